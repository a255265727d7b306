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
//!
//! Bulk calls ([`Db::write_bulk`]: the chunks of a large submission) never share a
//! transaction with the others: the calls queued with one are committed and answered
//! first, then the bulk call runs alone, so a claim or heartbeat waits at most for one
//! bulk call already running.
//!
//! Before each COMMIT the thread adds the batch's claims and completions to the kept
//! counts ([`super::counts`]), once per (sweep, kind, state) rather than once per change.
//!
//! Checkpoints of the WAL run on a thread of their own ([`checkpointer`]), not inside a
//! commit of this thread (`wal_autocheckpoint = 0` here and on the sqlx writer), so the
//! copy of the WAL into the file and its fsync never stall the lease path.

use std::path::Path;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use super::Db;
use crate::error::{ApiError, ApiResult};

/// What the writer thread runs: the call's work, returning how to answer it once the
/// transaction's fate is known.
type Work = Box<dyn FnOnce(&rusqlite::Connection) -> Reply + Send>;

/// A call: its work, and whether it is a bulk call (committed alone).
struct Op {
    work: Work,
    bulk: bool,
}
/// Answers a call with the outcome of the COMMIT.
type Reply = Box<dyn FnOnce(Result<(), String>) + Send>;

/// Most calls committed together.
pub const MAX_BATCH: usize = 256;

/// A transaction held at least this long is logged (debug level).
const SLOW_TRANSACTION: Duration = Duration::from_millis(10);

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
    conn.pragma_update(None, "wal_autocheckpoint", 0)?;
    // Each call's savepoint journals the pages it changes: in memory, not a temp file.
    conn.pragma_update(None, "temp_store", "MEMORY")?;
    // 8 MiB of page cache. Measured side by side with 64 MiB (campaign_load): 242-306
    // against 253-347 us of coordinator CPU per round trip (4,658-4,923 against
    // 4,249-4,687 combined round trips/s), the same claim latency while a 100,000-job sweep
    // is stored (p99 7.0 against 7.5 ms) and 57 MB less peak RSS: the commit's page-cache
    // upkeep grows with the cache, and the hot pages of a campaign fit in 8 MiB.
    conn.pragma_update(None, "cache_size", -8192)?;
    conn.set_prepared_statement_cache_capacity(64);
    Ok(conn)
}

/// How often the checkpointer copies the WAL into the database file.
const CHECKPOINT_PERIOD: Duration = Duration::from_millis(500);

/// Runs `PRAGMA wal_checkpoint(PASSIVE)` every [`CHECKPOINT_PERIOD`] on its own connection
/// until `stop` is set: it never blocks a writer (a passive checkpoint copies what no reader
/// still needs and leaves the rest for the next one).
fn checkpointer(path: std::path::PathBuf, stop: Arc<std::sync::atomic::AtomicBool>) {
    let conn = match rusqlite::Connection::open(&path) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!(error = %e, "checkpointer: open");
            return;
        }
    };
    let _ = conn.busy_timeout(Duration::from_millis(100));
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(CHECKPOINT_PERIOD);
        if let Err(e) = conn.query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |_| Ok(())) {
            tracing::debug!(error = %e, "checkpointer");
        }
    }
}

/// Opens the writer's connection on `path` and starts the thread; it stops when the last
/// [`JobWriter`] is dropped.
pub(super) fn start(path: &Path) -> std::io::Result<JobWriter> {
    let conn = connection(path).map_err(std::io::Error::other)?;
    let (tx, rx) = mpsc::channel();
    let name = path.to_path_buf();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let (path, stop) = (path.to_path_buf(), stop.clone());
        std::thread::Builder::new()
            .name("checkpointer".into())
            .spawn(move || checkpointer(path, stop))?;
    }
    std::thread::Builder::new()
        .name("job-writer".into())
        .spawn(move || {
            run(conn, rx);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            tracing::debug!(db = %name.display(), "job writer stopped");
        })?;
    Ok(JobWriter(Arc::new(tx)))
}

