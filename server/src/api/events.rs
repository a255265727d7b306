//! Server-Sent Events: `/api/events` (the list of sweeps) and `/api/sweeps/{id}/events` (one
//! sweep's progress). Both read the one snapshot of [`crate::analysis::feed`] (computed twice a second
//! for every watcher together), both are capped (429 with `Retry-After` past
//! `--max-streams`), and both end when the server shuts down.

use std::convert::Infallible;
use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use tokio::sync::{watch, OwnedSemaphorePermit};

use crate::analysis::feed::Snapshot;
use crate::analysis::status::{self, Progress};
use crate::error::{ApiResult, ErrorBody};
use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/api/events", get(list_events))
        .route("/api/sweeps/{id}/events", get(events))
}

/// Seconds a client refused for the stream cap is told to wait.
const RETRY_AFTER_S: u32 = 5;

/// 429: every stream place is taken.
fn too_many(state: &AppState) -> Response {
    (
        StatusCode::TOO_MANY_REQUESTS,
        [(header::RETRY_AFTER, RETRY_AFTER_S.to_string())],
        Json(ErrorBody {
            error: format!(
                "{} event streams are open, the most this server keeps (--max-streams); retry later",
                state.config.max_streams
            ),
            field: None,
        }),
    )
        .into_response()
}

/// Waits for the next snapshot after the one last seen; None once the feed has closed
/// (shutdown).
async fn next_snapshot(rx: &mut watch::Receiver<Arc<Snapshot>>) -> Option<Arc<Snapshot>> {
    rx.changed().await.ok()?;
    Some(rx.borrow_and_update().clone())
}

#[utoipa::path(get, path = "/api/events",
    responses((status = 200, description = "text/event-stream of `sweeps` events: the whole list (Vec<SweepSummary> as JSON) whenever it changes", content_type = "text/event-stream"),
              (status = 429, body = ErrorBody, description = "too many event streams open; see Retry-After")))]
/// Server-Sent Events for the list of sweeps: a `sweeps` event at once and then whenever a
/// sweep appears or its progress changes (checked twice a second). One stream serves the
/// whole list, so a page needs one connection however many sweeps run.
pub async fn list_events(State(state): State<AppState>) -> Response {
    let Some(permit) = state.streams.admit() else {
        return too_many(&state);
    };
    let mut rx = state.feed.rx.clone();
    // The first event is read now (from the kept counts: a few rows per sweep), so that a
    // sweep stored since the last snapshot is in it; the rest come from the feed.
    rx.borrow_and_update();
    let first: Arc<str> = match status::summaries(&state.db).await {
        Ok(list) => serde_json::to_string(&list).unwrap_or_default().into(),
        Err(e) => return e.into_response(),
    };
    let stream = futures_util::stream::unfold(
        (rx, permit, Some(first)),
        |(mut rx, permit, first): (_, OwnedSemaphorePermit, Option<Arc<str>>)| async move {
            let data = match first {
                Some(data) => data,
                None => next_snapshot(&mut rx).await?.list_json.clone(),
            };
            let ev = Event::default().event("sweeps").data(&*data);
            Some((Ok::<_, Infallible>(ev), (rx, permit, None)))
        },
    );
    Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response()
}

/// What a per-sweep stream carries along.
struct SweepStream {
    rx: watch::Receiver<Arc<Snapshot>>,
    id: String,
    last: Option<Progress>,
    ended: bool,
    /// The first event's progress, read when the stream opened.
    first: Option<Progress>,
    _permit: OwnedSemaphorePermit,
}

#[utoipa::path(get, path = "/api/sweeps/{id}/events", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, description = "text/event-stream of `progress` events (a Progress as JSON) and a last `end` event", content_type = "text/event-stream"),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
              (status = 429, body = ErrorBody, description = "too many event streams open; see Retry-After")))]
/// Server-Sent Events: a `progress` event whenever the counts change (checked twice a
/// second), and `end` once the sweep is no longer active.
pub async fn events(State(state): State<AppState>, Path(raw): Path<String>) -> ApiResult<Response> {
    let id = super::sweep_id(&raw)?;
    let Some(permit) = state.streams.admit() else {
        return Ok(too_many(&state));
    };
    let mut rx = state.feed.rx.clone();
    rx.borrow_and_update();
    let row = status::sweep_row(&state.db, &id).await?;
    let first = status::progress(&state.db, &id, row.2).await?;
    let start = SweepStream {
        rx,
        id,
        last: None,
        ended: false,
        first: Some(first),
        _permit: permit,
    };
    let stream = futures_util::stream::unfold(start, |mut s| async move {
        if s.ended {
            return None;
        }
        loop {
            let p = match s.first.take() {
                Some(p) => p,
                None => {
                    let snap = next_snapshot(&mut s.rx).await?;
                    // A sweep stored since the last snapshot is in the next one.
                    let Some(summary) = snap.sweep(&s.id) else {
                        continue;
                    };
                    summary.progress.clone()
                }
            };
            if p.state != "active" {
                let data = serde_json::to_string(&p).unwrap_or_default();
                s.ended = true;
                return Some((
                    Ok::<_, Infallible>(Event::default().event("end").data(data)),
                    s,
                ));
            }
            if s.last.as_ref() != Some(&p) {
                let data = serde_json::to_string(&p).unwrap_or_default();
                s.last = Some(p);
                return Some((Ok(Event::default().event("progress").data(data)), s));
            }
        }
    });
    Ok(Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response())
}
