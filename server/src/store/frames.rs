//! The `run_frames` table (migration 0015): a run's frames, one compressed row each, stored
//! while its job is leased (on the job writer, answered after the COMMIT), read one by one
//! or all in order, and deleted with a sweep when no other sweep's run needs them.

use serde::Serialize;
use utoipa::ToSchema;

use crate::error::ApiError;
use crate::store::Db;

/// One frame as the upload stores it: its index, what its header says, and its stream.
#[derive(Clone, Debug)]
pub struct FrameRow {
    /// Frame index from 0.
    pub k: i64,
    /// Time [t_g].
    pub t: f64,
    /// Plate displacement [d].
    pub delta_y: f64,
    /// Drag [mg].
    pub f: f64,
    /// Grains [-].
    pub grains: i64,
    /// Loaded contacts [-].
    pub contacts: i64,
    /// Bytes before compression.
    pub raw_bytes: i64,
    /// The zlib stream.
    pub data: Vec<u8>,
}

/// Replaces the frames of job `id` with `rows`, if the lease of `token` still holds it
/// (409 naming `token` otherwise, 404 naming `id` for no such job).
pub async fn store(db: &Db, id: i64, token: i64, rows: Vec<FrameRow>) -> Result<(), ApiError> {
    db.write_bulk(move |conn| {
        let held: Option<(String, i64)> = conn
            .prepare_cached("SELECT state, token FROM jobs WHERE id = ? AND kind = 'uplift'")?
            .query_row([id], |r| Ok((r.get(0)?, r.get(1)?)))
            .map(Some)
            .or_else(|e| match e {
                rusqlite::Error::QueryReturnedNoRows => Ok(None),
                e => Err(e),
            })?;
        match held {
            None => return Ok(Err(ApiError::not_found("id", format!("no uplift job {id}")))),
            Some((state, t)) if state != "leased" || t != token => {
                return Ok(Err(ApiError::conflict(
                    "token",
                    format!("job {id} is {state} under token {t}, not leased under {token}"),
                )))
            }
            Some(_) => {}
        }
        conn.prepare_cached("DELETE FROM run_frames WHERE job_id = ?")?
            .execute([id])?;
        let mut insert = conn.prepare_cached(
            "INSERT INTO run_frames (job_id, k, t, delta_y, f, grains, contacts, raw_bytes, bytes, data)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )?;
        for r in &rows {
            insert.execute(rusqlite::params![
                id,
                r.k,
                r.t,
                r.delta_y,
                r.f,
                r.grains,
                r.contacts,
                r.raw_bytes,
                r.data.len() as i64,
                r.data.as_slice()
            ])?;
        }
        Ok(Ok(()))
    })
    .await
}

/// One frame's row without its data.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FrameInfo {
    /// Frame index from 0.
    pub k: i64,
    /// Time [t_g].
    pub t: f64,
    /// Bytes stored (compressed).
    pub bytes: i64,
}

/// The frames of run `id` in order, without their data (empty: none recorded).
pub async fn list(db: &Db, id: i64) -> Result<Vec<FrameInfo>, sqlx::Error> {
    let rows: Vec<(i64, f64, i64)> =
        sqlx::query_as("SELECT k, t, bytes FROM run_frames WHERE job_id = ? ORDER BY k")
            .bind(id)
            .fetch_all(&db.reader)
            .await?;
    Ok(rows
        .into_iter()
        .map(|(k, t, bytes)| FrameInfo { k, t, bytes })
        .collect())
}

/// The stream of frame `k` of run `id`, if stored.
pub async fn stream(db: &Db, id: i64, k: i64) -> Result<Option<Vec<u8>>, sqlx::Error> {
    let row: Option<(Vec<u8>,)> =
        sqlx::query_as("SELECT data FROM run_frames WHERE job_id = ? AND k = ?")
            .bind(id)
            .bind(k)
            .fetch_optional(&db.reader)
            .await?;
    Ok(row.map(|(d,)| d))
}

