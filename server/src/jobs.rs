//! The job store: submission of an expanded sweep, claims, heartbeats, completion, failure,
//! lease expiry and cancellation. Every state change of the lease path runs on the job writer
//! thread ([`Db::write`]), atomically, and leaves a row in `job_events`; submission uses the
//! sqlx writer connection, in one transaction.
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
use protocol::{ClaimedJob, Completion, JobKind, Work};
use rusqlite::{params, Connection, OptionalExtension};
use sqlx::{Sqlite, SqliteConnection, Transaction};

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

async fn sqlx_event(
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
            sqlx_event(&mut *tx, id, "resubmitted", None, None, None, None).await?;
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

/// The columns a claim returns.
type ClaimRow = (i64, String, String, String, String, i64, i64, f64);

/// The atomic claim: one `UPDATE ... RETURNING` that increments the fencing token (the
/// `job_claimed` trigger records the claim in `job_events`). With `max_grain_steps` (a
/// deadline-aware claim) only a job whose estimate is at most that is taken.
fn claim_on(
    conn: &Connection,
    worker: &str,
    lease_ms: i64,
    max_grain_steps: Option<f64>,
) -> rusqlite::Result<Option<ClaimRow>> {
    conn.prepare_cached(
        "UPDATE jobs SET state = 'leased', attempts = attempts + 1, token = token + 1,
                worker = ?1, lease_expires_ms = ?2 + ?3, started_ms = COALESCE(started_ms, ?2),
                progress = 0
         WHERE id = (SELECT id FROM jobs WHERE state = 'queued'
                       AND (?4 IS NULL OR est_grain_steps <= ?4)
                     ORDER BY priority, id LIMIT 1)
         RETURNING id, kind, hash, packing_hash, payload, token, attempts, est_grain_steps",
    )?
    .query_row(params![worker, now_ms(), lease_ms, max_grain_steps], |r| {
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
    })
    .optional()
}

fn claimed_job(row: ClaimRow, lease_ms: i64) -> ApiResult<ClaimedJob> {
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
    })
}

/// Claims the next queued job for `worker` with one atomic statement, or returns None. With
/// `max_grain_steps`, only a job estimated at most that many grain-steps.
pub async fn claim(
    db: &Db,
    worker: &str,
    lease_ms: i64,
    max_grain_steps: Option<f64>,
) -> ApiResult<Option<ClaimedJob>> {
    let worker = worker.to_string();
    let row = db
        .write(move |conn| Ok(Ok(claim_on(conn, &worker, lease_ms, max_grain_steps)?)))
        .await?;
    row.map(|row| claimed_job(row, lease_ms)).transpose()
}

/// The lease fields of a job.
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

fn lease_row(conn: &Connection, id: i64) -> rusqlite::Result<Option<LeaseRow>> {
    conn.prepare_cached(
        "SELECT kind, state, token, attempts, max_attempts, cancel_requested, packing_hash,
                payload, worker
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
            payload: r.get(7)?,
            worker: r.get(8)?,
        })
    })
    .optional()
}

fn no_job(id: i64) -> ApiError {
    ApiError::not_found("id", format!("no job {id}"))
}

#[allow(clippy::too_many_arguments)]
fn event(
    conn: &Connection,
    job_id: i64,
    event: &str,
    attempt: Option<i64>,
    token: Option<i64>,
    worker: Option<&str>,
    detail: Option<&str>,
) -> rusqlite::Result<()> {
    conn.prepare_cached(
        "INSERT INTO job_events (job_id, at_ms, event, attempt, token, worker, detail)
         VALUES (?, ?, ?, ?, ?, ?, ?)",
    )?
    .execute(params![
        job_id,
        now_ms(),
        event,
        attempt,
        token,
        worker,
        detail
    ])?;
    Ok(())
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
        Ok(match row {
            Some(cancel) => Ok(cancel),
            None if lease_row(conn, id)?.is_none() => Err(no_job(id)),
            None => Err(ApiError::conflict(
                "token",
                format!("job {id}: the lease with token {token} is no longer held"),
            )),
        })
    })
    .await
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

/// An uplift result ready to store: what can be computed off the writer thread is.
struct PreparedResult {
    result: UpliftResult,
    /// The result as JSON, series and snapshot left out.
    summary: String,
    series: Vec<u8>,
    /// `stop_reason` as its JSON name (displacement, time, after_peak).
    stop_reason: String,
    /// The warnings as a JSON array, None when there is none.
    warnings: Option<String>,
    /// The snapshot at t_peak as JSON, when the scene asked for one.
    snapshot: Option<String>,
}

