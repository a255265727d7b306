//! `protocol`: the typed wire protocol of the worker endpoints, used by both sides: the
//! worker (client) serialises these types and the coordinator (`server`) parses them, and the
//! OpenAPI description of `/api/jobs/*` is generated from them (utoipa).
//!
//! The job inputs and the result inside the bodies are `dem`'s own types ([`Scene`],
//! [`PackingParams`], [`UpliftResult`]): no copy of their fields exists here.
//!
//! Main types: [`Work`] (a job's kind and typed input), [`ClaimedJob`], and the request and
//! answer bodies of claim, heartbeat, complete and fail.
//!
//! # Compatibility
//! The JSON is that of the first version of the protocol: a claim answer carries `kind`
//! (`"packing"` or `"uplift"`) beside `payload` (the `PackingParams` or `Scene` object), a
//! completion `{token, result, next?}`. A worker of the previous version talks to this
//! coordinator and the other way round. Requests refuse unknown fields (a typo is a 400
//! naming it); answers do not, so that a coordinator may add fields to them. What a
//! worker may send beyond the first version (`measured`, `series_f32`) it sends only when
//! the claim answer asks for it (`report_measured`, `packed_series`).
//!
//! Versions are exchanged in headers ([`version`]): a peer of the previous version sends none
//! and ignores them, so the bodies stay those of the first version.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

pub use dem::{PackingParams, Scene, UpliftResult};

pub mod frames;
mod schema;
pub mod series;
pub mod version;

pub use series::{PackedSeries, PackedSeriesError};

/// Most compressed bytes of one run's frames (the `frames` output) [bytes]: the
/// coordinator's estimate refuses a scene whose frames would pass it, the worker keeps no
/// frame beyond it, and the coordinator's body limit of `PUT /api/jobs/{id}/frames` is it
/// plus [`FRAMES_BODY_MARGIN`]. 64 MiB: about 100 frames of a 15,000-grain run (the
/// largest the page plays at 30 frames a second), and the completion's body limit.
pub const MAX_RUN_FRAMES_BYTES: usize = 64 << 20;

/// What the upload's framing adds to its frames' bytes at most (magic and a length per
/// frame, for up to 10,000 frames) [bytes].
pub const FRAMES_BODY_MARGIN: usize = 64 << 10;

/// An integer field that also takes a number with no fraction (`601.0`): JSON Schema's
/// `integer` admits those, and the OpenAPI document promises what JSON Schema says.
pub mod integral {
    use serde::de::{Deserializer, Error, Visitor};

    struct Integral;

    impl Visitor<'_> for Integral {
        type Value = i64;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an integer")
        }
        fn visit_i64<E: Error>(self, v: i64) -> Result<i64, E> {
            Ok(v)
        }
        fn visit_u64<E: Error>(self, v: u64) -> Result<i64, E> {
            i64::try_from(v).map_err(|_| E::custom(format!("{v} is out of range for i64")))
        }
        fn visit_f64<E: Error>(self, v: f64) -> Result<i64, E> {
            // 2^63 is the first float past i64::MAX.
            if v.fract() == 0.0
                && (-9.223_372_036_854_776e18..9.223_372_036_854_776e18).contains(&v)
            {
                Ok(v as i64)
            } else {
                Err(E::custom(format!(
                    "invalid type: floating point `{v}`, expected an integer"
                )))
            }
        }
    }

    /// `#[serde(deserialize_with = "integral::i64")]`.
    pub fn i64<'de, D: Deserializer<'de>>(d: D) -> Result<i64, D::Error> {
        d.deserialize_any(Integral)
    }

    /// `#[serde(default, deserialize_with = "integral::opt_i64")]`: null or an integer.
    pub fn opt_i64<'de, D: Deserializer<'de>>(d: D) -> Result<Option<i64>, D::Error> {
        struct Opt;
        impl<'de> Visitor<'de> for Opt {
            type Value = Option<i64>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an integer or null")
            }
            fn visit_none<E: Error>(self) -> Result<Option<i64>, E> {
                Ok(None)
            }
            fn visit_unit<E: Error>(self) -> Result<Option<i64>, E> {
                Ok(None)
            }
            fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Option<i64>, D::Error> {
                d.deserialize_any(Integral).map(Some)
            }
        }
        d.deserialize_option(Opt)
    }
}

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
    /// The name used on the wire, in the database (`jobs.kind`) and in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Packing => "packing",
            JobKind::Uplift => "uplift",
        }
    }

    /// The kind called `name` (`"packing"` or `"uplift"`).
    pub fn from_name(name: &str) -> Option<JobKind> {
        match name {
            "packing" => Some(JobKind::Packing),
            "uplift" => Some(JobKind::Uplift),
            _ => None,
        }
    }
}

