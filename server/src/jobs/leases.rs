//! The lease path: claims, heartbeats, failures, lease expiry and the cancellation of a
//! sweep's jobs. Every state change runs on the job writer thread ([`Db::write`]), atomically,
//! and leaves a row in `job_events` ([`crate::store::events`]); completions are in
//! [`crate::jobs::completion`].
//!
//! Job states: `waiting` (an uplift test whose packing is not ready), `queued`, `leased`,
//! `done`, `failed` (for good, error kept), `cancelled`.
//!
//! Lease rules:
//! - a claim is one atomic `UPDATE ... RETURNING` that increments the fencing token (the
//!   `job_claimed` trigger records it);
//! - a heartbeat, complete or fail must carry the token of the latest claim;
//! - an expired lease requeues the job (event `expired`) without charging the attempt: an
//!   expiry means the coordinator lost touch with the worker (the worker process died or
//!   was cut off; a job that hangs keeps heartbeating, because the heartbeat is a task of
//!   its own), which is infrastructure loss, not a failure of the job. Only a reported
//!   failure (`/fail`) counts against `max_attempts`. A job that takes its worker down with
//!   it every time (out of memory, say) looks the same, so a job whose lease is lost
//!   [`MAX_LOST_LEASES`] times fails for good;
//! - a coordinator that restarts gives every lease that was live one lease period from its
//!   start ([`grant_grace`]): its own downtime expires nobody;
//! - a heartbeat or completion carrying the current token of a lease that expired but was
//!   not claimed again revives it (event `revived`, the attempt charged again);
//! - a claim with a worker-chosen `request_id` is idempotent: retried with the same id while
//!   its job is leased under it, it answers the same lease (`jobs.claim_request`);
//! - a second completion by the same lease is a `duplicate` (answered 200, stored once);
//!   a completion with an older token is `stale` (409), never stored.

use protocol::{ClaimedJob, JobKind, Work};
use rusqlite::{params, Connection, OptionalExtension};

use crate::error::{ApiError, ApiResult};
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};

/// The columns a claim returns.
pub(crate) type ClaimRow = (i64, String, String, String, String, i64, i64, f64);

/// Leases lost before a job fails for good (see the module doc).
pub const MAX_LOST_LEASES: i64 = 10;

fn claim_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<ClaimRow> {
    Ok((
        r.get(0)?,
        r.get(1)?,
        r.get(2)?,
        r.get(3)?,
        r.get(4)?,
        r.get(5)?,
        r.get(6)?,
        r.get(7)?,
    ))
}

/// The lease `worker` holds under claim request `request`, its lease renewed, if any.
pub(crate) fn claimed_before(
    conn: &Connection,
    worker: &str,
    request: &str,
    lease_ms: i64,
) -> rusqlite::Result<Option<ClaimRow>> {
    conn.prepare_cached(
        "UPDATE jobs SET lease_expires_ms = MAX(lease_expires_ms, ?3)
         WHERE claim_request = ?1 AND worker = ?2 AND state = 'leased'
         RETURNING id, kind, hash, packing_hash, payload, token, attempts, est_grain_steps",
    )?
    .query_row(params![request, worker, now_ms() + lease_ms], claim_row)
    .optional()
}

/// The atomic claim: one `UPDATE ... RETURNING` that increments the fencing token (the
/// `job_claimed` trigger records the claim in `job_events`) and keeps the claim's request
/// id. With `max_grain_steps` (a deadline-aware claim) only a job whose estimate is at most
/// that is taken.
pub(crate) fn claim_on(
    conn: &Connection,
    worker: &str,
    lease_ms: i64,
    max_grain_steps: Option<f64>,
    request: Option<&str>,
) -> rusqlite::Result<Option<ClaimRow>> {
    let claimed = conn
        .prepare_cached(
            "UPDATE jobs SET state = 'leased', attempts = attempts + 1, token = token + 1,
                worker = ?1, lease_expires_ms = ?2 + ?3, started_ms = COALESCE(started_ms, ?2),
                progress = 0, claim_request = ?5
         WHERE id = (SELECT id FROM jobs WHERE state = 'queued'
                       AND (?4 IS NULL OR est_grain_steps <= ?4)
                     ORDER BY priority, id LIMIT 1)
         RETURNING id, kind, hash, packing_hash, payload, token, attempts, est_grain_steps",
        )?
        .query_row(
            params![worker, now_ms(), lease_ms, max_grain_steps, request],
            claim_row,
        )
        .optional()?;
    Ok(claimed)
}

