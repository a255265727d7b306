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
            // Checkpoints run on the job writer's checkpointer thread, never in a commit.
            .pragma("wal_autocheckpoint", "0")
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
    })
}

/// Now, in Unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}
