//! `/api/sweeps`: submit, list, inspect, watch and cancel sweeps; their runs, fits and
//! convergence studies.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::middleware::from_fn_with_state;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::IntoResponse;
use axum::routing::{get, post};
use axum::{Json, Router};
use futures_util::Stream;
use serde::Serialize;
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::extract::ApiJson;
use crate::fits::Fit;
use crate::sweep::{self, SweepDefinition};
use crate::{auth, jobs, AppState};

/// Routes of this resource.
pub fn router(state: &AppState) -> Router<AppState> {
    let protected = Router::new()
        .route("/api/sweeps", post(create))
        .route("/api/sweeps/{id}/cancel", post(cancel))
        .route_layer(from_fn_with_state(state.clone(), auth::require_token));
    Router::new()
        .route("/api/sweeps", get(list))
        .route("/api/sweeps/estimate", post(estimate))
        .route("/api/events", get(list_events))
        .route("/api/sweeps/{id}", get(detail))
        .route("/api/sweeps/{id}/runs", get(runs))
        .route("/api/sweeps/{id}/runs.csv", get(runs_csv))
        .route("/api/sweeps/{id}/failed", get(failed))
        .route("/api/sweeps/{id}/fits", get(fits))
        .route("/api/sweeps/{id}/convergence", get(convergence))
        .route("/api/sweeps/{id}/events", get(events))
        .merge(protected)
}

/// What a sweep will cost.
#[derive(Debug, Serialize, ToSchema)]
pub struct Estimate {
    /// Uplift tests of the sweep (grid product x realizations).
    pub uplift_tests: usize,
    /// Of those, already finished by earlier sweeps and reused.
    pub reused_uplift_tests: usize,
    /// Uplift tests that will run.
    pub new_uplift_tests: usize,
    /// Packings the sweep uses, and how many must be prepared.
    pub packings: usize,
    pub new_packings: usize,
    /// Estimated grain-steps of the new work (packings and uplift tests).
    pub grain_steps: f64,
    /// grain_steps at `grain_steps_per_core_second` [core s].
    pub core_seconds: f64,
    /// The rate used (a `dem bench --threads 1` figure).
    pub grain_steps_per_core_second: f64,
}

/// Answer to a submission.
#[derive(Debug, Serialize, ToSchema)]
pub struct Created {
    /// Sweep id.
    pub id: String,
    /// Uplift tests of the sweep (grid product x realizations).
    pub jobs: usize,
    /// Packing jobs it needs (shared with other sweeps where they agree).
    pub packing_jobs: usize,
    /// Job ids of the uplift tests reused from earlier sweeps (finished, not run again).
    pub reused: Vec<i64>,
    pub estimate: Estimate,
}

#[utoipa::path(post, path = "/api/sweeps", request_body = SweepDefinition,
    responses((status = 201, body = Created), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 422, body = ErrorBody)))]
/// Validates, expands and stores a sweep.
pub async fn create(
    State(state): State<AppState>,
    ApiJson(def): ApiJson<SweepDefinition>,
) -> ApiResult<(StatusCode, Json<Created>)> {
    Ok((StatusCode::CREATED, Json(submit(&state, def).await?)))
}

/// Validates and expands a definition off the async threads.
async fn expand(state: &AppState, def: &SweepDefinition) -> ApiResult<sweep::Expansion> {
    let def = def.clone();
    let max_jobs = state.config.max_jobs;
    tokio::task::spawn_blocking(move || sweep::expand(&def, &dem::Limits::default(), max_jobs))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
}

fn estimate_of(
    state: &AppState,
    expansion: &sweep::Expansion,
    submitted: &jobs::Submitted,
) -> Estimate {
    let rate = state.config.grain_steps_per_core_second;
    Estimate {
        uplift_tests: expansion.uplifts.len(),
        reused_uplift_tests: submitted.reused.len(),
        new_uplift_tests: submitted.new_uplift_tests,
        packings: expansion.packings.len(),
        new_packings: submitted.new_packings,
        grain_steps: submitted.grain_steps,
        core_seconds: submitted.grain_steps / rate,
        grain_steps_per_core_second: rate,
    }
}