/// The claim answer of a claimed row (its payload parsed into the typed job), made off the
/// writer thread.
pub(crate) fn claimed_job(row: ClaimRow, lease_ms: i64) -> ApiResult<ClaimedJob> {
    let (id, kind, hash, packing_hash, payload, token, attempts, est_grain_steps) = row;
    let kind = JobKind::from_name(&kind)
        .ok_or_else(|| ApiError::Internal(format!("job {id}: unknown kind {kind:?}")))?;
    let work = Work::from_payload(kind, &payload)
        .map_err(|e| ApiError::Internal(format!("job {id}: {e}")))?;
    Ok(ClaimedJob {
        id,
        hash,
        packing_hash,
        work,
        token,
        attempt: attempts,
        lease_s: lease_ms as f64 / 1000.0,
        est_grain_steps: Some(est_grain_steps),
        report_measured: true,
        packed_series: true,
    })
}

/// Claims the next queued job for `worker` with one atomic statement, or returns None. With
/// `max_grain_steps`, only a job estimated at most that many grain-steps. With `request`
/// (the worker's request id), the lease already made under it when there is one.
pub async fn claim(
    db: &Db,
    worker: &str,
    lease_ms: i64,
    max_grain_steps: Option<f64>,
    request: Option<&str>,
) -> ApiResult<Option<ClaimedJob>> {
    let worker = worker.to_string();
    let request = request.map(str::to_string);
    let row = db
        .write(move |conn| {
            if let Some(req) = &request {
                if let Some(row) = claimed_before(conn, &worker, req, lease_ms)? {
                    return Ok(Ok(Some(row)));
                }
            }
            Ok(Ok(claim_on(
                conn,
                &worker,
                lease_ms,
                max_grain_steps,
                request.as_deref(),
            )?))
        })
        .await?;
    row.map(|row| claimed_job(row, lease_ms)).transpose()
}

/// The lease fields of a job.
pub(crate) struct LeaseRow {
    pub kind: String,
    pub state: String,
    pub token: i64,
    pub attempts: i64,
    pub max_attempts: i64,
    pub cancel_requested: bool,
    pub packing_hash: String,
    pub worker: Option<String>,
}

pub(crate) fn lease_row(conn: &Connection, id: i64) -> rusqlite::Result<Option<LeaseRow>> {
    conn.prepare_cached(
        "SELECT kind, state, token, attempts, max_attempts, cancel_requested, packing_hash,
                worker
         FROM jobs WHERE id = ?",
    )?
    .query_row([id], |r| {
        Ok(LeaseRow {
            kind: r.get(0)?,
            state: r.get(1)?,
            token: r.get(2)?,
            attempts: r.get(3)?,
            max_attempts: r.get(4)?,
            cancel_requested: r.get(5)?,
            packing_hash: r.get(6)?,
            worker: r.get(7)?,
        })
    })
    .optional()
}

/// 404 naming `id`.
pub(crate) fn no_job(id: i64) -> ApiError {
    ApiError::not_found("id", format!("no job {id}"))
}

/// Renews the lease; returns whether the worker should cancel.
pub async fn heartbeat(
    db: &Db,
    id: i64,
    token: i64,
    progress: f64,
    lease_ms: i64,
) -> ApiResult<bool> {
    let progress = progress.clamp(0.0, 1.0);
    db.write(move |conn| {
        let row: Option<bool> = conn
            .prepare_cached(
                "UPDATE jobs SET lease_expires_ms = ?, progress = ?
                 WHERE id = ? AND token = ? AND state = 'leased'
                 RETURNING cancel_requested",
            )?
            .query_row(params![now_ms() + lease_ms, progress, id, token], |r| {
                r.get(0)
            })
            .optional()?;
        if let Some(cancel) = row {
            return Ok(Ok(cancel));
        }
        let Some(job) = lease_row(conn, id)? else {
            return Ok(Err(no_job(id)));
        };
        if job.token == token && revivable(conn, id, &job.state)? {
            revive(conn, id, token, job.attempts, job.worker.as_deref())?;
            conn.prepare_cached("UPDATE jobs SET lease_expires_ms = ?, progress = ? WHERE id = ?")?
                .execute(params![now_ms() + lease_ms, progress, id])?;
            return Ok(Ok(job.cancel_requested));
        }
        Ok(Err(ApiError::conflict(
            "token",
            format!("job {id}: the lease with token {token} is no longer held"),
        )))
    })
    .await
}

