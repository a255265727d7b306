//! Submitting a sweep: validation and expansion off the async threads ([`submit_sweep`],
//! [`estimate`]), then storing it: its row, its packings and jobs (shared with earlier sweeps when their
//! content hashes agree), and which jobs serve it. The writes run on the job writer thread
//! ([`Db::write`]), in one call, so the sweep appears whole or not at all and the job
//! writer stays the only writer of `jobs` and `job_events`; [`dry_run`] only reads.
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
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};
use crate::sweep::{self, Expansion, SweepDefinition};
use crate::AppState;

/// Result of a submission.
#[derive(Clone, Debug)]
pub struct Submitted {
    /// Uplift tests already finished before this sweep (their job ids).
    pub reused: Vec<i64>,
    /// Uplift tests that will run.
    pub new_uplift_tests: usize,
    /// Packings that will be prepared.
    pub new_packings: usize,
    /// Estimated grain-steps of the new work.
    pub grain_steps: f64,
}

/// What [`submit`] would find, without storing anything: the uplift tests and packings
/// already done (reused) and the grain-steps of the rest. `reused` holds the job ids.
pub async fn dry_run(db: &Db, expansion: &Expansion) -> ApiResult<Submitted> {
    let packing_hashes: Vec<&str> = expansion.packings.iter().map(|p| p.hash.as_str()).collect();
    let uplift_hashes: Vec<&str> = expansion.uplifts.iter().map(|u| u.hash.as_str()).collect();
    let done_packings = done_jobs(db, JobKind::Packing, &packing_hashes).await?;
    let done_uplifts = done_jobs(db, JobKind::Uplift, &uplift_hashes).await?;
    let mut grain_steps = 0.0;
    let mut new_packings = 0;
    for p in &expansion.packings {
        if !done_packings.contains_key(p.hash.as_str()) {
            grain_steps += p.grain_steps;
            new_packings += 1;
        }
    }
    let mut reused = Vec::new();
    for u in &expansion.uplifts {
        match done_uplifts.get(u.hash.as_str()) {
            Some(&id) => reused.push(id),
            None => grain_steps += u.grain_steps,
        }
    }
    Ok(Submitted {
        new_uplift_tests: expansion.uplifts.len() - reused.len(),
        reused,
        new_packings,
        grain_steps,
    })
}

/// Ids of the done jobs of one kind among `hashes`, by hash (queried in chunks so the
/// statement stays under SQLite's parameter limit).
async fn done_jobs(db: &Db, kind: JobKind, hashes: &[&str]) -> ApiResult<HashMap<String, i64>> {
    let mut done = HashMap::new();
    for chunk in hashes.chunks(500) {
        let marks = vec!["?"; chunk.len()].join(",");
        let sql = format!(
            "SELECT hash, id FROM jobs WHERE kind = ? AND state = 'done' AND hash IN ({marks})"
        );
        let mut q = sqlx::query_as::<_, (String, i64)>(&sql).bind(kind.as_str());
        for h in chunk {
            q = q.bind(*h);
        }
        done.extend(q.fetch_all(&db.reader).await?);
    }
    Ok(done)
}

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
}

/// Claim order of a kind: lower first (packings before the uplift tests that wait for them).
fn priority(kind: JobKind) -> i64 {
    match kind {
        JobKind::Packing => 0,
        JobKind::Uplift => 1,
    }
}