/// Validates, expands and stores a sweep (the handler's work, also used by `server --submit`).
pub async fn submit(state: &AppState, def: SweepDefinition) -> ApiResult<Created> {
    let config = &state.config;
    let expansion = expand(state, &def).await?;
    let id = uuid::Uuid::new_v4().hyphenated().to_string();
    let submitted = jobs::submit(
        &state.db,
        &id,
        &def,
        &expansion,
        config.max_attempts,
        config.grain_steps_per_core_second,
    )
    .await?;
    state.work.notify_waiters();
    tracing::info!(sweep = %id, uplift_tests = expansion.uplifts.len(),
                   reused = submitted.reused.len(), "sweep submitted");
    let estimate = estimate_of(state, &expansion, &submitted);
    Ok(Created {
        id,
        jobs: expansion.uplifts.len(),
        packing_jobs: expansion.packings.len(),
        reused: submitted.reused,
        estimate,
    })
}

#[utoipa::path(post, path = "/api/sweeps/estimate", request_body = SweepDefinition,
    responses((status = 200, body = Estimate), (status = 400, body = ErrorBody),
              (status = 413, body = ErrorBody), (status = 422, body = ErrorBody)))]
/// A dry run of `POST /api/sweeps`: the same validation (the same errors, naming the same
/// fields) and the estimate it would answer, but nothing is stored. Needs no token.
pub async fn estimate(
    State(state): State<AppState>,
    ApiJson(def): ApiJson<SweepDefinition>,
) -> ApiResult<Json<Estimate>> {
    let expansion = expand(&state, &def).await?;
    let submitted = jobs::dry_run(&state.db, &expansion).await?;
    Ok(Json(estimate_of(&state, &expansion, &submitted)))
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

#[utoipa::path(get, path = "/api/sweeps", responses((status = 200, body = Vec<SweepSummary>)))]
/// All sweeps, newest first, each with its progress.
pub async fn list(State(state): State<AppState>) -> ApiResult<Json<Vec<SweepSummary>>> {
    Ok(Json(summaries(&state).await?))
}

/// All sweeps with their progress: two queries whatever the number of sweeps.
pub async fn summaries(state: &AppState) -> ApiResult<Vec<SweepSummary>> {
    let sweeps: Vec<(String, String, String, i64, i64, Option<i64>)> = sqlx::query_as(
        "SELECT id, name, state, uplift_tests, created_ms, finished_ms
         FROM sweeps ORDER BY created_ms DESC, id",
    )
    .fetch_all(&state.db.reader)
    .await?;
    let rows: Vec<SweepStateRow> = sqlx::query_as(
        "SELECT sj.sweep_id, j.kind, j.state, COUNT(*), TOTAL(j.progress),
                    TOTAL(j.est_grain_steps),
                    TOTAL(CASE WHEN sj.reused THEN 0.0 ELSE j.est_grain_steps END),
                    MIN(CASE WHEN sj.reused THEN NULL ELSE j.started_ms END),
                    MAX(j.finished_ms), SUM(j.expirations)
             FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
             GROUP BY sj.sweep_id, j.kind, j.state",
    )
    .fetch_all(&state.db.reader)
    .await?;
    let mut by_sweep: std::collections::HashMap<String, Vec<StateRow>> = Default::default();
    for (sweep, kind, st, n, prog, gs, new_gs, started, finished, exp) in rows {
        by_sweep
            .entry(sweep)
            .or_default()
            .push((kind, st, n, prog, gs, new_gs, started, finished, exp));
    }
    let now = crate::db::now_ms();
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

#[utoipa::path(get, path = "/api/events",
    responses((status = 200, description = "text/event-stream of `sweeps` events: the whole list (Vec<SweepSummary> as JSON) whenever it changes")))]
