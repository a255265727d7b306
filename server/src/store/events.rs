//! The one writer of `job_events`, the audit trail of every job: a row per claim, expiry,
//! completion, duplicate, stale report, retry, failure, release, cancellation,
//! resubmission and revival.
//!
//! Rows are written here, on the job writer thread's connection (the only rusqlite
//! connection that writes, so nothing else can call this), or by the schema's trigger
//! `job_claimed` (migration 0002) inside the claim's statement. (0002's `result_accepted`
//! trigger is gone since migration 0009: a stored result's `done` is written here.)

use rusqlite::{params, Connection};

use super::now_ms;

/// What happened to a job, as `job_events.event` names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobEvent {
    /// A completion repeated by the lease that delivered it (answered 200, stored once).
    Duplicate,
    /// A report from a lease that is no longer the job's (answered 409).
    Stale,
    /// A job finished (a packing job uploaded, an uplift job's result stored).
    Done,
    /// A failure that will be retried.
    Retry,
    /// A failure after the last attempt: the job failed for good.
    Failed,
    /// Handed back by a worker that shuts down (no attempt counted).
    Released,
    /// Stopped because its sweeps were cancelled.
    Cancelled,
    /// A lease that ran out.
    Expired,
    /// Queued again by a new sweep after an earlier one left it failed or cancelled.
    Resubmitted,
    /// An expired lease, not claimed since, taken up again by its holder's heartbeat or
    /// completion (same token).
    Revived,
}

impl JobEvent {
    /// The name stored in `job_events.event`.
    pub fn as_str(self) -> &'static str {
        match self {
            JobEvent::Duplicate => "duplicate",
            JobEvent::Stale => "stale",
            JobEvent::Done => "done",
            JobEvent::Retry => "retry",
            JobEvent::Failed => "failed",
            JobEvent::Released => "released",
            JobEvent::Cancelled => "cancelled",
            JobEvent::Expired => "expired",
            JobEvent::Resubmitted => "resubmitted",
            JobEvent::Revived => "revived",
        }
    }
}

/// The lease a [`JobEvent`] concerns (all optional).
#[derive(Clone, Copy, Debug, Default)]
pub struct Lease<'a> {
    /// `jobs.attempts` at the time.
    pub attempt: Option<i64>,
    /// Fencing token concerned.
    pub token: Option<i64>,
    /// Worker concerned.
    pub worker: Option<&'a str>,
}

/// Records `event` of job `job_id` now, with its lease and an optional detail (error text).
pub fn record(
    conn: &Connection,
    job_id: i64,
    event: JobEvent,
    lease: Lease<'_>,
    detail: Option<&str>,
) -> rusqlite::Result<()> {
    conn.prepare_cached(
        "INSERT INTO job_events (job_id, at_ms, event, attempt, token, worker, detail)
         VALUES (?, ?, ?, ?, ?, ?, ?)",
    )?
    .execute(params![
        job_id,
        now_ms(),
        event.as_str(),
        lease.attempt,
        lease.token,
        lease.worker,
        detail
    ])?;
    Ok(())
}
