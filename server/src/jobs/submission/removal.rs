//! Removing a submission that did not finish: at once when it fails ([`abandon`], retried
//! by [`abandon_until_done`] while the disk that failed it is still full), and at start-up
//! after a crash ([`recover`]), which also queues what a finished one had not released.

use std::sync::Arc;

use rusqlite::params;

use super::SUBMIT_CHUNK;
use crate::error::ApiResult;
use crate::store::{now_ms, Db};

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
        conn.execute("DELETE FROM fits WHERE sweep_id = ?", [&*id])?;
        conn.execute("DELETE FROM precision_decisions WHERE sweep_id = ?", [&*id])?;
        conn.execute("DELETE FROM precision_units WHERE sweep_id = ?", [&*id])?;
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
pub(super) async fn abandon_until_done(db: Db, id: String) {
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