impl PreparedResult {
    fn new(mut result: UpliftResult) -> Self {
        let series = encode_series(&result.series);
        let samples = std::mem::take(&mut result.series);
        // The snapshot (hundreds of KB) has a column of its own, like the series.
        let snapshot = result
            .snapshot
            .take()
            .map(|s| serde_json::to_string(&s).unwrap_or_default());
        let summary = serde_json::to_string(&result).unwrap_or_default();
        result.series = samples;
        let stop_reason = serde_json::to_value(result.stop_reason)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        let warnings = (!result.warnings.is_empty())
            .then(|| serde_json::to_string(&result.warnings).unwrap_or_default());
        PreparedResult {
            result,
            summary,
            series,
            stop_reason,
            warnings,
            snapshot,
        }
    }
}

/// Completes a job. `result` is required for uplift jobs; a packing job's data must have
/// been uploaded first.
pub async fn complete(
    db: &Db,
    id: i64,
    token: i64,
    result: Option<UpliftResult>,
) -> ApiResult<Completion> {
    Ok(complete_and_claim(db, id, token, result, None).await?.0)
}

/// [`complete`], then, when the completion is accepted or a duplicate and `next` names a
/// worker, a claim of the next queued job for it (never waiting), in the same transaction.
pub async fn complete_and_claim(
    db: &Db,
    id: i64,
    token: i64,
    result: Option<UpliftResult>,
    next: Option<(String, i64)>,
) -> ApiResult<(Completion, Option<ClaimedJob>)> {
    let prepared = result.map(PreparedResult::new);
    let lease_ms = next.as_ref().map_or(0, |n| n.1);
    let (completion, row) = db
        .write(move |conn| {
            let completion = match complete_on(conn, id, token, prepared.as_ref())? {
                Ok(c) => c,
                Err(e) => return Ok(Err(e)),
            };
            let row = match &next {
                Some((worker, lease_ms)) => claim_on(conn, worker, *lease_ms, None)?,
                None => None,
            };
            Ok(Ok((completion, row)))
        })
        .await?;
    let next = row.map(|row| claimed_job(row, lease_ms)).transpose()?;
    Ok((completion, next))
}

fn complete_on(
    conn: &Connection,
    id: i64,
    token: i64,
    result: Option<&PreparedResult>,
) -> rusqlite::Result<ApiResult<Completion>> {
    let Some(row) = lease_row(conn, id)? else {
        return Ok(Err(no_job(id)));
    };
    if row.state == "done" {
        let delivered: Option<i64> = if row.kind == "uplift" {
            conn.prepare_cached("SELECT token FROM results WHERE job_id = ?")?
                .query_row([id], |r| r.get(0))
                .optional()?
        } else {
            Some(row.token)
        };
        if delivered == Some(token) {
            event(
                conn,
                id,
                "duplicate",
                Some(row.attempts),
                Some(token),
                None,
                None,
            )?;
            return Ok(Ok(Completion::Duplicate));
        }
        event(
            conn,
            id,
            "stale",
            Some(row.attempts),
            Some(token),
            None,
            None,
        )?;
        return Ok(Err(ApiError::conflict(
            "token",
            format!("job {id} was completed by another lease"),
        )));
    }
    // A result from the latest lease is good even if the lease just expired (nobody else
    // holds the job then); anything older is stale.
    let current = token == row.token && matches!(row.state.as_str(), "leased" | "queued");
    if !current {
        event(
            conn,
            id,
            "stale",
            Some(row.attempts),
            Some(token),
            None,
            None,
        )?;
        return Ok(Err(ApiError::conflict(
            "token",
            format!(
                "job {id}: token {token} is stale (job is {}, current token {})",
                row.state, row.token
            ),
        )));
    }
    if row.kind == "uplift" {
        let Some(result) = result else {
            return Ok(Err(ApiError::bad_request(
                "result",
                "an uplift job completes with its result",
            )));
        };
        let scene: Scene = match serde_json::from_str(&row.payload) {
            Ok(s) => s,
            Err(e) => return Ok(Err(ApiError::Internal(format!("job {id} scene: {e}")))),
        };
        if !insert_result(conn, id, token, row.worker.as_deref(), &scene, result)? {
            return Ok(Err(ApiError::Internal(format!(
                "job {id}: the guarded result insert found no current lease"
            ))));
        }
        return Ok(Ok(Completion::Accepted));
    }
    let ready: Option<i64> = conn
        .prepare_cached("SELECT 1 FROM packings WHERE hash = ? AND data IS NOT NULL")?
        .query_row([&row.packing_hash], |r| r.get(0))
        .optional()?;
    if ready.is_none() {
        return Ok(Err(ApiError::conflict(
            "result",
            "upload the packing with PUT /api/packings/{hash} before completing",
        )));
    }
    conn.prepare_cached(
        "UPDATE jobs SET state = 'queued' WHERE packing_hash = ? AND state = 'waiting'",
    )?
    .execute([&row.packing_hash])?;
    conn.prepare_cached(
        "UPDATE jobs SET state = 'done', progress = 1, finished_ms = ?, lease_expires_ms = NULL
         WHERE id = ?",
    )?
    .execute(params![now_ms(), id])?;
    event(
        conn,
        id,
        "done",
        Some(row.attempts),
        Some(token),
        row.worker.as_deref(),
        None,
    )?;
    Ok(Ok(Completion::Accepted))
}

