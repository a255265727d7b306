//! `/healthz` and `/api/openapi.json` (the page is [`super::web`]).

use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::{OpenApi, ToSchema};

use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/api/openapi.json", get(openapi))
}

/// Liveness answer.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// Always "ok".
    pub status: String,
    /// dem::VERSION of this build.
    pub dem_version: String,
}

#[utoipa::path(get, path = "/healthz", responses((status = 200, body = Health)))]
/// Liveness check.
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        dem_version: dem::VERSION.into(),
    })
}

#[utoipa::path(get, path = "/api/openapi.json", responses((status = 200, description = "this description")))]
/// The OpenAPI description of the whole API.
pub async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(crate::openapi::ApiDoc::openapi())
}
