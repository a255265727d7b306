//! `/api/packings/{hash}`: workers upload prepared packings and fetch the ones they need.
//! Packings are content-addressed: the hash is that of their parameters and the dem version,
//! and an upload is accepted only if its bytes decode to a packing with those parameters.

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::header::CONTENT_TYPE;
use axum::middleware::from_fn_with_state;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;

use crate::api::auth;
use crate::definition::{canonical_json, packing_hash};
use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::store::packings;
use crate::{AppState, LARGE_BODY_LIMIT};

/// Routes of this resource.
pub fn router(state: &AppState) -> Router<AppState> {
    Router::new()
        .route("/api/packings/{hash}", get(fetch).put(upload))
        .layer(DefaultBodyLimit::max(LARGE_BODY_LIMIT))
        .route_layer(from_fn_with_state(state.clone(), auth::require_token))
}

fn check_hash(raw: &str) -> ApiResult<()> {
    if raw.len() == 64
        && raw
            .bytes()
            .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
    {
        Ok(())
    } else {
        Err(ApiError::bad_request(
            "hash",
            "a packing hash is 64 lowercase hex digits",
        ))
    }
}

#[utoipa::path(get, path = "/api/packings/{hash}", params(("hash" = String, Path, pattern = "^[0-9a-f]{64}$", description = "packing hash: 64 lowercase hex digits")),
    security(("bearer" = [])),
    responses((status = 200, description = "Packing::to_bytes()", content_type = "application/octet-stream", body = Vec<u8>),
              (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
              (status = 404, body = ErrorBody)))]
/// The bytes of a prepared packing.
pub async fn fetch(
    State(state): State<AppState>,
    Path(hash): Path<String>,
) -> ApiResult<impl IntoResponse> {
    check_hash(&hash)?;
    match packings::data(&state.db, &hash).await? {
        Some(Some(data)) => Ok(([(CONTENT_TYPE, "application/octet-stream")], data)),
        Some(None) => Err(ApiError::not_found(
            "hash",
            format!("packing {hash} is not prepared yet"),
        )),
        None => Err(ApiError::not_found("hash", format!("no packing {hash}"))),
    }
}

#[utoipa::path(put, path = "/api/packings/{hash}", params(("hash" = String, Path, pattern = "^[0-9a-f]{64}$", description = "packing hash: 64 lowercase hex digits")),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "Packing::to_bytes()"),
    security(("bearer" = [])),
    responses((status = 204, description = "stored (or already there)"), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 404, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 422, body = ErrorBody), (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Stores a prepared packing (first upload wins; later identical uploads are no-ops).
pub async fn upload(
    State(state): State<AppState>,
    Path(hash): Path<String>,
    req: Request,
) -> ApiResult<axum::http::StatusCode> {
    check_hash(&hash)?;
    let bytes: Bytes = crate::api::extract::read_body(req, &()).await?;
    let data = bytes.to_vec();
    let packing = tokio::task::spawn_blocking(move || dem::Packing::from_bytes(&data))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
        .map_err(|e| ApiError::bad_request("body", format!("not a packing: {e}")))?;
    let actual = packing_hash(&canonical_json(&packing.params));
    if actual != hash {
        return Err(ApiError::invalid(
            "hash",
            format!("the packing's parameters hash to {actual}"),
        ));
    }
    if !packings::known(&state.db, &hash).await? {
        return Err(ApiError::not_found(
            "hash",
            format!("no sweep asked for packing {hash}"),
        ));
    }
    let (grains, stats) = (packing.grains.len() as i64, packing.stats);
    packings::store(&state.db, hash, bytes.to_vec(), grains, stats).await?;
    Ok(axum::http::StatusCode::NO_CONTENT)
}
