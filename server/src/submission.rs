//! Submitting a sweep ([`submit_sweep`]): validation and expansion off the async threads
//! (shared with the estimate, [`crate::estimate`]), then storing it: its row, its packings and jobs (shared with earlier sweeps when their
//! content hashes agree), and which jobs serve it. The writes run on the job writer thread
//! ([`Db::write`]), in chunks of [`SUBMIT_CHUNK`] jobs so that the lease path never waits
//! long behind a large sweep; the sweep stays hidden until its last chunk (see [`submit`]),
//! so it appears whole or not at all, and the job writer stays the only writer of `jobs`
//! and `job_events`. One idea, storing a sweep whole or not at all, hence its length.
//!
//! Jobs that exist already are reused: finished uplift tests as they are, failed or
//! cancelled ones requeued (event `resubmitted`), a leased one kept running.

use std::collections::HashMap;
use std::sync::Arc;

use protocol::JobKind;
use rusqlite::{params, Connection, OptionalExtension};
use serde::Serialize;
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult};
use crate::estimate::{expand, rates, Estimate, NewWork, Submitted};
use crate::rates::Rates;
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};
use crate::sweep::{Expansion, PackingSpec, SweepDefinition, UpliftSpec};
use crate::AppState;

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
}

/// Claim order of a kind: lower first (packings before the uplift tests that wait for them).
fn priority(kind: JobKind) -> i64 {
    match kind {
        JobKind::Packing => 0,
        JobKind::Uplift => 1,
    }
}

