//! The decisions of precision sweeps: a unit whose current seeds have all ended is met, at
//! max, without result, or given more seeds; one job-writer transaction each, guarded by the
//! unit's `batch` (the parent module's doc says why).

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::time::{Duration, Instant};

use dem::group_fit::{self, GroupRun};
use dem::precision::{self as policy, Decision};
use rusqlite::params;

use crate::definition::{SweepDefinition, Target};
use crate::error::{ApiError, ApiResult};
use crate::jobs::expansion;
use crate::store::now_ms;
use crate::AppState;

/// One unit as stored.
#[derive(Clone, Debug, sqlx::FromRow)]
struct UnitRow {
    unit: String,
    points: String,
    seeds: i64,
    batch: i64,
}

/// A finished run of a precision sweep, as a decision needs it.
#[derive(sqlx::FromRow)]
struct RunRow {
    point: i64,
    seed: i64,
    v_inf: f64,
    f0: f64,
    f_s: f64,
    m_h: f64,
    t_w: f64,
    f_post: Option<f64>,
}

/// The achieved relative standard error of a unit over its runs.
fn achieved(target: Target, runs: &[&RunRow]) -> Option<f64> {
    match target {
        Target::Alpha => {
            let rs: Vec<GroupRun> = runs
                .iter()
                .map(|r| GroupRun {
                    seed: r.seed as u64,
                    v_inf: r.v_inf,
                    f0: r.f0,
                    f_s: r.f_s,
                    m_h: r.m_h,
                    t_w: r.t_w,
                })
                .collect();
            policy::relative_error_of_alpha(&group_fit::fit_group(&rs, f64::NAN, &BTreeMap::new()))
        }
        Target::F0 => {
            policy::relative_error_of_mean(&runs.iter().map(|r| r.f0).collect::<Vec<_>>())
        }
        Target::FPost => policy::relative_error_of_mean(
            &runs.iter().filter_map(|r| r.f_post).collect::<Vec<_>>(),
        ),
    }
}

/// Sweeps whose decisions were last looked at, with the count of ended tests then.
#[derive(Default)]
pub struct Looked {
    at: HashMap<String, (i64, Instant)>,
}

/// Takes the due decisions of every active precision sweep (the sweep watcher's step,
/// before it ends sweeps): a sweep is looked at again when tests of it have ended since,
/// and at least every 10 s.
pub(crate) async fn decide_all(state: &AppState, looked: &mut Looked) -> ApiResult<()> {
    let sweeps: Vec<(String, i64)> = sqlx::query_as(
        "SELECT s.id, COALESCE((SELECT SUM(c.n) FROM sweep_counts c WHERE c.sweep_id = s.id
                                  AND c.kind = 'uplift'
                                  AND c.state IN ('done', 'failed', 'cancelled')), 0)
         FROM sweeps s WHERE s.state = 'active' AND s.submitting = 0
           AND EXISTS (SELECT 1 FROM precision_units u
                       WHERE u.sweep_id = s.id AND u.state = 'sampling')",
    )
    .fetch_all(&state.db.reader)
    .await?;
    looked.at.retain(|id, _| sweeps.iter().any(|s| &s.0 == id));
    for (id, ended) in sweeps {
        let due = looked
            .at
            .get(&id)
            .is_none_or(|&(n, at)| n != ended || at.elapsed() >= Duration::from_secs(10));
        if !due {
            continue;
        }
        decide(state, &id).await?;
        looked.at.insert(id, (ended, Instant::now()));
    }
    Ok(())
}

