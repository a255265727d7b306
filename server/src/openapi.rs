//! The OpenAPI description, generated from the handlers' `#[utoipa::path]` and the types'
//! `ToSchema`, so it follows the code.

use utoipa::OpenApi;

use crate::routes::{events, jobs, meta, packings, runs, sql, sweep_runs, sweeps};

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
        events::list_events,
        sweeps::detail,
        sweep_runs::runs,
        sweep_runs::runs_csv,
        sweep_runs::failed,
        sweep_runs::fits,
        sweep_runs::convergence,
        events::events,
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
        meta::openapi,
        meta::fields
    )
)]
pub struct ApiDoc;