/// Server-Sent Events for the list of sweeps: a `sweeps` event at once and then whenever a
/// sweep appears or its progress changes (checked twice a second). One stream serves the
/// whole list, so a page needs one connection however many sweeps run.
pub async fn list_events(
    State(state): State<AppState>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let stream = futures_util::stream::unfold(
        (state, None::<Vec<SweepSummary>>),
        |(state, last)| async move {
            let mut first = last.is_none();
            loop {
                if state.is_stopping() {
                    return None;
                }
                if !first {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                first = false;
                let Ok(list) = summaries(&state).await else {
                    return None;
                };
                if last.as_ref() != Some(&list) {
                    let data = serde_json::to_string(&list).unwrap_or_default();
                    let ev = Event::default().event("sweeps").data(data);
                    return Some((Ok(ev), (state, Some(list))));
                }
            }
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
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
    /// `grain_steps` at the one-core rate [core s].
    pub core_seconds: f64,
    /// The largest single job left [core s]: no worker finishes the sweep sooner.
    pub largest_job_core_seconds: f64,
    /// The rate used (a `dem bench --threads 1` figure) [grain-steps per core second].
    pub grain_steps_per_core_second: f64,
}

/// The [`Remaining`] work of a sweep.
async fn remaining(state: &AppState, id: &str) -> ApiResult<Remaining> {
    let (jobs, packing_jobs, grain_steps, largest): (i64, i64, f64, f64) = sqlx::query_as(
        "SELECT COUNT(*), COALESCE(SUM(j.kind = 'packing'), 0),
                TOTAL(j.est_grain_steps * (1.0 - CASE WHEN j.state = 'leased' THEN j.progress
                                                      ELSE 0.0 END)),
                COALESCE(MAX(j.est_grain_steps), 0.0)
         FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
         WHERE sj.sweep_id = ? AND j.state IN ('waiting', 'queued', 'leased')",
    )
    .bind(id)
    .fetch_one(&state.db.reader)
    .await?;
    let rate = state.config.grain_steps_per_core_second;
    Ok(Remaining {
        jobs,
        packing_jobs,
        grain_steps,
        core_seconds: grain_steps / rate,
        largest_job_core_seconds: largest / rate,
        grain_steps_per_core_second: rate,
    })
}

async fn sweep_row(
    state: &AppState,
    id: &str,
) -> ApiResult<(String, String, String, i64, Option<i64>, i64, i64, f64, f64)> {
    sqlx::query_as(
        "SELECT name, definition, state, created_ms, finished_ms, uplift_tests, reused,
                grain_steps, core_seconds
         FROM sweeps WHERE id = ?",
    )
    .bind(id)
    .fetch_optional(&state.db.reader)
    .await?
    .ok_or_else(|| ApiError::not_found("id", format!("no sweep {id}")))
}

/// kind, state, count, summed progress, grain-steps, grain-steps not reused, first start,
/// last finish and lease expirations of a sweep's jobs in one state.
type StateRow = (
    String,
    String,
    i64,
    f64,
    f64,
    f64,
    Option<i64>,
    Option<i64>,
    i64,
);

/// A [`StateRow`] preceded by its sweep id.
type SweepStateRow = (
    String,
    String,
    String,
    i64,
    f64,
    f64,
    f64,
    Option<i64>,
    Option<i64>,
    i64,
);

/// Counts, progress and ETA of a sweep.
pub async fn progress(state: &AppState, id: &str, sweep_state: String) -> ApiResult<Progress> {
    let rows: Vec<StateRow> = sqlx::query_as(
        "SELECT j.kind, j.state, COUNT(*), TOTAL(j.progress), TOTAL(j.est_grain_steps),
                    TOTAL(CASE WHEN sj.reused THEN 0.0 ELSE j.est_grain_steps END),
                    MIN(CASE WHEN sj.reused THEN NULL ELSE j.started_ms END),
                    MAX(j.finished_ms), SUM(j.expirations)
             FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
             WHERE sj.sweep_id = ? GROUP BY j.kind, j.state",
    )
    .bind(id)
    .fetch_all(&state.db.reader)
    .await?;
    Ok(progress_of(&rows, sweep_state, crate::db::now_ms()))
}

/// Counts, progress and ETA from a sweep's per-state rows at time `now_ms`.
fn progress_of(rows: &[StateRow], sweep_state: String, now_ms: i64) -> Progress {
    let mut uplift = Counts::default();
    let mut packing = Counts::default();
    let (mut leased_n, mut leased_sum) = (0i64, 0.0);
    let (mut left_gs, mut done_new_gs) = (0.0, 0.0);
    let mut first_start: Option<i64> = None;
    for (kind, st, n, prog, gs, new_gs, started, _, expirations) in rows {
        let c = if kind == "uplift" {
            &mut uplift
        } else {
            &mut packing
        };
        c.expired += expirations;
        match st.as_str() {
            "waiting" => c.waiting = *n,
            "queued" => c.queued = *n,
            "leased" => c.leased = *n,
            "done" => c.done = *n,
            "failed" => c.failed = *n,
            _ => c.cancelled = *n,
        }
        match st.as_str() {
            "leased" => {
                leased_n += n;
                leased_sum += prog;
                left_gs += gs * (1.0 - prog / *n as f64);
            }
            "waiting" | "queued" => left_gs += gs,
            "done" => done_new_gs += new_gs,
            _ => {}
        }
        if let Some(s) = started {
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

#[utoipa::path(get, path = "/api/sweeps/{id}", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = SweepDetail), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The definition of a sweep, its job counts per state and its ETA.
pub async fn detail(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<SweepDetail>> {
    let id = super::sweep_id(&raw)?;
    let (name, definition, st, created_ms, finished_ms, uplift_tests, reused, gs, cs) =
        sweep_row(&state, &id).await?;
    let definition: SweepDefinition =
        serde_json::from_str(&definition).map_err(|e| ApiError::Internal(e.to_string()))?;
    let progress = progress(&state, &id, st).await?;
    let remaining = remaining(&state, &id).await?;
    Ok(Json(SweepDetail {
        id,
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
    }))
}

/// One finished uplift test (the columns of the `runs` view less the internals).
#[derive(Debug, Serialize, ToSchema, sqlx::FromRow)]
pub struct Run {
    pub run_id: i64,
    pub point: Option<i64>,
    pub realization: i64,
    pub reused: bool,
    pub plate_width: f64,
    pub depth_ratio: f64,
    pub width_ratio: f64,
    pub youngs_modulus: f64,
    pub restitution: f64,
    pub friction: f64,
    pub polydispersity: f64,
    pub v_inf: f64,
    pub tau: f64,
    pub dt_fraction: f64,
    pub seed: i64,
    pub stop_displacement: f64,
    pub f0: f64,
    pub t_peak: f64,
    pub delta_y_peak: f64,
    pub f_post: Option<f64>,
    pub f_s: f64,
    pub m_h: f64,
    pub n_gamma: f64,
    pub t_w: f64,
    pub rho: f64,
    pub steps: i64,
    pub dt: f64,
    pub grains: i64,
    pub max_overlap: f64,
    pub wall_s: f64,
    pub series_len: i64,
    pub worker: Option<String>,
    pub finished_ms: i64,
    /// Early stop after the peak [d]; null: off.
    pub stop_after_peak: Option<f64>,
    /// Why the test ended: displacement, time or after_peak (null for results stored
    /// before it was recorded).
    pub stop_reason: Option<String>,
    /// The result's warnings (a dt_fraction beyond the safe limit run with allow_unsafe, a
    /// poor energy ledger closure); empty when none. In SQL: a JSON array, NULL when none.
    #[serde(serialize_with = "warnings_list")]
    #[schema(value_type = Vec<String>)]
    pub warnings: Option<String>,
    /// steps x grains [grain-steps].
    pub grain_steps: i64,
    /// Whether `GET /api/runs/{run_id}/snapshot` has the run's snapshot at t_peak.
    pub has_snapshot: bool,
}

/// The `warnings` column (a JSON array or NULL) as a list.
fn warnings_list<S: serde::Serializer>(text: &Option<String>, s: S) -> Result<S::Ok, S::Error> {
    let list: Vec<String> = text
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok())
        .unwrap_or_default();
    serde::Serialize::serialize(&list, s)
}

#[utoipa::path(get, path = "/api/sweeps/{id}/runs", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Vec<Run>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// One row per finished uplift test of the sweep (series at `/api/runs/{run_id}/series`).
pub async fn runs(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Vec<Run>>> {
    let id = super::sweep_id(&raw)?;
    sweep_row(&state, &id).await?;
    Ok(Json(run_rows(&state, &id).await?))
}

async fn run_rows(state: &AppState, id: &str) -> ApiResult<Vec<Run>> {
    Ok(sqlx::query_as::<_, Run>(
        "SELECT run_id, point, realization, reused, plate_width, depth_ratio, width_ratio,
                youngs_modulus, restitution, friction, polydispersity, v_inf, tau, dt_fraction,
                seed, stop_displacement, f0, t_peak, delta_y_peak, f_post, f_s, m_h, n_gamma,
                t_w, rho, steps, dt, grains, max_overlap, wall_s, series_len, worker,
                finished_ms, stop_after_peak, stop_reason, warnings, grain_steps, has_snapshot
         FROM runs WHERE sweep_id = ? ORDER BY point, realization",
    )
    .bind(id)
    .fetch_all(&state.db.reader)
    .await?)
}

/// The columns of `runs.csv`, in order (the fields of [`Run`]).
pub const CSV_COLUMNS: &[&str] = &[
    "run_id",
    "point",
    "realization",
    "reused",
    "plate_width",
    "depth_ratio",
    "width_ratio",
    "youngs_modulus",
    "restitution",
    "friction",
    "polydispersity",
    "v_inf",
    "tau",
    "dt_fraction",
    "seed",
    "stop_displacement",
    "f0",
    "t_peak",
    "delta_y_peak",
    "f_post",
    "f_s",
    "m_h",
    "n_gamma",
    "t_w",
    "rho",
    "steps",
    "dt",
    "grains",
    "max_overlap",
    "wall_s",
    "series_len",
    "worker",
    "finished_ms",
    "stop_after_peak",
    "stop_reason",
    "warnings",
    "grain_steps",
    "has_snapshot",
];

/// One CSV field: numbers as JSON writes them (shortest round trip), null as empty, text
/// quoted when it holds a comma, quote or line break.
fn csv_field(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => String::new(),
        serde_json::Value::String(t) if t.contains([',', '"', '\n', '\r']) => {
            format!("\"{}\"", t.replace('"', "\"\""))
        }
        serde_json::Value::String(t) => t.clone(),
        // The warnings: empty when none, else the JSON array (quoted: it holds quotes).
        serde_json::Value::Array(items) if items.is_empty() => String::new(),
        serde_json::Value::Array(_) => csv_field(&serde_json::Value::String(v.to_string())),
        other => other.to_string(),
    }
}

/// The runs of a sweep as CSV text (header line, then one line per run).
pub fn runs_to_csv(rows: &[Run]) -> String {
    let mut out = CSV_COLUMNS.join(",");
    out.push('\n');
    for row in rows {
        let value = serde_json::to_value(row).unwrap_or_default();
        let fields: Vec<String> = CSV_COLUMNS.iter().map(|c| csv_field(&value[c])).collect();
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

#[utoipa::path(get, path = "/api/sweeps/{id}/runs.csv", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, description = "text/csv: a header line with the columns of `runs`, then one line per finished uplift test", content_type = "text/csv"),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The runs of a sweep as a CSV download (`sweep-<id>-runs.csv`).
pub async fn runs_csv(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let id = super::sweep_id(&raw)?;
    sweep_row(&state, &id).await?;
    let rows = run_rows(&state, &id).await?;
    let disposition = format!("attachment; filename=\"sweep-{id}-runs.csv\"");
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        runs_to_csv(&rows),
    ))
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

#[utoipa::path(get, path = "/api/sweeps/{id}/failed", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Vec<FailedJob>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The jobs of a sweep that failed for good, with their error text.
pub async fn failed(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Vec<FailedJob>>> {
    let id = super::sweep_id(&raw)?;
    sweep_row(&state, &id).await?;
    let rows = sqlx::query_as::<_, FailedJob>(
        "SELECT j.id, j.kind, sj.point, sj.realization, j.attempts, j.expirations, j.error,
                j.payload, j.worker, j.finished_ms
         FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
         WHERE sj.sweep_id = ? AND j.state = 'failed'
         ORDER BY j.kind, sj.point, sj.realization",
    )
    .bind(&id)
    .fetch_all(&state.db.reader)
    .await?;
    Ok(Json(rows))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/fits", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Vec<Fit>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// Fits per group of the sweep, recomputed from its finished runs.
pub async fn fits(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Vec<Fit>>> {
    let id = super::sweep_id(&raw)?;
    sweep_row(&state, &id).await?;
    Ok(Json(crate::fits::refresh(&state.db, &id).await?))
}

/// The convergence studies of a sweep.
#[derive(Debug, Serialize, ToSchema)]
pub struct Convergence {
    pub sweep_id: String,
    /// One `dem::convergence::KnobStudy` per grid field that is a numerical knob
    /// (dt_fraction, youngs_modulus, width_ratio, clearance_ratio, stop_displacement,
    /// stop_after_peak) with two values or more, in the grid's order, then one for
    /// `realizations` when the sweep has two or more: `{knob, finest, points: [{value,
    /// is_finest, runs, f0, f_post, alpha, cost}]}`, where f0, f_post and alpha are `{deviation,
    /// bias, noise, within_noise, points}` (relative to the finest value; null when nothing
    /// compares) and cost is `{steps, grain_steps, wall_s, relative}`. Empty when the sweep
    /// varies no knob and has one realisation.
    #[schema(value_type = Vec<Object>)]
    pub knobs: Vec<dem::convergence::KnobStudy>,
}

#[utoipa::path(get, path = "/api/sweeps/{id}/convergence", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Convergence), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// How far F0, F_post and alpha move with each numerical knob the sweep varies (and with
/// the number of realisations), against what the coarser values save: deviation, bias and
/// realisation noise relative to the finest value, and the cost relative to it. Computed
/// from the finished runs (so it grows while the sweep runs).
pub async fn convergence(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Convergence>> {
    let id = super::sweep_id(&raw)?;
    let (_, definition, ..) = sweep_row(&state, &id).await?;
    let definition: SweepDefinition =
        serde_json::from_str(&definition).map_err(|e| ApiError::Internal(e.to_string()))?;
    let knobs = crate::convergence::studies(&state.db, &id, &definition).await?;
    Ok(Json(Convergence {
        sweep_id: id,
        knobs,
    }))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/events", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, description = "text/event-stream of `progress` events (a Progress as JSON) and a last `end` event"),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// Server-Sent Events: a `progress` event whenever the counts change (checked twice a
/// second), and `end` once the sweep is no longer active.
pub async fn events(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    let id = super::sweep_id(&raw)?;
    sweep_row(&state, &id).await?;
    let stream = futures_util::stream::unfold(
        (state, id, None::<Progress>, false),
        |(state, id, last, ended)| async move {
            if ended {
                return None;
            }
            let mut first = last.is_none();
            loop {
                if !first {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                first = false;
                let st = match sweep_row(&state, &id).await {
                    Ok(row) => row.2,
                    Err(_) => return None,
                };
                let Ok(p) = progress(&state, &id, st).await else {
                    return None;
                };
                let done = p.state != "active";
                if done {
                    let data = serde_json::to_string(&p).unwrap_or_default();
                    let ev = Event::default().event("end").data(data);
                    return Some((Ok(ev), (state, id, Some(p), true)));
                }
                if last.as_ref() != Some(&p) {
                    let data = serde_json::to_string(&p).unwrap_or_default();
                    let ev = Event::default().event("progress").data(data);
                    return Some((Ok(ev), (state, id, Some(p), false)));
                }
            }
        },
    );
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}

/// Answer to a cancellation.
#[derive(Debug, Serialize, ToSchema)]
pub struct Cancelled {
    pub id: String,
    pub state: String,
    /// Uplift jobs per state after the cancellation (finished ones are kept).
    pub uplift: Counts,
}

#[utoipa::path(post, path = "/api/sweeps/{id}/cancel", params(("id" = String, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Cancelled), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
              (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
/// Cancels a sweep; finished results are kept, running jobs stop at their next heartbeat.
pub async fn cancel(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Cancelled>> {
    let id = super::sweep_id(&raw)?;
    jobs::cancel_sweep(&state.db, &id).await?;
    let p = progress(&state, &id, "cancelled".into()).await?;
    tracing::info!(sweep = %id, "sweep cancelled");
    Ok(Json(Cancelled {
        id,
        state: p.state,
        uplift: p.uplift,
    }))
}
