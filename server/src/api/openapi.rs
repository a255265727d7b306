//! The OpenAPI description, generated from the handlers' `#[utoipa::path]` and the types'
//! `ToSchema`, so it follows the code; served as `GET /api/openapi.json`.

use axum::routing::get;
use axum::{Json, Router};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{RefOr, ResponseBuilder};
use utoipa::{Modify, OpenApi};

use crate::api::{events, frames, jobs, meta, packings, runs, sql, sweep_runs, sweeps};

/// The route of the description.
pub fn router() -> Router<crate::AppState> {
    Router::new().route("/api/openapi.json", get(openapi))
}

#[utoipa::path(get, path = "/api/openapi.json", responses((status = 200, description = "this description")))]
/// The OpenAPI description of the whole API.
pub async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

/// The whole API. Endpoints that need the bearer token (when the server has one; each says
/// so with the `bearer` security requirement): every POST/PUT/DELETE but `/api/sweeps/estimate`
/// (which writes nothing), `/api/sql`, and all of `/api/jobs` and `/api/packings`.
#[derive(OpenApi)]
#[openapi(
    modifiers(&Common),
    info(
        title = "Granular uplift sweep service",
        description = "Coordinator of dem uplift-test sweeps. Errors are {\"error\", \"field\"} with a 4xx status."
    ),
    paths(
        sweeps::create,
        sweeps::estimate,
        sweeps::list,
        events::list_events,
        sweeps::detail,
        sweep_runs::runs,
        sweep_runs::runs_csv,
        sweep_runs::failed,
        sweep_runs::fits,
        sweep_runs::precision,
        sweep_runs::convergence,
        events::events,
        sweeps::cancel,
        frames::delete_frames,
        jobs::claim,
        jobs::heartbeat,
        jobs::complete,
        jobs::fail,
        frames::upload,
        packings::fetch,
        packings::upload,
        runs::result,
        runs::series,
        runs::snapshot,
        runs::snapshot_vtp,
        frames::frames_json,
        frames::frames_pvd,
        frames::frame_vtp,
        sql::query,
        meta::healthz,
        openapi,
        meta::fields
    )
)]
pub struct ApiDoc;

/// What every operation shares: the `bearer` scheme its security requirements name, and the
/// 500 any of them answers when the database fails.
struct Common;

impl Modify for Common {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "Authorization: Bearer TOKEN (the scheme in any case), when the server has a token",
                    ))
                    .build(),
            ),
        );
        for item in openapi.paths.paths.values_mut() {
            for op in [
                &mut item.get,
                &mut item.post,
                &mut item.put,
                &mut item.delete,
                &mut item.patch,
            ]
            .into_iter()
            .flatten()
            {
                op.responses
                    .responses
                    .entry("500".into())
                    .or_insert_with(|| {
                        RefOr::T(
                            ResponseBuilder::new()
                                .description(
                                    "the database or the server failed (details in its log)",
                                )
                                .build(),
                        )
                    });
            }
        }
    }
}