/// Inserts the job if new; requeues it if an earlier sweep left it failed or cancelled.
/// Returns (job id, state before this submission or None when new).
fn upsert_job(
    conn: &Connection,
    job: &NewJob<'_>,
    max_attempts: i64,
) -> rusqlite::Result<(i64, Option<String>)> {
    let inserted: Option<i64> = conn
        .prepare_cached(
            "INSERT INTO jobs (kind, hash, packing_hash, payload, priority, state, max_attempts,
                               est_grain_steps, created_ms)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)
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
                now_ms()
            ],
            |r| r.get(0),
        )
        .optional()?;
    if let Some(id) = inserted {
        return Ok((id, None));
    }
    let (id, state): (i64, String) = conn
        .prepare_cached("SELECT id, state FROM jobs WHERE kind = ? AND hash = ?")?
        .query_row(params![job.kind.as_str(), job.hash], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })?;
    match state.as_str() {
        "failed" | "cancelled" => {
            conn.prepare_cached(
                "UPDATE jobs SET state = ?, attempts = 0, error = NULL, cancel_requested = 0,
                        finished_ms = NULL, max_attempts = ? WHERE id = ?",
            )?
            .execute(params![job.initial_state, max_attempts, id])?;
            events::record(conn, id, JobEvent::Resubmitted, Lease::default(), None)?;
        }
        "leased" => {
            conn.prepare_cached("UPDATE jobs SET cancel_requested = 0 WHERE id = ?")?
                .execute([id])?;
        }
        _ => {}
    }
    Ok((id, Some(state)))
}

/// What [`submit`] stores besides the expansion.
pub struct NewSweep {
    /// Sweep id (UUID, hyphenated).
    pub id: String,
    /// The definition as submitted.
    pub definition: SweepDefinition,
    /// Claims after which a failure or expiry is final.
    pub max_attempts: i64,
    /// The rate of the core-second estimate [grain-steps per core-second].
    pub grain_steps_per_core_second: f64,
}

/// Stores a validated sweep and its jobs in one call of the job writer. Jobs that exist
/// already (same content hash) are shared, not duplicated: finished uplift tests are reused
/// as they are.
pub async fn submit(db: &Db, sweep: NewSweep, expansion: Arc<Expansion>) -> ApiResult<Submitted> {
    let definition =
        serde_json::to_string(&sweep.definition).map_err(|e| ApiError::Internal(e.to_string()))?;
    db.write(move |conn| store(conn, &sweep, &definition, &expansion).map(Ok))
        .await
}

fn store(
    conn: &Connection,
    sweep: &NewSweep,
    definition: &str,
    expansion: &Expansion,
) -> rusqlite::Result<Submitted> {
    let id = sweep.id.as_str();
    let now = now_ms();
    conn.prepare_cached(
        "INSERT INTO sweeps (id, name, definition, state, uplift_tests, reused, grain_steps,
                             core_seconds, created_ms)
         VALUES (?, ?, ?, 'active', ?, 0, 0, 0, ?)",
    )?
    .execute(params![
        id,
        sweep.definition.name,
        definition,
        expansion.uplifts.len() as i64,
        now
    ])?;
    let mut member = conn.prepare_cached(
        "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
         VALUES (?, ?, ?, ?, ?)",
    )?;
    let mut grain_steps = 0.0;
    let mut new_packings = 0;
    let mut packing_ready = HashMap::new();
    for p in &expansion.packings {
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
            initial_state: "queued",
            grain_steps: p.grain_steps,
        };
        let (job_id, before) = upsert_job(conn, &job, sweep.max_attempts)?;
        let done = before.as_deref() == Some("done");
        if !done {
            grain_steps += p.grain_steps;
            new_packings += 1;
        }
        packing_ready.insert(p.hash.as_str(), done);
        member.execute(params![id, job_id, None::<i64>, p.realization, done])?;
    }
    let mut reused = Vec::new();
    for u in &expansion.uplifts {
        let ready = packing_ready
            .get(u.packing_hash.as_str())
            .copied()
            .unwrap_or(false);
        let job = NewJob {
            kind: JobKind::Uplift,
            hash: &u.hash,
            packing_hash: &u.packing_hash,
            payload: &u.scene_json,
            initial_state: if ready { "queued" } else { "waiting" },
            grain_steps: u.grain_steps,
        };
        let (job_id, before) = upsert_job(conn, &job, sweep.max_attempts)?;
        let done = before.as_deref() == Some("done");
        if done {
            reused.push(job_id);
        } else {
            grain_steps += u.grain_steps;
        }
        member.execute(params![id, job_id, u.point, u.realization, done])?;
    }
    conn.prepare_cached(
        "UPDATE sweeps SET reused = ?, grain_steps = ?, core_seconds = ? WHERE id = ?",
    )?
    .execute(params![
        reused.len() as i64,
        grain_steps,
        grain_steps / sweep.grain_steps_per_core_second,
        id
    ])?;
    Ok(Submitted {
        new_uplift_tests: expansion.uplifts.len() - reused.len(),
        reused,
        new_packings,
        grain_steps,
    })
}

