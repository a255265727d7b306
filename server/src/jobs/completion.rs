//! Completions: a worker's result is checked against the job's lease and against the job
//! itself (the content hash the worker names; the result against the job's scene in
//! [`report`]), and stored at most once; a finished packing releases the uplift tests waiting
//! for it. A completion with `next` claims the next job under the request id
//! `next:<job id>:<token>`, so that its repeats answer the same next job. The result is encoded
//! and its scene read (the job's payload never changes) before the job writer thread runs
//! the guarded insert, so the writer only writes.

use std::sync::{Arc, OnceLock};

use dem::fields::{RESULT_COLUMNS, SCENE_FIELDS};
use dem::Scene;
use protocol::{ClaimedJob, Completion, Measured};
use rusqlite::{params, params_from_iter, Connection, OptionalExtension};

use crate::error::{ApiError, ApiResult};
use crate::jobs::lease_cache::{Leased, LeasedJob};
use crate::jobs::leases::{
    claim_on, claimed_before, claimed_job, lease_row, no_job, revivable, revive,
};
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};

mod report;

use report::{uplift_row, UpliftRow};
pub use report::{Delivered, Report};

/// Prepares the result of job `id` for the writer; None when the job is not an uplift test
/// (a packing job's completion carries no result) or does not exist (the writer answers 404).
/// The job's hash and scene come from `leased` when its claim was answered by this process,
/// else from its row.
async fn prepare(
    db: &Db,
    leased: &Leased,
    id: i64,
    result: Option<Delivered>,
    job_hash: Option<String>,
) -> ApiResult<Option<UpliftRow>> {
    let job = match leased.get(id) {
        Some(job) => job,
        None => match read_job(db, id, result.is_some()).await? {
            Some(job) => Arc::new(job),
            None => return Ok(None),
        },
    };
    if let Some(claimed) = &job_hash {
        if *claimed != job.hash {
            return Err(ApiError::invalid(
                "job_hash",
                format!(
                    "job {id} has hash {}, not {claimed}: a result of another job",
                    job.hash
                ),
            ));
        }
    }
    let Some(Delivered { result, packed }) = result else {
        return Ok(None);
    };
    let large = result_is_large(&job);
    let row = move || match job.scene.as_ref() {
        Some(scene) => uplift_row(id, scene, result, packed).map(Some),
        None => Ok(None),
    };
    if large {
        tokio::task::spawn_blocking(row)
            .await
            .map_err(|e| ApiError::Internal(e.to_string()))?
    } else {
        // A few tens of microseconds: less than a hand-off to the blocking pool.
        row()
    }
}

/// Whether the result's encoding takes long enough to run off the async runtime: the
/// snapshot at t_peak (hundreds of KB of JSON) when the scene asks for one.
fn result_is_large(job: &LeasedJob) -> bool {
    job.scene.as_ref().is_some_and(|s| s.snapshot_at_peak)
}

