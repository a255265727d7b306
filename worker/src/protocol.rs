//! The wire types of the worker endpoints, shared by the worker (client) and the server.
//!
//! These are JSON bodies only; the scene, packing parameters and results inside them are the
//! `dem` crate's own types, serialised with serde.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The kind of a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    /// Prepare a settled packing and upload it (`PUT /api/packings/{hash}`).
    Packing,
    /// Run one uplift test on a packing.
    Uplift,
}

impl JobKind {
    /// The name used in the database and in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Packing => "packing",
            JobKind::Uplift => "uplift",
        }
    }
}

/// `POST /api/jobs/claim`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClaimRequest {
    /// Name of the worker (for logs and the lease record).
    pub worker: String,
    /// How long to wait for a job before answering 204 [s]; at most 30. Default 20.
    #[serde(default)]
    pub wait_s: Option<f64>,
    /// Deadline-aware claim: the worker must hand its job back within this many seconds
    /// (the time left in its allocation less its drain margin) [s]. Only a job whose
    /// estimate fits is claimed: `est_grain_steps <= seconds_left x grain_steps_per_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds_left: Option<f64>,
    /// The worker's speed for the estimate above, in estimated grain-steps per second of
    /// one slot [1/s]; default: the coordinator's one-core `dem bench` rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grain_steps_per_s: Option<f64>,
}

/// A claimed job: what to run, and the lease that lets the worker report on it.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct ClaimedJob {
    /// Job id.
    pub id: i64,
    /// Packing or uplift.
    pub kind: JobKind,
    /// Content hash of the job (the packing hash for packing jobs).
    pub hash: String,
    /// Hash of the packing the job needs (fetch with `GET /api/packings/{hash}`).
    pub packing_hash: String,
    /// `dem::PackingParams` for packing jobs, `dem::Scene` for uplift jobs.
    #[schema(value_type = Object)]
    pub payload: serde_json::Value,
    /// Fencing token of this lease: every later call about the job must carry it.
    pub token: i64,
    /// Attempt number (1 for the first claim).
    pub attempt: i64,
    /// Lease length [s]; heartbeat well within it.
    pub lease_s: f64,
    /// The coordinator's estimate of the job's grain-steps (`jobs.est_grain_steps`) [-].
    #[serde(default)]
    pub est_grain_steps: Option<f64>,
}

/// `POST /api/jobs/{id}/heartbeat`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatRequest {
    /// Fencing token of the lease.
    pub token: i64,
    /// Fraction done, in [0, 1].
    pub progress: f64,
}

/// Answer to a heartbeat.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct HeartbeatResponse {
    /// True when the job's sweeps were cancelled: stop and report with `/fail`.
    pub cancel: bool,
    /// Lease length from now [s].
    pub lease_s: f64,
}

/// `POST /api/jobs/{id}/complete`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CompleteRequest {
    /// Fencing token of the lease.
    pub token: i64,
    /// The `dem::UpliftResult` (uplift jobs); absent for packing jobs, whose data is uploaded
    /// first with `PUT /api/packings/{hash}`.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// Optional: also claim the next queued job for this worker, in the same call (saves a
    /// claim round trip). Never waits; the claim is made only when the completion is
    /// `accepted` or `duplicate`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next: Option<ClaimNext>,
}

/// The `next` field of a completion: who claims the next job.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClaimNext {
    /// Name of the worker (as in [`ClaimRequest`]).
    pub worker: String,
}

/// Answer to a completion.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct CompleteResponse {
    /// `accepted` the first time, `duplicate` when the same lease completes again.
    pub status: String,
    /// With `next` in the request: the job claimed for the worker (a lease like the answer of
    /// `POST /api/jobs/claim`); absent when none was queued (then claim as usual) or when
    /// the request did not ask.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next: Option<ClaimedJob>,
}

/// `POST /api/jobs/{id}/fail`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FailRequest {
    /// Fencing token of the lease.
    pub token: i64,
    /// What went wrong (kept in `jobs.error`).
    pub error: String,
    /// True to hand the job back without counting an attempt (worker shutting down).
    #[serde(default)]
    pub release: bool,
}

/// Answer to a failure report: the job's new state.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct FailResponse {
    /// queued (will be retried), failed (for good), or cancelled.
    pub state: String,
}
