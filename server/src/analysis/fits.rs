//! Fits of F0 = F_s + alpha v_inf per group of a sweep (all scene fields but v_inf, seed and
//! the early stop's guard, `dem::fields::group_key`),
//! with `dem::analysis`: alpha with F_s fixed at the group's mean measured f_s, the
//! free-intercept fit, the spread of alpha across realisations (one fixed-intercept fit per
//! seed, then their standard deviation), the model's alpha from the measured M_h and t_w with
//! beta = 2, and beta fitted over all groups of the sweep.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use dem::analysis;
use dem::fields::ValueType;
use dem::group_fit::{self, GroupFit, GroupRun};
use rusqlite::types::Value as SqlValue;
use serde::Serialize;
use serde_json::{Map, Value};
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult};
use crate::store::columns;
use crate::store::{now_ms, Db};

/// One row of `fits`.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Fit {
    /// Canonical JSON of the group's scene, v_inf, seed and the early stop's guard left out
    /// (`dem::fields::group_key`).
    pub group_key: String,
    /// The group's scene fields: every field of `dem::fields::SCENE_FIELDS` but v_inf and
    /// seed, by name (unset optional fields null).
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub group: Map<String, Value>,
    /// Finished uplift tests in the group.
    pub runs: i64,
    /// Distinct v_inf values.
    pub velocities: i64,
    /// Distinct seeds.
    pub realizations: i64,
    /// Mean formula capacity F_s = N_gamma M_h g of the group's runs [mg].
    pub f_s: f64,
    /// alpha with F_s fixed by each run's formula value, sum v (F0 - F_s) / sum v^2 over the
    /// runs (`dem::group_fit`, the paper's convention) [m sqrt(g/d)].
    pub alpha: Option<f64>,
    /// Standard error of `alpha`: the delete-one-seed jackknife over the group's seeds
    /// (null with one seed) [m sqrt(g/d)].
    pub alpha_error: Option<f64>,
    /// alpha with each seed's measured quasi-static F0 (its runs at v_inf <= 0.1 sqrt(gd))
    /// as intercept, over its faster runs, and its jackknife error; null without such runs
    /// [m sqrt(g/d)].
    pub alpha_qs: Option<f64>,
    pub alpha_qs_error: Option<f64>,
    /// alpha of the free-intercept fit.
    pub alpha_free: Option<f64>,
    pub intercept_free: Option<f64>,
    pub alpha_free_error: Option<f64>,
    /// Standard deviation across realisations of the per-seed alpha.
    pub alpha_spread: Option<f64>,
    /// Mean measured M_h [m] and t_w [t_g].
    pub m_h: f64,
    pub t_w: f64,
    /// The model's alpha with beta = 2.
    pub model_alpha: f64,
    /// beta fitted over the sweep, and the model's alpha with it.
    pub beta: Option<f64>,
    pub model_alpha_beta: Option<f64>,
}

