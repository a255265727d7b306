//! The `frames` output on the worker: an uplift test run with `dem::uplift::run_with_frames`
//! when its scene sets `frame_interval`, each frame compressed as it comes
//! (`protocol::frames::compress`, so no more than one uncompressed frame is held), kept
//! within `protocol::MAX_RUN_FRAMES_BYTES` and `protocol::frames::MAX_FRAMES`, and sent
//! with `PUT /api/jobs/{id}/frames` before the completion. A run without `frame_interval`
//! takes none of this path: its completion is what it was.

use std::ops::ControlFlow;

use dem::snapshot::Snapshot;
use dem::{uplift, Control, DemError, Packing, Scene, UpliftResult};
use protocol::frames::{compress, FramesUpload, PackedFrame, MAX_FRAMES};
use protocol::ClaimedJob;
use tracing::{info, warn};

use super::calls::send_until_answered;
use crate::Shared;

/// A run's frames as recorded: the upload, and the frames left out because the cap was
/// reached.
pub(crate) struct Recorded {
    pub(crate) upload: FramesUpload,
    pub(crate) dropped: usize,
}

/// Runs the test of `scene` recording a frame every `interval` [t_g]; frames past the
/// per-run cap (bytes or count) are dropped, not the run.
pub(crate) fn run_recording(
    scene: &Scene,
    packing: &Packing,
    ctl: &Control,
    interval: f64,
) -> Result<(UpliftResult, Recorded), DemError> {
    let mut rec = Recorded {
        upload: FramesUpload::new(),
        dropped: 0,
    };
    let mut on_frame = |snap: Snapshot| {
        if rec.dropped == 0 && rec.upload.frames() < MAX_FRAMES {
            let stream = compress(&PackedFrame::of(&snap));
            if rec.upload.len() + 4 + stream.len() <= protocol::MAX_RUN_FRAMES_BYTES {
                rec.upload.push(&stream);
                return ControlFlow::Continue(());
            }
        }
        rec.dropped += 1;
        ControlFlow::Continue(())
    };
    let result = uplift::run_with_frames(
        scene,
        packing,
        &uplift::Options::default(),
        ctl,
        interval,
        &mut on_frame,
    )?;
    Ok((result, rec))
}

/// Sends a run's frames under the job's lease until the coordinator answers; a refusal is
/// logged and the completion goes on (the result is worth more than its frames).
pub(crate) async fn send(shared: &Shared, job: &ClaimedJob, rec: Recorded) {
    if rec.dropped > 0 {
        warn!(
            kept = rec.upload.frames(),
            dropped = rec.dropped,
            "frames past the per-run cap were left out"
        );
    }
    let frames = rec.upload.frames();
    let body = rec.upload.into_body();
    let bytes = body.len();
    let url = shared.url(&format!("/api/jobs/{}/frames?token={}", job.id, job.token));
    match send_until_answered("upload frames", || {
        shared
            .client
            .put(&url)
            .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
            .body(body.clone())
    })
    .await
    {
        Ok(_) => info!(frames, bytes, "frames uploaded"),
        Err((status, text)) => warn!(%status, %text, "frames refused; completing without them"),
    }
}
