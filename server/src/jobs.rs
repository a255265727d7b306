//! The job store: submission of an expanded sweep, claims, heartbeats, completion, failure,
//! lease expiry and cancellation. Every state change goes through the single writer
//! connection, inside one transaction, and leaves a row in `job_events`.
//!
//! Job states: `waiting` (an uplift test whose packing is not ready), `queued`, `leased`,
//! `done`, `failed` (for good, error kept), `cancelled`.
//!
//! Lease rules:
//! - a claim is one atomic `UPDATE ... RETURNING` that increments the fencing token;
//! - a heartbeat, complete or fail must carry the token of the latest claim;
//! - an expired lease requeues the job (event `expired`), or fails it for good once
//!   `max_attempts` claims have been made;
//! - a second completion by the same lease is a `duplicate` (answered 200, stored once);
//!   a completion with an older token is `stale` (409), never stored.

use dem::{Scene, UpliftResult};
use sqlx::{Sqlite, SqliteConnection, Transaction};
use worker::protocol::{ClaimedJob, JobKind};

use crate::db::{now_ms, Db};
use crate::error::{ApiError, ApiResult};
use crate::sweep::{group_key, Expansion, SweepDefinition};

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
    let done_packings = done_jobs(db, "packing", &packing_hashes).await?;
    let done_uplifts = done_jobs(db, "uplift", &uplift_hashes).await?;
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
async fn done_jobs(
    db: &Db,
    kind: &str,
    hashes: &[&str],
) -> ApiResult<std::collections::HashMap<String, i64>> {
    let mut done = std::collections::HashMap::new();
    for chunk in hashes.chunks(500) {
        let marks = vec!["?"; chunk.len()].join(",");
        let sql = format!(
            "SELECT hash, id FROM jobs WHERE kind = ? AND state = 'done' AND hash IN ({marks})"
        );
        let mut q = sqlx::query_as::<_, (String, i64)>(&sql).bind(kind);
        for h in chunk {
            q = q.bind(*h);
        }
        done.extend(q.fetch_all(&db.reader).await?);
    }
    Ok(done)
}

async fn event(
    tx: &mut SqliteConnection,
    job_id: i64,
    event: &str,
    attempt: Option<i64>,
    token: Option<i64>,
    worker: Option<&str>,
    detail: Option<&str>,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO job_events (job_id, at_ms, event, attempt, token, worker, detail)
         VALUES (?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(job_id)
    .bind(now_ms())
    .bind(event)
    .bind(attempt)
    .bind(token)
    .bind(worker)
    .bind(detail)
    .execute(tx)
    .await?;
    Ok(())
}

/// Inserts the job if new; requeues it if an earlier sweep left it failed or cancelled.
/// Returns (job id, state before this submission or None when new).
#[allow(clippy::too_many_arguments)]
async fn upsert_job(
    tx: &mut Transaction<'_, Sqlite>,
    kind: JobKind,
    hash: &str,
    packing_hash: &str,
    payload: &str,
    initial_state: &str,
    max_attempts: i64,
    grain_steps: f64,
) -> Result<(i64, Option<String>), sqlx::Error> {
    let now = now_ms();
    let priority = match kind {
        JobKind::Packing => 0,
        JobKind::Uplift => 1,
    };
    let inserted: Option<(i64,)> = sqlx::query_as(
        "INSERT INTO jobs (kind, hash, packing_hash, payload, priority, state, max_attempts,
                           est_grain_steps, created_ms)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)
         ON CONFLICT (kind, hash) DO NOTHING
         RETURNING id",
    )
    .bind(kind.as_str())
    .bind(hash)
    .bind(packing_hash)
    .bind(payload)
    .bind(priority)
    .bind(initial_state)
    .bind(max_attempts)
    .bind(grain_steps)
    .bind(now)
    .fetch_optional(&mut **tx)
    .await?;
    if let Some((id,)) = inserted {
        return Ok((id, None));
    }
    let (id, state): (i64, String) =
        sqlx::query_as("SELECT id, state FROM jobs WHERE kind = ? AND hash = ?")
            .bind(kind.as_str())
            .bind(hash)
            .fetch_one(&mut **tx)
            .await?;
    match state.as_str() {
        "failed" | "cancelled" => {
            sqlx::query(
                "UPDATE jobs SET state = ?, attempts = 0, error = NULL, cancel_requested = 0,
                        finished_ms = NULL, max_attempts = ? WHERE id = ?",
            )
            .bind(initial_state)
            .bind(max_attempts)
            .bind(id)
            .execute(&mut **tx)
            .await?;
            event(&mut *tx, id, "resubmitted", None, None, None, None).await?;
        }
        "leased" => {
            sqlx::query("UPDATE jobs SET cancel_requested = 0 WHERE id = ?")
                .bind(id)
                .execute(&mut **tx)
                .await?;
        }
        _ => {}
    }
    Ok((id, Some(state)))
}

