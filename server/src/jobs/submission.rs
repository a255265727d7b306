//! Submitting a sweep ([`submit_sweep`]): validation and expansion off the async threads
//! (shared with the estimate, [`crate::analysis::estimate`]), then storing it: its row, its packings and jobs (shared with earlier sweeps when their
//! content hashes agree), and which jobs serve it. The writes run on the job writer thread
//! ([`Db::write`]), in chunks of [`SUBMIT_CHUNK`] jobs so that the lease path never waits
//! long behind a large sweep; the sweep stays hidden until its last chunk (see [`submit`]),
//! so it appears whole or not at all, and the job writer stays the only writer of `jobs`
//! and `job_events`. The rows of one chunk are [`jobs`]'s; removing a submission that did
//! not finish is [`removal`]'s.
//!
//! Jobs that exist already are reused: finished uplift tests as they are, failed or
//! cancelled ones requeued (event `resubmitted`), a leased one kept running.

use std::collections::HashMap;
use std::sync::Arc;

use rusqlite::params;
use serde::Serialize;
use utoipa::ToSchema;

use crate::analysis::estimate::{expand, rates, Estimate, Submitted};
use crate::analysis::rates::Rates;
use crate::definition::{Realizations, SweepDefinition};
use crate::error::{ApiError, ApiResult};
use crate::jobs::expansion::Expansion;
use crate::store::{now_ms, Db};
use crate::AppState;

mod jobs;
mod removal;

use jobs::{store_packings, store_uplifts, Chunk};
use removal::abandon_until_done;
pub use removal::{abandon, recover};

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
                store_uplifts(conn, &id, uplifts, &staged, max_attempts, None).map(Ok)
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
    let estimate = Estimate::new(&expansion, &submitted, &sweep.rates)
        .with_precision(db, &sweep.definition, &expansion)
        .await?;
    let requires = serde_json::to_string(&expansion.requires)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let settings = serde_json::to_string(&expansion.settings)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let estimate_json =
        serde_json::to_string(&estimate).map_err(|e| ApiError::Internal(e.to_string()))?;
    let core_seconds = estimate.core_seconds;
    {
        let (id, expansion) = (id.clone(), expansion.clone());
        db.write(move |conn| {
            if let Some(plan) = &expansion.precision {
                crate::analysis::precision::store_units(conn, &id, plan)?;
            }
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

/// Queues one staged job: a packing job at once, an uplift test when its packing is done
/// (otherwise the packing's completion does).
const QUEUE_STAGED: &str = "UPDATE jobs SET state = 'queued'
     WHERE id = ? AND state = 'waiting'
       AND (kind = 'packing' OR EXISTS (
            SELECT 1 FROM jobs p WHERE p.kind = 'packing'
              AND p.hash = jobs.packing_hash AND p.state = 'done'))";

/// Adds the jobs of `expansion` to the stored sweep `sweep_id` within the caller's
/// transaction (a precision sweep's added seeds: a few hundred jobs at most, so one call of
/// the job writer): packings, uplift tests (new ones at `priority`), their memberships, the
/// staged jobs queued as [`release`] would, and the sweep's count of uplift tests. Returns
/// the uplift tests added.
pub(crate) fn store_added(
    conn: &rusqlite::Connection,
    sweep_id: &str,
    expansion: &Expansion,
    max_attempts: i64,
    priority: i64,
) -> rusqlite::Result<usize> {
    let mut total = store_packings(conn, sweep_id, &expansion.packings, max_attempts)?;
    let staged: HashMap<String, bool> = total.packings.iter().cloned().collect();
    let uplifts = store_uplifts(
        conn,
        sweep_id,
        &expansion.uplifts,
        &staged,
        max_attempts,
        Some(priority),
    )?;
    total.add(uplifts);
    let mut queue = conn.prepare_cached(QUEUE_STAGED)?;
    for id in &total.staged {
        queue.execute([id])?;
    }
    conn.prepare_cached("UPDATE sweeps SET uplift_tests = uplift_tests + ? WHERE id = ?")?
        .execute(params![expansion.uplifts.len() as i64, sweep_id])?;
    Ok(expansion.uplifts.len())
}

/// Queues the staged jobs of a stored sweep, [`SUBMIT_CHUNK`] per call: a packing job at
/// once, an uplift test when its packing is done (otherwise the packing's completion does).
async fn release(db: &Db, ids: Vec<i64>) -> ApiResult<()> {
    let ids = Arc::new(ids);
    for start in (0..ids.len()).step_by(SUBMIT_CHUNK) {
        let ids = ids.clone();
        db.write_bulk(move |conn| {
            let mut stmt = conn.prepare_cached(QUEUE_STAGED)?;
            for id in &ids[start..(start + SUBMIT_CHUNK).min(ids.len())] {
                stmt.execute([id])?;
            }
            Ok(Ok(()))
        })
        .await?;
    }
    Ok(())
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
    if !matches!(definition.realizations, Some(Realizations::Range { .. })) {
        definition.realizations = Some(Realizations::Count(definition.realization_count()));
    }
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