/// A job as [`upsert_job`] left it, with what the kept counts need.
struct Member {
    id: i64,
    /// State before this submission; None when new.
    before: Option<String>,
    /// State now.
    state: String,
    grain_steps: f64,
    started_ms: Option<i64>,
    expirations: i64,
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
                priority(job.kind),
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
            grain_steps: job.grain_steps,
            started_ms: None,
            expirations: 0,
        });
    }
    let mut m = conn
        .prepare_cached(
            "SELECT id, state, est_grain_steps, started_ms, expirations
             FROM jobs WHERE kind = ? AND hash = ?",
        )?
        .query_row(params![job.kind.as_str(), job.hash], |r| {
            let state: String = r.get(1)?;
            Ok(Member {
                id: r.get(0)?,
                before: Some(state.clone()),
                state,
                grain_steps: r.get(2)?,
                started_ms: r.get(3)?,
                expirations: r.get(4)?,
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

/// What a chunk adds to one row of `sweep_counts`.
#[derive(Default)]
struct Tally {
    n: i64,
    grain_steps: f64,
    new_grain_steps: f64,
    max_grain_steps: f64,
    first_started_ms: Option<i64>,
    expirations: i64,
}

/// The kept counts a chunk adds, by (kind, state).
#[derive(Default)]
struct Tallies(HashMap<(&'static str, String), Tally>);

impl Tallies {
    fn add(&mut self, kind: JobKind, m: &Member, reused: bool) {
        let t = self.0.entry((kind.as_str(), m.state.clone())).or_default();
        t.n += 1;
        t.grain_steps += m.grain_steps;
        if !reused {
            t.new_grain_steps += m.grain_steps;
            if let Some(s) = m.started_ms {
                t.first_started_ms = Some(t.first_started_ms.map_or(s, |f| f.min(s)));
            }
        }
        t.max_grain_steps = t.max_grain_steps.max(m.grain_steps);
        t.expirations += m.expirations;
    }

    /// Adds them to `sweep_counts`: one upsert per (kind, state).
    fn apply(&self, conn: &Connection, sweep_id: &str) -> rusqlite::Result<()> {
        let mut stmt = conn.prepare_cached(
            "INSERT INTO sweep_counts (sweep_id, kind, state, n, grain_steps, new_grain_steps,
                                       max_grain_steps, first_started_ms, expirations)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)
             ON CONFLICT (sweep_id, kind, state) DO UPDATE SET
                 n = n + excluded.n, grain_steps = grain_steps + excluded.grain_steps,
                 new_grain_steps = new_grain_steps + excluded.new_grain_steps,
                 max_grain_steps = MAX(COALESCE(max_grain_steps, excluded.max_grain_steps),
                                       excluded.max_grain_steps),
                 first_started_ms = COALESCE(MIN(first_started_ms, excluded.first_started_ms),
                                             first_started_ms, excluded.first_started_ms),
                 expirations = expirations + excluded.expirations",
        )?;
        for ((kind, state), t) in &self.0 {
            stmt.execute(params![
                sweep_id,
                kind,
                state,
                t.n,
                t.grain_steps,
                t.new_grain_steps,
                t.max_grain_steps,
                t.first_started_ms,
                t.expirations
            ])?;
        }
        Ok(())
    }
}

/// What [`submit`] stores besides the expansion.
pub struct NewSweep {
    /// Sweep id (UUID, hyphenated).
    pub id: String,
    /// The definition as submitted.
    pub definition: SweepDefinition,
    /// Claims after which a failure or expiry is final.
    pub max_attempts: i64,
    /// The rates of the core-second estimate.
    pub rates: Rates,
}

/// Jobs stored per call of the job writer while a sweep is stored: small enough that one
/// call holds the writer for a few milliseconds (a few tens of microseconds per job with
/// its membership row and indexes), so claims, heartbeats and completions queued meanwhile
/// wait at most that long (bulk calls commit alone: [`Db::write_bulk`]).
pub const SUBMIT_CHUNK: usize = 100;

/// What one chunk of jobs stored: the new work (its grain-steps and counts in `work`), the
/// reused uplift tests and the jobs left `waiting` for [`release`].
#[derive(Default)]
struct Chunk {
    reused: Vec<i64>,
    staged: Vec<i64>,
    /// Packings: hash and whether this sweep staged its job (created or requeued it).
    packings: Vec<(String, bool)>,
    /// The new work by kind and grain count, for pricing.
    work: NewWork,
}

/// Stores a validated sweep and its jobs. Jobs that exist already (same content hash) are
/// shared, not duplicated: finished uplift tests are reused as they are.
///
/// The writes are cut into calls of the job writer of at most [`SUBMIT_CHUNK`] jobs each,
/// so a 100,000-job sweep never holds the write lock for more than a few milliseconds:
///
/// 1. the sweep's row, marked `submitting` (hidden from lists, details, streams, the
///    watcher and cancellation);
/// 2. its packings, then its uplift tests, chunk by chunk. Every job this sweep creates or
///    requeues is stored `waiting`: a packing job waits for the end of the submission, an
///    uplift test for that or for its packing, so nothing of the sweep can be claimed yet
///    (except uplift tests of a packing that another sweep finishes meanwhile: they were
///    going to be claimable anyway);
/// 3. one call clears `submitting` and writes the totals: the sweep appears whole;
/// 4. [`release`] queues, chunk by chunk, the staged packing jobs and the staged uplift
///    tests whose packing is done.
///
/// The work runs in a task of its own, so a client that leaves does not stop it halfway.
/// A failure removes what was stored ([`abandon`]); so does the next start-up after a
/// crash ([`recover`]).
pub async fn submit(
    db: &Db,
    sweep: NewSweep,
    expansion: Arc<Expansion>,
) -> ApiResult<(Submitted, Estimate)> {
    let db = db.clone();
    tokio::spawn(async move {
        let id = sweep.id.clone();
        let out = store_in_chunks(&db, sweep, expansion).await;
        if out.is_err() {
            abandon_until_done(db, id).await;
        }
        out
    })
    .await
    .map_err(|e| ApiError::Internal(format!("submission task: {e}")))?
}

async fn store_in_chunks(
    db: &Db,
    sweep: NewSweep,
    expansion: Arc<Expansion>,
) -> ApiResult<(Submitted, Estimate)> {
    let definition =
        serde_json::to_string(&sweep.definition).map_err(|e| ApiError::Internal(e.to_string()))?;
    let id: Arc<str> = sweep.id.as_str().into();
    let max_attempts = sweep.max_attempts;
    {
        let (id, name) = (id.clone(), sweep.definition.name.clone());
        let uplift_tests = expansion.uplifts.len() as i64;
        db.write(move |conn| {
            conn.prepare_cached(
                "INSERT INTO sweeps (id, name, definition, state, uplift_tests, reused,
                                     grain_steps, core_seconds, created_ms, submitting)
                 VALUES (?, ?, ?, 'active', ?, 0, 0, 0, ?, 1)",
            )?
            .execute(params![&*id, name, definition, uplift_tests, now_ms()])?;
            Ok(Ok(()))
        })
        .await?;
    }
    let mut total = Chunk::default();
    let mut packing_staged: HashMap<String, bool> = HashMap::new();
    for start in (0..expansion.packings.len()).step_by(SUBMIT_CHUNK) {
        let (id, expansion) = (id.clone(), expansion.clone());
        let chunk = db
            .write_bulk(move |conn| {
                let end = (start + SUBMIT_CHUNK).min(expansion.packings.len());
                store_packings(conn, &id, &expansion.packings[start..end], max_attempts).map(Ok)
            })
            .await?;
        packing_staged.extend(chunk.packings.iter().cloned());
        total.add(chunk);
    }
    let mut staged_packings = std::mem::take(&mut total.staged);
    let packing_staged = Arc::new(packing_staged);
    for start in (0..expansion.uplifts.len()).step_by(SUBMIT_CHUNK) {
        let (id, expansion, staged) = (id.clone(), expansion.clone(), packing_staged.clone());
        let chunk = db
            .write_bulk(move |conn| {
                let end = (start + SUBMIT_CHUNK).min(expansion.uplifts.len());
                let uplifts = &expansion.uplifts[start..end];
                store_uplifts(conn, &id, uplifts, &staged, max_attempts).map(Ok)
            })
            .await?;
        total.add(chunk);
    }
    let new_uplift_tests = expansion.uplifts.len() - total.reused.len();
    let new_packings = total.work.packings;
    let (reused, grain_steps) = (total.reused.len() as i64, total.work.grain_steps());
    staged_packings.append(&mut total.staged);
    let submitted = Submitted {
        new_uplift_tests,
        reused: total.reused,
        new_packings,
        grain_steps,
        work: total.work,
    };
    let estimate = Estimate::new(&expansion, &submitted, &sweep.rates);
    let requires = serde_json::to_string(&expansion.requires)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let settings = serde_json::to_string(&expansion.settings)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let estimate_json =
        serde_json::to_string(&estimate).map_err(|e| ApiError::Internal(e.to_string()))?;
    let core_seconds = estimate.core_seconds;
    {
        let id = id.clone();
        db.write(move |conn| {
            conn.prepare_cached(
                "UPDATE sweeps SET reused = ?, grain_steps = ?, core_seconds = ?, requires = ?,
                                   settings = ?, estimate = ?, submitting = 0
                 WHERE id = ?",
            )?
            .execute(params![
                reused,
                grain_steps,
                core_seconds,
                requires,
                settings,
                estimate_json,
                &*id
            ])?;
            Ok(Ok(()))
        })
        .await?;
    }
    release(db, staged_packings).await?;
    Ok((submitted, estimate))
}

impl Chunk {
    fn add(&mut self, other: Chunk) {
        self.reused.extend(other.reused);
        self.staged.extend(other.staged);
        self.work.absorb(other.work);
    }
}

/// Stores a chunk of a sweep's packings: the packing rows, their jobs and memberships.
fn store_packings(
    conn: &Connection,
    sweep_id: &str,
    packings: &[PackingSpec],
    max_attempts: i64,
) -> rusqlite::Result<Chunk> {
    let now = now_ms();
    let mut out = Chunk::default();
    let mut tallies = Tallies::default();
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
        tallies.add(JobKind::Packing, &m, done);
    }
    tallies.apply(conn, sweep_id)?;
    Ok(out)
}

/// Stores a chunk of a sweep's uplift tests and their memberships.
fn store_uplifts(
    conn: &Connection,
    sweep_id: &str,
    uplifts: &[UpliftSpec],
    packing_staged: &HashMap<String, bool>,
    max_attempts: i64,
) -> rusqlite::Result<Chunk> {
    let mut out = Chunk::default();
    let mut tallies = Tallies::default();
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
        tallies.add(JobKind::Uplift, &m, done);
    }
    tallies.apply(conn, sweep_id)?;
    Ok(out)
}

fn member_statement(conn: &Connection) -> rusqlite::Result<rusqlite::CachedStatement<'_>> {
    conn.prepare_cached(
        "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
         VALUES (?, ?, ?, ?, ?)",
    )
}

