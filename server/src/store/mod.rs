//! The SQLite store: one file in WAL mode, reached two ways, each for what it is best at.
//!
//! - The **job writer thread** ([`Db::write`], [`writer`]): one rusqlite connection that runs
//!   every state change of jobs and the only code that writes `jobs` and `job_events`
//!   ([`events`]): submission, claims, heartbeats, completions, failures, expiry,
//!   cancellation. Calls that arrive together are committed together (group commit), each
//!   in its own savepoint, and answered after the commit. The lease path is the hot path
//!   (thousands of round trips a second): one hand-off per call and cached statements beat
//!   sqlx's one hand-off per statement, and one writer means no `database is locked` between
//!   two writers of the same rows.
//! - **sqlx pools** (async, for everything else): `reader`, a few connections for the GET
//!   endpoints, the sweep watcher and the convergence studies; `writer`, one connection for
//!   the writes off the job path (migrations at start-up, packing uploads, fits, a sweep's
//!   end). Its transactions start with a write, so they wait on the busy timeout for the job
//!   writer rather than fail.
//!
//! Migrations from `migrations/` are applied at start-up ([`MIGRATOR`]).

use std::path::Path;
use std::str::FromStr;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

pub mod events;
pub mod writer;

/// The migrations, embedded in the binary at build time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

/// The connections over one database file.
#[derive(Clone, Debug)]
pub struct Db {
    /// The sqlx writer connection: writes off the job path (see the module doc).
    pub writer: SqlitePool,
    /// Readers for GET endpoints.
    pub reader: SqlitePool,
    /// The job writer thread.
    jobs: writer::JobWriter,
    /// Unix ms of the last probe that passed ([`Db::probe`]).
    probed_ms: Arc<AtomicI64>,
}

/// Longest a [`Db::probe`] waits for each of its checks.
pub const PROBE_TIMEOUT: Duration = Duration::from_secs(1);

/// How long a passed probe is taken as still true [ms] (a flood of probes costs one write a
/// second).
const PROBE_REUSE_MS: i64 = 1000;

/// Why the database is not usable.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// The job writer thread did not commit a write in time, or has stopped.
    #[error("job writer: {0}")]
    Writer(String),
    /// The reader pool did not answer a read in time.
    #[error("readers: {0}")]
    Reader(String),
}

impl Db {
    /// Whether the store is usable: the job writer thread commits a one-row write (the
    /// `health` table) and a reader answers, each within [`PROBE_TIMEOUT`].
    pub async fn probe(&self) -> Result<(), ProbeError> {
        let now = now_ms();
        if now - self.probed_ms.load(Ordering::Relaxed) < PROBE_REUSE_MS {
            return Ok(());
        }
        let write = self.write(move |conn| {
            conn.execute(
                "INSERT INTO health (id, probed_ms) VALUES (1, ?1)
                 ON CONFLICT (id) DO UPDATE SET probed_ms = excluded.probed_ms",
                [now],
            )?;
            Ok(Ok(()))
        });
        match tokio::time::timeout(PROBE_TIMEOUT, write).await {
            Err(_) => {
                return Err(ProbeError::Writer(format!(
                    "no commit within {} ms",
                    PROBE_TIMEOUT.as_millis()
                )))
            }
            Ok(Err(e)) => return Err(ProbeError::Writer(e.to_string())),
            Ok(Ok(())) => {}
        }
        let read = sqlx::query_scalar::<_, i64>("SELECT probed_ms FROM health WHERE id = 1")
            .fetch_one(&self.reader);
        match tokio::time::timeout(PROBE_TIMEOUT, read).await {
            Err(_) => Err(ProbeError::Reader(format!(
                "no answer within {} ms",
                PROBE_TIMEOUT.as_millis()
            ))),
            Ok(Err(e)) => Err(ProbeError::Reader(e.to_string())),
            Ok(Ok(_)) => {
                self.probed_ms.store(now, Ordering::Relaxed);
                Ok(())
            }
        }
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
    /// The file could not be opened or created.
    #[error(transparent)]
    Sqlx(#[from] sqlx::Error),
    /// A migration failed (or the file holds migrations this binary does not know).
    #[error(transparent)]
    Migrate(#[from] sqlx::migrate::MigrateError),
}

/// Opens (creating if needed) the database at `path`, applies the migrations and starts the
/// job writer thread.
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
    let jobs = writer::start(path).map_err(sqlx::Error::Io)?;
    Ok(Db {
        writer,
        reader,
        jobs,
        probed_ms: Arc::new(AtomicI64::new(0)),
    })
}

/// Now, in Unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}