/// What a fit needs of one run: its group, abscissa, seed and measurements.
#[derive(sqlx::FromRow)]
struct RunRow {
    group_key: String,
    v_inf: f64,
    seed: i64,
    f0: f64,
    f_s: f64,
    m_h: f64,
    t_w: f64,
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Computes the fits of a sweep from its runs: one [`group_fit::fit_group`] per group, and
/// beta over the sweep's groups.
fn compute(rows: &[RunRow]) -> ApiResult<Vec<Fit>> {
    let mut groups: BTreeMap<&str, Vec<GroupRun>> = BTreeMap::new();
    for r in rows {
        groups.entry(&r.group_key).or_default().push(GroupRun {
            seed: r.seed as u64,
            v_inf: r.v_inf,
            f0: r.f0,
            f_s: r.f_s,
            m_h: r.m_h,
            t_w: r.t_w,
        });
    }
    let mut fits: Vec<(f64, GroupFit, Fit)> = groups
        .iter()
        .map(|(key, runs)| {
            let group = columns::group_values(key)
                .map_err(|e| ApiError::Internal(format!("group_key {key}: {e}")))?;
            let tau = group.get("tau").and_then(Value::as_f64).unwrap_or(f64::NAN);
            let g = group_fit::fit_group(runs, tau, &BTreeMap::new());
            let fit = Fit {
                group_key: key.to_string(),
                group,
                runs: g.runs as i64,
                velocities: g.velocities as i64,
                realizations: g.realizations as i64,
                f_s: g.f_s,
                alpha: g.alpha,
                alpha_error: g.alpha_error,
                alpha_qs: g.alpha_qs,
                alpha_qs_error: g.alpha_qs_error,
                alpha_free: g.alpha_free,
                intercept_free: g.intercept_free,
                alpha_free_error: g.alpha_free_error,
                alpha_spread: g.alpha_spread,
                m_h: g.m_h,
                t_w: g.t_w,
                model_alpha: g.model_alpha,
                beta: None,
                model_alpha_beta: None,
            };
            Ok((tau, g, fit))
        })
        .collect::<ApiResult<_>>()?;
    let by_tau: Vec<(f64, &GroupFit)> = fits.iter().map(|(t, g, _)| (*t, g)).collect();
    if let Some(beta) = group_fit::fit_beta(&by_tau) {
        for (tau, _, f) in &mut fits {
            f.beta = Some(beta);
            f.model_alpha_beta = finite(analysis::model_alpha(f.m_h, f.t_w, *tau, beta));
        }
    }
    Ok(fits.into_iter().map(|(_, _, f)| f).collect())
}

/// A stored row of `fits` less its group fields (rebuilt from `group_key`).
#[derive(sqlx::FromRow)]
struct StoredFit {
    group_key: String,
    runs: i64,
    velocities: i64,
    realizations: i64,
    f_s: f64,
    alpha: Option<f64>,
    alpha_error: Option<f64>,
    alpha_qs: Option<f64>,
    alpha_qs_error: Option<f64>,
    alpha_free: Option<f64>,
    intercept_free: Option<f64>,
    alpha_free_error: Option<f64>,
    alpha_spread: Option<f64>,
    m_h: f64,
    t_w: f64,
    model_alpha: f64,
    beta: Option<f64>,
    model_alpha_beta: Option<f64>,
}

/// The sweep's rows of `fits` as stored (what the sweep watcher last computed, see
/// `tasks.rs`), in group order. Only reads.
pub async fn stored(db: &Db, sweep_id: &str) -> ApiResult<Vec<Fit>> {
    let rows: Vec<StoredFit> = sqlx::query_as(&format!(
        "SELECT group_key, {} FROM fits WHERE sweep_id = ? ORDER BY group_key",
        STATS.join(", ")
    ))
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    rows.into_iter()
        .map(|r| {
            let group = columns::group_values(&r.group_key)
                .map_err(|e| ApiError::Internal(format!("group_key {}: {e}", r.group_key)))?;
            Ok(Fit {
                group_key: r.group_key,
                group,
                runs: r.runs,
                velocities: r.velocities,
                realizations: r.realizations,
                f_s: r.f_s,
                alpha: r.alpha,
                alpha_error: r.alpha_error,
                alpha_qs: r.alpha_qs,
                alpha_qs_error: r.alpha_qs_error,
                alpha_free: r.alpha_free,
                intercept_free: r.intercept_free,
                alpha_free_error: r.alpha_free_error,
                alpha_spread: r.alpha_spread,
                m_h: r.m_h,
                t_w: r.t_w,
                model_alpha: r.model_alpha,
                beta: r.beta,
                model_alpha_beta: r.model_alpha_beta,
            })
        })
        .collect()
}

/// The insert of one row of `fits`: the sweep, the group's key and scene fields (every
/// group field of `dem::fields`), its statistics and the time.
fn insert_sql() -> &'static str {
    static SQL: OnceLock<String> = OnceLock::new();
    SQL.get_or_init(|| {
        let mut names = vec!["sweep_id", "group_key"];
        names.extend(columns::group_fields().map(|f| f.name));
        names.extend(STATS);
        names.push("updated_ms");
        let marks = vec!["?"; names.len()].join(", ");
        format!("INSERT INTO fits ({}) VALUES ({marks})", names.join(", "))
    })
}

/// The statistics columns of `fits`, in the order [`refresh`] binds them.
const STATS: [&str; 17] = [
    "runs",
    "velocities",
    "realizations",
    "f_s",
    "alpha",
    "alpha_error",
    "alpha_qs",
    "alpha_qs_error",
    "alpha_free",
    "intercept_free",
    "alpha_free_error",
    "alpha_spread",
    "m_h",
    "t_w",
    "model_alpha",
    "beta",
    "model_alpha_beta",
];

