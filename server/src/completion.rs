//! Completions: a worker's result is checked against the job's lease and stored at most
//! once; a finished packing releases the uplift tests waiting for it. The result is encoded
//! and its scene read (the job's payload never changes) before the job writer thread runs
//! the guarded insert, so the writer only writes.

use dem::{Scene, UpliftResult};
use protocol::{ClaimedJob, Completion, Measured};
use rusqlite::{params, Connection, OptionalExtension};

use crate::error::{ApiError, ApiResult};
use crate::leases::{claim_on, claimed_job, lease_row, no_job};
use crate::results::PreparedResult;
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};
use crate::sweep::group_key;

/// An uplift job's result with what its row needs from the job: the scene and its fit group.
struct UpliftRow {
    scene: Scene,
    group_key: String,
    prepared: PreparedResult,
}

/// Prepares the result of job `id` for the writer; None when the job is not an uplift test
/// (a packing job's completion carries no result) or does not exist (the writer answers 404).
async fn prepare(db: &Db, id: i64, result: UpliftResult) -> ApiResult<Option<UpliftRow>> {
    let job: Option<(String, String)> =
        sqlx::query_as("SELECT kind, payload FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&db.reader)
            .await?;
    let Some((_, payload)) = job.filter(|(kind, _)| kind == "uplift") else {
        return Ok(None);
    };
    tokio::task::spawn_blocking(move || {
        let scene: Scene = serde_json::from_str(&payload)
            .map_err(|e| ApiError::Internal(format!("job {id} scene: {e}")))?;
        Ok(Some(UpliftRow {
            group_key: group_key(&scene),
            scene,
            prepared: PreparedResult::new(result),
        }))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?
}

/// Completes a job. `result` is required for uplift jobs; a packing job's data must have
/// been uploaded first.
pub async fn complete(
    db: &Db,
    id: i64,
    token: i64,
    result: Option<UpliftResult>,
) -> ApiResult<Completion> {
    Ok(complete_and_claim(db, id, token, result, None, None)
        .await?
        .0)
}

/// [`complete`], then, when the completion is accepted or a duplicate and `next` names a
/// worker (with its lease length [ms]), a claim of the next queued job for it (never
/// waiting), in the same transaction. An accepted completion stores what the worker
/// `measured` on the job (`jobs.grain_steps`, `core_seconds`, ...: the rates' data).
pub async fn complete_and_claim(
    db: &Db,
    id: i64,
    token: i64,
    result: Option<UpliftResult>,
    measured: Option<Measured>,
    next: Option<(String, i64)>,
) -> ApiResult<(Completion, Option<ClaimedJob>)> {
    let prepared = match result {
        Some(result) => prepare(db, id, result).await?,
        None => None,
    };
    let lease_ms = next.as_ref().map_or(0, |n| n.1);
    let (completion, row) = db
        .write(move |conn| {
            let completion = match complete_on(conn, id, token, prepared.as_ref())? {
                Ok(c) => c,
                Err(e) => return Ok(Err(e)),
            };
            if let (Completion::Accepted, Some(m)) = (completion, measured) {
                conn.prepare_cached(
                    "UPDATE jobs SET grain_steps = ?, grains = ?, core_seconds = ?,
                            wall_seconds = ?, threads = ? WHERE id = ?",
                )?
                .execute(params![
                    m.grain_steps,
                    m.grains as i64,
                    m.core_seconds,
                    m.wall_seconds,
                    i64::from(m.threads),
                    id
                ])?;
            }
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

/// 409 naming `token`, and its `stale` event.
fn stale(
    conn: &Connection,
    id: i64,
    attempts: i64,
    token: i64,
    message: String,
) -> rusqlite::Result<ApiResult<Completion>> {
    let lease = Lease {
        attempt: Some(attempts),
        token: Some(token),
        worker: None,
    };
    events::record(conn, id, JobEvent::Stale, lease, None)?;
    Ok(Err(ApiError::conflict("token", message)))
}

fn complete_on(
    conn: &Connection,
    id: i64,
    token: i64,
    result: Option<&UpliftRow>,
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
            let lease = Lease {
                attempt: Some(row.attempts),
                token: Some(token),
                worker: None,
            };
            events::record(conn, id, JobEvent::Duplicate, lease, None)?;
            return Ok(Ok(Completion::Duplicate));
        }
        let message = format!("job {id} was completed by another lease");
        return stale(conn, id, row.attempts, token, message);
    }
    // A result from the latest lease is good even if the lease just expired (nobody else
    // holds the job then); anything older is stale.
    let current = token == row.token && matches!(row.state.as_str(), "leased" | "queued");
    if !current {
        let message = format!(
            "job {id}: token {token} is stale (job is {}, current token {})",
            row.state, row.token
        );
        return stale(conn, id, row.attempts, token, message);
    }
    if row.kind == "uplift" {
        let Some(result) = result else {
            return Ok(Err(ApiError::bad_request(
                "result",
                "an uplift job completes with its result",
            )));
        };
        if !insert_result(conn, id, token, row.worker.as_deref(), result)? {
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
    let lease = Lease {
        attempt: Some(row.attempts),
        token: Some(token),
        worker: row.worker.as_deref(),
    };
    events::record(conn, id, JobEvent::Done, lease, None)?;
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
    row: &UpliftRow,
) -> rusqlite::Result<bool> {
    let (s, p) = (&row.scene, &row.prepared);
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
            row.group_key,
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
            p.series_len,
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
