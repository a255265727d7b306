//! Sweeps that ask for a precision (`"precision": {"alpha": 0.03}` with `"realizations":
//! {"min": 3, "max": 20}`): the checks of the definition, the units stored with the sweep,
//! the decisions that add seeds (taken by the sweep watcher, [`decide_all`]), what the
//! estimate expects (`estimate`), and the units' state for the API and the page.
//!
//! The policy itself is `dem::precision`'s. A decision is taken for a unit when every
//! uplift test of its current seeds has ended, from those results alone, so the same sweep
//! on the same results gets the same seeds whatever order its tests finish in. Each
//! decision is one call of the job writer: the unit's row is moved on from the `batch` it
//! was read at (nothing is written when another decision got there first), the decision is
//! recorded, and the jobs it adds are stored and queued, all in one transaction: a
//! coordinator killed mid-decision leaves either all of it or none, and the next start
//! takes the same decision again.

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::time::{Duration, Instant};

use dem::group_fit::{self, GroupRun};
use dem::precision::{self as policy, Decision};
use rusqlite::params;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use utoipa::ToSchema;

use crate::definition::{Output, Realizations, SweepDefinition, Target};
use crate::error::{ApiError, ApiResult};
use crate::jobs::expansion;
use crate::store::{columns, now_ms, Db};
use crate::AppState;

/// A precision sweep's target and units, made by the expansion.
#[derive(Clone, Debug)]
pub struct PrecisionPlan {
    /// The output the target is for.
    pub target: Target,
    /// The relative standard error to reach [-].
    pub value: f64,
    /// Seeds every unit runs first, and at most [-].
    pub min: u32,
    pub max: u32,
    /// The units: fit groups (alpha) or grid points (f0, f_post).
    pub units: Vec<Unit>,
}

/// One unit of a precision sweep.
#[derive(Clone, Debug)]
pub struct Unit {
    /// The fit group's key (alpha) or the grid point's index (f0, f_post).
    pub key: String,
    /// The grid points it holds.
    pub points: Vec<i64>,
}

/// The relative per-seed standard deviations assumed without earlier runs of similar scenes:
/// those of docs/accuracy.md's paper settings (5 seeds at H/B = 1 and 2: F0's standard error
/// 3.5-4.5 %, alpha's 4.8-6.1 %, times sqrt(5)) [-].
const PRIOR_RELATIVE_SD: [(Target, f64); 3] = [
    (Target::Alpha, 0.12),
    (Target::F0, 0.09),
    (Target::FPost, 0.09),
];