/// Recomputes the sweep's rows of `fits` from its runs and returns them.
pub async fn refresh(db: &Db, sweep_id: &str) -> ApiResult<Vec<Fit>> {
    let rows: Vec<RunRow> = sqlx::query_as(
        "SELECT group_key, v_inf, seed, f0, f_s, m_h, t_w
         FROM runs WHERE sweep_id = ? ORDER BY run_id",
    )
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    let fits = compute(&rows)?;
    let now = now_ms();
    let rows: Vec<Vec<SqlValue>> = fits
        .iter()
        .map(|f| insert_values(sweep_id, f, now))
        .collect();
    let sweep = sweep_id.to_string();
    // On the job writer, like every write: answered after its COMMIT, and a COMMIT that
    // fails (a full disk) leaves no transaction open behind it (store::writer).
    db.write(move |conn| {
        conn.prepare_cached("DELETE FROM fits WHERE sweep_id = ?")?
            .execute([&sweep])?;
        let mut insert = conn.prepare_cached(insert_sql())?;
        for row in &rows {
            insert.execute(rusqlite::params_from_iter(row))?;
        }
        Ok(Ok(()))
    })
    .await?;
    Ok(fits)
}

/// The values of one row of `fits`, in the order of [`insert_sql`]: the sweep, the group's
/// key and scene fields (flags as 0/1), its statistics ([`STATS`]) and the time [Unix ms].
fn insert_values(sweep_id: &str, f: &Fit, now_ms: i64) -> Vec<SqlValue> {
    let real = |x: Option<f64>| x.map_or(SqlValue::Null, SqlValue::Real);
    let mut row = vec![
        SqlValue::Text(sweep_id.to_string()),
        SqlValue::Text(f.group_key.clone()),
    ];
    for field in columns::group_fields() {
        let v = f.group.get(field.name).unwrap_or(&Value::Null);
        row.push(match field.value_type {
            ValueType::Bool => v
                .as_bool()
                .map_or(SqlValue::Null, |b| SqlValue::Integer(i64::from(b))),
            ValueType::Integer => v.as_i64().map_or(SqlValue::Null, SqlValue::Integer),
            _ => real(v.as_f64()),
        });
    }
    row.extend([
        SqlValue::Integer(f.runs),
        SqlValue::Integer(f.velocities),
        SqlValue::Integer(f.realizations),
        SqlValue::Real(f.f_s),
        real(f.alpha),
        real(f.alpha_error),
        real(f.alpha_qs),
        real(f.alpha_qs_error),
        real(f.alpha_free),
        real(f.intercept_free),
        real(f.alpha_free_error),
        real(f.alpha_spread),
        SqlValue::Real(f.m_h),
        SqlValue::Real(f.t_w),
        SqlValue::Real(f.model_alpha),
        real(f.beta),
        real(f.model_alpha_beta),
        SqlValue::Integer(now_ms),
    ]);
    row
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(v: f64, seed: i64, f0: f64) -> RunRow {
        RunRow {
            group_key: dem::fields::group_key(&dem::Scene::default(), None),
            v_inf: v,
            seed,
            f0,
            f_s: 100.0,
            m_h: 100.0,
            t_w: 0.1,
        }
    }

    #[test]
    fn exact_line_gives_its_slope_and_no_spread() {
        let rows: Vec<RunRow> = [1, 2]
            .iter()
            .flat_map(|&s| [0.5, 1.0, 2.0].map(|v| run(v, s, 100.0 + 300.0 * v)))
            .collect();
        let fits = compute(&rows).expect("fits");
        assert_eq!(fits.len(), 1);
        let f = &fits[0];
        let alpha = f.alpha.expect("fixed-intercept fit");
        assert!((alpha - 300.0).abs() < 1e-9, "alpha {alpha}");
        assert!((f.alpha_free.unwrap() - 300.0).abs() < 1e-9);
        assert!(f.alpha_spread.unwrap() < 1e-9);
        assert_eq!((f.runs, f.velocities, f.realizations), (6, 3, 2));
        let model = analysis::model_alpha(100.0, 0.1, 1.0, 2.0);
        assert!((f.model_alpha - model).abs() < 1e-9);
    }
}
