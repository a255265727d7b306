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
//!
//! By concern: this module the plan, the checks and the units stored at submission;
//! `estimate.rs` what a target is expected to cost; `decide.rs` the decisions; `view.rs`
//! what the API and the page show, and the outcome stored when a sweep ends.

use rusqlite::params;

use crate::definition::{Output, Realizations, SweepDefinition, Target};
use crate::error::{ApiError, ApiResult};
use crate::store::now_ms;

mod decide;
mod estimate;
mod view;

pub use decide::decide;
pub(crate) use decide::{decide_all, Looked};
pub use estimate::{estimate, PrecisionEstimate};
pub use view::{outcome, state_of, PrecisionState, UnitState};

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