/// What a job asks for: its kind and its typed input. On the wire, the two fields `kind`
/// and `payload` of a [`ClaimedJob`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "payload", rename_all = "lowercase")]
pub enum Work {
    /// Prepare the packing of these parameters.
    Packing(PackingParams),
    /// Run the uplift test of this scene on its packing.
    Uplift(Scene),
}

impl Work {
    /// The kind of this job.
    pub fn kind(&self) -> JobKind {
        match self {
            Work::Packing(_) => JobKind::Packing,
            Work::Uplift(_) => JobKind::Uplift,
        }
    }

    /// The job of kind `kind` whose input is the JSON text `payload` (as stored in
    /// `jobs.payload`).
    pub fn from_payload(kind: JobKind, payload: &str) -> Result<Work, serde_json::Error> {
        Ok(match kind {
            JobKind::Packing => Work::Packing(serde_json::from_str(payload)?),
            JobKind::Uplift => Work::Uplift(serde_json::from_str(payload)?),
        })
    }
}

/// `POST /api/jobs/claim`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClaimRequest {
    /// Name of the worker (for logs and the lease record), 1 to 200 characters.
    #[schema(min_length = 1, max_length = 200)]
    pub worker: String,
    /// How long to wait for a job before answering 204 [s], >= 0; at most the server's
    /// `--max-claim-wait-s` (30 by default) is waited. Default 20.
    #[serde(default)]
    #[schema(minimum = 0.0)]
    pub wait_s: Option<f64>,
    /// Deadline-aware claim: the worker must hand its job back within this many seconds
    /// (the time left in its allocation less its drain margin) [s]. Only a job whose
    /// estimate fits is claimed: `est_grain_steps <= seconds_left x grain_steps_per_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0)]
    pub seconds_left: Option<f64>,
    /// The worker's speed for the estimate above, in estimated grain-steps per second of
    /// one slot [1/s]; default: the coordinator's one-core `dem bench` rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0)]
    pub grain_steps_per_s: Option<f64>,
    /// Idempotency key chosen by the worker (1 to 200 characters), fresh for each claim it
    /// means to make and the same on every retry of that claim: while the job it claimed is
    /// leased under this key, a claim with it answers that lease again (same job, same
    /// token) instead of claiming another. Without it every claim takes a new job.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 200)]
    pub request_id: Option<String>,
}

/// A claimed job: what to run, and the lease that lets the worker report on it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ClaimedJob {
    /// Job id.
    pub id: i64,
    /// Content hash of the job (the packing hash for packing jobs).
    pub hash: String,
    /// Hash of the packing the job needs (fetch with `GET /api/packings/{hash}`).
    pub packing_hash: String,
    /// `kind` and `payload`: `dem::PackingParams` for packing jobs, `dem::Scene` for uplift
    /// jobs.
    #[serde(flatten)]
    pub work: Work,
    /// Fencing token of this lease: every later call about the job must carry it.
    pub token: i64,
    /// Attempt number (1 for the first claim).
    pub attempt: i64,
    /// Lease length [s]; heartbeat well within it.
    pub lease_s: f64,
    /// The coordinator's estimate of the job's grain-steps (`jobs.est_grain_steps`) [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub est_grain_steps: Option<f64>,
    /// True when the coordinator takes [`Measured`] with the completion (a coordinator of
    /// the first version refuses unknown fields, so a worker sends it only when asked).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub report_measured: bool,
    /// True when the coordinator takes the result's series packed
    /// ([`CompleteRequest::series_f32`]) instead of its JSON arrays (a coordinator that
    /// does not say so refuses the field, so a worker packs it only when asked).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub packed_series: bool,
}

impl ClaimedJob {
    /// The kind of the job.
    pub fn kind(&self) -> JobKind {
        self.work.kind()
    }
}

/// The lease of a claim answer whose job this side cannot read (a payload of a newer
/// coordinator, say): enough to report the job as failed with the reason.
#[derive(Clone, Debug, PartialEq)]
pub struct UnreadableJob {
    /// Job id.
    pub id: i64,
    /// Fencing token of the lease.
    pub token: i64,
    /// Why the job cannot be read.
    pub error: String,
}