/// Whether [`upsert_job`] left the job `waiting` for the submission: new, or requeued.
fn staged(before: Option<&str>) -> bool {
    matches!(before, None | Some("failed") | Some("cancelled"))
}

/// Queues the staged jobs of a stored sweep, [`SUBMIT_CHUNK`] per call: a packing job at
/// once, an uplift test when its packing is done (otherwise the packing's completion does).
async fn release(db: &Db, ids: Vec<i64>) -> ApiResult<()> {
    let ids = Arc::new(ids);
    for start in (0..ids.len()).step_by(SUBMIT_CHUNK) {
        let ids = ids.clone();
        db.write_bulk(move |conn| {
            let mut stmt = conn.prepare_cached(
                "UPDATE jobs SET state = 'queued'
                 WHERE id = ? AND state = 'waiting'
                   AND (kind = 'packing' OR EXISTS (
                        SELECT 1 FROM jobs p WHERE p.kind = 'packing'
                          AND p.hash = jobs.packing_hash AND p.state = 'done'))",
            )?;
            for id in &ids[start..(start + SUBMIT_CHUNK).min(ids.len())] {
                stmt.execute([id])?;
            }
            Ok(Ok(()))
        })
        .await?;
    }
    Ok(())
}

/// Removes a sweep whose submission did not finish, [`SUBMIT_CHUNK`] memberships per call:
/// its jobs that serve no other sweep and have not run are cancelled (a leased one is told
/// to stop), then its row goes.
pub async fn abandon(db: &Db, id: &str) -> ApiResult<()> {
    let id: Arc<str> = id.into();
    loop {
        let sweep = id.clone();
        let removed = db
            .write_bulk(move |conn| {
                let jobs: Vec<i64> = conn
                    .prepare_cached(
                        "DELETE FROM sweep_jobs WHERE rowid IN (
                             SELECT rowid FROM sweep_jobs WHERE sweep_id = ? LIMIT ?)
                         RETURNING job_id",
                    )?
                    .query_map(params![&*sweep, SUBMIT_CHUNK as i64], |r| r.get(0))?
                    .collect::<rusqlite::Result<_>>()?;
                let orphan = "id = ?1 AND NOT EXISTS (SELECT 1 FROM sweep_jobs WHERE job_id = ?1)";
                for job in &jobs {
                    conn.prepare_cached(&format!(
                        "UPDATE jobs SET state = 'cancelled', finished_ms = ?2
                         WHERE state IN ('waiting', 'queued') AND {orphan}"
                    ))?
                    .execute(params![job, now_ms()])?;
                    conn.prepare_cached(&format!(
                        "UPDATE jobs SET cancel_requested = 1 WHERE state = 'leased' AND {orphan}"
                    ))?
                    .execute(params![job])?;
                    // A packing job staged here that another sweep shares: queue it.
                    conn.prepare_cached(
                        "UPDATE jobs SET state = 'queued'
                         WHERE id = ? AND kind = 'packing' AND state = 'waiting'",
                    )?
                    .execute(params![job])?;
                }
                Ok(Ok(jobs.len()))
            })
            .await?;
        if removed == 0 {
            break;
        }
    }
    db.write(move |conn| {
        conn.execute("DELETE FROM sweep_counts WHERE sweep_id = ?", [&*id])?;
        conn.execute("DELETE FROM fits WHERE sweep_id = ?", [&*id])?;
        conn.execute("DELETE FROM sweeps WHERE id = ?", [&*id])?;
        Ok(Ok(()))
    })
    .await
}