/// Job `id`'s hash and, for an uplift job when `with_scene`, its scene, from its row; None
/// when there is no such job.
async fn read_job(db: &Db, id: i64, with_scene: bool) -> ApiResult<Option<LeasedJob>> {
    let job: Option<(String, String, String)> =
        sqlx::query_as("SELECT kind, hash, payload FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&db.reader)
            .await?;
    let Some((kind, hash, payload)) = job else {
        return Ok(None);
    };
    let scene = if kind == "uplift" && with_scene {
        let scene: Scene = serde_json::from_str(&payload)
            .map_err(|e| ApiError::Internal(format!("job {id} scene: {e}")))?;
        Some(scene)
    } else {
        None
    };
    Ok(Some(LeasedJob { hash, scene }))
}

/// Completes a job (`result` is required for uplift jobs; a packing job's data must have been
/// uploaded first), checked against the content hash the worker names when it does; then, when `next`
/// names a worker (with its lease length [ms]): for an accepted completion a claim of the
/// next queued job for it (never waiting), in the same transaction; for a duplicate the job
/// the first completion claimed, if that worker still holds it.
/// An accepted completion stores what the worker `measured` on the job (`jobs.grain_steps`,
/// `core_seconds`, ...: the rates' data).
pub async fn complete_and_claim(
    db: &Db,
    leased: &Leased,
    report: Report,
    next: Option<(String, i64)>,
) -> ApiResult<(Completion, Option<ClaimedJob>)> {
    let Report {
        id,
        token,
        result,
        job_hash,
        measured,
    } = report;
    let prepared = if result.is_some() || job_hash.is_some() {
        prepare(db, leased, id, result, job_hash).await?
    } else {
        None
    };
    let lease_ms = next.as_ref().map_or(0, |n| n.1);
    let (completion, row) = db
        .write(move |conn| {
            let completion =
                match complete_on(conn, id, token, prepared.as_ref(), measured.as_ref())? {
                    Ok(c) => c,
                    Err(e) => return Ok(Err(e)),
                };
            let request = format!("next:{id}:{token}");
            let row = match (&next, completion) {
                (Some((worker, lease_ms)), Completion::Accepted) => {
                    claim_on(conn, worker, *lease_ms, None, Some(&request))?
                }
                (Some((worker, lease_ms)), Completion::Duplicate) => {
                    claimed_before(conn, worker, &request, *lease_ms)?
                }
                (None, _) => None,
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

/// The SET of what a worker measured, in an UPDATE of `jobs` whose parameters ?3 to ?7 are
/// [`measured_values`]: a column stays as it is when the worker did not report.
macro_rules! set_measured {
    () => {
        "grain_steps = COALESCE(?3, grain_steps), grains = COALESCE(?4, grains),
         core_seconds = COALESCE(?5, core_seconds), wall_seconds = COALESCE(?6, wall_seconds),
         threads = COALESCE(?7, threads)"
    };
}

/// What the worker measured as the parameters of [`set_measured`]: grain-steps [-], grains
/// [-], core seconds [core s], wall seconds [s], threads [-]; all NULL when it did not say.
type MeasuredValues = (
    Option<f64>,
    Option<i64>,
    Option<f64>,
    Option<f64>,
    Option<i64>,
);

fn measured_values(m: Option<&Measured>) -> MeasuredValues {
    (
        m.map(|m| m.grain_steps),
        m.map(|m| m.grains as i64),
        m.map(|m| m.core_seconds),
        m.map(|m| m.wall_seconds),
        m.map(|m| i64::from(m.threads)),
    )
}

/// Completes job `id` under lease `token` on the writer: an accepted completion also stores
/// what the worker `measured`.
fn complete_on(
    conn: &Connection,
    id: i64,
    token: i64,
    result: Option<&UpliftRow>,
    measured: Option<&Measured>,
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
    if revivable(conn, id, row.state.as_str())? {
        // The lease expired (its attempt refunded) and nobody claimed the job since: the
        // attempt that delivered this result counts again.
        revive(conn, id, token, row.attempts, row.worker.as_deref())?;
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
        finish_uplift(conn, id, token, row.worker.as_deref(), measured)?;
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
    let (g, n, c, w, t) = measured_values(measured);
    conn.prepare_cached(concat!(
        "UPDATE jobs SET state = 'done', progress = 1, finished_ms = ?1, lease_expires_ms = NULL, ",
        set_measured!(),
        " WHERE id = ?2"
    ))?
    .execute(params![now_ms(), id, g, n, c, w, t])?;
    let lease = Lease {
        attempt: Some(row.attempts),
        token: Some(token),
        worker: row.worker.as_deref(),
    };
    events::record(conn, id, JobEvent::Done, lease, None)?;
    Ok(Ok(Completion::Accepted))
}

/// Marks uplift job `id` done once its result is stored, with what
/// the worker `measured` when it says (migration 0011's trigger counts the change into
/// `sweep_counts`), and records the `done` event.
fn finish_uplift(
    conn: &Connection,
    id: i64,
    token: i64,
    worker: Option<&str>,
    measured: Option<&Measured>,
) -> rusqlite::Result<()> {
    let (g, n, c, w, t) = measured_values(measured);
    let attempts: i64 = conn
        .prepare_cached(concat!(
            "UPDATE jobs SET state = 'done', progress = 1, finished_ms = ?1,
                    lease_expires_ms = NULL, ",
            set_measured!(),
            " WHERE id = ?2
             RETURNING attempts"
        ))?
        .query_row(params![now_ms(), id, g, n, c, w, t], |r| r.get(0))?;
    let lease = Lease {
        attempt: Some(attempts),
        token: Some(token),
        worker,
    };
    events::record(conn, id, JobEvent::Done, lease, None)
}

/// The guarded insert of a result: the service's columns, every scene field and every
/// stored measurement (from `dem::fields`), the rest of the result, the series and the
/// snapshot; only if the lease is still current.
fn insert_sql() -> &'static str {
    static SQL: OnceLock<String> = OnceLock::new();
    SQL.get_or_init(|| {
        let mut columns = vec!["job_id", "token", "worker", "group_key"];
        columns.extend(SCENE_FIELDS.iter().map(|f| f.name));
        columns.extend(RESULT_COLUMNS.iter().map(|c| c.name));
        columns.extend(["result", "series_len", "series", "snapshot", "finished_ms"]);
        let marks = vec!["?"; columns.len()].join(", ");
        format!(
            "INSERT INTO results ({}) SELECT {marks}
             WHERE EXISTS (SELECT 1 FROM jobs WHERE id = ? AND token = ? AND kind = 'uplift'
                           AND state IN ('leased', 'queued'))",
            columns.join(", ")
        )
    })
}

/// Stores a result if `token` is still the job's current lease (leased, or expired and not
/// yet re-claimed); [`finish_uplift`] then marks the job done. Returns whether it was
/// stored.
fn insert_result(
    conn: &Connection,
    id: i64,
    token: i64,
    worker: Option<&str>,
    row: &UpliftRow,
) -> rusqlite::Result<bool> {
    use rusqlite::types::Value as Sql;
    let p = &row.prepared;
    let head = [
        Sql::Integer(id),
        Sql::Integer(token),
        worker.map_or(Sql::Null, |w| Sql::Text(w.to_string())),
        Sql::Text(row.group_key.clone()),
    ];
    let tail = [
        Sql::Text(p.summary.clone()),
        Sql::Integer(p.series_len),
        Sql::Blob(p.series.clone()),
        p.snapshot.clone().map_or(Sql::Null, Sql::Text),
        Sql::Integer(now_ms()),
        Sql::Integer(id),
        Sql::Integer(token),
    ];
    let values = head.iter().chain(&row.columns).chain(tail.iter());
    let n = conn
        .prepare_cached(insert_sql())?
        .execute(params_from_iter(values))?;
    Ok(n == 1)
}