/// Stores a result if `token` is still the job's current lease (leased, or expired and not
/// yet re-claimed); the `result_accepted` trigger then marks the job done. Returns whether
/// it was stored.
fn insert_result(
    conn: &Connection,
    id: i64,
    token: i64,
    worker: Option<&str>,
    s: &Scene,
    p: &PreparedResult,
) -> rusqlite::Result<bool> {
    let r = &p.result;
    let n = conn
        .prepare_cached(
            "INSERT INTO results (job_id, token, worker, group_key,
            plate_width, depth_ratio, width_ratio, clearance_ratio, youngs_modulus, restitution,
            friction, polydispersity, v_inf, tau, dt_fraction, seed, stop_displacement,
            f0, t_peak, delta_y_peak, f_post, f_s, m_h, n_gamma, t_w, rho, plate_grains,
            plate_mass, f_initial, steps, dt, grains, max_overlap, wall_s, result, series_len,
            series, finished_ms, stop_after_peak, stop_reason, warnings, snapshot)
         SELECT ?, ?, ?, ?,  ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?,
                ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?,  ?, ?, ?, ?
         WHERE EXISTS (SELECT 1 FROM jobs WHERE id = ? AND token = ? AND kind = 'uplift'
                       AND state IN ('leased', 'queued'))",
        )?
        .execute(params![
            id,
            token,
            worker,
            group_key(s),
            s.plate_width,
            s.depth_ratio,
            s.width_ratio,
            s.clearance_ratio,
            s.youngs_modulus,
            s.restitution,
            s.friction,
            s.polydispersity,
            s.v_inf,
            s.tau,
            s.dt_fraction,
            s.seed as i64,
            s.stop_displacement,
            r.f0,
            r.t_peak,
            r.delta_y_peak,
            r.f_post,
            r.f_s,
            r.m_h,
            r.n_gamma,
            r.t_w,
            r.rho,
            r.plate.grains as i64,
            r.plate.mass,
            r.f_initial,
            r.steps as i64,
            r.dt,
            r.grains as i64,
            r.max_overlap,
            r.wall_s,
            p.summary,
            r.series.len() as i64,
            p.series,
            now_ms(),
            s.stop_after_peak,
            p.stop_reason,
            p.warnings,
            p.snapshot,
            id,
            token,
        ])?;
    Ok(n == 1)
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

/// A worker reports a failure (or hands the job back with `release`). Returns the new state.
pub async fn fail(db: &Db, id: i64, token: i64, error: &str, release: bool) -> ApiResult<String> {
    let error = error.to_string();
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
            ("cancelled", "cancelled")
        } else if release {
            ("queued", "released")
        } else if row.attempts >= row.max_attempts {
            ("failed", "failed")
        } else {
            ("queued", "retry")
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
        event(
            conn,
            id,
            ev,
            Some(row.attempts),
            Some(token),
            row.worker.as_deref(),
            Some(&error),
        )?;
        Ok(Ok(state.to_string()))
    })
    .await
}

/// id, kind, new state, attempts, token, last worker, packing hash of an expired lease.
type ExpiredRow = (i64, String, String, i64, i64, Option<String>, String);

/// Requeues (or fails for good, or cancels) every job whose lease has expired. Returns how
/// many jobs went back to the queue.
pub async fn reap_expired(db: &Db) -> ApiResult<usize> {
    let (expired, requeued) = db
        .write(|conn| {
            let now = now_ms();
            let rows: Vec<ExpiredRow> = conn
                .prepare_cached(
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
                )?
                .query_map([now], |r| {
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
                event(
                    conn,
                    *id,
                    "expired",
                    Some(*attempts),
                    Some(*token),
                    worker.as_deref(),
                    Some(state),
                )?;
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
            .prepare_cached("SELECT state FROM sweeps WHERE id = ?")?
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
