//! The SQLite store, in WAL mode with a busy timeout. Migrations from `migrations/` are
//! applied at start-up.
//!
//! - [`Db::write`]: the job/lease path (claims, heartbeats, completions, failures, expiry,
//!   cancellation) runs on one dedicated writer thread that owns a rusqlite connection with
//!   cached prepared statements. A call is one hand-off to that thread and one back, instead
//!   of one per statement through sqlx's worker thread. The thread takes every call queued
//!   at the time, runs each in its own SAVEPOINT inside one `BEGIN IMMEDIATE` transaction
//!   (group commit) and answers them only after the COMMIT: every call is still atomic and
//!   durable before it is acknowledged, a failing call rolls back alone.
//! - `writer`: a single sqlx connection for the other writes (submission, fits, packing
//!   uploads, sweep state). Its transactions start with a write, so they wait on the busy
//!   timeout for the job writer rather than fail.
//! - `reader`: a small pool of readers for GET endpoints.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

/// The migrations, embedded in the binary at build time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

use crate::error::{ApiError, ApiResult};

/// The connections over one database file.
#[derive(Clone, Debug)]
pub struct Db {
    /// The sqlx writer connection: writes off the job path (see the module doc).
    pub writer: SqlitePool,
    /// Readers for GET endpoints.
    pub reader: SqlitePool,
    /// The job writer thread.
    jobs: JobWriter,
}

/// What the writer thread runs: the call's work, returning how to answer it once the
/// transaction's fate is known.
type Op = Box<dyn FnOnce(&rusqlite::Connection) -> Reply + Send>;
/// Answers a call with the outcome of the COMMIT.
type Reply = Box<dyn FnOnce(Result<(), String>) + Send>;

/// Most calls committed together.
const MAX_BATCH: usize = 64;

#[derive(Clone)]
struct JobWriter(Arc<mpsc::Sender<Op>>);

impl std::fmt::Debug for JobWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("JobWriter")
    }
}

fn writer_connection(path: &Path) -> rusqlite::Result<rusqlite::Connection> {
    let conn = rusqlite::Connection::open(path)?;
    conn.busy_timeout(Duration::from_secs(10))?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    conn.pragma_update(None, "foreign_keys", "ON")?;
    conn.set_prepared_statement_cache_capacity(64);
    Ok(conn)
}

fn writer_loop(conn: rusqlite::Connection, rx: mpsc::Receiver<Op>) {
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

fn options(path: &Path) -> Result<SqliteConnectOptions, sqlx::Error> {
    Ok(
        SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // NORMAL in WAL mode: a commit survives a crash of the process (kill -9); only a
            // power loss may drop the last transactions.
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true),
    )
}

/// Why the database could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error(transparent)]
    Sqlx(#[from] sqlx::Error),
    #[error(transparent)]
    Migrate(#[from] sqlx::migrate::MigrateError),
}

/// Opens (creating if needed) the database at `path` and applies the migrations.
pub async fn open(path: &Path) -> Result<Db, OpenError> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir).map_err(sqlx::Error::Io)?;
        }
    }
    let writer = SqlitePoolOptions::new()
        .max_connections(1)
        .min_connections(1)
        // A ping before every acquire would double the round trips of the hot path.
        .test_before_acquire(false)
        .connect_with(options(path)?)
        .await?;
    MIGRATOR.run(&writer).await?;
    let reader = SqlitePoolOptions::new()
        .max_connections(4)
        .test_before_acquire(false)
        .connect_with(options(path)?)
        .await?;
    let conn = writer_connection(path).map_err(|e| sqlx::Error::Configuration(Box::new(e)))?;
    let (tx, rx) = mpsc::channel();
    let name = PathBuf::from(path);
    std::thread::Builder::new()
        .name("job-writer".into())
        .spawn(move || {
            writer_loop(conn, rx);
            tracing::debug!(db = %name.display(), "job writer stopped");
        })
        .map_err(sqlx::Error::Io)?;
    Ok(Db {
        writer,
        reader,
        jobs: JobWriter(Arc::new(tx)),
    })
}

/// Now, in Unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}
