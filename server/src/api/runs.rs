//! `/api/runs/{id}`: one finished uplift test in full, its F(delta_y) series and, when its
//! scene asked for one, its snapshot at t_peak (as JSON, or as VTK XML PolyData for ParaView
//! and OVITO).

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::store::runs;
use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/api/runs/{id}", get(result))
        .route("/api/runs/{id}/series", get(series))
        .route("/api/runs/{id}/snapshot", get(snapshot))
        .route("/api/runs/{id}/snapshot.vtp", get(snapshot_vtp))
}

#[utoipa::path(get, path = "/api/runs/{id}", params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)")),
    responses((status = 200, description = "the dem::UpliftResult, series left out", body = Object),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The whole `dem::UpliftResult` of a run, without its series.
pub async fn result(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<serde_json::Value>> {
    let id = super::job_id(&raw)?;
    let text = runs::column_of(&state.db, id, runs::RunColumn::Result)
        .await?
        .ok_or_else(|| ApiError::not_found("id", format!("no finished run {id}")))?;
    let text = text.unwrap_or_default();
    let value = serde_json::from_str(&text).map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(Json(value))
}

/// The sampled series of a run (stored as f32).
#[derive(Debug, Serialize, ToSchema)]
pub struct SeriesBody {
    pub run_id: i64,
    /// Times [t_g].
    pub t: Vec<f64>,
    /// Plate displacements [d].
    pub delta_y: Vec<f64>,
    /// Drag forces, positive downward [mg].
    pub f: Vec<f64>,
}

#[utoipa::path(get, path = "/api/runs/{id}/series", params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)")),
    responses((status = 200, body = SeriesBody), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The F(t), delta_y(t) samples of a run.
pub async fn series(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<SeriesBody>> {
    let id = super::job_id(&raw)?;
    let blob = runs::series_of(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::not_found("id", format!("no finished run {id}")))?;
    let s = protocol::series::unpack(&blob);
    Ok(Json(SeriesBody {
        run_id: id,
        t: s.t,
        delta_y: s.delta_y,
        f: s.f,
    }))
}

#[utoipa::path(get, path = "/api/runs/{id}/snapshot", params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)")),
    responses((status = 200, description = "the dem::snapshot::Snapshot at t_peak: {t, delta_y, f, width, grains: {x, y, radius, vx, vy, spin, kind}, contacts: {i, j, f_n, f_t}}, one entry per grain (contact) in each column", body = Object),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The grains and the contact force network of a run at t_peak, recorded when its scene set
/// `snapshot_at_peak` (404 naming `id` for a run without one, or no such run).
pub async fn snapshot(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let id = super::job_id(&raw)?;
    let text = snapshot_text(&state, id).await?;
    // Stored as the JSON the worker computed: served as it is, without a parse.
    Ok(([(header::CONTENT_TYPE, "application/json")], text))
}

/// The stored snapshot JSON of run `id`: 404 naming `id` when there is no such run or it
/// has no snapshot.
async fn snapshot_text(state: &AppState, id: i64) -> ApiResult<String> {
    let text = runs::column_of(&state.db, id, runs::RunColumn::Snapshot)
        .await?
        .ok_or_else(|| ApiError::not_found("id", format!("no finished run {id}")))?;
    text.ok_or_else(|| {
        ApiError::not_found(
            "id",
            format!("run {id} has no snapshot (its scene did not set snapshot_at_peak)"),
        )
    })
}

#[utoipa::path(get, path = "/api/runs/{id}/snapshot.vtp", params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)")),
    responses((status = 200, description = "the snapshot at t_peak as VTK XML PolyData (ASCII): one point per grain with point data radius [d], velocity [sqrt(g d)], angular_velocity [sqrt(g/d)], grain_id, kind (0 free, 1 floor, 2 plate); one line cell per loaded contact with cell data normal_force and tangential_force [mg]; field data time [t_g], delta_y [d], drag [mg], domain_width [d]", content_type = "application/xml", body = String),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// A run's snapshot at t_peak as a `.vtp` file (`dem::vtk::polydata`), to open in ParaView
/// or OVITO (404 naming `id` for a run without one, or no such run).
pub async fn snapshot_vtp(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let id = super::job_id(&raw)?;
    let text = snapshot_text(&state, id).await?;
    // A snapshot of 15,000 grains is a few MB of JSON: parsed and written off the runtime.
    let vtp = tokio::task::spawn_blocking(move || {
        serde_json::from_str::<dem::snapshot::Snapshot>(&text)
            .map(|s| dem::vtk::polydata(&s))
            .map_err(|e| ApiError::Internal(format!("stored snapshot of run {id}: {e}")))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok((
        [
            (header::CONTENT_TYPE, "application/xml".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"run-{id}-peak.vtp\""),
            ),
        ],
        vtp,
    ))
}
