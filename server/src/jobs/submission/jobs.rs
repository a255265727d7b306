//! The rows one chunk of a submission writes, on the job writer: each job upserted by its
//! content hash (new, reused as it is when finished, requeued when failed or cancelled),
//! its membership in the sweep (whose share of the kept counts migration 0011's trigger adds).
//! [`Chunk`] is what a chunk stored.

use std::collections::HashMap;

use protocol::JobKind;
use rusqlite::{params, Connection, OptionalExtension};

use crate::analysis::estimate::NewWork;
use crate::jobs::expansion::{PackingSpec, UpliftSpec};
use crate::store::events::{self, JobEvent, Lease};
use crate::store::now_ms;

/// A job as a submission asks for it.
struct NewJob<'a> {
    kind: JobKind,
    hash: &'a str,
    packing_hash: &'a str,
    /// `PackingParams` or `Scene` as canonical JSON.
    payload: &'a str,
    /// `waiting` (for its packing) or `queued`.
    initial_state: &'a str,
    grain_steps: f64,
    grains: usize,
    /// Claim order: lower first ([`priority`], or a precision sweep's added seeds').
    priority: i64,
}

/// Claim order of a kind: lower first (packings before the uplift tests that wait for them).
fn priority(kind: JobKind) -> i64 {
    match kind {
        JobKind::Packing => 0,
        JobKind::Uplift => 1,
    }
}

/// A job as [`upsert_job`] left it.
struct Member {
    id: i64,
    /// State before this submission; None when new.
    before: Option<String>,
    /// State now.
    state: String,
}

/// Inserts the job if new; requeues it if an earlier sweep left it failed or cancelled.
fn upsert_job(conn: &Connection, job: &NewJob<'_>, max_attempts: i64) -> rusqlite::Result<Member> {
    let inserted: Option<i64> = conn
        .prepare_cached(
            "INSERT INTO jobs (kind, hash, packing_hash, payload, priority, state, max_attempts,
                               est_grain_steps, grains, created_ms)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)
             ON CONFLICT (kind, hash) DO NOTHING
             RETURNING id",
        )?
        .query_row(
            params![
                job.kind.as_str(),
                job.hash,
                job.packing_hash,
                job.payload,
                job.priority,
                job.initial_state,
                max_attempts,
                job.grain_steps,
                job.grains as i64,
                now_ms()
            ],
            |r| r.get(0),
        )
        .optional()?;
    if let Some(id) = inserted {
        return Ok(Member {
            id,
            before: None,
            state: job.initial_state.to_string(),
        });
    }
    let mut m = conn
        .prepare_cached("SELECT id, state FROM jobs WHERE kind = ? AND hash = ?")?
        .query_row(params![job.kind.as_str(), job.hash], |r| {
            let state: String = r.get(1)?;
            Ok(Member {
                id: r.get(0)?,
                before: Some(state.clone()),
                state,
            })
        })?;
    match m.state.as_str() {
        "failed" | "cancelled" => {
            conn.prepare_cached(
                "UPDATE jobs SET state = ?, attempts = 0, error = NULL, cancel_requested = 0,
                        finished_ms = NULL, max_attempts = ? WHERE id = ?",
            )?
            .execute(params![job.initial_state, max_attempts, m.id])?;
            events::record(conn, m.id, JobEvent::Resubmitted, Lease::default(), None)?;
            m.state = job.initial_state.to_string();
        }
        "leased" => {
            conn.prepare_cached("UPDATE jobs SET cancel_requested = 0 WHERE id = ?")?
                .execute([m.id])?;
        }
        _ => {}
    }
    Ok(m)
}

/// What one chunk of jobs stored: the new work (its grain-steps and counts in `work`), the
/// reused uplift tests and the jobs left `waiting` for `submission::release`.
#[derive(Default)]
pub(super) struct Chunk {
    pub(super) reused: Vec<i64>,
    pub(super) staged: Vec<i64>,
    /// Packings: hash and whether this sweep staged its job (created or requeued it).
    pub(super) packings: Vec<(String, bool)>,
    /// The new work by kind and grain count, for pricing.
    pub(super) work: NewWork,
}

