//! The `frames` output before it runs: how many frames a scene records, how many bytes they
//! will take compressed ([`frame_bytes`], [`run_bytes`]), the interval the plan derives when
//! only `requires: ["frames"]` is given ([`default_interval`]), and the caps the submission
//! checks enforce ([`check_run`], [`check_sweep`]) on both `POST /api/sweeps` and
//! `POST /api/sweeps/estimate`.
//!
//! The size model (docs/service.md, "Frames"): a frame is [`protocol::frames`]' columns,
//! 40 bytes of header, 25 bytes a grain and 16 bytes a loaded contact, then deflated. A
//! settled 2D packing of frictional disks has about [`CONTACTS_PER_GRAIN`] loaded contacts
//! a grain (mean coordination ~3.3, each contact shared by two), and the byte-plane columns
//! deflate to about [`COMPRESSION`] of their size (both measured on the e2e test's runs,
//! tests/tests/e2e/frames.rs, which checks the estimate against the stored bytes).

use dem::Scene;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::error::ApiError;

/// Loaded contacts per grain assumed by the estimate [-].
pub const CONTACTS_PER_GRAIN: f64 = 1.5;

/// Compressed bytes over raw bytes assumed by the estimate [-].
pub const COMPRESSION: f64 = 0.75;

/// Frames the derived interval aims at over a test's expected duration [-].
pub const DEFAULT_FRAMES: f64 = 100.0;

/// Most compressed bytes of one run's frames [bytes] (`protocol::MAX_RUN_FRAMES_BYTES`).
pub const RUN_CAP_BYTES: f64 = protocol::MAX_RUN_FRAMES_BYTES as f64;

/// Most compressed bytes of the frames of one sweep's runs together [bytes]: 2 GiB, so
/// that a sweep's frames stay a small part of a coordinator's disk and a sweep cannot
/// record more than 32 runs at the per-run cap (the page plays one run at a time; a study
/// of many runs needs their F(t) series, not their frames).
pub const SWEEP_CAP_BYTES: f64 = (2u64 << 30) as f64;

/// Frames recorded by a test of `scene` at `interval` [t_g]: t = 0, every interval over the
/// expected duration, and the last step [-].
pub fn frame_count(scene: &Scene, interval: f64) -> f64 {
    (scene.expected_duration() / interval).floor() + 2.0
}

/// Estimated compressed bytes of one frame of `scene` [bytes].
pub fn frame_bytes(scene: &Scene) -> f64 {
    let grains = scene.estimate().grains as f64;
    let raw = protocol::frames::FRAME_HEADER_BYTES as f64
        + grains
            * (protocol::frames::GRAIN_BYTES as f64
                + CONTACTS_PER_GRAIN * protocol::frames::CONTACT_BYTES as f64);
    // The upload's length prefix of the frame's stream.
    COMPRESSION * raw + 4.0
}

/// Estimated compressed bytes of the frames of `scene` (0 without `frame_interval`)
/// [bytes].
pub fn run_bytes(scene: &Scene) -> f64 {
    match scene.frame_interval {
        Some(dt) if dt > 0.0 => frame_count(scene, dt) * frame_bytes(scene),
        _ => 0.0,
    }
}

/// The interval the plan derives: the expected duration / [`DEFAULT_FRAMES`], or longer
/// when that many frames would pass [`RUN_CAP_BYTES`] (as many frames as fit, at least
/// three: t = 0, one between and the last step) [t_g].
pub fn default_interval(scene: &Scene) -> f64 {
    let duration = scene.expected_duration();
    let fit = (RUN_CAP_BYTES / frame_bytes(scene)).floor();
    let frames = DEFAULT_FRAMES.min(fit - 2.0).max(1.0);
    duration / frames
}

