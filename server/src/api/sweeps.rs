//! `/api/sweeps`: submit, estimate, list, inspect and cancel sweeps. The work is in
//! [`crate::jobs::submission`], [`crate::analysis::status`] and [`crate::jobs::leases`]; a sweep's runs, fits and
//! studies are in [`super::sweep_runs`], its event streams in [`super::events`].

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::middleware::from_fn_with_state;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Serialize;
use utoipa::ToSchema;

use crate::analysis::estimate::{self, Estimate};
use crate::analysis::status::{self, Counts, SweepDetail, SweepSummary};
use crate::api::auth;
use crate::api::extract::ApiJson;
use crate::definition::SweepDefinition;
use crate::error::{ApiResult, ErrorBody};
use crate::jobs::leases;
use crate::jobs::submission::{self, Created};
use crate::AppState;

/// Routes of this resource.
pub fn router(state: &AppState) -> Router<AppState> {
    let protected = Router::new()
        .route("/api/sweeps", post(create))
        .route("/api/sweeps/{id}/cancel", post(cancel))
        .route_layer(from_fn_with_state(state.clone(), auth::require_token));
    Router::new()
        .route("/api/sweeps", get(list))
        .route("/api/sweeps/estimate", post(estimate))
        .route("/api/sweeps/{id}", get(detail))
        .merge(protected)
}

#[utoipa::path(post, path = "/api/sweeps", request_body = SweepDefinition,
    security(("bearer" = [])),
    responses((status = 201, body = Created), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 415, body = ErrorBody), (status = 422, body = ErrorBody),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Validates, expands and stores a sweep.
pub async fn create(
    State(state): State<AppState>,
    ApiJson(def): ApiJson<SweepDefinition>,
) -> ApiResult<(StatusCode, Json<Created>)> {
    let created = submission::submit_sweep(&state, def).await?;
    Ok((StatusCode::CREATED, Json(created)))
}

#[utoipa::path(post, path = "/api/sweeps/estimate", request_body = SweepDefinition,
    responses((status = 200, body = Estimate), (status = 400, body = ErrorBody),
              (status = 413, body = ErrorBody), (status = 415, body = ErrorBody),
              (status = 422, body = ErrorBody),
              (status = 429, body = ErrorBody, description = "the expansions in flight hold the memory budget; see Retry-After")))]
/// A dry run of `POST /api/sweeps`: the same validation (the same errors, naming the same
/// fields) and the estimate it would answer, but nothing is stored. Needs no token; bounded by
/// the expansion budget (429 with Retry-After beyond it).
pub async fn estimate(
    State(state): State<AppState>,
    ApiJson(def): ApiJson<SweepDefinition>,
) -> ApiResult<Json<Estimate>> {
    Ok(Json(estimate::estimate(&state, &def).await?))
}

#[utoipa::path(get, path = "/api/sweeps", responses((status = 200, body = Vec<SweepSummary>)))]
/// All sweeps, newest first, each with its progress.
pub async fn list(State(state): State<AppState>) -> ApiResult<Json<Vec<SweepSummary>>> {
    Ok(Json(status::summaries(&state.db).await?))
}

#[utoipa::path(get, path = "/api/sweeps/{id}", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, body = SweepDetail), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The definition of a sweep, its job counts per state and its ETA.
pub async fn detail(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<SweepDetail>> {
    let id = super::sweep_id(&raw)?;
    let rate = estimate::rates(&state).await?.uplift_overall();
    Ok(Json(
        status::detail(&state.db, &state.actuals, &id, rate).await?,
    ))
}

/// Answer to a cancellation.
#[derive(Debug, Serialize, ToSchema)]
pub struct Cancelled {
    pub id: String,
    pub state: String,
    /// Uplift jobs per state after the cancellation (finished ones are kept).
    pub uplift: Counts,
}

#[utoipa::path(post, path = "/api/sweeps/{id}/cancel", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    security(("bearer" = [])),
    responses((status = 200, body = Cancelled), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
              (status = 404, body = ErrorBody), (status = 409, body = ErrorBody),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Cancels a sweep; finished results are kept, running jobs stop at their next heartbeat.
pub async fn cancel(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<Cancelled>> {
    let id = super::sweep_id(&raw)?;
    leases::cancel_sweep(&state.db, &id).await?;
    let p = status::progress(&state.db, &id, "cancelled".into()).await?;
    tracing::info!(sweep = %id, "sweep cancelled");
    Ok(Json(Cancelled {
        id,
        state: p.state,
        uplift: p.uplift,
    }))
}
