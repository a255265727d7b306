//! What the coordinator tells about its sweeps: a sweep's stored row, its jobs counted per
//! state with the progress and ETA, the list of every sweep, and the jobs that failed for
//! good. Reads only (the sqlx reader pool).
//!
//! Counts come from `sweep_counts` (migrations 0005 and 0009), kept as jobs change state
//! (see `store::counts`): a few rows per sweep, whatever its size. Only the leased jobs (as
//! many as there are worker slots) are read for the mean progress of the running tests.
//! Sweeps still being stored (`submitting`) are not shown.

use serde::Serialize;
use utoipa::ToSchema;

use crate::analysis::requires::{Delivery, Setting};
use crate::definition::SweepDefinition;
use crate::definition::{Output, DEFAULT_REQUIRES};
use crate::error::{ApiError, ApiResult};
use crate::store::{now_ms, Db};

/// A sweep's row of `sweeps`: name, definition (JSON), state, created_ms, finished_ms,
/// uplift_tests, reused, grain_steps, core_seconds.
pub type SweepRow = (String, String, String, i64, Option<i64>, i64, i64, f64, f64);

/// The stored row of sweep `id`; 404 naming `id` when there is none.
pub async fn sweep_row(db: &Db, id: &str) -> ApiResult<SweepRow> {
    sqlx::query_as(
        "SELECT name, definition, state, created_ms, finished_ms, uplift_tests, reused,
                grain_steps, core_seconds
         FROM sweeps WHERE id = ? AND submitting = 0",
    )
    .bind(id)
    .fetch_optional(&db.reader)
    .await?
    .ok_or_else(|| ApiError::not_found("id", format!("no sweep {id}")))
}

/// A sweep in the list.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct SweepSummary {
    pub id: String,
    pub name: String,
    /// active, done or cancelled.
    pub state: String,
    pub uplift_tests: i64,
    /// Finished uplift tests.
    pub done: i64,
    pub created_ms: i64,
    pub finished_ms: Option<i64>,
    /// Counts per state, fraction ended and ETA (as in `GET /api/sweeps/{id}`).
    pub progress: Progress,
}

/// All sweeps with their progress: three small queries whatever the number of jobs.
pub async fn summaries(db: &Db) -> ApiResult<Vec<SweepSummary>> {
    let sweeps: Vec<(String, String, String, i64, i64, Option<i64>)> = sqlx::query_as(
        "SELECT id, name, state, uplift_tests, created_ms, finished_ms
         FROM sweeps WHERE submitting = 0 ORDER BY created_ms DESC, id",
    )
    .fetch_all(&db.reader)
    .await?;
    let mut by_sweep = kept_rows(db, None).await?;
    let now = now_ms();
    Ok(sweeps
        .into_iter()
        .map(|(id, name, st, uplift_tests, created_ms, finished_ms)| {
            let rows = by_sweep.remove(&id).unwrap_or_default();
            let progress = progress_of(&rows, st.clone(), now);
            SweepSummary {
                done: progress.uplift.done,
                id,
                name,
                state: st,
                uplift_tests,
                created_ms,
                finished_ms,
                progress,
            }
        })
        .collect())
}

/// A row of `sweep_counts` with the progress of its leased jobs.
#[derive(Clone, Debug, Default)]
pub(crate) struct KeptRow {
    kind: String,
    state: String,
    n: i64,
    grain_steps: f64,
    new_grain_steps: f64,
    max_grain_steps: Option<f64>,
    first_started_ms: Option<i64>,
    expirations: i64,
    /// Leased rows: summed progress, and summed est_grain_steps x progress.
    progress: f64,
    done_grain_steps: f64,
}

type CountRow = (
    String,
    String,
    String,
    i64,
    f64,
    f64,
    Option<f64>,
    Option<i64>,
    i64,
);

