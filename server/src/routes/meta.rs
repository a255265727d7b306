//! `/healthz`, `/api/openapi.json` and `/api/fields` (the page is [`super::web`]).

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
        .route("/api/fields", get(fields))
}

/// Every scene field and every column of a run, as `dem::fields` and the store define them:
/// what the page builds its form, table and axis labels from.
#[derive(Debug, Serialize, ToSchema)]
pub struct Fields {
    /// The scene fields in `dem::Scene`'s order: `name`, `label`, `unit`, `type` (real,
    /// integer, bool), `optional`, `default` (null: unset), `range` ({min, min_open, max}),
    /// `doc`, `packing`, `knob` (null, or which value is finest: smallest, largest,
    /// off_else_largest), `fit_group` and `grid`.
    #[schema(value_type = Vec<Object>)]
    pub scene: &'static [dem::fields::SceneField],
    /// The stored measurements of a result: `name`, `label`, `unit`, `type`, `nullable`,
    /// `pointer` (into the result JSON) and `doc`.
    #[schema(value_type = Vec<Object>)]
    pub results: &'static [dem::fields::ResultColumn],
    /// The columns of `GET /api/sweeps/{id}/runs` and `runs.csv`, in order.
    pub runs: Vec<&'static str>,
    /// The scene fields that make a fit group (all but v_inf and seed).
    pub fit_group: Vec<&'static str>,
}

#[utoipa::path(get, path = "/api/fields", responses((status = 200, body = Fields)))]
/// The scene fields, the stored measurements and the columns of a run.
pub async fn fields() -> Json<Fields> {
    Json(Fields {
        scene: dem::fields::SCENE_FIELDS,
        results: dem::fields::RESULT_COLUMNS,
        runs: crate::runs::csv_columns().collect(),
        fit_group: crate::columns::group_fields().map(|f| f.name).collect(),
    })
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
