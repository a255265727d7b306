//! The job writer thread: the one rusqlite connection that runs every state change of jobs
//! (submission, claims, heartbeats, completions, failures, expiry, cancellation), with group
//! commit.
//!
//! A call ([`Db::write`]) is one hand-off to the thread and one back, instead of one per
//! statement through sqlx's worker thread, and the connection keeps its prepared statements
//! cached. The thread takes every call queued at the time (at most [`MAX_BATCH`]), runs them
//! in one `BEGIN IMMEDIATE` transaction and answers them only after the COMMIT: every call
//! is durable before it is acknowledged, and a burst of N calls costs one commit (one WAL
//! fsync point) instead of N.
//!
//! Every call is atomic, and a call that fails (a database error) rolls back alone. The
//! calls of a batch first run straight in the transaction, without a savepoint each: a
//! savepoint copies every page a call changes into its journal, which cost 14 % of the
//! thread's time on the round-trip benchmark. When a call fails, the whole transaction is
//! rolled back and the batch runs again, each call now in its own SAVEPOINT, so that the
//! failing call is rolled back alone and the others commit. A call's work can therefore
//! run twice (`FnMut`); its first run left nothing behind.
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

/// A call as the writer thread runs it: its work, which may run twice (see the module
/// documentation), and its answer once the transaction's fate is known.
trait Call: Send {
    /// Runs the call's work on `conn` and keeps its outcome; the database's failure, when it
    /// failed, so that the work must be rolled back.
    fn run(&mut self, conn: &rusqlite::Connection) -> Result<(), Failure>;
    /// Answers the caller: the kept outcome if `commit` succeeded, else its error.
    fn answer(self: Box<Self>, commit: Result<(), Failure>);
}

/// The [`Call`] of a [`Db::write`]: the work `f`, the outcome of its latest run, and where
/// the answer goes.
struct Typed<T, F> {
    f: F,
    out: Option<ApiResult<T>>,
    tx: tokio::sync::oneshot::Sender<ApiResult<T>>,
}

impl<T, F> Call for Typed<T, F>
where
    T: Send + 'static,
    F: FnMut(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
{
    fn run(&mut self, conn: &rusqlite::Connection) -> Result<(), Failure> {
        let (out, failed) = match (self.f)(conn) {
            Ok(out) => (out, Ok(())),
            Err(e) => {
                let failure = Failure::of(&e, "");
                (Err(failure.clone().into()), Err(failure))
            }
        };
        self.out = Some(out);
        failed
    }

    fn answer(self: Box<Self>, commit: Result<(), Failure>) {
        let out = match (commit, self.out) {
            (Ok(()), Some(out)) => out,
            (Ok(()), None) => Err(ApiError::Internal("the job writer ran nothing".into())),
            (Err(e), _) => Err(e.into()),
        };
        let _ = self.tx.send(out);
    }
}

/// Why a transaction (or a call's statement) failed, as every call of the batch is told:
/// the message, and whether the disk is full (answered 507, not 500).
#[derive(Clone, Debug)]
struct Failure {
    message: String,
    full: bool,
}

impl Failure {
    /// The failure of `e` during `step` ("begin", "commit", or "" for a call's statement).
    fn of(e: &rusqlite::Error, step: &str) -> Failure {
        let sep = if step.is_empty() { "" } else { ": " };
        Failure {
            message: format!("database: {step}{sep}{e}"),
            full: crate::error::rusqlite_disk_full(e),
        }
    }
}

impl From<Failure> for ApiError {
    fn from(f: Failure) -> ApiError {
        if f.full {
            ApiError::StorageFull(f.message)
        } else {
            ApiError::Internal(f.message)
        }
    }
}

/// A call queued for the thread, and whether it is a bulk call (committed alone).
struct Op {
    call: Box<dyn Call>,
    bulk: bool,
}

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
    conn.pragma_update(None, "journal_size_limit", super::WAL_SIZE_LIMIT_BYTES)?;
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
            run(conn, &name, rx);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            tracing::debug!(db = %name.display(), "job writer stopped");
        })?;
    Ok(JobWriter(Arc::new(tx)))
}