/// The kept rows of one sweep (or of all), by sweep.
pub(crate) async fn kept_rows(
    db: &Db,
    sweep: Option<&str>,
) -> ApiResult<std::collections::HashMap<String, Vec<KeptRow>>> {
    let rows: Vec<CountRow> = sqlx::query_as(
        "SELECT sweep_id, kind, state, n, grain_steps, new_grain_steps, max_grain_steps,
                first_started_ms, expirations
         FROM sweep_counts WHERE (?1 IS NULL OR sweep_id = ?1)",
    )
    .bind(sweep)
    .fetch_all(&db.reader)
    .await?;
    // The leased jobs first (CROSS JOIN keeps that order): a handful, however large the sweep.
    let leased: Vec<(String, String, f64, f64)> = sqlx::query_as(
        "SELECT sj.sweep_id, j.kind, TOTAL(j.progress), TOTAL(j.progress * j.est_grain_steps)
         FROM jobs j CROSS JOIN sweep_jobs sj ON sj.job_id = j.id
         WHERE j.state = 'leased' AND (?1 IS NULL OR sj.sweep_id = ?1)
         GROUP BY sj.sweep_id, j.kind",
    )
    .bind(sweep)
    .fetch_all(&db.reader)
    .await?;
    let mut by_sweep: std::collections::HashMap<String, Vec<KeptRow>> = Default::default();
    for (sweep, kind, state, n, gs, new_gs, max_gs, started, exp) in rows {
        let (progress, done_grain_steps) = if state == "leased" {
            leased
                .iter()
                .find(|l| l.0 == sweep && l.1 == kind)
                .map_or((0.0, 0.0), |l| (l.2, l.3))
        } else {
            (0.0, 0.0)
        };
        by_sweep.entry(sweep).or_default().push(KeptRow {
            kind,
            state,
            n,
            grain_steps: gs,
            new_grain_steps: new_gs,
            max_grain_steps: max_gs,
            first_started_ms: started,
            expirations: exp,
            progress,
            done_grain_steps,
        });
    }
    Ok(by_sweep)
}

/// Counts of jobs per state.
#[derive(Debug, Default, Clone, PartialEq, Serialize, ToSchema)]
pub struct Counts {
    pub waiting: i64,
    pub queued: i64,
    pub leased: i64,
    pub done: i64,
    pub failed: i64,
    pub cancelled: i64,
    /// Lease expirations so far (not a state: an expired lease requeues its job, or fails it
    /// after the last attempt).
    pub expired: i64,
}

/// Progress of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Progress {
    /// active, done or cancelled.
    pub state: String,
    /// Uplift jobs per state.
    pub uplift: Counts,
    /// Packing jobs per state.
    pub packing: Counts,
    /// Fraction of the uplift tests that ended (done, failed or cancelled).
    pub fraction: f64,
    /// Mean progress of the leased jobs, from their heartbeats.
    pub leased_progress: f64,
    /// Estimated seconds to the end, from the rate of this sweep's finished new work; null
    /// before anything finished or when nothing is left.
    pub eta_s: Option<f64>,
}

/// A sweep in full.
#[derive(Debug, Serialize, ToSchema)]
pub struct SweepDetail {
    pub id: String,
    pub name: String,
    /// The submitted definition.
    pub definition: SweepDefinition,
    pub created_ms: i64,
    pub finished_ms: Option<i64>,
    pub uplift_tests: i64,
    /// Uplift tests reused from earlier sweeps.
    pub reused: i64,
    /// Estimated grain-steps and core-seconds of the new work at submission.
    pub grain_steps: f64,
    pub core_seconds: f64,
    pub progress: Progress,
    /// The outputs the sweep requires (`requires`, resolved at submission; the default for
    /// sweeps stored before it existed).
    pub requires: Vec<Output>,
    /// The settings derived from them, with why and what each saves.
    pub settings: Vec<Setting>,
    /// What the tests deliver of each output, required or not, from the plan at submission
    /// (the estimate's `delivers`); null for sweeps stored before it was kept.
    pub delivers: Option<Vec<Delivery>>,
    /// The estimate answered at submission (rates and their source); null for sweeps
    /// stored before it was kept.
    #[schema(value_type = Object)]
    pub estimate: Option<serde_json::Value>,
    /// What the sweep's new work measured so far, against the prediction.
    pub actual: Actual,
    /// The work not yet done, for sizing a batch of workers (`worker sbatch`).
    pub remaining: Remaining,
}

/// The jobs of a sweep still to run (waiting, queued or leased) and their estimate.
#[derive(Debug, Default, Serialize, ToSchema)]
pub struct Remaining {
    /// Jobs not yet ended: packing and uplift.
    pub jobs: i64,
    /// Of those, packing jobs.
    pub packing_jobs: i64,
    /// Estimated grain-steps left (a leased job counts for its unreported part) [-].
    pub grain_steps: f64,
    /// `grain_steps` at the uplift rate (measured when enough jobs reported, else the
    /// prior) [core s].
    pub core_seconds: f64,
    /// The largest single job left [core s]: no worker finishes the sweep sooner.
    pub largest_job_core_seconds: f64,
    /// The rate used [grain-steps per core second].
    pub grain_steps_per_core_second: f64,
}

