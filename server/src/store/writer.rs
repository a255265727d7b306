//! The job writer thread: the one rusqlite connection that runs every state change of jobs
//! (submission, claims, heartbeats, completions, failures, expiry, cancellation), with group
//! commit.
//!
//! A call ([`Db::write`]) is one hand-off to the thread and one back, instead of one per
//! statement through sqlx's worker thread, and the connection keeps its prepared statements
//! cached. The thread takes every call queued at the time (at most [`MAX_BATCH`]), runs each
//! in its own SAVEPOINT inside one `BEGIN IMMEDIATE` transaction and answers them only after
//! the COMMIT: every call is atomic and durable before it is acknowledged, a failing call
//! rolls back alone, and a burst of N calls costs one commit (one WAL fsync point) instead of
//! N.

use std::path::Path;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use super::Db;
use crate::error::{ApiError, ApiResult};

/// What the writer thread runs: the call's work, returning how to answer it once the
/// transaction's fate is known.
type Op = Box<dyn FnOnce(&rusqlite::Connection) -> Reply + Send>;
/// Answers a call with the outcome of the COMMIT.
type Reply = Box<dyn FnOnce(Result<(), String>) + Send>;

/// Most calls committed together.
pub const MAX_BATCH: usize = 64;

/// The sending side of the writer thread's queue.
#[derive(Clone)]
pub(super) struct JobWriter(Arc<mpsc::Sender<Op>>);

impl std::fmt::Debug for JobWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("JobWriter")
    }
}

fn connection(path: &Path) -> rusqlite::Result<rusqlite::Connection> {
    let conn = rusqlite::Connection::open(path)?;
    conn.busy_timeout(Duration::from_secs(10))?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    conn.pragma_update(None, "foreign_keys", "ON")?;
    conn.set_prepared_statement_cache_capacity(64);
    Ok(conn)
}

/// Opens the writer's connection on `path` and starts the thread; it stops when the last
/// [`JobWriter`] is dropped.
pub(super) fn start(path: &Path) -> std::io::Result<JobWriter> {
    let conn = connection(path).map_err(std::io::Error::other)?;
    let (tx, rx) = mpsc::channel();
    let name = path.to_path_buf();
    std::thread::Builder::new()
        .name("job-writer".into())
        .spawn(move || {
            run(conn, rx);
            tracing::debug!(db = %name.display(), "job writer stopped");
        })?;
    Ok(JobWriter(Arc::new(tx)))
}

fn run(conn: rusqlite::Connection, rx: mpsc::Receiver<Op>) {
    while let Ok(first) = rx.recv() {
        let mut batch = vec![first];
        while batch.len() < MAX_BATCH {
            match rx.try_recv() {
                Ok(op) => batch.push(op),
                Err(_) => break,
            }
        }
        if let Err(e) = conn.execute_batch("BEGIN IMMEDIATE") {
            // Run nothing: dropping the calls answers each with a 500.
            tracing::error!(error = %e, calls = batch.len(), "job writer: begin");
            continue;
        }
        let mut replies = Vec::with_capacity(batch.len());
        for op in batch {
            replies.push(op(&conn));
        }
        let outcome = conn
            .execute_batch("COMMIT")
            .map_err(|e| format!("database: commit: {e}"));
        if outcome.is_err() {
            let _ = conn.execute_batch("ROLLBACK");
        }
        for reply in replies {
            reply(outcome.clone());
        }
    }
}

impl Db {
    /// Runs `f` on the job writer thread, atomically (its own savepoint) and committed before
    /// this returns. `f`'s outer error (a database failure) rolls its work back and answers
    /// 500; its inner result (which may be an API error such as 409) is committed as is.
    pub async fn write<T, F>(&self, f: F) -> ApiResult<T>
    where
        T: Send + 'static,
        F: FnOnce(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
    {
        let (tx, rx) = tokio::sync::oneshot::channel::<ApiResult<T>>();
        let op: Op = Box::new(move |conn| {
            let out = match conn.execute_batch("SAVEPOINT op") {
                Err(e) => Err(ApiError::Internal(format!("database: {e}"))),
                Ok(()) => match f(conn) {
                    Ok(out) => match conn.execute_batch("RELEASE op") {
                        Ok(()) => out,
                        Err(e) => Err(ApiError::Internal(format!("database: {e}"))),
                    },
                    Err(e) => {
                        let _ = conn.execute_batch("ROLLBACK TO op; RELEASE op");
                        Err(ApiError::Internal(format!("database: {e}")))
                    }
                },
            };
            Box::new(move |commit: Result<(), String>| {
                let _ = tx.send(match commit {
                    Ok(()) => out,
                    Err(e) => Err(ApiError::Internal(e)),
                });
            })
        });
        self.jobs
            .0
            .send(op)
            .map_err(|_| ApiError::Internal("the job writer has stopped".into()))?;
        rx.await
            .map_err(|_| ApiError::Internal("the job writer dropped a call".into()))?
    }
}
