//! Server-Sent Events: `/api/events` (the list of sweeps) and `/api/sweeps/{id}/events` (one
//! sweep's progress).

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::routing::get;
use axum::Router;
use futures_util::Stream;

use crate::error::{ApiResult, ErrorBody};
use crate::status::{self, Progress, SweepSummary};
use crate::AppState;

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/api/events", get(list_events))
        .route("/api/sweeps/{id}/events", get(events))
}

#[utoipa::path(get, path = "/api/events",
    responses((status = 200, description = "text/event-stream of `sweeps` events: the whole list (Vec<SweepSummary> as JSON) whenever it changes", content_type = "text/event-stream")))]
/// Server-Sent Events for the list of sweeps: a `sweeps` event at once and then whenever a
/// sweep appears or its progress changes (checked twice a second). One stream serves the
/// whole list, so a page needs one connection however many sweeps run.
pub async fn list_events(
    State(state): State<AppState>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let stream = futures_util::stream::unfold(
        (state, None::<Vec<SweepSummary>>),
        |(state, last)| async move {
            let mut first = last.is_none();
            loop {
                if state.is_stopping() {
                    return None;
                }
                if !first {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                first = false;
                let Ok(list) = status::summaries(&state.db).await else {
                    return None;
                };
                if last.as_ref() != Some(&list) {
                    let data = serde_json::to_string(&list).unwrap_or_default();
                    let ev = Event::default().event("sweeps").data(data);
                    return Some((Ok(ev), (state, Some(list))));
                }
            }
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
}

#[utoipa::path(get, path = "/api/sweeps/{id}/events", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    responses((status = 200, description = "text/event-stream of `progress` events (a Progress as JSON) and a last `end` event", content_type = "text/event-stream"),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// Server-Sent Events: a `progress` event whenever the counts change (checked twice a
/// second), and `end` once the sweep is no longer active.
pub async fn events(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    let id = super::sweep_id(&raw)?;
    status::sweep_row(&state.db, &id).await?;
    let stream = futures_util::stream::unfold(
        (state, id, None::<Progress>, false),
        |(state, id, last, ended)| async move {
            if ended {
                return None;
            }
            let mut first = last.is_none();
            loop {
                if !first {
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                first = false;
                let st = match status::sweep_row(&state.db, &id).await {
                    Ok(row) => row.2,
                    Err(_) => return None,
                };
                let Ok(p) = status::progress(&state.db, &id, st).await else {
                    return None;
                };
                let done = p.state != "active";
                if done {
                    let data = serde_json::to_string(&p).unwrap_or_default();
                    let ev = Event::default().event("end").data(data);
                    return Some((Ok(ev), (state, id, Some(p), true)));
                }
                if last.as_ref() != Some(&p) {
                    let data = serde_json::to_string(&p).unwrap_or_default();
                    let ev = Event::default().event("progress").data(data);
                    return Some((Ok(ev), (state, id, Some(p), false)));
                }
            }
        },
    );
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}