/// One page of run `id`'s frames: the streams of frames `from`, `from + 1`, ... in order,
/// as many as `count` (at most) and as fit in `raw_budget` bytes before compression (at
/// least one), with the run's frame count. Reads only the page's data.
pub async fn page(
    db: &Db,
    id: i64,
    from: i64,
    count: i64,
    raw_budget: i64,
) -> Result<(Vec<Vec<u8>>, i64), sqlx::Error> {
    let sizes: Vec<(i64, i64)> =
        sqlx::query_as("SELECT k, raw_bytes FROM run_frames WHERE job_id = ? ORDER BY k")
            .bind(id)
            .fetch_all(&db.reader)
            .await?;
    let total = sizes.len() as i64;
    let (mut end, mut raw) = (from, 0i64);
    for &(k, bytes) in sizes.iter().filter(|(k, _)| *k >= from) {
        if k - from >= count || (k > from && raw + bytes > raw_budget) {
            break;
        }
        raw += bytes;
        end = k + 1;
    }
    if end <= from {
        return Ok((Vec::new(), total));
    }
    let rows: Vec<(Vec<u8>,)> = sqlx::query_as(
        "SELECT data FROM run_frames WHERE job_id = ? AND k >= ? AND k < ? ORDER BY k",
    )
    .bind(id)
    .bind(from)
    .bind(end)
    .fetch_all(&db.reader)
    .await?;
    Ok((rows.into_iter().map(|(d,)| d).collect(), total))
}

/// What `DELETE /api/sweeps/{id}/frames` removed and kept.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize, ToSchema)]
pub struct FramesDeleted {
    /// The sweep.
    pub id: String,
    /// Runs of the sweep whose frames were deleted [-].
    pub runs: i64,
    /// Frames deleted [-].
    pub frames: i64,
    /// Compressed bytes deleted [bytes].
    pub bytes: i64,
    /// Runs of the sweep whose frames were kept because another sweep, which has not asked
    /// for its frames to go, has the same test (content-addressed jobs are shared) [-].
    pub kept_runs: i64,
}

/// Deletes the frames of sweep `id`'s runs but those another sweep has among its jobs and
/// keeps (one that has not asked for its frames to go); the runs themselves (results,
/// series, snapshot) stay. 404 naming `id` for no such sweep.
pub async fn delete_for_sweep(db: &Db, id: String) -> Result<FramesDeleted, ApiError> {
    db.write_bulk(move |conn| {
        let known: i64 = conn
            .prepare_cached("SELECT COUNT(*) FROM sweeps WHERE id = ?")?
            .query_row([&id], |r| r.get(0))?;
        if known == 0 {
            return Ok(Err(ApiError::not_found("id", format!("no sweep {id}"))));
        }
        conn.prepare_cached(
            "INSERT OR IGNORE INTO sweep_frames_deleted (sweep_id, deleted_ms) VALUES (?, ?)",
        )?
        .execute(rusqlite::params![&id, crate::store::now_ms()])?;
        // The sweep's runs with frames, and whether another sweep that has not asked for
        // its frames to go holds the same job.
        let mine = "SELECT DISTINCT f.job_id,
                           EXISTS (SELECT 1 FROM sweep_jobs o
                                   WHERE o.job_id = f.job_id AND o.sweep_id != ?1
                                     AND o.sweep_id NOT IN
                                         (SELECT sweep_id FROM sweep_frames_deleted)) AS shared
                    FROM run_frames f JOIN sweep_jobs sj ON sj.job_id = f.job_id
                    WHERE sj.sweep_id = ?1";
        let runs: Vec<(i64, bool)> = conn
            .prepare_cached(mine)?
            .query_map([&id], |r| Ok((r.get(0)?, r.get(1)?)))?
            .collect::<rusqlite::Result<_>>()?;
        let mut out = FramesDeleted {
            id: id.clone(),
            ..FramesDeleted::default()
        };
        let mut sizes = conn.prepare_cached(
            "SELECT COUNT(*), COALESCE(SUM(bytes), 0) FROM run_frames WHERE job_id = ?",
        )?;
        let mut delete = conn.prepare_cached("DELETE FROM run_frames WHERE job_id = ?")?;
        for (job, shared) in runs {
            if shared {
                out.kept_runs += 1;
                continue;
            }
            let (n, b): (i64, i64) = sizes.query_row([job], |r| Ok((r.get(0)?, r.get(1)?)))?;
            delete.execute([job])?;
            out.runs += 1;
            out.frames += n;
            out.bytes += b;
        }
        Ok(Ok(out))
    })
    .await
}