/// Stores a validated sweep and its jobs in one transaction. Jobs that exist already (same
/// content hash) are shared, not duplicated: finished uplift tests are reused as they are.
pub async fn submit(
    db: &Db,
    id: &str,
    def: &SweepDefinition,
    expansion: &Expansion,
    max_attempts: i64,
    grain_steps_per_core_second: f64,
) -> ApiResult<Submitted> {
    let mut tx = db.writer.begin().await?;
    let now = now_ms();
    let definition = serde_json::to_string(def).map_err(|e| ApiError::Internal(e.to_string()))?;
    sqlx::query(
        "INSERT INTO sweeps (id, name, definition, state, uplift_tests, reused, grain_steps,
                             core_seconds, created_ms)
         VALUES (?, ?, ?, 'active', ?, 0, 0, 0, ?)",
    )
    .bind(id)
    .bind(&def.name)
    .bind(&definition)
    .bind(expansion.uplifts.len() as i64)
    .bind(now)
    .execute(&mut *tx)
    .await?;

    let mut grain_steps = 0.0;
    let mut new_packings = 0;
    let mut packing_ready = std::collections::HashMap::new();
    for p in &expansion.packings {
        sqlx::query(
            "INSERT INTO packings (hash, params, dem_version, created_ms) VALUES (?, ?, ?, ?)
             ON CONFLICT (hash) DO NOTHING",
        )
        .bind(&p.hash)
        .bind(&p.params_json)
        .bind(dem::VERSION)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        let (job_id, before) = upsert_job(
            &mut tx,
            JobKind::Packing,
            &p.hash,
            &p.hash,
            &p.params_json,
            "queued",
            max_attempts,
            p.grain_steps,
        )
        .await?;
        let done = before.as_deref() == Some("done");
        if !done {
            grain_steps += p.grain_steps;
            new_packings += 1;
        }
        packing_ready.insert(p.hash.as_str(), done);
        sqlx::query(
            "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
             VALUES (?, ?, NULL, ?, ?)",
        )
        .bind(id)
        .bind(job_id)
        .bind(p.realization)
        .bind(done)
        .execute(&mut *tx)
        .await?;
    }
    let mut reused = Vec::new();
    for u in &expansion.uplifts {
        let ready = packing_ready
            .get(u.packing_hash.as_str())
            .copied()
            .unwrap_or(false);
        let (job_id, before) = upsert_job(
            &mut tx,
            JobKind::Uplift,
            &u.hash,
            &u.packing_hash,
            &u.scene_json,
            if ready { "queued" } else { "waiting" },
            max_attempts,
            u.grain_steps,
        )
        .await?;
        let done = before.as_deref() == Some("done");
        if done {
            reused.push(job_id);
        } else {
            grain_steps += u.grain_steps;
        }
        sqlx::query(
            "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
             VALUES (?, ?, ?, ?, ?)",
        )
        .bind(id)
        .bind(job_id)
        .bind(u.point)
        .bind(u.realization)
        .bind(done)
        .execute(&mut *tx)
        .await?;
    }
    sqlx::query("UPDATE sweeps SET reused = ?, grain_steps = ?, core_seconds = ? WHERE id = ?")
        .bind(reused.len() as i64)
        .bind(grain_steps)
        .bind(grain_steps / grain_steps_per_core_second)
        .bind(id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(Submitted {
        new_uplift_tests: expansion.uplifts.len() - reused.len(),
        reused,
        new_packings,
        grain_steps,
    })
}

