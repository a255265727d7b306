//! The `frames` output's doors: the worker's upload (`PUT /api/jobs/{id}/frames`, while it
//! holds the lease), a run's frames for the page (`GET /api/runs/{id}/frames`, JSON), each
//! frame as VTK (`GET /api/runs/{id}/frames/{k}.vtp`) and their ParaView collection
//! (`GET /api/runs/{id}/frames.pvd`), and a sweep's frames deleted
//! (`DELETE /api/sweeps/{id}/frames`).

use axum::extract::rejection::QueryRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, Request, State};
use axum::http::header;
use axum::middleware::from_fn_with_state;
use axum::response::IntoResponse;
use axum::routing::{delete, get, put};
use axum::{Json, Router};
use protocol::frames::{self as packed, FramesUpload, PackedFrame};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::api::auth;
use crate::error::{ApiError, ApiResult, ErrorBody};
use crate::store::frames::{self, FrameRow, FramesDeleted};
use crate::store::runs;
use crate::AppState;

/// Body limit of a frames upload: the per-run cap and the upload's framing [bytes].
pub const FRAMES_BODY_LIMIT: usize = protocol::MAX_RUN_FRAMES_BYTES + protocol::FRAMES_BODY_MARGIN;

/// Most bytes one frame may inflate to: a frame of 1.3 million grains [bytes].
const MAX_RAW_FRAME: usize = 64 << 20;

/// Routes of this resource.
pub fn router(state: &AppState) -> Router<AppState> {
    let writes = Router::new()
        .route(
            "/api/jobs/{id}/frames",
            put(upload).layer(DefaultBodyLimit::max(FRAMES_BODY_LIMIT)),
        )
        .route("/api/sweeps/{id}/frames", delete(delete_frames))
        .route_layer(from_fn_with_state(state.clone(), auth::require_token));
    Router::new()
        .route("/api/runs/{id}/frames", get(frames_json))
        .route("/api/runs/{id}/frames.pvd", get(frames_pvd))
        .route("/api/runs/{id}/frames/{file}", get(frame_vtp))
        .merge(writes)
}

/// The lease an upload is made under.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct UploadQuery {
    /// Fencing token of the job's lease.
    pub token: i64,
}

#[utoipa::path(put, path = "/api/jobs/{id}/frames",
    params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "job id"), UploadQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "protocol::frames::FramesUpload: the magic DEMFRM1\\n, then per frame a little-endian u32 length and the frame's zlib stream"),
    security(("bearer" = [])),
    responses((status = 204, description = "stored (replacing any earlier upload of the same lease)"),
              (status = 400, body = ErrorBody), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
              (status = 409, body = ErrorBody, description = "the job is not leased under this token"),
              (status = 413, body = ErrorBody, description = "past the per-run cap (protocol::MAX_RUN_FRAMES_BYTES) and the framing"),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Stores the frames of a leased uplift job (sent by the worker before its completion).
pub async fn upload(
    State(state): State<AppState>,
    Path(raw): Path<String>,
    query: Result<Query<UploadQuery>, QueryRejection>,
    req: Request,
) -> ApiResult<axum::http::StatusCode> {
    let id = super::job_id(&raw)?;
    // The app's error shape, naming the parameter, rather than axum's plain-text rejection.
    let Query(q) = query.map_err(|e| ApiError::bad_request("token", e.body_text()))?;
    let body = crate::api::extract::read_body(req, &()).await?;
    let rows = tokio::task::spawn_blocking(move || rows_of(&body))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    let (n, bytes) = (rows.len(), rows.iter().map(|r| r.data.len()).sum::<usize>());
    frames::store(&state.db, id, q.token, rows).await?;
    tracing::info!(job = id, frames = n, bytes, "frames stored");
    Ok(axum::http::StatusCode::NO_CONTENT)
}

/// The rows of an upload, every frame inflated (one at a time) and checked.
fn rows_of(body: &[u8]) -> ApiResult<Vec<FrameRow>> {
    let bad = |e: packed::FramesError| ApiError::bad_request("body", e.to_string());
    let streams = FramesUpload::streams(body).map_err(bad)?;
    if streams.len() > packed::MAX_FRAMES {
        return Err(ApiError::bad_request(
            "body",
            format!("{} frames, more than {}", streams.len(), packed::MAX_FRAMES),
        ));
    }
    let mut rows = Vec::with_capacity(streams.len());
    for (k, s) in streams.into_iter().enumerate() {
        let frame = packed::decompress(s, k, MAX_RAW_FRAME).map_err(bad)?;
        rows.push(FrameRow {
            k: k as i64,
            t: frame.t,
            delta_y: frame.delta_y,
            f: frame.f,
            grains: frame.grains() as i64,
            contacts: frame.contacts() as i64,
            raw_bytes: packed::raw_frame_bytes(frame.grains(), frame.contacts()) as i64,
            data: s.to_vec(),
        });
    }
    Ok(rows)
}

/// One frame as the page plays it: the grains' positions and velocities and the loaded
/// contacts with their normal forces (f32 values, shortest decimal form).
#[derive(Debug, Serialize, ToSchema)]
pub struct FrameBody {
    /// Frame index from 0.
    pub k: usize,
    /// Time [t_g].
    pub t: f64,
    /// Plate displacement [d].
    pub delta_y: f64,
    /// Drag on the plate [mg].
    pub f: f64,
    /// Grain centres x [d].
    pub x: Vec<f32>,
    /// Grain centres y [d].
    pub y: Vec<f32>,
    /// Grain velocities x [sqrt(g d)].
    pub vx: Vec<f32>,
    /// Grain velocities y [sqrt(g d)].
    pub vy: Vec<f32>,
    /// First grain of each loaded contact.
    pub i: Vec<u32>,
    /// Second grain.
    pub j: Vec<u32>,
    /// Normal force, repulsive positive [mg].
    pub f_n: Vec<f32>,
}

/// A run's frames: what stays the same from frame to frame once, then each frame.
#[derive(Debug, Serialize, ToSchema)]
pub struct FramesBody {
    /// The run.
    pub run_id: i64,
    /// Domain width L [d].
    pub width: f64,
    /// Grain radii [d] (the same in every frame).
    pub radius: Vec<f32>,
    /// Grain kinds, 0 free, 1 floor, 2 plate (the same in every frame).
    pub kind: Vec<u8>,
    /// Frames the run recorded [-].
    pub total: i64,
    /// The first frame not in this page, to ask for with `?from=`; absent after the last.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next: Option<i64>,
    /// This page's frames in time order (each with its index `k`).
    pub frames: Vec<FrameBody>,
}

/// Most bytes before compression one `GET /api/runs/{id}/frames` answers with: about 11
/// frames of 15,000 grains, so that a request holds tens of MB of memory at most whatever
/// the run recorded (a run's frames can reach 64 MiB compressed, ~90 MB inflated) [bytes].
pub const FRAMES_PAGE_RAW_BYTES: i64 = 8 << 20;

/// Which frames one request asks for.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct FramesPageQuery {
    /// The first frame wanted [-]; default 0.
    #[serde(default)]
    #[param(minimum = 0, maximum = 10000)]
    pub from: Option<u32>,
    /// Most frames wanted [-]; default as many as fit in the page's budget
    /// ([`FRAMES_PAGE_RAW_BYTES`] before compression, at least one frame).
    #[serde(default)]
    #[param(minimum = 1, maximum = 10000)]
    pub count: Option<u32>,
}