impl Chunk {
    pub(super) fn add(&mut self, other: Chunk) {
        self.reused.extend(other.reused);
        self.staged.extend(other.staged);
        self.work.absorb(other.work);
    }
}

/// Stores a chunk of a sweep's packings: the packing rows, their jobs and memberships.
pub(super) fn store_packings(
    conn: &Connection,
    sweep_id: &str,
    packings: &[PackingSpec],
    max_attempts: i64,
) -> rusqlite::Result<Chunk> {
    let now = now_ms();
    let mut out = Chunk::default();
    let mut member = member_statement(conn)?;
    for p in packings {
        conn.prepare_cached(
            "INSERT INTO packings (hash, params, dem_version, created_ms) VALUES (?, ?, ?, ?)
             ON CONFLICT (hash) DO NOTHING",
        )?
        .execute(params![p.hash, p.params_json, dem::VERSION, now])?;
        let job = NewJob {
            kind: JobKind::Packing,
            hash: &p.hash,
            packing_hash: &p.hash,
            payload: &p.params_json,
            initial_state: "waiting",
            grain_steps: p.grain_steps,
            grains: p.grains,
            priority: priority(JobKind::Packing),
        };
        let m = upsert_job(conn, &job, max_attempts)?;
        let done = m.before.as_deref() == Some("done");
        if !done {
            out.work.packing(p);
        }
        let staged = staged(m.before.as_deref());
        if staged {
            out.staged.push(m.id);
        }
        out.packings.push((p.hash.clone(), staged));
        member.execute(params![sweep_id, m.id, None::<i64>, p.realization, done])?;
    }
    Ok(out)
}

/// Stores a chunk of a sweep's uplift tests and their memberships; new ones get `priority`
/// when given (else the kind's).
pub(super) fn store_uplifts(
    conn: &Connection,
    sweep_id: &str,
    uplifts: &[UpliftSpec],
    packing_staged: &HashMap<String, bool>,
    max_attempts: i64,
    priority_of_new: Option<i64>,
) -> rusqlite::Result<Chunk> {
    let mut out = Chunk::default();
    let mut member = member_statement(conn)?;
    for u in uplifts {
        let job = NewJob {
            kind: JobKind::Uplift,
            hash: &u.hash,
            packing_hash: &u.packing_hash,
            payload: &u.scene_json,
            initial_state: "waiting",
            grain_steps: u.grain_steps,
            grains: u.grains,
            priority: priority_of_new.unwrap_or(priority(JobKind::Uplift)),
        };
        let m = upsert_job(conn, &job, max_attempts)?;
        let done = m.before.as_deref() == Some("done");
        if done {
            out.reused.push(m.id);
        } else {
            out.work.uplift(u);
        }
        // Behind a packing job this sweep staged: that job's completion releases it (it
        // cannot complete before the release). Any other packing may be done already, or
        // finish while the sweep is stored: [`release`] looks.
        let behind_staged_packing = packing_staged.get(&u.packing_hash) == Some(&true);
        if staged(m.before.as_deref()) && !behind_staged_packing {
            out.staged.push(m.id);
        }
        member.execute(params![sweep_id, m.id, u.point, u.realization, done])?;
    }
    Ok(out)
}

/// The membership of a job in a sweep; a packing that a precision sweep's earlier seeds or
/// another unit's decision made a member already stays as it is.
fn member_statement(conn: &Connection) -> rusqlite::Result<rusqlite::CachedStatement<'_>> {
    conn.prepare_cached(
        "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
         VALUES (?, ?, ?, ?, ?)
         ON CONFLICT (sweep_id, job_id) DO NOTHING",
    )
}

/// Whether [`upsert_job`] left the job `waiting` for the submission: new, or requeued.
fn staged(before: Option<&str>) -> bool {
    matches!(before, None | Some("failed") | Some("cancelled"))
}