/// Longest wait between two tries of removing a failed submission.
const ABANDON_RETRY_MAX: std::time::Duration = std::time::Duration::from_secs(5);

/// Removes a failed submission ([`abandon`]) at once; when that fails too (the disk that
/// failed the submission is still full), keeps trying in a task of its own, backing off
/// from 100 ms to [`ABANDON_RETRY_MAX`], until it is removed: the hidden sweep never
/// lingers until a restart. The sweep stays hidden (`submitting`) meanwhile.
async fn abandon_until_done(db: Db, id: String) {
    let Err(e) = abandon(&db, &id).await else {
        return;
    };
    tracing::warn!(sweep = %id, error = %e, "removing a failed submission; retrying");
    tokio::spawn(async move {
        let mut wait = std::time::Duration::from_millis(100);
        loop {
            tokio::time::sleep(wait).await;
            match abandon(&db, &id).await {
                Ok(()) => {
                    tracing::info!(sweep = %id, "failed submission removed");
                    return;
                }
                Err(e) => {
                    tracing::debug!(sweep = %id, error = %e, "removing a failed submission");
                    wait = (wait * 2).min(ABANDON_RETRY_MAX);
                }
            }
        }
    });
}

/// At start-up, before anything is served: removes the sweeps whose submission a crash
/// interrupted ([`abandon`]) and queues what a completed submission had not released yet
/// (packing jobs left `waiting`, uplift tests waiting for a packing that is done).
pub async fn recover(db: &Db) -> ApiResult<()> {
    let unfinished: Vec<(String,)> = sqlx::query_as("SELECT id FROM sweeps WHERE submitting = 1")
        .fetch_all(&db.reader)
        .await?;
    for (id,) in unfinished {
        tracing::warn!(sweep = %id, "removing a sweep whose submission was interrupted");
        abandon(db, &id).await?;
    }
    db.write(|conn| {
        conn.execute(
            "UPDATE jobs SET state = 'queued' WHERE kind = 'packing' AND state = 'waiting'",
            [],
        )?;
        conn.execute(
            "UPDATE jobs SET state = 'queued'
             WHERE kind = 'uplift' AND state = 'waiting' AND packing_hash IN (
                 SELECT hash FROM jobs WHERE kind = 'packing' AND state = 'done')",
            [],
        )?;
        Ok(Ok(()))
    })
    .await
}