/// Frames `from..` of run `id` (a page, `crate::store::frames::page`), inflated, with the run's
/// frame count; 404 naming `id` for a run without frames, `from` past its last.
async fn load(
    state: &AppState,
    id: i64,
    from: i64,
    count: i64,
) -> ApiResult<(Vec<PackedFrame>, i64)> {
    let (streams, total) = frames::page(&state.db, id, from, count, FRAMES_PAGE_RAW_BYTES).await?;
    if total == 0 {
        return Err(none_for(state, id).await);
    }
    if streams.is_empty() {
        return Err(ApiError::not_found(
            "from",
            format!(
                "run {id} has {total} frames (0 to {}); from = {from}",
                total - 1
            ),
        ));
    }
    let frames = tokio::task::spawn_blocking(move || {
        streams
            .iter()
            .enumerate()
            .map(|(k, s)| packed::decompress(s, from as usize + k, MAX_RAW_FRAME))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| ApiError::Internal(format!("stored frames of run {id}: {e}")))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok((frames, total))
}

/// The 404 of a run without frames: no such run, or a run that recorded none.
async fn none_for(state: &AppState, id: i64) -> ApiError {
    match runs::column_of(&state.db, id, runs::RunColumn::Result).await {
        Ok(Some(_)) => ApiError::not_found(
            "id",
            format!(
                "run {id} has no frames (its scene set no frame_interval, or they were deleted)"
            ),
        ),
        Ok(None) => ApiError::not_found("id", format!("no finished run {id}")),
        Err(e) => e.into(),
    }
}

#[utoipa::path(get, path = "/api/runs/{id}/frames", params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)"), FramesPageQuery),
    responses((status = 200, body = FramesBody), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// A page of a run's recorded frames, for the page's animation: frames `from` on, as many as
/// `count` and the page's byte budget allow, with `total` and the `next` frame to ask for
/// (404 naming `id` for a run without frames, `from` past its last; 400 naming a bad
/// parameter).
pub async fn frames_json(
    State(state): State<AppState>,
    Path(raw): Path<String>,
    query: Result<Query<FramesPageQuery>, QueryRejection>,
) -> ApiResult<Json<FramesBody>> {
    let id = super::job_id(&raw)?;
    let Query(q) = query.map_err(|e| {
        // The field serde names: an unknown one as it was sent, else `count` or `from`.
        let text = e.body_text();
        let field = match text.split("unknown field `").nth(1) {
            Some(rest) => rest.split('`').next().unwrap_or("from").to_string(),
            None if text.contains("count") => "count".to_string(),
            None => "from".to_string(),
        };
        ApiError::bad_request(field, text)
    })?;
    if q.count == Some(0) {
        return Err(ApiError::bad_request("count", "count must be at least 1"));
    }
    let from = i64::from(q.from.unwrap_or(0));
    let count = q.count.map_or(i64::MAX, i64::from);
    let (page, total) = load(&state, id, from, count).await?;
    let first = page.first().cloned().unwrap_or_default();
    let end = from + page.len() as i64;
    let frames = page
        .into_iter()
        .enumerate()
        .map(|(k, p)| FrameBody {
            k: from as usize + k,
            t: p.t,
            delta_y: p.delta_y,
            f: p.f,
            x: p.x,
            y: p.y,
            vx: p.vx,
            vy: p.vy,
            i: p.i,
            j: p.j,
            f_n: p.f_n,
        })
        .collect();
    Ok(Json(FramesBody {
        run_id: id,
        width: first.width,
        radius: first.radius,
        kind: first.kind,
        total,
        next: (end < total).then_some(end),
        frames,
    }))
}

#[utoipa::path(get, path = "/api/runs/{id}/frames.pvd", params(("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)")),
    responses((status = 200, description = "ParaView's collection of the run's frames: one DataSet per frame with its time [t_g] and the relative name frames/K.vtp", content_type = "application/xml", body = String),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// The `.pvd` collection of a run's frames (each `frames/{k}.vtp`, relative to it).
pub async fn frames_pvd(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let id = super::job_id(&raw)?;
    let list = frames::list(&state.db, id).await?;
    if list.is_empty() {
        return Err(none_for(&state, id).await);
    }
    let names: Vec<String> = list.iter().map(|f| format!("frames/{}.vtp", f.k)).collect();
    let entries: Vec<dem::vtk::Frame<'_>> = list
        .iter()
        .zip(&names)
        .map(|(f, name)| dem::vtk::Frame { t: f.t, file: name })
        .collect();
    Ok((
        [
            (header::CONTENT_TYPE, "application/xml".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("inline; filename=\"run-{id}-frames.pvd\""),
            ),
        ],
        dem::vtk::collection(&entries),
    ))
}

#[utoipa::path(get, path = "/api/runs/{id}/frames/{file}", params(
        ("id" = i64, Path, minimum = 1, maximum = 9_223_372_036_854_775_807_i64, description = "run id (= job id)"),
        ("file" = String, Path, pattern = "^[0-9]+\\.vtp$", description = "K.vtp: frame K from 0")),
    responses((status = 200, description = "frame K as VTK XML PolyData (the same layout as snapshot.vtp)", content_type = "application/xml", body = String),
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
/// Frame `k` of a run as a `.vtp` file (404 naming `id` for a run without frames, `k` for
/// a frame beyond the last).
pub async fn frame_vtp(
    State(state): State<AppState>,
    Path((raw, file)): Path<(String, String)>,
) -> ApiResult<impl IntoResponse> {
    let id = super::job_id(&raw)?;
    let k: i64 = file
        .strip_suffix(".vtp")
        .and_then(|n| n.parse().ok())
        .filter(|&k: &i64| k >= 0)
        .ok_or_else(|| ApiError::bad_request("k", format!("not a frame file K.vtp: {file:?}")))?;
    let Some(stream) = frames::stream(&state.db, id, k).await? else {
        if frames::list(&state.db, id).await?.is_empty() {
            return Err(none_for(&state, id).await);
        }
        return Err(ApiError::not_found(
            "k",
            format!("run {id} has no frame {k}"),
        ));
    };
    let vtp = tokio::task::spawn_blocking(move || {
        packed::decompress(&stream, k as usize, MAX_RAW_FRAME)
            .map(|f| dem::vtk::polydata(&f.to_snapshot()))
            .map_err(|e| ApiError::Internal(format!("stored frame {k} of run {id}: {e}")))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok((
        [
            (header::CONTENT_TYPE, "application/xml".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("inline; filename=\"run-{id}-frame-{k}.vtp\""),
            ),
        ],
        vtp,
    ))
}

#[utoipa::path(delete, path = "/api/sweeps/{id}/frames", params(("id" = uuid::Uuid, Path, description = "sweep id (UUID)")),
    security(("bearer" = [])),
    responses((status = 200, body = FramesDeleted), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
              (status = 404, body = ErrorBody),
              (status = 507, body = ErrorBody, description = "the database's disk is full; retry once space is freed")))]
/// Deletes the frames of a sweep's runs, except those of runs that another sweep also has
/// (jobs are shared by content) and has not asked to delete; the runs and their results
/// stay.
pub async fn delete_frames(
    State(state): State<AppState>,
    Path(raw): Path<String>,
) -> ApiResult<Json<FramesDeleted>> {
    let id = super::sweep_id(&raw)?;
    let out = frames::delete_for_sweep(&state.db, id).await?;
    tracing::info!(sweep = %out.id, runs = out.runs, frames = out.frames, bytes = out.bytes, kept = out.kept_runs, "frames deleted");
    Ok(Json(out))
}