/// The [`Remaining`] work of a sweep from its kept rows, at `rate` grain-steps per core
/// second. The largest job is an upper bound: the largest that entered a pending state
/// since that state was last empty for the sweep.
pub(crate) fn remaining_of(rows: &[KeptRow], rate: f64) -> Remaining {
    let mut r = Remaining {
        grain_steps_per_core_second: rate,
        ..Remaining::default()
    };
    let mut largest: f64 = 0.0;
    for row in rows {
        if !matches!(row.state.as_str(), "waiting" | "queued" | "leased") || row.n <= 0 {
            continue;
        }
        r.jobs += row.n;
        if row.kind == "packing" {
            r.packing_jobs += row.n;
        }
        r.grain_steps += row.grain_steps - row.done_grain_steps;
        largest = largest.max(row.max_grain_steps.unwrap_or(0.0));
    }
    r.grain_steps = r.grain_steps.max(0.0);
    r.core_seconds = r.grain_steps / rate;
    r.largest_job_core_seconds = largest / rate;
    r
}

/// The [`Remaining`] work of sweep `id`, at `rate` grain-steps per core second.
pub async fn remaining(db: &Db, id: &str, rate: f64) -> ApiResult<Remaining> {
    let rows = kept_rows(db, Some(id))
        .await?
        .remove(id)
        .unwrap_or_default();
    Ok(remaining_of(&rows, rate))
}

/// What a sweep's new jobs (not reused from earlier sweeps) measured, as their workers
/// reported it: the actual cost against the predicted `core_seconds`.
#[derive(Clone, Debug, Default, Serialize, ToSchema)]
pub struct Actual {
    /// Finished new jobs that reported their measurements.
    pub measured_jobs: i64,
    /// Finished new jobs in all (older workers report no measurement).
    pub done_jobs: i64,
    /// Their measured grain-steps, and those predicted for the same jobs [-].
    pub grain_steps: f64,
    pub predicted_grain_steps: f64,
    /// Their measured CPU time [core s], packing and uplift.
    pub core_seconds: f64,
    pub packing_core_seconds: f64,
    pub uplift_core_seconds: f64,
    /// Their wall time in dem, summed over jobs [s].
    pub wall_seconds: f64,
    /// The sweep's predicted core-seconds at submission [core s].
    pub predicted_core_seconds: f64,
    /// core_seconds / predicted_core_seconds once every new job has ended (failed and
    /// cancelled jobs report nothing); null before.
    pub ratio: Option<f64>,
}

/// The [`Actual`] cost of each sweep, kept between requests: computing it sums over every
/// job of the sweep (100,000 rows for a campaign), which no request should wait for each
/// time. An entry is recomputed when jobs of its sweep have ended since, and while jobs are
/// open at most once per max(2 s, 20 x the time its last computation took) (the figures
/// lag by that much); once no job is open the next request recomputes it, so the final
/// ratio is exact.
#[derive(Default)]
pub struct ActualCache(std::sync::Mutex<std::collections::HashMap<String, CachedActual>>);

struct CachedActual {
    /// Jobs of the sweep that had ended (done, failed, cancelled) when it was computed.
    ended: i64,
    at: std::time::Instant,
    took: std::time::Duration,
    actual: Actual,
}

impl ActualCache {
    /// The [`Actual`] of sweep `id`, whose kept rows are `rows`: from the cache when it is
    /// current enough (see [`ActualCache`]), else computed and kept.
    pub(crate) async fn get(
        &self,
        db: &Db,
        id: &str,
        rows: &[KeptRow],
        predicted_core_seconds: f64,
    ) -> ApiResult<Actual> {
        let count = |states: &[&str]| -> i64 {
            rows.iter()
                .filter(|r| states.contains(&r.state.as_str()))
                .map(|r| r.n.max(0))
                .sum()
        };
        let ended = count(&["done", "failed", "cancelled"]);
        let open = count(&["waiting", "queued", "leased"]) > 0;
        if ended == 0 {
            // Nothing has ended: nothing measured yet, no need to read the jobs.
            return Ok(Actual {
                predicted_core_seconds,
                ..Actual::default()
            });
        }
        if let Ok(map) = self.0.lock() {
            if let Some(c) = map.get(id) {
                let fresh =
                    c.ended == ended || (open && !crate::tasks::recompute_due(c.at, c.took));
                if fresh && c.actual.predicted_core_seconds == predicted_core_seconds {
                    return Ok(c.actual.clone());
                }
            }
        }
        let t = std::time::Instant::now();
        let a = actual(db, id, predicted_core_seconds).await?;
        if let Ok(mut map) = self.0.lock() {
            map.insert(
                id.to_string(),
                CachedActual {
                    ended,
                    at: std::time::Instant::now(),
                    took: t.elapsed(),
                    actual: a.clone(),
                },
            );
        }
        Ok(a)
    }
}

