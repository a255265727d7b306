//! `/api/runs/{id}`: one finished uplift test in full, its F(delta_y) series and, when its
//! scene asked for one, its snapshot at t_peak.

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
    let text = runs::column_of(&state.db, id, runs::RunColumn::Snapshot)
        .await?
        .ok_or_else(|| ApiError::not_found("id", format!("no finished run {id}")))?;
    let text = text.ok_or_else(|| {
        ApiError::not_found(
            "id",
            format!("run {id} has no snapshot (its scene did not set snapshot_at_peak)"),
        )
    })?;
    // Stored as the JSON the worker computed: served as it is, without a parse.
    Ok(([(header::CONTENT_TYPE, "application/json")], text))
}