/// Answer to a submission.
#[derive(Debug, Serialize, ToSchema)]
pub struct Created {
    /// Sweep id.
    pub id: String,
    /// Uplift tests of the sweep (grid product x realizations).
    pub jobs: usize,
    /// Packing jobs it needs (shared with other sweeps where they agree).
    pub packing_jobs: usize,
    /// Job ids of the uplift tests reused from earlier sweeps (finished, not run again).
    pub reused: Vec<i64>,
    pub estimate: Estimate,
}

/// Validates, expands and stores a sweep, and wakes the waiting claims (`POST /api/sweeps`
/// and `server --submit`).
pub async fn submit_sweep(state: &AppState, mut definition: SweepDefinition) -> ApiResult<Created> {
    let config = &state.config;
    let t = std::time::Instant::now();
    // Held until the sweep is stored: the expansion's memory counts against the budget.
    let _permit = state.expansions.take(&definition).await?;
    let expansion = expand(state, &definition).await?;
    let expand_s = t.elapsed().as_secs_f64();
    // Stored with the realisations it ran (the preset's when it named none).
    let realizations = definition.realization_count();
    definition.realizations = Some(realizations);
    let id = uuid::Uuid::new_v4().hyphenated().to_string();
    let sweep = NewSweep {
        id: id.clone(),
        definition,
        max_attempts: config.max_attempts,
        rates: rates(state).await?,
    };
    let t = std::time::Instant::now();
    let (submitted, estimate) = submit(&state.db, sweep, expansion.clone()).await?;
    state.work.notify_waiters();
    tracing::info!(sweep = %id, uplift_tests = expansion.uplifts.len(),
                   reused = submitted.reused.len(), expand_s, store_s = t.elapsed().as_secs_f64(),
                   "sweep submitted");
    Ok(Created {
        id,
        jobs: expansion.uplifts.len(),
        packing_jobs: expansion.packings.len(),
        reused: submitted.reused,
        estimate,
    })
}