/// Takes the decisions of one sweep's units whose current seeds have all ended. Returns
/// the decisions taken.
pub async fn decide(state: &AppState, sweep_id: &str) -> ApiResult<usize> {
    let db = &state.db;
    let units: Vec<UnitRow> = sqlx::query_as(
        "SELECT unit, points, seeds, batch FROM precision_units
         WHERE sweep_id = ? AND state = 'sampling' ORDER BY unit",
    )
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    if units.is_empty() {
        return Ok(0);
    }
    let (definition,): (String,) = sqlx::query_as("SELECT definition FROM sweeps WHERE id = ?")
        .bind(sweep_id)
        .fetch_one(&db.reader)
        .await?;
    let def: SweepDefinition = serde_json::from_str(&definition)
        .map_err(|e| ApiError::Internal(format!("sweep {sweep_id}'s definition: {e}")))?;
    let Some((target, value)) = def.precision.and_then(|p| p.target()) else {
        return Ok(0);
    };
    let max = def.realization_max();
    let pending: Vec<(i64, i64)> = sqlx::query_as(
        "SELECT sj.point, COUNT(*) FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
         WHERE sj.sweep_id = ? AND j.kind = 'uplift'
           AND j.state IN ('waiting', 'queued', 'leased')
         GROUP BY sj.point",
    )
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    let busy: std::collections::HashSet<i64> =
        pending.iter().filter(|p| p.1 > 0).map(|p| p.0).collect();
    let ready: Vec<(UnitRow, Vec<i64>)> = units
        .into_iter()
        .filter_map(|u| {
            let points: Vec<i64> = serde_json::from_str(&u.points).ok()?;
            (!points.iter().any(|p| busy.contains(p))).then_some((u, points))
        })
        .collect();
    if ready.is_empty() {
        return Ok(0);
    }
    let runs: Vec<RunRow> = sqlx::query_as(
        "SELECT sj.point, r.seed, r.v_inf, r.f0, r.f_s, r.m_h, r.t_w, r.f_post
         FROM runs r JOIN sweep_jobs sj ON sj.job_id = r.run_id AND sj.sweep_id = r.sweep_id
         WHERE r.sweep_id = ? ORDER BY r.run_id",
    )
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    let mut by_point: HashMap<i64, Vec<&RunRow>> = HashMap::new();
    for r in &runs {
        by_point.entry(r.point).or_default().push(r);
    }
    let rates = crate::analysis::estimate::rates(state).await?;
    let mut taken = 0;
    for (unit, points) in ready {
        let rs: Vec<&RunRow> = points
            .iter()
            .flat_map(|p| by_point.get(p).into_iter().flatten().copied())
            .collect();
        let seeds = unit.seeds as u32;
        let e = achieved(target, &rs);
        let decision = policy::decide(seeds, e, value, max);
        let (added, priority) = match decision {
            Decision::Grow { to } => {
                let range: Range<u32> = seeds..to;
                let map: BTreeMap<usize, Range<u32>> = points
                    .iter()
                    .map(|&p| (p as usize, range.clone()))
                    .collect();
                let (d, max_jobs) = (def.clone(), state.config.max_jobs);
                let exp = tokio::task::spawn_blocking(move || {
                    expansion::expand_seeds(&d, &dem::Limits::default(), max_jobs, Some(&map))
                })
                .await
                .map_err(|e| ApiError::Internal(e.to_string()))??;
                let core_s: f64 = exp
                    .uplifts
                    .iter()
                    .map(|u| {
                        u.grain_steps / rates.rate("uplift", u.grains).grain_steps_per_core_second
                    })
                    .sum();
                let value_per_s =
                    policy::value_per_core_second(seeds, to, e.unwrap_or(f64::INFINITY), core_s);
                (Some(exp), Some(policy::priority_of_value(value_per_s)))
            }
            _ => (None, None),
        };
        let (name, to) = match decision {
            Decision::Met => ("met", seeds),
            Decision::MaxReached => ("max_reached", seeds),
            Decision::NoResult => ("no_result", seeds),
            Decision::Grow { to } => ("grow", to),
        };
        let state_after = if name == "grow" { "sampling" } else { name };
        let (sweep, key, batch) = (sweep_id.to_string(), unit.unit.clone(), unit.batch);
        let max_attempts = state.config.max_attempts;
        let moved = db
            .write(move |conn| {
                let changed = conn
                    .prepare_cached(
                        "UPDATE precision_units SET seeds = ?, batch = batch + 1, state = ?,
                                achieved = ?, updated_ms = ?
                         WHERE sweep_id = ? AND unit = ? AND batch = ? AND state = 'sampling'",
                    )?
                    .execute(params![to, state_after, e, now_ms(), &sweep, &key, batch])?;
                if changed == 0 {
                    // Another decision moved the unit on first: nothing written.
                    return Ok(Ok(false));
                }
                conn.prepare_cached(
                    "INSERT INTO precision_decisions (sweep_id, unit, batch, seeds_before,
                            seeds_after, achieved, decision, priority, decided_ms)
                     VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                )?
                .execute(params![
                    &sweep,
                    &key,
                    batch + 1,
                    seeds,
                    to,
                    e,
                    name,
                    priority,
                    now_ms()
                ])?;
                if let (Some(exp), Some(p)) = (&added, priority) {
                    crate::jobs::submission::store_added(conn, &sweep, exp, max_attempts, p)?;
                }
                Ok(Ok(true))
            })
            .await?;
        if moved {
            taken += 1;
            tracing::info!(sweep = %sweep_id, unit = %unit.unit, seeds, to, achieved = ?e,
                           decision = name, "precision decision");
        }
    }
    if taken > 0 {
        state.work.notify_waiters();
    }
    Ok(taken)
}