/// Checks a definition's `precision` and `realizations` together: one target, in (0, 1],
/// on an output the sweep requires, with `realizations` as `{min, max}`, 2 <= min <= max;
/// a range without a target is refused. Returns the target.
pub fn check(def: &SweepDefinition, requires: &[Output]) -> ApiResult<Option<(Target, f64)>> {
    let range = match def.realizations {
        Some(Realizations::Range { min, max }) => Some((min, max)),
        _ => None,
    };
    let Some(precision) = &def.precision else {
        if range.is_some() {
            return Err(ApiError::invalid(
                "realizations",
                "a range {min, max} needs a precision target (\"precision\": {\"alpha\": 0.03}); \
                 give a count otherwise",
            ));
        }
        return Ok(None);
    };
    let targets = precision.targets();
    let [(target, value)] = targets[..] else {
        return Err(ApiError::invalid(
            "precision",
            "name exactly one target: alpha, f0 or f_post",
        ));
    };
    let field = format!("precision.{}", target.as_str());
    if !(value > 0.0 && value <= 1.0) {
        return Err(ApiError::invalid(
            field,
            format!("a relative standard error in (0, 1], got {value}"),
        ));
    }
    if !requires.contains(&target.output()) {
        return Err(ApiError::invalid(
            field,
            format!(
                "the sweep does not require {} (requires: {}); add it to `requires`",
                target.output().as_str(),
                requires
                    .iter()
                    .map(|o| o.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    let Some((min, max)) = range else {
        return Err(ApiError::invalid(
            "realizations",
            "a precision target needs realizations as {\"min\": 3, \"max\": 20}",
        ));
    };
    if min < 2 {
        return Err(ApiError::invalid(
            "realizations.min",
            format!("at least 2 (a standard error needs two seeds), got {min}"),
        ));
    }
    if max < min || max > crate::definition::MAX_REALIZATIONS {
        return Err(ApiError::invalid(
            "realizations.max",
            format!(
                "in [min, {}] = [{min}, {}], got {max}",
                crate::definition::MAX_REALIZATIONS,
                crate::definition::MAX_REALIZATIONS
            ),
        ));
    }
    Ok(Some((target, value)))
}

/// Stores a precision sweep's units (each at `min` seeds, sampling) within the
/// submission's transaction.
pub(crate) fn store_units(
    conn: &rusqlite::Connection,
    sweep_id: &str,
    plan: &PrecisionPlan,
) -> rusqlite::Result<()> {
    let mut insert = conn.prepare_cached(
        "INSERT INTO precision_units (sweep_id, unit, points, seeds, batch, state, updated_ms)
         VALUES (?, ?, ?, ?, 0, 'sampling', ?)",
    )?;
    for u in &plan.units {
        let points = serde_json::to_string(&u.points).unwrap_or_else(|_| "[]".into());
        insert.execute(params![sweep_id, u.key, points, plan.min, now_ms()])?;
    }
    Ok(())
}

/// What the estimate expects of a precision sweep.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct PrecisionEstimate {
    /// The output and its target relative standard error [-].
    pub target: Target,
    pub value: f64,
    /// Seeds per unit: first, at most [-].
    pub min: u32,
    pub max: u32,
    /// Units (fit groups or grid points) [-].
    pub units: usize,
    /// The noise model: relative per-seed standard deviation s [-], where it comes from
    /// (`earlier runs`: the median over similar earlier groups or points, the same plate
    /// width and depth ratio with 3 seeds or more; `prior`: docs/accuracy.md's), and how
    /// many groups or points it rests on.
    pub relative_sd: f64,
    pub noise_source: String,
    pub noise_samples: usize,
    /// Seeds each unit is expected to need: the fewest n in [min, max] at which the policy
    /// would call a unit of this noise met (`dem::precision::expected_seeds`) [-].
    pub expected_seeds: u32,
    /// Uplift tests expected and at most [-].
    pub expected_uplift_tests: usize,
    pub most_uplift_tests: usize,
    /// Core-seconds expected and at most: the first seeds' estimate scaled by the seeds
    /// [core s].
    pub expected_core_seconds: f64,
    pub most_core_seconds: f64,
}

/// The relative per-seed standard deviation of `target` over earlier runs of scenes like
/// `scene` (the same plate width and depth ratio): the median over fit groups (alpha:
/// alpha_spread / |alpha| of `fits` rows with 3 seeds or more) or grid points (F0, F_post:
/// s / |mean| over the seeds of each (sweep, group, v_inf) with 3 or more), with how many
/// it rests on; None without any.
async fn earlier_noise(
    db: &Db,
    target: Target,
    scene: &dem::Scene,
) -> ApiResult<Option<(f64, usize)>> {
    let rows: Vec<f64> = match target {
        Target::Alpha => {
            let rows: Vec<(f64,)> = sqlx::query_as(
                "SELECT alpha_spread / ABS(alpha) FROM fits
                 WHERE plate_width = ? AND depth_ratio = ? AND realizations >= 3
                   AND alpha_spread IS NOT NULL AND alpha IS NOT NULL AND alpha != 0",
            )
            .bind(scene.plate_width)
            .bind(scene.depth_ratio)
            .fetch_all(&db.reader)
            .await?;
            rows.into_iter().map(|r| r.0).collect()
        }
        Target::F0 | Target::FPost => {
            let col = if target == Target::F0 { "f0" } else { "f_post" };
            // (n, sum, sum of squares) of the values over their mean, per point: SQLite has
            // no SQRT, so s = sqrt((sum x^2 - (sum x)^2 / n) / (n - 1)) is taken here.
            let rows: Vec<(i64, f64, f64)> = sqlx::query_as(&format!(
                "SELECT COUNT(*), SUM(x) / AVG(x), SUM(x * x) / (AVG(x) * AVG(x))
                 FROM (SELECT sweep_id, group_key, v_inf, {col} AS x FROM runs
                       WHERE plate_width = ? AND depth_ratio = ? AND {col} IS NOT NULL)
                 GROUP BY sweep_id, group_key, v_inf
                 HAVING COUNT(*) >= 3 AND AVG(x) != 0"
            ))
            .bind(scene.plate_width)
            .bind(scene.depth_ratio)
            .fetch_all(&db.reader)
            .await?;
            rows.into_iter()
                .map(|(n, sum, sum_sq)| {
                    let n = n as f64;
                    ((sum_sq - sum * sum / n) / (n - 1.0)).max(0.0).sqrt()
                })
                .collect()
        }
    };
    let mut v: Vec<f64> = rows.into_iter().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return Ok(None);
    }
    v.sort_by(f64::total_cmp);
    Ok(Some((v[v.len() / 2], v.len())))
}

/// What a precision sweep is expected to cost, from its first seeds' estimate
/// (`first_core_seconds` for `first_uplift_tests` tests at `min` seeds).
pub async fn estimate(
    db: &Db,
    def: &SweepDefinition,
    plan: &PrecisionPlan,
    first_uplift_tests: usize,
    first_core_seconds: f64,
) -> ApiResult<PrecisionEstimate> {
    let scene: dem::Scene = serde_json::from_value(Value::Object(def.scene.clone()))
        .map_err(|e| ApiError::invalid("scene", e.to_string()))?;
    let (relative_sd, noise_source, noise_samples) =
        match earlier_noise(db, plan.target, &scene).await? {
            Some((s, n)) => (s, "earlier runs".to_string(), n),
            None => {
                let prior = PRIOR_RELATIVE_SD
                    .iter()
                    .find(|(t, _)| *t == plan.target)
                    .map_or(0.1, |p| p.1);
                (prior, "prior".to_string(), 0)
            }
        };
    let expected_seeds = policy::expected_seeds(relative_sd, plan.value, plan.min, plan.max);
    let per_seed = |n: u32| f64::from(n) / f64::from(plan.min.max(1));
    Ok(PrecisionEstimate {
        target: plan.target,
        value: plan.value,
        min: plan.min,
        max: plan.max,
        units: plan.units.len(),
        relative_sd,
        noise_source,
        noise_samples,
        expected_seeds,
        expected_uplift_tests: (first_uplift_tests as f64 * per_seed(expected_seeds)).round()
            as usize,
        most_uplift_tests: (first_uplift_tests as f64 * per_seed(plan.max)).round() as usize,
        expected_core_seconds: first_core_seconds * per_seed(expected_seeds),
        most_core_seconds: first_core_seconds * per_seed(plan.max),
    })
}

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
    let Some((target, value)) = def.precision.and_then(|p| p.targets().first().copied()) else {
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

/// A unit as the API shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct UnitState {
    /// The fit group's key (alpha) or the grid point's index (f0, f_post).
    pub unit: String,
    /// The fit group's scene fields (alpha), by name; empty for a grid point.
    #[schema(value_type = Object)]
    pub group: Map<String, Value>,
    /// The grid points it holds.
    pub points: Vec<i64>,
    /// Seeds asked for so far [-].
    pub seeds: i64,
    /// `sampling` (tests of its seeds still running, or a decision due), `met`,
    /// `max_reached` (the target is out of reach within `max`; the results are kept),
    /// `no_result` (every test failed), or `stopped` (the sweep was cancelled while sampling).
    pub state: String,
    /// The relative standard error at the last decision [-]; null before the first.
    pub achieved: Option<f64>,
    /// Decisions taken [-].
    pub decisions: i64,
}

/// A precision sweep's target and units (`GET /api/sweeps/{id}/precision`).
#[derive(Debug, Serialize, ToSchema)]
pub struct PrecisionState {
    /// The output and the relative standard error asked for [-].
    pub target: Target,
    pub value: f64,
    /// Seeds per unit: first, at most [-].
    pub min: u32,
    pub max: u32,
    /// Units by state: met, max_reached, no_result, sampling (or stopped) [-].
    pub met: usize,
    pub max_reached: usize,
    pub no_result: usize,
    pub sampling: usize,
    /// Seeds over all units [-].
    pub seeds: i64,
    /// What the estimate expected (null for a sweep stored before it was made).
    pub expected: Option<PrecisionEstimate>,
    /// The units.
    pub units: Vec<UnitState>,
}

/// The precision state of a sweep; None when it states no precision.
pub async fn state_of(db: &Db, sweep_id: &str) -> ApiResult<Option<PrecisionState>> {
    let row: Option<(String, String, Option<String>)> =
        sqlx::query_as("SELECT definition, state, estimate FROM sweeps WHERE id = ?")
            .bind(sweep_id)
            .fetch_optional(&db.reader)
            .await?;
    let Some((definition, sweep_state, estimate)) = row else {
        return Err(ApiError::not_found("id", format!("no sweep {sweep_id}")));
    };
    let def: SweepDefinition = serde_json::from_str(&definition)
        .map_err(|e| ApiError::Internal(format!("sweep {sweep_id}'s definition: {e}")))?;
    let Some((target, value)) = def.precision.and_then(|p| p.targets().first().copied()) else {
        return Ok(None);
    };
    let rows: Vec<(String, String, i64, i64, String, Option<f64>)> = sqlx::query_as(
        "SELECT unit, points, seeds, batch, state, achieved FROM precision_units
         WHERE sweep_id = ? ORDER BY unit",
    )
    .bind(sweep_id)
    .fetch_all(&db.reader)
    .await?;
    let units: Vec<UnitState> = rows
        .into_iter()
        .map(|(unit, points, seeds, batch, state, achieved)| {
            let group = if target == Target::Alpha {
                columns::group_values(&unit).unwrap_or_default()
            } else {
                Map::new()
            };
            let state = if state == "sampling" && sweep_state != "active" {
                "stopped".to_string()
            } else {
                state
            };
            UnitState {
                unit,
                group,
                points: serde_json::from_str(&points).unwrap_or_default(),
                seeds,
                state,
                achieved,
                decisions: batch,
            }
        })
        .collect();
    let count = |s: &str| units.iter().filter(|u| u.state == s).count();
    let expected = estimate
        .and_then(|e| serde_json::from_str::<Value>(&e).ok())
        .and_then(|e| serde_json::from_value(e["precision"].clone()).ok());
    Ok(Some(PrecisionState {
        target,
        value,
        min: def.realization_count(),
        max: def.realization_max(),
        met: count("met"),
        max_reached: count("max_reached"),
        no_result: count("no_result"),
        sampling: count("sampling") + count("stopped"),
        seeds: units.iter().map(|u| u.seeds).sum(),
        expected,
        units,
    }))
}

/// What a precision sweep took beside what its estimate expected, written when it ends
/// (`sweeps.precision_outcome`): JSON `{expected, seeds, uplift_tests, core_seconds, met,
/// max_reached, no_result, units}`; None for a sweep without a precision.
pub async fn outcome(db: &Db, sweep_id: &str) -> ApiResult<Option<String>> {
    let Some(p) = state_of(db, sweep_id).await? else {
        return Ok(None);
    };
    let (tests, core_s): (i64, f64) =
        sqlx::query_as("SELECT COUNT(*), COALESCE(SUM(wall_s), 0) FROM runs WHERE sweep_id = ?")
            .bind(sweep_id)
            .fetch_one(&db.reader)
            .await?;
    let out = serde_json::json!({
        "expected": p.expected,
        "units": p.units.len(),
        "seeds": p.seeds,
        "uplift_tests": tests,
        "core_seconds": core_s,
        "met": p.met,
        "max_reached": p.max_reached,
        "no_result": p.no_result,
    });
    Ok(Some(out.to_string()))
}