/// Claims the next queued job for `worker` with one atomic statement, or returns None.
/// (The `job_claimed` trigger records the claim in `job_events`.)
pub async fn claim(db: &Db, worker: &str, lease_ms: i64) -> ApiResult<Option<ClaimedJob>> {
    let now = now_ms();
    let row: Option<(i64, String, String, String, String, i64, i64)> = sqlx::query_as(
        "UPDATE jobs SET state = 'leased', attempts = attempts + 1, token = token + 1,
                worker = ?1, lease_expires_ms = ?2 + ?3, started_ms = COALESCE(started_ms, ?2),
                progress = 0
         WHERE id = (SELECT id FROM jobs WHERE state = 'queued' ORDER BY priority, id LIMIT 1)
         RETURNING id, kind, hash, packing_hash, payload, token, attempts",
    )
    .bind(worker)
    .bind(now)
    .bind(lease_ms)
    .fetch_optional(&db.writer)
    .await?;
    let Some((id, kind, hash, packing_hash, payload, token, attempts)) = row else {
        return Ok(None);
    };
    let kind = if kind == "packing" {
        JobKind::Packing
    } else {
        JobKind::Uplift
    };
    let payload =
        serde_json::from_str(&payload).map_err(|e| ApiError::Internal(format!("job {id}: {e}")))?;
    Ok(Some(ClaimedJob {
        id,
        kind,
        hash,
        packing_hash,
        payload,
        token,
        attempt: attempts,
        lease_s: lease_ms as f64 / 1000.0,
    }))
}

/// The lease fields of a job.
#[derive(sqlx::FromRow)]
struct LeaseRow {
    kind: String,
    state: String,
    token: i64,
    attempts: i64,
    max_attempts: i64,
    cancel_requested: bool,
    packing_hash: String,
    payload: String,
    worker: Option<String>,
}

async fn lease_row(tx: &mut SqliteConnection, id: i64) -> ApiResult<LeaseRow> {
    sqlx::query_as::<_, LeaseRow>(
        "SELECT kind, state, token, attempts, max_attempts, cancel_requested, packing_hash,
                payload, worker
         FROM jobs WHERE id = ?",
    )
    .bind(id)
    .fetch_optional(&mut *tx)
    .await?
    .ok_or_else(|| ApiError::not_found("id", format!("no job {id}")))
}

/// Renews the lease; returns whether the worker should cancel.
pub async fn heartbeat(
    db: &Db,
    id: i64,
    token: i64,
    progress: f64,
    lease_ms: i64,
) -> ApiResult<bool> {
    let row: Option<(bool,)> = sqlx::query_as(
        "UPDATE jobs SET lease_expires_ms = ?, progress = ?
         WHERE id = ? AND token = ? AND state = 'leased'
         RETURNING cancel_requested",
    )
    .bind(now_ms() + lease_ms)
    .bind(progress.clamp(0.0, 1.0))
    .bind(id)
    .bind(token)
    .fetch_optional(&db.writer)
    .await?;
    match row {
        Some((cancel,)) => Ok(cancel),
        None => {
            let mut conn = db.reader.acquire().await?;
            lease_row(&mut conn, id).await?;
            Err(ApiError::conflict(
                "token",
                format!("job {id}: the lease with token {token} is no longer held"),
            ))
        }
    }
}

/// How a completion was taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Completion {
    /// Stored now.
    Accepted,
    /// The same lease completed before: nothing stored again.
    Duplicate,
}

/// Series as little-endian f32 triples (t, delta_y, F).
pub fn encode_series(s: &dem::uplift::Series) -> Vec<u8> {
    let mut out = Vec::with_capacity(s.len() * 12);
    for i in 0..s.len() {
        for v in [s.t[i], s.delta_y[i], s.f[i]] {
            out.extend_from_slice(&(v as f32).to_le_bytes());
        }
    }
    out
}

/// Inverse of [`encode_series`].
pub fn decode_series(bytes: &[u8]) -> dem::uplift::Series {
    let mut s = dem::uplift::Series::default();
    for c in bytes.chunks_exact(12) {
        let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]) as f64;
        s.t.push(f(0));
        s.delta_y.push(f(4));
        s.f.push(f(8));
    }
    s
}