/// Reads a claim answer: the job, or, when its lease can be read but not its work, the
/// lease and the reason (the worker then reports the job failed instead of leaving it
/// leased until the lease expires). `None`: not a claim answer at all.
pub fn read_claim(answer: &serde_json::Value) -> Option<Result<ClaimedJob, UnreadableJob>> {
    match ClaimedJob::deserialize(answer) {
        Ok(job) => Some(Ok(job)),
        Err(e) => {
            let id = answer.get("id")?.as_i64()?;
            let token = answer.get("token")?.as_i64()?;
            Some(Err(UnreadableJob {
                id,
                token,
                error: format!("cannot read job {id}: {e}"),
            }))
        }
    }
}

/// `POST /api/jobs/{id}/heartbeat`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatRequest {
    /// Fencing token of the lease.
    #[serde(deserialize_with = "integral::i64")]
    pub token: i64,
    /// Fraction done, in [0, 1].
    #[schema(minimum = 0.0, maximum = 1.0)]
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
    #[serde(deserialize_with = "integral::i64")]
    pub token: i64,
    /// The `dem::UpliftResult` (uplift jobs); absent or null for packing jobs, whose data is
    /// uploaded first with `PUT /api/packings/{hash}`.
    #[serde(default)]
    #[schema(schema_with = schema::uplift_result)]
    pub result: Option<UpliftResult>,
    /// Optional: also claim the next queued job for this worker, in the same call (saves a
    /// claim round trip). Never waits; the claim is made only when the completion is
    /// `accepted`. A repeated completion (`duplicate`) answers the job that the first one
    /// claimed, while it is still leased, and claims nothing more.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next: Option<ClaimNext>,
    /// Optional: the content hash of the job the result was computed for (`hash` of the
    /// claim answer). A completion whose hash is not the job's is refused (422 naming
    /// `job_hash`), as is a result whose time step is not the job scene's (`result.dt`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job_hash: Option<String>,
    /// What the job took, measured by the worker (sent when the claim answer set
    /// `report_measured`): the coordinator learns its rates from it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured: Option<Measured>,
    /// Optional (when the claim answer set `packed_series`): the result's series packed,
    /// little-endian f32 triples (t [t_g], delta_y [d], F [mg]) a sample, as base64; the
    /// result's own `series` is then empty. The coordinator stores these bytes as they
    /// come: the same bytes it would store from the JSON arrays, for far less work on
    /// both sides.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<String>, format = Byte)]
    pub series_f32: Option<PackedSeries>,
}

/// The work a job took, as the worker measured it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Measured {
    /// Grain-steps done: steps x grains (uplift: `UpliftResult::steps` x `grains`, the
    /// snapshot's replay included; packing: settle steps x grains) [-].
    pub grain_steps: f64,
    /// Grains of the job, free and fixed [-].
    pub grains: u64,
    /// CPU time of the slot's threads over the job [core s] (their thread CPU clocks; wall
    /// x threads where those cannot be read).
    pub core_seconds: f64,
    /// Wall time in dem [s].
    pub wall_seconds: f64,
    /// Threads of the slot's pool [-].
    pub threads: u32,
}

impl Measured {
    /// Checks the figures are finite and not negative, at most 1e18 grain-steps, 1e8 s and
    /// 4096 threads; names the field that is not.
    pub fn check(&self) -> Result<(), &'static str> {
        let ok = |v: f64, hi: f64| v.is_finite() && (0.0..=hi).contains(&v);
        if !ok(self.grain_steps, 1e18) {
            return Err("measured.grain_steps");
        }
        if self.grains > 1 << 40 {
            return Err("measured.grains");
        }
        if !ok(self.core_seconds, 1e8) {
            return Err("measured.core_seconds");
        }
        if !ok(self.wall_seconds, 1e8) {
            return Err("measured.wall_seconds");
        }
        if self.threads == 0 || self.threads > 4096 {
            return Err("measured.threads");
        }
        Ok(())
    }
}

/// The `next` field of a completion: who claims the next job.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClaimNext {
    /// Name of the worker (as in [`ClaimRequest`]), 1 to 200 characters.
    #[schema(min_length = 1, max_length = 200)]
    pub worker: String,
}