/// Whether a job in `state` is an expired lease that nobody claimed since: queued, and
/// its last event is the expiry (not a failure report or a hand-back by the same lease).
pub(crate) fn revivable(conn: &Connection, id: i64, state: &str) -> rusqlite::Result<bool> {
    if state != "queued" {
        return Ok(false);
    }
    let last: Option<String> = conn
        .prepare_cached("SELECT event FROM job_events WHERE job_id = ? ORDER BY id DESC LIMIT 1")?
        .query_row([id], |r| r.get(0))
        .optional()?;
    Ok(last.as_deref() == Some("expired"))
}

/// Revives the expired lease `token` of job `id`: leased again to its worker (the lease
/// length is set by the caller), its attempt charged again (the expiry had refunded it).
pub(crate) fn revive(
    conn: &Connection,
    id: i64,
    token: i64,
    attempts: i64,
    worker: Option<&str>,
) -> rusqlite::Result<()> {
    conn.prepare_cached("UPDATE jobs SET state = 'leased', attempts = attempts + 1 WHERE id = ?")?
        .execute([id])?;
    let lease = Lease {
        attempt: Some(attempts + 1),
        token: Some(token),
        worker,
    };
    events::record(conn, id, JobEvent::Revived, lease, None)
}

/// At start-up, before the reaper runs: every lease still held gets at least one lease
/// period from now, so that the coordinator's own downtime expires no lease (a worker that
/// kept computing meanwhile heartbeats again within it).
pub async fn grant_grace(db: &Db, lease_ms: i64) -> ApiResult<()> {
    let n = db
        .write(move |conn| {
            Ok(Ok(conn
                .prepare_cached(
                    "UPDATE jobs SET lease_expires_ms = MAX(COALESCE(lease_expires_ms, 0), ?)
                     WHERE state = 'leased'",
                )?
                .execute([now_ms() + lease_ms])?))
        })
        .await?;
    if n > 0 {
        tracing::info!(
            leases = n,
            "leases held at start-up given one lease period of grace"
        );
    }
    Ok(())
}

/// Fails every uplift test waiting for a packing that failed for good.
fn fail_dependents(conn: &Connection, packing_hash: &str, error: &str) -> rusqlite::Result<()> {
    conn.prepare_cached(
        "UPDATE jobs SET state = 'failed', error = ?, finished_ms = ?
         WHERE packing_hash = ? AND kind = 'uplift' AND state = 'waiting'",
    )?
    .execute(params![
        format!("packing failed: {error}"),
        now_ms(),
        packing_hash
    ])?;
    Ok(())
}

/// What a worker's failure report asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failure {
    /// The job failed on this attempt: retry it until `max_attempts`.
    Failed,
    /// The job failed in a way every attempt would repeat (a deterministic engine error):
    /// fail it for good now.
    Deterministic,
    /// The worker hands the job back unrun (shutting down): requeue it, no attempt counted.
    Released,
}

/// A worker reports a failure (or hands the job back). Returns the new state.
pub async fn fail(
    db: &Db,
    id: i64,
    token: i64,
    error: &str,
    failure: Failure,
) -> ApiResult<String> {
    let error = error.to_string();
    let release = failure == Failure::Released;
    db.write(move |conn| {
        let Some(row) = lease_row(conn, id)? else {
            return Ok(Err(no_job(id)));
        };
        if row.state != "leased" || row.token != token {
            return Ok(Err(ApiError::conflict(
                "token",
                format!("job {id}: the lease with token {token} is no longer held"),
            )));
        }
        let (state, ev) = if row.cancel_requested {
            ("cancelled", JobEvent::Cancelled)
        } else if release {
            ("queued", JobEvent::Released)
        } else if row.attempts >= row.max_attempts || failure == Failure::Deterministic {
            ("failed", JobEvent::Failed)
        } else {
            ("queued", JobEvent::Retry)
        };
        let finished = matches!(state, "cancelled" | "failed").then(now_ms);
        conn.prepare_cached(
            "UPDATE jobs SET state = ?, error = ?, worker = NULL, lease_expires_ms = NULL,
                    finished_ms = ?, attempts = attempts - ?
             WHERE id = ?",
        )?
        .execute(params![
            state,
            error,
            finished,
            i64::from(release && state == "queued"),
            id
        ])?;
        if state == "failed" && row.kind == "packing" {
            fail_dependents(conn, &row.packing_hash, &error)?;
        }
        let lease = Lease {
            attempt: Some(row.attempts),
            token: Some(token),
            worker: row.worker.as_deref(),
        };
        events::record(conn, id, ev, lease, Some(&error))?;
        Ok(Ok(state.to_string()))
    })
    .await
}