/// The [`Actual`] cost of sweep `id` (predicted: `predicted_core_seconds`), read from its jobs.
pub async fn actual(db: &Db, id: &str, predicted_core_seconds: f64) -> ApiResult<Actual> {
    let (measured, done, gs, pgs, cs, pcs, ucs, ws, open): (
        i64,
        i64,
        f64,
        f64,
        f64,
        f64,
        f64,
        f64,
        i64,
    ) = sqlx::query_as(
        "SELECT COALESCE(SUM(j.state = 'done' AND j.core_seconds IS NOT NULL), 0),
                    COALESCE(SUM(j.state = 'done'), 0),
                    TOTAL(j.grain_steps),
                    TOTAL(CASE WHEN j.core_seconds IS NOT NULL THEN j.est_grain_steps END),
                    TOTAL(j.core_seconds),
                    TOTAL(CASE WHEN j.kind = 'packing' THEN j.core_seconds END),
                    TOTAL(CASE WHEN j.kind = 'uplift' THEN j.core_seconds END),
                    TOTAL(j.wall_seconds),
                    COALESCE(SUM(j.state IN ('waiting', 'queued', 'leased')), 0)
             FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
             WHERE sj.sweep_id = ? AND NOT sj.reused",
    )
    .bind(id)
    .fetch_one(&db.reader)
    .await?;
    Ok(Actual {
        measured_jobs: measured,
        done_jobs: done,
        grain_steps: gs,
        predicted_grain_steps: pgs,
        core_seconds: cs,
        packing_core_seconds: pcs,
        uplift_core_seconds: ucs,
        wall_seconds: ws,
        predicted_core_seconds,
        ratio: (open == 0 && measured > 0 && predicted_core_seconds > 0.0)
            .then(|| cs / predicted_core_seconds),
    })
}

/// The stored `requires`, settings and estimate of sweep `id` (NULL for sweeps from before
/// migration 0006: the default requires, no settings).
async fn requires_row(
    db: &Db,
    id: &str,
) -> ApiResult<(Vec<Output>, Vec<Setting>, Option<serde_json::Value>)> {
    let (requires, settings, estimate): (Option<String>, Option<String>, Option<String>) =
        sqlx::query_as("SELECT requires, settings, estimate FROM sweeps WHERE id = ?")
            .bind(id)
            .fetch_one(&db.reader)
            .await?;
    let requires = match requires {
        Some(t) => serde_json::from_str(&t).map_err(|e| ApiError::Internal(e.to_string()))?,
        None => DEFAULT_REQUIRES.to_vec(),
    };
    let settings = match settings {
        Some(t) => serde_json::from_str(&t).map_err(|e| ApiError::Internal(e.to_string()))?,
        None => Vec::new(),
    };
    let estimate = estimate.and_then(|t| serde_json::from_str(&t).ok());
    Ok((requires, settings, estimate))
}

/// Sweep `id` in full (404 naming `id` when there is none); `rate` [grain-steps per core
/// second] prices the remaining work; `actuals` keeps its measured cost between requests.
pub async fn detail(db: &Db, actuals: &ActualCache, id: &str, rate: f64) -> ApiResult<SweepDetail> {
    let (name, definition, st, created_ms, finished_ms, uplift_tests, reused, gs, cs) =
        sweep_row(db, id).await?;
    let definition = parse_definition(&definition)?;
    let rows = kept_rows(db, Some(id))
        .await?
        .remove(id)
        .unwrap_or_default();
    let progress = progress_of(&rows, st, now_ms());
    let remaining = remaining_of(&rows, rate);
    let (requires, settings, estimate) = requires_row(db, id).await?;
    let actual = actuals.get(db, id, &rows, cs).await?;
    let delivers = estimate
        .as_ref()
        .and_then(|e| e.get("delivers"))
        .and_then(|d| serde_json::from_value(d.clone()).ok());
    Ok(SweepDetail {
        delivers,
        requires,
        settings,
        estimate,
        actual,
        id: id.to_string(),
        name,
        definition,
        created_ms,
        finished_ms,
        uplift_tests,
        reused,
        grain_steps: gs,
        core_seconds: cs,
        progress,
        remaining,
    })
}