fn run(conn: rusqlite::Connection, rx: mpsc::Receiver<Op>) {
    let mut bulk: std::collections::VecDeque<Work> = Default::default();
    loop {
        let mut batch = Vec::new();
        let wait = bulk.is_empty();
        let mut take = |op: Op, batch: &mut Vec<Work>| {
            if op.bulk {
                bulk.push_back(op.work);
            } else {
                batch.push(op.work);
            }
        };
        if wait {
            match rx.recv() {
                Ok(op) => take(op, &mut batch),
                Err(_) => return,
            }
        }
        while batch.len() < MAX_BATCH {
            match rx.try_recv() {
                Ok(op) => take(op, &mut batch),
                Err(_) => break,
            }
        }
        if !batch.is_empty() {
            transaction(&conn, batch);
        }
        if let Some(work) = bulk.pop_front() {
            transaction(&conn, vec![work]);
        }
    }
}

/// Runs `batch` in one transaction (each call in its own savepoint) and answers every call
/// after the COMMIT.
fn transaction(conn: &rusqlite::Connection, batch: Vec<Work>) {
    let started = std::time::Instant::now();
    if let Err(e) = conn.execute_batch("BEGIN IMMEDIATE") {
        // Run nothing: dropping the calls answers each with a 500.
        tracing::error!(error = %e, calls = batch.len(), "job writer: begin");
        return;
    }
    let mut replies = Vec::with_capacity(batch.len());
    for work in batch {
        replies.push(work(conn));
    }
    // The counts of the batch's claims and completions, then the commit.
    let outcome = super::counts::apply(conn)
        .map_err(|e| format!("database: sweep counts: {e}"))
        .and_then(|()| {
            conn.execute_batch("COMMIT")
                .map_err(|e| format!("database: commit: {e}"))
        });
    if outcome.is_err() {
        super::counts::clear();
        let _ = conn.execute_batch("ROLLBACK");
    }
    let held = started.elapsed();
    if held >= SLOW_TRANSACTION {
        tracing::debug!(
            ms = held.as_secs_f64() * 1e3,
            calls = replies.len(),
            "job writer: slow transaction"
        );
    }
    for reply in replies {
        reply(outcome.clone());
    }
}

/// Runs `sql`, one statement without parameters, as a cached prepared statement: the
/// savepoint of every call is parsed once, not once per call.
fn cached(conn: &rusqlite::Connection, sql: &str) -> rusqlite::Result<()> {
    conn.prepare_cached(sql)?.execute([]).map(|_| ())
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
        self.call(f, false).await
    }

    /// [`Db::write`] for a bulk call (a chunk of a large submission): committed in a
    /// transaction of its own, after the ordinary calls queued with it.
    pub async fn write_bulk<T, F>(&self, f: F) -> ApiResult<T>
    where
        T: Send + 'static,
        F: FnOnce(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
    {
        self.call(f, true).await
    }

    async fn call<T, F>(&self, f: F, bulk: bool) -> ApiResult<T>
    where
        T: Send + 'static,
        F: FnOnce(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
    {
        let (tx, rx) = tokio::sync::oneshot::channel::<ApiResult<T>>();
        let work: Work = Box::new(move |conn| {
            let notes = super::counts::mark();
            let out = match cached(conn, "SAVEPOINT op") {
                Err(e) => Err(ApiError::Internal(format!("database: {e}"))),
                Ok(()) => match f(conn) {
                    Ok(out) => match cached(conn, "RELEASE op") {
                        Ok(()) => out,
                        Err(e) => Err(ApiError::Internal(format!("database: {e}"))),
                    },
                    Err(e) => {
                        let _ = conn.execute_batch("ROLLBACK TO op; RELEASE op");
                        super::counts::rollback_to(notes);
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
            .send(Op { work, bulk })
            .map_err(|_| ApiError::Internal("the job writer has stopped".into()))?;
        rx.await
            .map_err(|_| ApiError::Internal("the job writer dropped a call".into()))?
    }
}