/// How a completion was taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Completion {
    /// Stored now.
    Accepted,
    /// The same lease completed before: nothing stored again.
    Duplicate,
}

/// Answer to a completion.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct CompleteResponse {
    /// `accepted` the first time, `duplicate` when the same lease completes again.
    pub status: Completion,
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
    #[serde(deserialize_with = "integral::i64")]
    pub token: i64,
    /// What went wrong (kept in `jobs.error`; at most 10,000 characters are kept).
    pub error: String,
    /// True to hand the job back without counting an attempt (worker shutting down).
    #[serde(default)]
    pub release: bool,
    /// True when the failure is a property of the job itself: the engine is deterministic
    /// (the same scene and seed give the same run on any worker and thread count), so a
    /// numerically unsafe scene or a packing that does not settle fails the same way on every
    /// attempt. The job then fails for good at once instead of being retried up to
    /// `max_attempts`. Ignored with `release`.
    #[serde(default)]
    pub deterministic: bool,
}

/// Answer to a failure report: the job's new state.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct FailResponse {
    /// queued (will be retried), failed (for good), or cancelled.
    pub state: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn job(work: Work) -> ClaimedJob {
        ClaimedJob {
            id: 7,
            hash: "h".into(),
            packing_hash: "p".into(),
            work,
            token: 3,
            attempt: 1,
            lease_s: 30.0,
            est_grain_steps: None,
            report_measured: false,
            packed_series: false,
        }
    }

    #[test]
    fn a_claimed_job_carries_kind_and_payload_as_the_first_protocol_did() {
        let scene = Scene::default();
        let value = serde_json::to_value(job(Work::Uplift(scene.clone()))).unwrap();
        assert_eq!(value["kind"], "uplift");
        assert_eq!(value["payload"], serde_json::to_value(&scene).unwrap());
        assert_eq!(
            (value["id"].clone(), value["token"].clone()),
            (json!(7), json!(3))
        );
        let params = scene.packing_params();
        let value = serde_json::to_value(job(Work::Packing(params.clone()))).unwrap();
        assert_eq!(value["kind"], "packing");
        assert_eq!(value["payload"], serde_json::to_value(&params).unwrap());
        // What a coordinator of the first version sent reads back typed.
        let old = json!({"id": 7, "kind": "packing", "hash": "h", "packing_hash": "p",
                         "payload": serde_json::to_value(&params).unwrap(),
                         "token": 3, "attempt": 1, "lease_s": 30.0});
        assert_eq!(read_claim(&old), Some(Ok(job(Work::Packing(params)))));
    }

    #[test]
    fn a_job_that_cannot_be_read_still_gives_its_lease() {
        let answer = json!({"id": 9, "kind": "uplift", "hash": "h", "packing_hash": "p",
                            "payload": {"plate_width": 10, "from_the_future": 1},
                            "token": 4, "attempt": 1, "lease_s": 30.0});
        let Some(Err(unreadable)) = read_claim(&answer) else {
            panic!("an unknown scene field is unreadable");
        };
        assert_eq!((unreadable.id, unreadable.token), (9, 4));
        assert!(
            unreadable.error.contains("from_the_future"),
            "{}",
            unreadable.error
        );
        assert_eq!(read_claim(&json!({"what": 1})), None);
    }

    #[test]
    fn completions_read_both_shapes_and_refuse_unknown_fields() {
        let packing: CompleteRequest = serde_json::from_str(r#"{"token": 2}"#).unwrap();
        assert!(packing.result.is_none() && packing.next.is_none());
        let packing: CompleteRequest =
            serde_json::from_str(r#"{"token": 2, "result": null}"#).unwrap();
        assert!(packing.result.is_none());
        assert!(serde_json::from_str::<CompleteRequest>(r#"{"token": 2, "x": 1}"#).is_err());
        let body = CompleteRequest {
            token: 2,
            result: None,
            next: None,
            job_hash: None,
            measured: None,
            series_f32: None,
        };
        assert_eq!(
            serde_json::to_value(&body).unwrap(),
            json!({"token": 2, "result": null}),
            "no `next` key: a coordinator of the first version refuses unknown fields"
        );
        let answer = CompleteResponse {
            status: Completion::Duplicate,
            next: None,
        };
        assert_eq!(
            serde_json::to_value(&answer).unwrap(),
            json!({"status": "duplicate"})
        );
    }
}
