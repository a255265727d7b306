//! `/healthz`, `/api/openapi.json` and the page at `/`.

use axum::response::Html;
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::{OpenApi, ToSchema};

use crate::AppState;

/// The browser page, embedded at build time from `web/index.html`.
const PAGE: &str = include_str!("../../../web/index.html");

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/", get(page))
        .route("/healthz", get(healthz))
        .route("/api/openapi.json", get(openapi))
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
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
