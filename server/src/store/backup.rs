//! `server backup`: a consistent copy of a database while a coordinator writes to it.
//!
//! SQLite's `VACUUM INTO` reads the source in one read transaction, so the copy is the
//! database as of one commit, whatever commits come after it: in WAL mode a reader neither
//! blocks the coordinator's writers nor is blocked by them. The copy is written beside its
//! destination as `TO.partial`, checked (`PRAGMA quick_check`), synced, and only then
//! renamed to `TO`: a destination that exists is always a whole, checked backup. The
//! backup takes no lock of the coordinator's ([`crate::store::lock`]): it only reads.
//!
//! Restore: stop the coordinator, replace its file by the backup (and remove the old
//! file's `-wal` and `-shm`), start it again (docs/service.md, "Backup and restore").

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rusqlite::{Connection, OpenFlags};

/// What a backup made.
#[derive(Debug, Clone)]
pub struct BackupReport {
    /// The backup's path.
    pub to: PathBuf,
    /// Its size [bytes].
    pub bytes: u64,
    /// Finished uplift tests in it [-].
    pub results: i64,
    /// Time taken, copy and check [s].
    pub took: Duration,
}

/// Why a backup was not made.
#[derive(Debug, thiserror::Error)]
pub enum BackupError {
    /// The source does not exist (a backup must not create an empty database).
    #[error("database {0} does not exist")]
    NoDatabase(PathBuf),
    /// The destination exists: a backup never overwrites one.
    #[error("{0} exists: remove it or choose another --to")]
    Exists(PathBuf),
    /// SQLite failed reading the source or writing the copy.
    #[error("{path}: {source}")]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    /// The copy did not pass `PRAGMA quick_check`.
    #[error("the copy {path} failed its check: {answer}")]
    Check { path: PathBuf, answer: String },
    /// A file operation on the copy failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// How long the backup's read waits for a lock it needs [s] (checkpoints can hold one).
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

/// Copies `db` into `to` consistently (module documentation).
pub fn backup(db: &Path, to: &Path) -> Result<BackupReport, BackupError> {
    let started = Instant::now();
    if !db.exists() {
        return Err(BackupError::NoDatabase(db.to_path_buf()));
    }
    if to.exists() {
        return Err(BackupError::Exists(to.to_path_buf()));
    }
    let mut partial = to.as_os_str().to_os_string();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| BackupError::Io { path, source }
    };
    match std::fs::remove_file(&partial) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(io(&partial)(e)),
    }
    let sqlite = |path: &Path| {
        let path = path.to_path_buf();
        move |source| BackupError::Sqlite { path, source }
    };
    let source = Connection::open_with_flags(
        db,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(sqlite(db))?;
    source.busy_timeout(BUSY_TIMEOUT).map_err(sqlite(db))?;
    let target = partial.to_string_lossy().to_string();
    source
        .execute("VACUUM INTO ?1", [&target])
        .map_err(sqlite(db))?;
    drop(source);
    let (answer, results) = {
        let copy = Connection::open_with_flags(&partial, OpenFlags::SQLITE_OPEN_READ_ONLY)
            .map_err(sqlite(&partial))?;
        let answer: String = copy
            .query_row("PRAGMA quick_check", [], |r| r.get(0))
            .map_err(sqlite(&partial))?;
        let results: i64 = copy
            .query_row("SELECT COUNT(*) FROM results", [], |r| r.get(0))
            .map_err(sqlite(&partial))?;
        (answer, results)
    };
    if answer != "ok" {
        return Err(BackupError::Check {
            path: partial,
            answer,
        });
    }
    std::fs::File::open(&partial)
        .and_then(|f| f.sync_all())
        .map_err(io(&partial))?;
    std::fs::rename(&partial, to).map_err(io(to))?;
    if let Some(dir) = to.parent().filter(|d| !d.as_os_str().is_empty()) {
        // The rename itself survives a power loss once the folder is synced.
        let _ = std::fs::File::open(dir).and_then(|d| d.sync_all());
    }
    let bytes = std::fs::metadata(to).map_err(io(to))?.len();
    Ok(BackupReport {
        to: to.to_path_buf(),
        bytes,
        results,
        took: started.elapsed(),
    })
}