/// id, kind, new state, attempts, token, last worker, packing hash of an expired lease.
type ExpiredRow = (i64, String, String, i64, i64, Option<String>, String);

/// Requeues (or cancels, or after [`MAX_LOST_LEASES`] fails for good) every job whose lease
/// has expired, refunding the attempt (see the module doc). Returns how many jobs went back
/// to the queue.
pub async fn reap_expired(db: &Db, _lease_ms: i64) -> ApiResult<usize> {
    let (expired, requeued) = db
        .write(|conn| {
            let now = now_ms();
            let rows: Vec<ExpiredRow> = conn
                .prepare_cached(
                    "UPDATE jobs SET
                state = CASE WHEN cancel_requested THEN 'cancelled'
                             WHEN expirations + 1 >= ?2 THEN 'failed'
                             ELSE 'queued' END,
                error = CASE WHEN NOT cancel_requested AND expirations + 1 >= ?2
                             THEN 'lease lost ' || (expirations + 1)
                                  || ' times: its worker vanished every time it ran it'
                             ELSE error END,
                finished_ms = CASE WHEN cancel_requested OR expirations + 1 >= ?2 THEN ?1
                                   ELSE NULL END,
                attempts = attempts - 1,
                expirations = expirations + 1, lease_expires_ms = NULL
             WHERE state = 'leased' AND lease_expires_ms < ?1
             RETURNING id, kind, state, attempts, token, worker, packing_hash",
                )?
                .query_map(params![now, MAX_LOST_LEASES], |r| {
                    Ok((
                        r.get(0)?,
                        r.get(1)?,
                        r.get(2)?,
                        r.get(3)?,
                        r.get(4)?,
                        r.get(5)?,
                        r.get(6)?,
                    ))
                })?
                .collect::<rusqlite::Result<_>>()?;
            let mut requeued = 0;
            for (id, kind, state, attempts, token, worker, packing_hash) in &rows {
                let lease = Lease {
                    attempt: Some(*attempts),
                    token: Some(*token),
                    worker: worker.as_deref(),
                };
                events::record(conn, *id, JobEvent::Expired, lease, Some(state))?;
                if state == "failed" && kind == "packing" {
                    fail_dependents(conn, packing_hash, "lease expired too often")?;
                }
                if state == "queued" {
                    requeued += 1;
                }
            }
            Ok(Ok((rows.len(), requeued)))
        })
        .await?;
    if expired > 0 {
        tracing::warn!(expired, requeued, "leases expired");
    }
    Ok(requeued)
}

/// Cancels a sweep: its queued and waiting jobs that serve no other active sweep are
/// cancelled, leased ones are told to stop at their next heartbeat. Finished results stay.
pub async fn cancel_sweep(db: &Db, id: &str) -> ApiResult<()> {
    let id = id.to_string();
    db.write(move |conn| {
        let state: Option<String> = conn
            .prepare_cached("SELECT state FROM sweeps WHERE id = ? AND submitting = 0")?
            .query_row([&id], |r| r.get(0))
            .optional()?;
        match state {
            None => return Ok(Err(ApiError::not_found("id", format!("no sweep {id}")))),
            Some(s) if s != "active" => {
                return Ok(Err(ApiError::conflict(
                    "id",
                    format!("sweep {id} is already {s}"),
                )))
            }
            Some(_) => {}
        }
        let now = now_ms();
        conn.prepare_cached("UPDATE sweeps SET state = 'cancelled', finished_ms = ? WHERE id = ?")?
            .execute(params![now, id])?;
        let only_here = "id IN (SELECT job_id FROM sweep_jobs WHERE sweep_id = ?1)
             AND NOT EXISTS (SELECT 1 FROM sweep_jobs o JOIN sweeps s ON s.id = o.sweep_id
                             WHERE o.job_id = jobs.id AND s.state = 'active')";
        conn.execute(
            &format!(
                "UPDATE jobs SET state = 'cancelled', finished_ms = ?2
                 WHERE state IN ('waiting', 'queued') AND {only_here}"
            ),
            params![id, now],
        )?;
        conn.execute(
            &format!("UPDATE jobs SET cancel_requested = 1 WHERE state = 'leased' AND {only_here}"),
            params![id],
        )?;
        Ok(Ok(()))
    })
    .await
}