/// Completes a job. `result` is required for uplift jobs; a packing job's data must have
/// been uploaded first.
pub async fn complete(
    db: &Db,
    id: i64,
    token: i64,
    result: Option<UpliftResult>,
) -> ApiResult<Completion> {
    // Fast path, the usual case: the current lease delivers an uplift result. The lease is
    // read on a reader; the INSERT re-checks it (same statement, so atomically) and the
    // `result_accepted` trigger marks the job done.
    if let Some(result) = &result {
        let mut conn = db.reader.acquire().await?;
        let row = lease_row(&mut conn, id).await?;
        drop(conn);
        if row.kind == "uplift"
            && row.token == token
            && matches!(row.state.as_str(), "leased" | "queued")
        {
            let scene: Scene = serde_json::from_str(&row.payload)
                .map_err(|e| ApiError::Internal(format!("job {id} scene: {e}")))?;
            let mut conn = db.writer.acquire().await?;
            if insert_result(&mut conn, id, token, row.worker.as_deref(), &scene, result).await? {
                return Ok(Completion::Accepted);
            }
        }
    }
    let mut tx = db.writer.begin().await?;
    let row = lease_row(&mut tx, id).await?;
    if row.state == "done" {
        let delivered: Option<(i64,)> = if row.kind == "uplift" {
            sqlx::query_as("SELECT token FROM results WHERE job_id = ?")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?
        } else {
            Some((row.token,))
        };
        if delivered.map(|d| d.0) == Some(token) {
            event(
                &mut tx,
                id,
                "duplicate",
                Some(row.attempts),
                Some(token),
                None,
                None,
            )
            .await?;
            tx.commit().await?;
            return Ok(Completion::Duplicate);
        }
        event(
            &mut tx,
            id,
            "stale",
            Some(row.attempts),
            Some(token),
            None,
            None,
        )
        .await?;
        tx.commit().await?;
        return Err(ApiError::conflict(
            "token",
            format!("job {id} was completed by another lease"),
        ));
    }
    // A result from the latest lease is good even if the lease just expired (nobody else
    // holds the job then); anything older is stale.
    let current = token == row.token && matches!(row.state.as_str(), "leased" | "queued");
    if !current {
        event(
            &mut tx,
            id,
            "stale",
            Some(row.attempts),
            Some(token),
            None,
            None,
        )
        .await?;
        tx.commit().await?;
        return Err(ApiError::conflict(
            "token",
            format!(
                "job {id}: token {token} is stale (job is {}, current token {})",
                row.state, row.token
            ),
        ));
    }
    let now = now_ms();
    if row.kind == "uplift" {
        let result = result.ok_or_else(|| {
            ApiError::bad_request("result", "an uplift job completes with its result")
        })?;
        let scene: Scene = serde_json::from_str(&row.payload)
            .map_err(|e| ApiError::Internal(format!("job {id} scene: {e}")))?;
        insert_result(&mut tx, id, token, row.worker.as_deref(), &scene, &result).await?;
        tx.commit().await?;
        return Ok(Completion::Accepted);
    }
    let ready: Option<(i64,)> =
        sqlx::query_as("SELECT 1 FROM packings WHERE hash = ? AND data IS NOT NULL")
            .bind(&row.packing_hash)
            .fetch_optional(&mut *tx)
            .await?;
    if ready.is_none() {
        return Err(ApiError::conflict(
            "result",
            "upload the packing with PUT /api/packings/{hash} before completing",
        ));
    }
    sqlx::query("UPDATE jobs SET state = 'queued' WHERE packing_hash = ? AND state = 'waiting'")
        .bind(&row.packing_hash)
        .execute(&mut *tx)
        .await?;
    sqlx::query(
        "UPDATE jobs SET state = 'done', progress = 1, finished_ms = ?, lease_expires_ms = NULL
         WHERE id = ?",
    )
    .bind(now)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    event(
        &mut tx,
        id,
        "done",
        Some(row.attempts),
        Some(token),
        row.worker.as_deref(),
        None,
    )
    .await?;
    tx.commit().await?;
    Ok(Completion::Accepted)
}

