//! The OpenAPI description, generated from the handlers' `#[utoipa::path]` and the types'
//! `ToSchema`, so it follows the code.

use utoipa::OpenApi;

use crate::routes::{jobs, meta, packings, runs, sql, sweeps};

/// The whole API. Endpoints that need the bearer token (when the server has one): every
/// POST/PUT but `/api/sql` and `/api/sweeps/estimate`, and all of `/api/jobs` and
/// `/api/packings`.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "Granular uplift sweep service",
        description = "Coordinator of dem uplift-test sweeps. Errors are {\"error\", \"field\"} with a 4xx status."
    ),
    paths(
        sweeps::create,
        sweeps::estimate,
        sweeps::list,
        sweeps::list_events,
        sweeps::detail,
        sweeps::runs,
        sweeps::runs_csv,
        sweeps::failed,
        sweeps::fits,
        sweeps::convergence,
        sweeps::events,
        sweeps::cancel,
        jobs::claim,
        jobs::heartbeat,
        jobs::complete,
        jobs::fail,
        packings::fetch,
        packings::upload,
        runs::result,
        runs::series,
        runs::snapshot,
        sql::query,
        meta::healthz,
        meta::openapi
    )
)]
pub struct ApiDoc;