fn run(mut conn: rusqlite::Connection, path: &Path, rx: mpsc::Receiver<Op>) {
    let mut bulk: std::collections::VecDeque<Box<dyn Call>> = Default::default();
    loop {
        let mut batch = Vec::new();
        let wait = bulk.is_empty();
        let mut take = |op: Op, batch: &mut Vec<Box<dyn Call>>| {
            if op.bulk {
                bulk.push_back(op.call);
            } else {
                batch.push(op.call);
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
            ensure_outside_transaction(&mut conn, path);
        }
        if let Some(call) = bulk.pop_front() {
            transaction(&conn, vec![call]);
            ensure_outside_transaction(&mut conn, path);
        }
    }
}

/// After every transaction, checks with SQLite itself (`sqlite3_get_autocommit`, not a
/// count kept on our side) that the connection holds no open transaction: a COMMIT that
/// fails on a full disk may or may not have rolled back already, and a transaction left
/// open would hold the write lock for good. A ROLLBACK ends it; a connection that still
/// reports one is replaced by a new connection.
fn ensure_outside_transaction(conn: &mut rusqlite::Connection, path: &Path) {
    if conn.is_autocommit() {
        return;
    }
    tracing::warn!("job writer: a transaction was left open; rolling it back");
    rollback(conn);
    if conn.is_autocommit() {
        return;
    }
    match connection(path) {
        Ok(fresh) => {
            tracing::warn!("job writer: connection replaced");
            *conn = fresh;
        }
        Err(e) => tracing::error!(error = %e, "job writer: cannot reopen the database"),
    }
}

/// Runs `batch` in one transaction and answers every call after the COMMIT: straight,
/// or when a call fails, again with each call in its own savepoint ([`with_savepoints`]).
fn transaction(conn: &rusqlite::Connection, mut batch: Vec<Box<dyn Call>>) {
    let started = std::time::Instant::now();
    let outcome = match begin(conn) {
        Err(e) => Err(e),
        Ok(()) => {
            let failed = batch.iter_mut().any(|call| call.run(conn).is_err());
            if failed && batch.len() > 1 {
                rollback(conn);
                begin(conn)
                    .and_then(|()| with_savepoints(conn, &mut batch))
                    .and_then(|()| commit(conn))
            } else if failed {
                // A call alone: its outcome is the database error.
                rollback(conn);
                Ok(())
            } else {
                commit(conn)
            }
        }
    };
    let held = started.elapsed();
    if held >= SLOW_TRANSACTION {
        tracing::debug!(
            ms = held.as_secs_f64() * 1e3,
            calls = batch.len(),
            "job writer: slow transaction"
        );
    }
    for call in batch {
        call.answer(outcome.clone());
    }
}

/// `BEGIN IMMEDIATE`, its error as the answer of every call.
fn begin(conn: &rusqlite::Connection) -> Result<(), Failure> {
    conn.execute_batch("BEGIN IMMEDIATE").map_err(|e| {
        tracing::error!(error = %e, "job writer: begin");
        Failure::of(&e, "begin")
    })
}

/// Rolls the open transaction back.
fn rollback(conn: &rusqlite::Connection) {
    let _ = conn.execute_batch("ROLLBACK");
}

/// Commits; rolls back when that fails.
fn commit(conn: &rusqlite::Connection) -> Result<(), Failure> {
    let outcome = conn
        .execute_batch("COMMIT")
        .map_err(|e| Failure::of(&e, "commit"));
    if outcome.is_err() {
        rollback(conn);
    }
    outcome
}

/// Runs every call of `batch` in its own savepoint: a call that fails is rolled back
/// alone, and answers its database error.
///
/// A failure that SQLite answers by rolling back the whole transaction itself (it may do so
/// on `SQLITE_FULL`, `SQLITE_IOERR`, `SQLITE_NOMEM`) takes the calls before it with it: the
/// connection is then in autocommit mode, and the batch fails as a whole with that error
/// rather than answering the earlier calls as committed.
fn with_savepoints(
    conn: &rusqlite::Connection,
    batch: &mut [Box<dyn Call>],
) -> Result<(), Failure> {
    for call in batch {
        if let Err(e) = cached(conn, "SAVEPOINT op") {
            // Not run: its outcome stays the error of its first run.
            if conn.is_autocommit() {
                return Err(Failure::of(&e, "savepoint"));
            }
            continue;
        }
        let released = call.run(conn).and_then(|()| {
            cached(conn, "RELEASE op").map_err(|e| Failure::of(&e, "release savepoint"))
        });
        if let Err(failure) = released {
            if conn.is_autocommit() {
                return Err(failure);
            }
            let _ = conn.execute_batch("ROLLBACK TO op; RELEASE op");
        }
    }
    Ok(())
}

/// Runs `sql`, one statement without parameters, as a cached prepared statement: the
/// savepoint of every call is parsed once, not once per call.
fn cached(conn: &rusqlite::Connection, sql: &str) -> rusqlite::Result<()> {
    conn.prepare_cached(sql)?.execute([]).map(|_| ())
}

impl Db {
    /// Runs `f` on the job writer thread, atomically and committed before this returns.
    /// `f`'s outer error (a database failure) rolls its work back and answers 500; its inner
    /// result (which may be an API error such as 409) is committed as is. `f` may run twice,
    /// its first run rolled back, when another call of its batch fails (module
    /// documentation).
    pub async fn write<T, F>(&self, f: F) -> ApiResult<T>
    where
        T: Send + 'static,
        F: FnMut(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
    {
        self.call(f, false).await
    }

    /// [`Db::write`] for a bulk call (a chunk of a large submission): committed in a
    /// transaction of its own, after the ordinary calls queued with it.
    pub async fn write_bulk<T, F>(&self, f: F) -> ApiResult<T>
    where
        T: Send + 'static,
        F: FnMut(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
    {
        self.call(f, true).await
    }

    async fn call<T, F>(&self, f: F, bulk: bool) -> ApiResult<T>
    where
        T: Send + 'static,
        F: FnMut(&rusqlite::Connection) -> rusqlite::Result<ApiResult<T>> + Send + 'static,
    {
        let (tx, rx) = tokio::sync::oneshot::channel::<ApiResult<T>>();
        let call = Box::new(Typed { f, out: None, tx });
        self.jobs
            .0
            .send(Op { call, bulk })
            .map_err(|_| ApiError::Internal("the job writer has stopped".into()))?;
        rx.await
            .map_err(|_| ApiError::Internal("the job writer dropped a call".into()))?
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// A call that inserts each of `values` into `t`, counting its runs in `runs`; the
    /// receiver of its answer.
    fn inserts(
        values: &'static [i64],
        runs: Arc<AtomicUsize>,
    ) -> (Box<dyn Call>, tokio::sync::oneshot::Receiver<ApiResult<()>>) {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let f = move |conn: &rusqlite::Connection| {
            runs.fetch_add(1, Ordering::Relaxed);
            for v in values {
                conn.execute("INSERT INTO t (x) VALUES (?)", [v])?;
            }
            Ok(Ok(()))
        };
        (Box::new(Typed { f, out: None, tx }), rx)
    }

    fn table() -> rusqlite::Connection {
        let conn = rusqlite::Connection::open_in_memory().unwrap();
        conn.execute_batch("CREATE TABLE t (x INTEGER UNIQUE)")
            .unwrap();
        conn
    }

    fn stored(conn: &rusqlite::Connection) -> Vec<i64> {
        let mut stmt = conn.prepare("SELECT x FROM t ORDER BY x").unwrap();
        let rows = stmt.query_map([], |r| r.get(0)).unwrap();
        rows.collect::<rusqlite::Result<_>>().unwrap()
    }

    #[test]
    fn a_failing_call_rolls_back_alone_and_the_batch_commits() {
        let conn = table();
        let runs: Vec<Arc<AtomicUsize>> = (0..3).map(|_| Arc::default()).collect();
        // The middle call writes 2, then fails on the UNIQUE constraint.
        let (a, mut ra) = inserts(&[1], runs[0].clone());
        let (b, mut rb) = inserts(&[2, 2], runs[1].clone());
        let (c, mut rc) = inserts(&[3], runs[2].clone());
        transaction(&conn, vec![a, b, c]);
        assert!(ra.try_recv().unwrap().is_ok());
        assert!(matches!(rb.try_recv().unwrap(), Err(ApiError::Internal(_))));
        assert!(rc.try_recv().unwrap().is_ok());
        // 2 is gone with its call; 1 and 3 are committed.
        assert_eq!(stored(&conn), vec![1, 3]);
        // The first call ran twice (its first run rolled back with the batch), the failing
        // one twice, the last once (the straight run stopped at the failure).
        let runs: Vec<usize> = runs.iter().map(|r| r.load(Ordering::Relaxed)).collect();
        assert_eq!(runs, vec![2, 2, 1]);
        assert!(conn.is_autocommit(), "no transaction left open");
    }

    #[test]
    fn a_batch_without_failure_runs_each_call_once() {
        let conn = table();
        let runs: Arc<AtomicUsize> = Arc::default();
        let (a, mut ra) = inserts(&[1, 2], runs.clone());
        let (b, mut rb) = inserts(&[3], runs.clone());
        transaction(&conn, vec![a, b]);
        assert!(ra.try_recv().unwrap().is_ok() && rb.try_recv().unwrap().is_ok());
        assert_eq!(stored(&conn), vec![1, 2, 3]);
        assert_eq!(runs.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn a_failure_that_ends_the_transaction_fails_the_whole_batch() {
        // As SQLite may on SQLITE_FULL: the failing statement's error comes after SQLite
        // rolled the whole transaction back. The calls before it must not be answered as
        // committed (their work is gone), and no transaction may be left open.
        let conn = table();
        let runs: Arc<AtomicUsize> = Arc::default();
        let (a, mut ra) = inserts(&[1], runs.clone());
        let (tx, mut rb) = tokio::sync::oneshot::channel();
        let f = |conn: &rusqlite::Connection| {
            conn.execute_batch("ROLLBACK")?;
            conn.execute("INSERT INTO no_such_table VALUES (1)", [])?;
            Ok(Ok(()))
        };
        let b: Box<dyn Call> = Box::new(Typed { f, out: None, tx });
        let (c, mut rc) = inserts(&[3], runs.clone());
        transaction(&conn, vec![a, b, c]);
        assert!(
            ra.try_recv().unwrap().is_err(),
            "a call rolled back was answered ok"
        );
        assert!(rb.try_recv().unwrap().is_err());
        assert!(rc.try_recv().unwrap().is_err());
        assert_eq!(stored(&conn), Vec::<i64>::new());
        assert!(conn.is_autocommit(), "no transaction left open");
    }

    #[test]
    fn a_failing_call_alone_leaves_nothing() {
        let conn = table();
        let runs: Arc<AtomicUsize> = Arc::default();
        let (a, mut ra) = inserts(&[5, 5], runs.clone());
        transaction(&conn, vec![a]);
        assert!(matches!(ra.try_recv().unwrap(), Err(ApiError::Internal(_))));
        assert_eq!(stored(&conn), Vec::<i64>::new());
        assert_eq!(runs.load(Ordering::Relaxed), 1);
        assert!(conn.is_autocommit());
    }

    #[test]
    fn the_wal_is_cut_back_to_its_limit_when_it_starts_over() {
        let dir = std::env::temp_dir().join(format!("writer-wal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("db.sqlite");
        let conn = connection(&path).unwrap();
        conn.execute_batch("CREATE TABLE b (x BLOB)").unwrap();
        // A burst of 80 MiB with no checkpoint between (as under full load): the WAL grows.
        for _ in 0..10 {
            conn.execute_batch(
                "BEGIN; WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < 1024)
                 INSERT INTO b SELECT zeroblob(8192) FROM n; COMMIT;",
            )
            .unwrap();
        }
        let wal = || std::fs::metadata(dir.join("db.sqlite-wal")).unwrap().len() as i64;
        assert!(wal() > 80 << 20, "the burst is in the WAL: {} bytes", wal());
        // The load pauses: a checkpoint copies every frame, and the next write starts the WAL
        // over, cut back to the limit.
        let (_, log, copied): (i64, i64, i64) = conn
            .query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?))
            })
            .unwrap();
        assert_eq!(log, copied, "every frame copied");
        conn.execute_batch("INSERT INTO b VALUES (1)").unwrap();
        assert!(
            wal() <= super::super::WAL_SIZE_LIMIT_BYTES,
            "WAL of {} bytes after it started over",
            wal()
        );
        drop(conn);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
