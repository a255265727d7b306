//! `POST /api/sql`: the read-only SQL console (see [`crate::sql`]).

use axum::extract::State;
use axum::routing::post;
use axum::{Json, Router};
use serde::Deserialize;
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::extract::ApiJson;
use crate::sql::SqlAnswer;
use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new().route("/api/sql", post(query))
}

/// A query.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SqlRequest {
    /// One read-only SQL statement.
    pub sql: String,
    /// Row cap for this answer (at most the server's cap, 10,000 by default).
    #[serde(default)]
    pub max_rows: Option<usize>,
}

#[utoipa::path(post, path = "/api/sql", request_body = SqlRequest,
    responses((status = 200, body = SqlAnswer), (status = 400, body = ErrorBody), (status = 422, body = ErrorBody)))]
/// Runs one read-only statement with a row cap and a time limit.
pub async fn query(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<SqlRequest>,
) -> ApiResult<Json<SqlAnswer>> {
    let cap = state.config.sql_max_rows;
    let max_rows = req.max_rows.unwrap_or(cap).min(cap);
    let path = state.config.db.clone();
    let limit = state.config.sql_time_limit;
    let answer =
        tokio::task::spawn_blocking(move || crate::sql::run(&path, &req.sql, max_rows, limit))
            .await
            .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok(Json(answer))
}
