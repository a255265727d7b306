//! What the API and the page show of a precision sweep (`GET /api/sweeps/{id}/precision`),
//! and the outcome stored beside the estimate when it ends.

use serde::Serialize;
use serde_json::{Map, Value};
use utoipa::ToSchema;

use super::PrecisionEstimate;
use crate::definition::{SweepDefinition, Target};
use crate::error::{ApiError, ApiResult};
use crate::store::{columns, Db};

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
    let Some((target, value)) = def.precision.and_then(|p| p.target()) else {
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
