//! `/api/jobs`: the worker endpoints (claim, heartbeat, complete, fail). All need the token.

use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::middleware::from_fn_with_state;
use axum::response::{IntoResponse, Response};
use axum::routing::post;
use axum::{extract::DefaultBodyLimit, Json, Router};
use protocol::{
    ClaimRequest, ClaimedJob, CompleteRequest, CompleteResponse, Completion, FailRequest,
    FailResponse, HeartbeatRequest, HeartbeatResponse,
};

use crate::api::auth;
use crate::api::extract::ApiJson;
use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::jobs::completion;
use crate::jobs::leases::{self, Failure};
use crate::{AppState, LARGE_BODY_LIMIT};

/// Routes of this resource.
pub fn router(state: &AppState) -> Router<AppState> {
    Router::new()
        .route("/api/jobs/claim", post(claim))
        .route("/api/jobs/{id}/heartbeat", post(heartbeat))
        .route(
            "/api/jobs/{id}/complete",
            post(complete).layer(DefaultBodyLimit::max(LARGE_BODY_LIMIT)),
        )
        .route("/api/jobs/{id}/fail", post(fail))
        .route_layer(from_fn_with_state(state.clone(), auth::require_token))
        .route_layer(axum::middleware::from_fn(protocol_version))
}

/// The protocol version exchange of every `/api/jobs/*` request (`protocol::version`): a
/// worker older than this coordinator accepts is answered 426 naming the header, an
/// unreadable version 400; every answer carries this coordinator's version and the oldest
/// it accepts.
async fn protocol_version(req: axum::extract::Request, next: axum::middleware::Next) -> Response {
    use protocol::version::{self, HEADER, OLDEST_HEADER};
    let sent = req.headers().get(HEADER).map(|v| v.to_str().unwrap_or("?"));
    let checked = version::parse(HEADER, sent).and_then(version::coordinator_accepts);
    let mut answer = match checked {
        Ok(()) => next.run(req).await,
        Err(e @ version::Mismatch::TooOld { .. }) => ApiError::UpgradeRequired {
            field: HEADER.into(),
            message: format!("{e}: upgrade the worker"),
        }
        .into_response(),
        Err(e) => ApiError::bad_request(HEADER, e.to_string()).into_response(),
    };
    let headers = answer.headers_mut();
    headers.insert(HEADER, version::CURRENT.into());
    headers.insert(OLDEST_HEADER, version::OLDEST.into());
    answer
}

/// A worker name: 1 to 200 characters (the OpenAPI document's minLength and maxLength).
fn check_worker(field: &str, worker: &str) -> ApiResult<()> {
    if worker.is_empty() || worker.chars().count() > 200 {
        return Err(ApiError::invalid(field, "a name of 1 to 200 characters"));
    }
    Ok(())
}

fn lease_ms(state: &AppState) -> i64 {
    state.config.lease.as_millis() as i64
}

/// The largest job a deadline-aware claim may take: `seconds_left x grain_steps_per_s`
/// (the coordinator's one-core rate when the worker gives none) [grain-steps]; None without
/// `seconds_left`.
fn fitting_grain_steps(state: &AppState, req: &ClaimRequest) -> ApiResult<Option<f64>> {
    let Some(left) = req.seconds_left else {
        return Ok(None);
    };
    if !(left.is_finite() && left >= 0.0) {
        return Err(ApiError::invalid(
            "seconds_left",
            "a number of seconds >= 0",
        ));
    }
    let rate = match req.grain_steps_per_s {
        None => state.config.grain_steps_per_core_second,
        Some(r) if r.is_finite() && r > 0.0 => r,
        Some(_) => {
            return Err(ApiError::invalid(
                "grain_steps_per_s",
                "a positive number of grain-steps per second",
            ))
        }
    };
    Ok(Some(left * rate))
}

