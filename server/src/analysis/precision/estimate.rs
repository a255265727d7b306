//! What a precision sweep is expected to cost: the noise model (earlier runs of similar
//! scenes, else a stated prior) and the expected seeds of `dem::precision::expected_seeds`.

use dem::precision as policy;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::ToSchema;

use super::PrecisionPlan;
use crate::definition::{SweepDefinition, Target};
use crate::error::{ApiError, ApiResult};
use crate::store::Db;

/// The relative per-seed standard deviations assumed without earlier runs of similar scenes:
/// those of docs/accuracy.md's paper settings (5 seeds at H/B = 1 and 2: F0's standard error
/// 3.5-4.5 %, alpha's 4.8-6.1 %, times sqrt(5)) [-].
const PRIOR_RELATIVE_SD: [(Target, f64); 3] = [
    (Target::Alpha, 0.12),
    (Target::F0, 0.09),
    (Target::FPost, 0.09),
];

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