/// What a sweep will cost.
#[derive(Debug, Serialize, ToSchema)]
pub struct Estimate {
    /// Uplift tests of the sweep (grid product x realizations).
    pub uplift_tests: usize,
    /// Of those, already finished by earlier sweeps and reused.
    pub reused_uplift_tests: usize,
    /// Uplift tests that will run.
    pub new_uplift_tests: usize,
    /// Packings the sweep uses, and how many must be prepared.
    pub packings: usize,
    pub new_packings: usize,
    /// Estimated grain-steps of the new work (packings and uplift tests).
    pub grain_steps: f64,
    /// grain_steps at `grain_steps_per_core_second` [core s].
    pub core_seconds: f64,
    /// The rate used (a `dem bench --threads 1` figure).
    pub grain_steps_per_core_second: f64,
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

/// Validates and expands a definition off the async threads.
async fn expand(state: &AppState, def: &SweepDefinition) -> ApiResult<Arc<Expansion>> {
    let def = def.clone();
    let max_jobs = state.config.max_jobs;
    tokio::task::spawn_blocking(move || sweep::expand(&def, &dem::Limits::default(), max_jobs))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
        .map(Arc::new)
}

fn estimate_of(state: &AppState, expansion: &Expansion, submitted: &Submitted) -> Estimate {
    let rate = state.config.grain_steps_per_core_second;
    Estimate {
        uplift_tests: expansion.uplifts.len(),
        reused_uplift_tests: submitted.reused.len(),
        new_uplift_tests: submitted.new_uplift_tests,
        packings: expansion.packings.len(),
        new_packings: submitted.new_packings,
        grain_steps: submitted.grain_steps,
        core_seconds: submitted.grain_steps / rate,
        grain_steps_per_core_second: rate,
    }
}

/// Validates, expands and stores a sweep, and wakes the waiting claims (`POST /api/sweeps`
/// and `server --submit`).
pub async fn submit_sweep(state: &AppState, definition: SweepDefinition) -> ApiResult<Created> {
    let config = &state.config;
    let expansion = expand(state, &definition).await?;
    let id = uuid::Uuid::new_v4().hyphenated().to_string();
    let sweep = NewSweep {
        id: id.clone(),
        definition,
        max_attempts: config.max_attempts,
        grain_steps_per_core_second: config.grain_steps_per_core_second,
    };
    let submitted = submit(&state.db, sweep, expansion.clone()).await?;
    state.work.notify_waiters();
    tracing::info!(sweep = %id, uplift_tests = expansion.uplifts.len(),
                   reused = submitted.reused.len(), "sweep submitted");
    let estimate = estimate_of(state, &expansion, &submitted);
    Ok(Created {
        id,
        jobs: expansion.uplifts.len(),
        packing_jobs: expansion.packings.len(),
        reused: submitted.reused,
        estimate,
    })
}

/// The estimate a submission of `definition` would answer, with the same validation, but
/// nothing stored (`POST /api/sweeps/estimate`).
pub async fn estimate(state: &AppState, definition: &SweepDefinition) -> ApiResult<Estimate> {
    let expansion = expand(state, definition).await?;
    let submitted = dry_run(&state.db, &expansion).await?;
    Ok(estimate_of(state, &expansion, &submitted))
}
