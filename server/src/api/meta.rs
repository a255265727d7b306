//! `/healthz` and `/api/fields` (the page is [`super::web`], `/api/openapi.json`
//! [`super::openapi`]).

use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::ToSchema;

use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/healthz", get(healthz))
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
        runs: crate::store::runs::csv_columns().collect(),
        fit_group: crate::store::columns::group_fields()
            .map(|f| f.name)
            .collect(),
    })
}

/// Health answer.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// "ok" (200), or "unavailable" (503).
    pub status: String,
    /// dem::VERSION of this build.
    pub dem_version: String,
    /// What is not usable (only with 503).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

#[utoipa::path(get, path = "/healthz", responses((status = 200, body = Health),
    (status = 503, body = Health, description = "the job writer thread did not commit a write within 1 s, or the readers did not answer")))]
/// Health check: 200 when the job writer thread commits a one-row write and a reader
/// answers, each within 1 s (a passed check is reused for 1 s); 503 naming what failed.
pub async fn healthz(State(state): State<AppState>) -> (StatusCode, Json<Health>) {
    let (code, status, error) = match state.db.probe().await {
        Ok(()) => (StatusCode::OK, "ok", None),
        Err(e) => {
            tracing::error!(error = %e, "health check failed");
            (
                StatusCode::SERVICE_UNAVAILABLE,
                "unavailable",
                Some(e.to_string()),
            )
        }
    };
    (
        code,
        Json(Health {
            status: status.into(),
            dem_version: dem::VERSION.into(),
            error,
        }),
    )
}
