//! Convergence studies of a sweep (`GET /api/sweeps/{id}/convergence`), computed by
//! `dem::convergence` from the sweep's finished runs.
//!
//! One study per grid field that is a [`Knob`] with at least two values: each run's group is
//! its scene less that knob, v_inf and seed (so the other grid fields separate groups), and
//! its knob value comes from its scene. Then, when the sweep has two realisations or more, a
//! `realizations` study over the fit groups with the counts 1, 3, 5, ... and n.

use dem::convergence::{self, Knob, KnobStudy, RunRecord};
use dem::Scene;

use crate::definition::SweepDefinition;
use crate::error::{ApiError, ApiResult};
use crate::store::Db;

/// The knobs a sweep varies: its grid fields that are knobs with two values or more, in
/// the grid's (sorted) order.
pub fn knobs_of(def: &SweepDefinition) -> Vec<Knob> {
    def.grid
        .iter()
        .filter(|(_, values)| values.len() >= 2)
        .filter_map(|(field, _)| Knob::from_field(field))
        .collect()
}

/// One finished run: its scene (the job's payload), fit group and measurements.
type Row = (
    String,
    String,
    f64,
    i64,
    f64,
    Option<f64>,
    f64,
    i64,
    i64,
    f64,
);

/// The studies of a sweep over its finished runs (empty when it varies no knob and has one
/// realisation).
pub async fn studies(db: &Db, sweep_id: &str, def: &SweepDefinition) -> ApiResult<Vec<KnobStudy>> {
    let knobs = knobs_of(def);
    let realizations = def.realization_max() as usize;
    if knobs.is_empty() && realizations < 2 {
        return Ok(Vec::new());
    }
    let rows: Vec<Row> = sqlx::query_as(
        "SELECT j.payload, r.group_key, r.v_inf, r.seed, r.f0, r.f_post, r.f_s, r.steps,
                r.grains, r.wall_s
         FROM runs r JOIN jobs j ON j.id = r.run_id
         WHERE r.sweep_id = ? ORDER BY r.run_id",
    )
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    tokio::task::spawn_blocking(move || compute(&knobs, realizations, &rows))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
}

/// Studies already computed, by sweep, with the number of finished uplift tests they
/// were computed from: a request recomputes only when results have landed since (the
/// count kept in `sweep_counts` changed), one computation at a time.
#[derive(Default)]
pub struct Cache {
    done: std::sync::Mutex<std::collections::HashMap<String, (i64, Vec<KnobStudy>)>>,
    computing: tokio::sync::Mutex<()>,
}

impl Cache {
    fn get(&self, sweep_id: &str, finished: i64) -> Option<Vec<KnobStudy>> {
        let done = self.done.lock().ok()?;
        done.get(sweep_id)
            .filter(|(n, _)| *n == finished)
            .map(|(_, s)| s.clone())
    }
}

/// [`studies`] through the cache: computed once per change of the sweep's finished runs.
pub async fn cached_studies(
    db: &Db,
    cache: &Cache,
    sweep_id: &str,
    def: &SweepDefinition,
) -> ApiResult<Vec<KnobStudy>> {
    let finished = || async {
        let n: Option<(i64,)> = sqlx::query_as(
            "SELECT n FROM sweep_counts WHERE sweep_id = ? AND kind = 'uplift' AND state = 'done'",
        )
        .bind(sweep_id)
        .fetch_optional(&db.reader)
        .await?;
        Ok::<_, ApiError>(n.map_or(0, |n| n.0))
    };
    let n = finished().await?;
    if let Some(s) = cache.get(sweep_id, n) {
        return Ok(s);
    }
    let _one = cache.computing.lock().await;
    // Counted before the runs are read: a run landing meanwhile makes the next request
    // recompute rather than serve a study that lacks it.
    let n = finished().await?;
    if let Some(s) = cache.get(sweep_id, n) {
        return Ok(s);
    }
    let out = studies(db, sweep_id, def).await?;
    if let Ok(mut done) = cache.done.lock() {
        done.insert(sweep_id.to_string(), (n, out.clone()));
    }
    Ok(out)
}

