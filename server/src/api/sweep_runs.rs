//! What a sweep produced: `/api/sweeps/{id}/runs` (and `runs.csv`), `/failed`, `/fits` and
//! `/convergence`.

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::ToSchema;

use crate::analysis::fits::Fit;
use crate::analysis::precision::PrecisionState;
use crate::analysis::status::{self, FailedJob};
use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::store::runs::{self, Run};
use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/api/sweeps/{id}/runs", get(runs))
        .route("/api/sweeps/{id}/runs.csv", get(runs_csv))
        .route("/api/sweeps/{id}/failed", get(failed))
        .route("/api/sweeps/{id}/fits", get(fits))
        .route("/api/sweeps/{id}/precision", get(precision))
        .route("/api/sweeps/{id}/convergence", get(convergence))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/runs", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Vec<Run>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// One row per finished uplift test of the sweep (series at `/api/runs/{run_id}/series`).
pub async fn runs(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Vec<Run>>> {
    let id = super::sweep_id(&raw)?;
    status::sweep_row(&state.db, &id).await?;
    Ok(Json(runs::run_rows(&state.db, &id).await?))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/runs.csv", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, description = "text/csv: a header line with the columns of `runs`, then one line per finished uplift test", content_type = "text/csv"),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The runs of a sweep as a CSV download (`sweep-<id>-runs.csv`).
pub async fn runs_csv(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let id = super::sweep_id(&raw)?;
    status::sweep_row(&state.db, &id).await?;
    let rows = runs::run_rows(&state.db, &id).await?;
    let disposition = format!("attachment; filename=\"sweep-{id}-runs.csv\"");
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        runs::runs_to_csv(&rows),
    ))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/failed", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Vec<FailedJob>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The jobs of a sweep that failed for good, with their error text.
pub async fn failed(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Vec<FailedJob>>> {
    let id = super::sweep_id(&raw)?;
    status::sweep_row(&state.db, &id).await?;
    Ok(Json(status::failed_jobs(&state.db, &id).await?))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/fits", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = Vec<Fit>), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// Fits per group of the sweep, as stored in `fits`: computed by the sweep watcher when
/// results land (within a few seconds while the sweep runs) and when it ends. Only reads.
pub async fn fits(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Vec<Fit>>> {
    let id = super::sweep_id(&raw)?;
    status::sweep_row(&state.db, &id).await?;
    Ok(Json(crate::analysis::fits::stored(&state.db, &id).await?))
}

#[utoipa::path(get, path = "/api/sweeps/{id}/precision", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = PrecisionState), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// A precision sweep's target and its units (fit groups or grid points): the seeds each has
/// been given, the relative standard error it reached against the target, and which are
/// still sampling; beside them what the estimate expected. 404 for a sweep that states no
/// precision. Only reads.
pub async fn precision(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<PrecisionState>> {
    let id = super::sweep_id(&raw)?;
    crate::analysis::precision::state_of(&state.db, &id)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found("id", format!("sweep {id} states no precision")))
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
    /// bias, noise, within_noise, paired_bias, paired_noise, detectable, seeds, points}`
    /// (relative to the finest value; null when nothing compares; `within_noise`: deviation
    /// <= noise, the finest's standard error, so a user's answer does not change beyond its
    /// realisation noise; `detectable`: |paired_bias| > t_95 x paired_noise over the seeds
    /// both settings share, so the bias is real at this number of seeds) and cost is
    /// `{steps, grain_steps, wall_s, relative}`. Empty when the sweep varies no knob and has
    /// one realisation.
    #[schema(value_type = Vec<Object>)]
    pub knobs: Vec<dem::convergence::KnobStudy>,
}

#[utoipa::path(get, path = "/api/sweeps/{id}/convergence", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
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
    let (_, definition, ..) = status::sweep_row(&state.db, &id).await?;
    let definition = status::parse_definition(&definition)?;
    let knobs =
        crate::analysis::convergence::cached_studies(&state.db, &state.studies, &id, &definition)
            .await?;
    Ok(Json(Convergence {
        sweep_id: id,
        knobs,
    }))
}