/// A stored definition (`sweeps.definition`).
pub fn parse_definition(text: &str) -> ApiResult<SweepDefinition> {
    serde_json::from_str(text).map_err(|e| ApiError::Internal(e.to_string()))
}

/// Counts, progress and ETA of a sweep.
pub async fn progress(db: &Db, id: &str, sweep_state: String) -> ApiResult<Progress> {
    let rows = kept_rows(db, Some(id))
        .await?
        .remove(id)
        .unwrap_or_default();
    Ok(progress_of(&rows, sweep_state, now_ms()))
}

/// Counts, progress and ETA from a sweep's per-state rows at time `now_ms`.
pub(crate) fn progress_of(rows: &[KeptRow], sweep_state: String, now_ms: i64) -> Progress {
    let mut uplift = Counts::default();
    let mut packing = Counts::default();
    let (mut leased_n, mut leased_sum) = (0i64, 0.0);
    let (mut left_gs, mut done_new_gs) = (0.0, 0.0);
    let mut first_start: Option<i64> = None;
    for row in rows {
        let (st, n, prog, gs, new_gs) = (
            &row.state,
            &row.n,
            &row.progress,
            &row.grain_steps,
            &row.new_grain_steps,
        );
        let c = if row.kind == "uplift" {
            &mut uplift
        } else {
            &mut packing
        };
        c.expired += row.expirations;
        match st.as_str() {
            "waiting" => c.waiting = *n,
            "queued" => c.queued = *n,
            "leased" => c.leased = *n,
            "done" => c.done = *n,
            "failed" => c.failed = *n,
            _ => c.cancelled = *n,
        }
        match st.as_str() {
            "leased" if *n > 0 => {
                leased_n += n;
                leased_sum += prog;
                left_gs += (gs - row.done_grain_steps).max(0.0);
            }
            "waiting" | "queued" => left_gs += gs,
            "done" => done_new_gs += new_gs,
            _ => {}
        }
        if let Some(s) = &row.first_started_ms {
            first_start = Some(first_start.map_or(*s, |f: i64| f.min(*s)));
        }
    }
    let total = uplift.waiting
        + uplift.queued
        + uplift.leased
        + uplift.done
        + uplift.failed
        + uplift.cancelled;
    let ended = uplift.done + uplift.failed + uplift.cancelled;
    let elapsed_s = first_start.map(|s| (now_ms - s) as f64 / 1000.0);
    let eta_s = match elapsed_s {
        Some(e) if e > 0.0 && done_new_gs > 0.0 && left_gs > 0.0 && sweep_state == "active" => {
            Some(left_gs / (done_new_gs / e))
        }
        _ => None,
    };
    Progress {
        state: sweep_state,
        uplift,
        packing,
        fraction: if total > 0 {
            ended as f64 / total as f64
        } else {
            1.0
        },
        leased_progress: if leased_n > 0 {
            leased_sum / leased_n as f64
        } else {
            0.0
        },
        eta_s,
    }
}

/// A job of a sweep that failed for good.
#[derive(Debug, Serialize, ToSchema, sqlx::FromRow)]
pub struct FailedJob {
    /// Job id.
    pub id: i64,
    /// packing or uplift.
    pub kind: String,
    /// Grid point index (uplift jobs) and realisation index.
    pub point: Option<i64>,
    pub realization: i64,
    /// Claims made.
    pub attempts: i64,
    /// Lease expirations.
    pub expirations: i64,
    /// The text of the last failure.
    pub error: Option<String>,
    /// The job's input: the Scene (uplift) or PackingParams (packing) as JSON text.
    pub payload: String,
    /// Worker of the last attempt.
    pub worker: Option<String>,
    pub finished_ms: Option<i64>,
}

/// The jobs of sweep `id` that failed for good, with their error text.
pub async fn failed_jobs(db: &Db, id: &str) -> ApiResult<Vec<FailedJob>> {
    let rows = sqlx::query_as::<_, FailedJob>(
        "SELECT j.id, j.kind, sj.point, sj.realization, j.attempts, j.expirations, j.error,
                j.payload, j.worker, j.finished_ms
         FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
         WHERE sj.sweep_id = ? AND j.state = 'failed'
         ORDER BY j.kind, sj.point, sj.realization",
    )
    .bind(id)
    .fetch_all(&db.reader)
    .await?;
    Ok(rows)
}