/// Stores a result if `token` is still the job's current lease (leased, or expired and not
/// yet re-claimed); the `result_accepted` trigger then marks the job done. Returns whether
/// it was stored.
async fn insert_result(
    tx: &mut SqliteConnection,
    id: i64,
    token: i64,
    worker: Option<&str>,
    s: &Scene,
    r: &UpliftResult,
) -> Result<bool, sqlx::Error> {
    let mut summary = r.clone();
    summary.series = Default::default();
    let summary = serde_json::to_string(&summary).unwrap_or_default();
    let done = sqlx::query(
        "INSERT INTO results (job_id, token, worker, group_key,
            plate_width, depth_ratio, width_ratio, clearance_ratio, youngs_modulus, restitution,
            friction, polydispersity, v_inf, tau, dt_fraction, seed, stop_displacement,
            f0, t_peak, delta_y_peak, f_post, f_s, m_h, n_gamma, t_w, rho, plate_grains,
            plate_mass, f_initial, steps, dt, grains, max_overlap, wall_s, result, series_len,
            series, finished_ms)
         SELECT ?, ?, ?, ?,  ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?,
                ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?
         WHERE EXISTS (SELECT 1 FROM jobs WHERE id = ? AND token = ? AND kind = 'uplift'
                       AND state IN ('leased', 'queued'))",
    )
    .bind(id)
    .bind(token)
    .bind(worker)
    .bind(group_key(s))
    .bind(s.plate_width)
    .bind(s.depth_ratio)
    .bind(s.width_ratio)
    .bind(s.clearance_ratio)
    .bind(s.youngs_modulus)
    .bind(s.restitution)
    .bind(s.friction)
    .bind(s.polydispersity)
    .bind(s.v_inf)
    .bind(s.tau)
    .bind(s.dt_fraction)
    .bind(s.seed as i64)
    .bind(s.stop_displacement)
    .bind(r.f0)
    .bind(r.t_peak)
    .bind(r.delta_y_peak)
    .bind(r.f_post)
    .bind(r.f_s)
    .bind(r.m_h)
    .bind(r.n_gamma)
    .bind(r.t_w)
    .bind(r.rho)
    .bind(r.plate.grains as i64)
    .bind(r.plate.mass)
    .bind(r.f_initial)
    .bind(r.steps as i64)
    .bind(r.dt)
    .bind(r.grains as i64)
    .bind(r.max_overlap)
    .bind(r.wall_s)
    .bind(summary)
    .bind(r.series.len() as i64)
    .bind(encode_series(&r.series))
    .bind(now_ms())
    .bind(id)
    .bind(token)
    .execute(tx)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Fails every uplift test waiting for a packing that failed for good.
async fn fail_dependents(
    tx: &mut SqliteConnection,
    packing_hash: &str,
    error: &str,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "UPDATE jobs SET state = 'failed', error = ?, finished_ms = ?
         WHERE packing_hash = ? AND kind = 'uplift' AND state = 'waiting'",
    )
    .bind(format!("packing failed: {error}"))
    .bind(now_ms())
    .bind(packing_hash)
    .execute(tx)
    .await?;
    Ok(())
}

/// A worker reports a failure (or hands the job back with `release`). Returns the new state.
pub async fn fail(db: &Db, id: i64, token: i64, error: &str, release: bool) -> ApiResult<String> {
    let mut tx = db.writer.begin().await?;
    let row = lease_row(&mut tx, id).await?;
    if row.state != "leased" || row.token != token {
        return Err(ApiError::conflict(
            "token",
            format!("job {id}: the lease with token {token} is no longer held"),
        ));
    }
    let (state, ev) = if row.cancel_requested {
        ("cancelled", "cancelled")
    } else if release {
        ("queued", "released")
    } else if row.attempts >= row.max_attempts {
        ("failed", "failed")
    } else {
        ("queued", "retry")
    };
    let finished = matches!(state, "cancelled" | "failed").then(now_ms);
    sqlx::query(
        "UPDATE jobs SET state = ?, error = ?, worker = NULL, lease_expires_ms = NULL,
                finished_ms = ?, attempts = attempts - ?
         WHERE id = ?",
    )
    .bind(state)
    .bind(error)
    .bind(finished)
    .bind(i64::from(release && state == "queued"))
    .bind(id)
    .execute(&mut *tx)
    .await?;
    if state == "failed" && row.kind == "packing" {
        fail_dependents(&mut tx, &row.packing_hash, error).await?;
    }
    event(
        &mut tx,
        id,
        ev,
        Some(row.attempts),
        Some(token),
        row.worker.as_deref(),
        Some(error),
    )
    .await?;
    tx.commit().await?;
    Ok(state.to_string())
}