/// Checks one scene's frames against the per-run caps (frames and bytes); 422 naming `field` (where the user
/// set `frame_interval`, or `requires` where the service derived it).
pub fn check_run(scene: &Scene, field: &str) -> Result<(), ApiError> {
    let Some(dt) = scene.frame_interval else {
        return Ok(());
    };
    let frames = frame_count(scene, dt);
    let most = protocol::frames::MAX_FRAMES as f64;
    if frames > most {
        return Err(ApiError::invalid(
            field,
            format!(
                "frame_interval = {dt} t_g records about {frames:.0} frames, more than the cap of {most:.0} frames a run: choose frame_interval >= {:.4} t_g",
                scene.expected_duration() / (most - 2.0)
            ),
        ));
    }
    let bytes = run_bytes(scene);
    if bytes > RUN_CAP_BYTES {
        let per = frame_bytes(scene);
        let fit = (RUN_CAP_BYTES / per).floor() - 2.0;
        let hint = if fit >= 1.0 {
            format!(
                "choose frame_interval >= {:.4} t_g",
                scene.expected_duration() / fit
            )
        } else {
            "even two frames of this scene pass it".to_string()
        };
        return Err(ApiError::invalid(
            field,
            format!(
                "frame_interval = {dt} t_g records about {:.0} frames of {:.0} bytes (compressed estimate), {:.1} MiB, more than the cap of {:.0} MiB a run: {hint}",
                frame_count(scene, dt),
                per,
                bytes / MIB,
                RUN_CAP_BYTES / MIB
            ),
        ));
    }
    Ok(())
}

/// Checks a sweep's frames against the per-sweep cap; 422 naming `field`.
pub fn check_sweep(total: &FramesEstimate, field: &str) -> Result<(), ApiError> {
    if total.bytes > SWEEP_CAP_BYTES {
        return Err(ApiError::invalid(
            field,
            format!(
                "the sweep's {} runs with frames record about {:.0} frames, {:.2} GiB (compressed estimate), more than the cap of {:.0} GiB a sweep: record fewer runs or a longer frame_interval",
                total.runs,
                total.frames,
                total.bytes / GIB,
                SWEEP_CAP_BYTES / GIB
            ),
        ));
    }
    Ok(())
}

const MIB: f64 = (1u64 << 20) as f64;
const GIB: f64 = (1u64 << 30) as f64;

/// The frames of a sweep as the estimate sizes them, with the caps.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FramesEstimate {
    /// Uplift tests that record frames [-].
    pub runs: usize,
    /// Frames they record [-].
    pub frames: f64,
    /// Their compressed bytes (the estimate's model) [bytes].
    pub bytes: f64,
    /// Of one run, the most [bytes].
    pub largest_run_bytes: f64,
    /// The cap of one run's frames [bytes].
    pub run_cap_bytes: f64,
    /// The cap of one sweep's frames [bytes].
    pub sweep_cap_bytes: f64,
    /// The compressed-over-raw ratio the estimate assumes [-].
    pub compression: f64,
    /// Loaded contacts per grain the estimate assumes [-].
    pub contacts_per_grain: f64,
}

impl FramesEstimate {
    /// Adds one scene's frames.
    pub fn add(&mut self, scene: &Scene) {
        let Some(dt) = scene.frame_interval else {
            return;
        };
        let bytes = run_bytes(scene);
        self.runs += 1;
        self.frames += frame_count(scene, dt);
        self.bytes += bytes;
        self.largest_run_bytes = self.largest_run_bytes.max(bytes);
        self.run_cap_bytes = RUN_CAP_BYTES;
        self.sweep_cap_bytes = SWEEP_CAP_BYTES;
        self.compression = COMPRESSION;
        self.contacts_per_grain = CONTACTS_PER_GRAIN;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derived_interval_records_about_a_hundred_frames_within_the_cap() {
        let mut s = Scene {
            plate_width: 4.0,
            width_ratio: 3.0,
            ..Scene::default()
        };
        let dt = default_interval(&s);
        s.frame_interval = Some(dt);
        let n = frame_count(&s, dt);
        assert!((101.0..=102.0).contains(&n), "{n}");
        assert!(check_run(&s, "requires").is_ok());
        // A wide deep scene: fewer frames, still within the cap.
        let mut big = Scene {
            plate_width: 100.0,
            width_ratio: 8.0,
            depth_ratio: 2.0,
            ..Scene::default()
        };
        let dt = default_interval(&big);
        big.frame_interval = Some(dt);
        assert!(run_bytes(&big) <= RUN_CAP_BYTES, "{}", run_bytes(&big));
        big.frame_interval = Some(dt / 4.0);
        match check_run(&big, "scene.frame_interval") {
            Err(ApiError::Invalid { field, message }) => {
                assert_eq!(field, "scene.frame_interval");
                assert!(message.contains("choose frame_interval >="), "{message}");
            }
            other => panic!("expected a 422, got {other:?}"),
        }
    }
}