/// The studies from the rows (the work of [`studies`], off the async threads).
fn compute(knobs: &[Knob], realizations: usize, rows: &[Row]) -> ApiResult<Vec<KnobStudy>> {
    let mut scenes = Vec::with_capacity(rows.len());
    for (payload, ..) in rows {
        let scene: Scene = serde_json::from_str(payload)
            .map_err(|e| ApiError::Internal(format!("a run's scene: {e}")))?;
        scenes.push(scene);
    }
    let records = |knob: Option<Knob>| -> Vec<RunRecord> {
        rows.iter()
            .zip(&scenes)
            .map(|(row, scene)| {
                let (_, _, v_inf, seed, f0, f_post, f_s, steps, grains, wall_s) = row;
                RunRecord {
                    knob_value: knob.and_then(|k| k.value_of(scene)),
                    group: convergence::group_of(scene, knob),
                    v_inf: *v_inf,
                    seed: (*seed).max(0) as u64,
                    f0: *f0,
                    f_post: *f_post,
                    f_s: *f_s,
                    steps: (*steps).max(0) as u64,
                    grains: (*grains).max(0) as usize,
                    wall_s: *wall_s,
                }
            })
            .collect()
    };
    let mut out: Vec<KnobStudy> = knobs
        .iter()
        .map(|&k| convergence::study(k, &records(Some(k))))
        .collect();
    if realizations >= 2 {
        out.push(convergence::realisations_study(
            &records(None),
            &convergence::realisation_counts(realizations),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knobs_are_the_grid_fields_with_two_values_that_are_knobs() {
        let def: SweepDefinition = serde_json::from_str(
            r#"{"grid": {"v_inf": [1, 2], "dt_fraction": [0.05, 0.1],
                         "youngs_modulus": [1e4], "stop_after_peak": [null, 1]}}"#,
        )
        .expect("definition");
        assert_eq!(
            knobs_of(&def),
            vec![Knob::DtFraction, Knob::StopAfterPeak],
            "v_inf is physics, one modulus is no study"
        );
    }

    fn row(scene: &Scene, f0: f64, steps: i64) -> Row {
        (
            serde_json::to_string(scene).unwrap(),
            dem::fields::group_key(scene, None),
            scene.v_inf,
            scene.seed as i64,
            f0,
            None,
            100.0,
            steps,
            50,
            0.1,
        )
    }

    #[test]
    fn other_grid_fields_separate_the_groups_of_a_knob() {
        let mut rows = Vec::new();
        for (tau, dt, seed, f0, steps) in [
            (1.0, 0.05, 1, 200.0, 100),
            (1.0, 0.05, 2, 210.0, 100),
            (1.0, 0.1, 1, 220.0, 50),
            (1.0, 0.1, 2, 230.0, 50),
            (0.5, 0.05, 1, 400.0, 100),
            (0.5, 0.05, 2, 410.0, 100),
            (0.5, 0.1, 1, 440.0, 50),
            (0.5, 0.1, 2, 450.0, 50),
        ] {
            let scene = Scene {
                tau,
                dt_fraction: dt,
                seed,
                ..Scene::default()
            };
            rows.push(row(&scene, f0, steps));
        }
        let out = compute(&[Knob::DtFraction], 2, &rows).expect("studies");
        assert_eq!(out.len(), 2);
        let dt = &out[0];
        assert_eq!(dt.knob, "dt_fraction");
        assert_eq!(dt.finest, Some(0.05));
        let coarse = &dt.points[1];
        let f0 = coarse.f0.as_ref().expect("F0 metric");
        assert_eq!(f0.points, 2, "one point per tau");
        assert!((coarse.cost.relative - 0.5).abs() < 1e-12);
        // tau = 1: 225/205 - 1; tau = 0.5: 445/405 - 1.
        let bias = (225.0 / 205.0 + 445.0 / 405.0) / 2.0 - 1.0;
        assert!((f0.bias - bias).abs() < 1e-12, "{f0:?}");
        let r = &out[1];
        assert_eq!(r.knob, "realizations");
        let counts: Vec<Option<f64>> = r.points.iter().map(|p| p.value).collect();
        assert_eq!(counts, vec![Some(1.0), Some(2.0)]);
        assert_eq!(
            r.points[0].f0.as_ref().map(|m| m.points),
            Some(4),
            "(tau, dt) groups"
        );
    }
}