/// id, kind, new state, attempts, token, last worker, packing hash of an expired lease.
type ExpiredRow = (i64, String, String, i64, i64, Option<String>, String);

/// Requeues (or fails for good, or cancels) every job whose lease has expired. Returns how
/// many jobs went back to the queue.
pub async fn reap_expired(db: &Db) -> ApiResult<usize> {
    let mut tx = db.writer.begin().await?;
    let now = now_ms();
    let rows: Vec<ExpiredRow> = sqlx::query_as(
        "UPDATE jobs SET
            state = CASE WHEN cancel_requested THEN 'cancelled'
                         WHEN attempts >= max_attempts THEN 'failed'
                         ELSE 'queued' END,
            error = CASE WHEN attempts >= max_attempts
                         THEN 'lease expired on attempt ' || attempts || ' of ' || max_attempts
                         ELSE error END,
            finished_ms = CASE WHEN cancel_requested OR attempts >= max_attempts THEN ?1
                               ELSE NULL END,
            expirations = expirations + 1, lease_expires_ms = NULL
         WHERE state = 'leased' AND lease_expires_ms < ?1
         RETURNING id, kind, state, attempts, token, worker, packing_hash",
    )
    .bind(now)
    .fetch_all(&mut *tx)
    .await?;
    let mut requeued = 0;
    for (id, kind, state, attempts, token, worker, packing_hash) in &rows {
        event(
            &mut tx,
            *id,
            "expired",
            Some(*attempts),
            Some(*token),
            worker.as_deref(),
            Some(state),
        )
        .await?;
        if state == "failed" && kind == "packing" {
            fail_dependents(&mut tx, packing_hash, "lease expired too often").await?;
        }
        if state == "queued" {
            requeued += 1;
        }
    }
    tx.commit().await?;
    if !rows.is_empty() {
        tracing::warn!(expired = rows.len(), requeued, "leases expired");
    }
    Ok(requeued)
}

/// Cancels a sweep: its queued and waiting jobs that serve no other active sweep are
/// cancelled, leased ones are told to stop at their next heartbeat. Finished results stay.
pub async fn cancel_sweep(db: &Db, id: &str) -> ApiResult<()> {
    let mut tx = db.writer.begin().await?;
    let state: Option<(String,)> = sqlx::query_as("SELECT state FROM sweeps WHERE id = ?")
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
    match state {
        None => return Err(ApiError::not_found("id", format!("no sweep {id}"))),
        Some((s,)) if s != "active" => {
            return Err(ApiError::conflict(
                "id",
                format!("sweep {id} is already {s}"),
            ))
        }
        Some(_) => {}
    }
    let now = now_ms();
    sqlx::query("UPDATE sweeps SET state = 'cancelled', finished_ms = ? WHERE id = ?")
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
    let only_here = "id IN (SELECT job_id FROM sweep_jobs WHERE sweep_id = ?1)
         AND NOT EXISTS (SELECT 1 FROM sweep_jobs o JOIN sweeps s ON s.id = o.sweep_id
                         WHERE o.job_id = jobs.id AND s.state = 'active')";
    sqlx::query(&format!(
        "UPDATE jobs SET state = 'cancelled', finished_ms = ?2
         WHERE state IN ('waiting', 'queued') AND {only_here}"
    ))
    .bind(id)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    sqlx::query(&format!(
        "UPDATE jobs SET cancel_requested = 1 WHERE state = 'leased' AND {only_here}"
    ))
    .bind(id)
    .execute(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_round_trips_as_f32() {
        let s = dem::uplift::Series {
            t: vec![0.0, 0.5],
            delta_y: vec![0.0, 0.25],
            f: vec![-3.0, 40.125],
        };
        let bytes = encode_series(&s);
        assert_eq!(bytes.len(), 24);
        assert_eq!(decode_series(&bytes), s);
    }
}