#[utoipa::path(post, path = "/api/jobs/claim", request_body = ClaimRequest,
    security(("bearer" = [])),
    responses((status = 200, body = ClaimedJob), (status = 204, description = "no job within wait_s"),
              (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
              (status = 413, body = ErrorBody), (status = 415, body = ErrorBody),
              (status = 422, body = ErrorBody), (status = 426, body = ErrorBody, description = "the x-sweep-protocol header names a version older than this coordinator accepts"),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Claims the next job, long-polling up to `wait_s` seconds when none is queued. With
/// `seconds_left`, only a job whose estimate fits in that time at the worker's speed.
pub async fn claim(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<ClaimRequest>,
) -> ApiResult<Response> {
    check_worker("worker", &req.worker)?;
    if let Some(r) = &req.request_id {
        if r.is_empty() || r.chars().count() > 200 {
            return Err(ApiError::invalid(
                "request_id",
                "an id of 1 to 200 characters",
            ));
        }
    }
    // Capped before it becomes a Duration: 1e20 s would overflow one.
    let max_wait = state.config.max_claim_wait;
    let wait = match req.wait_s {
        None => Duration::from_secs(20).min(max_wait),
        Some(w) if w.is_finite() && w >= 0.0 => {
            Duration::try_from_secs_f64(w.min(max_wait.as_secs_f64())).unwrap_or(max_wait)
        }
        Some(_) => return Err(ApiError::invalid("wait_s", "a number of seconds >= 0")),
    };
    let max_grain_steps = fitting_grain_steps(&state, &req)?;
    let deadline = tokio::time::Instant::now() + wait;
    loop {
        let notified = state.work.notified();
        tokio::pin!(notified);
        notified.as_mut().enable();
        if let Some(job) = leases::claim(
            &state.db,
            &req.worker,
            lease_ms(&state),
            max_grain_steps,
            req.request_id.as_deref(),
        )
        .await?
        {
            state.leased.remember(&job);
            tracing::info!(job = job.id, kind = job.kind().as_str(), worker = %req.worker,
                           token = job.token, attempt = job.attempt, "claimed");
            return Ok(Json(job).into_response());
        }
        if state.is_stopping() || tokio::time::Instant::now() >= deadline {
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        let stop = state.stop.notified();
        tokio::select! {
            _ = notified => {}
            _ = stop => {}
            _ = tokio::time::sleep_until(deadline) => {}
        }
    }
}

#[utoipa::path(post, path = "/api/jobs/{id}/heartbeat", request_body = HeartbeatRequest,
    params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "job id")),
    security(("bearer" = [])),
    responses((status = 200, body = HeartbeatResponse), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 415, body = ErrorBody), (status = 422, body = ErrorBody),
              (status = 426, body = ErrorBody, description = "the x-sweep-protocol header names a version older than this coordinator accepts"),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Renews the lease and records progress; says whether to cancel.
pub async fn heartbeat(
    State(state): State<AppState>,
    Path(raw): Path<String>,
    ApiJson(req): ApiJson<HeartbeatRequest>,
) -> ApiResult<Json<HeartbeatResponse>> {
    let id = super::job_id(&raw)?;
    if !(0.0..=1.0).contains(&req.progress) {
        return Err(ApiError::invalid("progress", "a fraction in [0, 1]"));
    }
    let cancel =
        leases::heartbeat(&state.db, id, req.token, req.progress, lease_ms(&state)).await?;
    Ok(Json(HeartbeatResponse {
        cancel,
        lease_s: state.config.lease.as_secs_f64(),
    }))
}

#[utoipa::path(post, path = "/api/jobs/{id}/complete", request_body = CompleteRequest,
    params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "job id")),
    security(("bearer" = [])),
    responses((status = 200, body = CompleteResponse), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 415, body = ErrorBody),
              (status = 422, body = ErrorBody, description = "the result is not the job's (job_hash, result.dt)"),
              (status = 426, body = ErrorBody, description = "the x-sweep-protocol header names a version older than this coordinator accepts"),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Completes a job (idempotent for the same lease; a stale token gets 409). With `next`, also
/// claims the next queued job for that worker (without waiting) and returns it in `next`.
pub async fn complete(
    State(state): State<AppState>,
    Path(raw): Path<String>,
    ApiJson(req): ApiJson<CompleteRequest>,
) -> ApiResult<Json<CompleteResponse>> {
    let id = super::job_id(&raw)?;
    let token = req.token;
    let (report, next) = completion::Report::of(id, req)?;
    let next = match next {
        Some(n) => {
            check_worker("next.worker", &n.worker)?;
            Some((n.worker, lease_ms(&state)))
        }
        None => None,
    };
    let worker = next.as_ref().map(|n| n.0.clone());
    let claim = next.is_some() && !state.is_stopping();
    let (outcome, next) =
        completion::complete_and_claim(&state.db, &state.leased, report, next.filter(|_| claim))
            .await?;
    if outcome == Completion::Accepted {
        state.leased.forget(id);
        // A finished packing may have made uplift tests claimable.
        state.work.notify_waiters();
    }
    if let Some(job) = &next {
        state.leased.remember(job);
    }
    tracing::info!(job = id, token, ?outcome, "completed");
    if let (Some(job), Some(worker)) = (&next, &worker) {
        tracing::info!(job = job.id, kind = job.kind().as_str(), worker = %worker,
                       token = job.token, attempt = job.attempt, "claimed");
    }
    Ok(Json(CompleteResponse {
        status: outcome,
        next,
    }))
}

#[utoipa::path(post, path = "/api/jobs/{id}/fail", request_body = FailRequest,
    params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "job id")),
    security(("bearer" = [])),
    responses((status = 200, body = FailResponse), (status = 400, body = ErrorBody),
              (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody), (status = 413, body = ErrorBody),
              (status = 415, body = ErrorBody), (status = 422, body = ErrorBody),
              (status = 426, body = ErrorBody, description = "the x-sweep-protocol header names a version older than this coordinator accepts"),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Reports a failure: the job is retried until `max_attempts`, then failed with its error;
/// a deterministic failure (`deterministic`) fails it at once.
pub async fn fail(
    State(state): State<AppState>,
    Path(raw): Path<String>,
    ApiJson(req): ApiJson<FailRequest>,
) -> ApiResult<Json<FailResponse>> {
    let id = super::job_id(&raw)?;
    let error: String = req.error.chars().take(10_000).collect();
    let failure = if req.release {
        Failure::Released
    } else if req.deterministic {
        Failure::Deterministic
    } else {
        Failure::Failed
    };
    let new_state = leases::fail(&state.db, id, req.token, &error, failure).await?;
    if new_state == "queued" {
        state.work.notify_waiters();
    }
    tracing::warn!(job = id, token = req.token, state = %new_state, %error, "job failed");
    Ok(Json(FailResponse { state: new_state }))
}
