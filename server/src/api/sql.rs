//! `POST /api/sql`: the read-only SQL console (see [`crate::store::console`]). Needs the token when the
//! server has one.

use axum::extract::State;
use axum::http::header::CONTENT_TYPE;
use axum::middleware::from_fn_with_state;
use axum::response::{IntoResponse, Response};
use axum::routing::post;
use axum::Router;
use serde::Deserialize;
use utoipa::ToSchema;

use crate::api::auth;
use crate::api::extract::ApiJson;
use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::store::console::SqlAnswer;
use crate::AppState;

/// Routes of this resource.
pub fn router(state: &AppState) -> Router<AppState> {
    Router::new()
        .route("/api/sql", post(query))
        .route_layer(from_fn_with_state(state.clone(), auth::require_token))
}

/// A query.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SqlRequest {
    /// One read-only SQL statement (at most 100,000 bytes).
    #[schema(min_length = 1)]
    pub sql: String,
    /// Row cap for this answer, >= 1 (at most the server's cap, 10,000 by default).
    #[serde(default, deserialize_with = "protocol::integral::opt_i64")]
    #[schema(minimum = 1)]
    pub max_rows: Option<i64>,
}

#[utoipa::path(post, path = "/api/sql", request_body = SqlRequest,
    security(("bearer" = [])),
    responses((status = 200, body = SqlAnswer), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 415, body = ErrorBody), (status = 422, body = ErrorBody),
              (status = 429, body = ErrorBody, description = "too many statements at once; see Retry-After",
               headers(("Retry-After" = u64, description = "seconds to wait")))))]
/// Runs one read-only statement in the console's child process: row and byte caps, a hard
/// time limit, a memory ceiling; 429 past the concurrency cap.
pub async fn query(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<SqlRequest>,
) -> ApiResult<Response> {
    let cap = state.sql.limits().max_rows;
    let max_rows = match req.max_rows {
        None => cap,
        Some(n) if n < 1 => return Err(ApiError::invalid("max_rows", "at least 1")),
        Some(n) => usize::try_from(n).unwrap_or(usize::MAX).min(cap),
    };
    let body = state.sql.query(req.sql, max_rows).await?;
    Ok(([(CONTENT_TYPE, "application/json")], body).into_response())
}
