//! One coordinator per database file: an exclusive `flock` on `FILE.lock` beside the
//! database, taken before anything touches the file and held for the life of the process.
//!
//! A second coordinator on the same file would run its start-up recovery against the first
//! one's live state (it removed an in-progress submission and granted every live lease a
//! grace period), so it must not start. The lock file holds the holder's pid, for the
//! message of the one refused. `flock` is released by the kernel when the holder dies, kill
//! -9 included, so a crash never leaves a stale lock; the pid in the file is only a note.
//! Programs that only read the file (the SQL console's child, `server backup`) take no lock.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The held lock of one database file; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct DbLock {
    /// The open lock file; the flock lives as long as this descriptor.
    _file: File,
    /// The lock file's path.
    pub path: PathBuf,
}

/// Why the lock was not taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds the lock.
    #[error(
        "database {db} is in use by another coordinator (pid {pid}, lock {lock}); \
         stop it first, or give this one another --db"
    )]
    InUse {
        db: PathBuf,
        lock: PathBuf,
        /// The holder's pid as its lock file says ("unknown" when unreadable).
        pid: String,
    },
    /// The lock file could not be opened or locked.
    #[error("lock {lock}: {source}")]
    Io {
        lock: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The lock file of the database at `db`: `db` with `.lock` appended.
pub fn lock_path(db: &Path) -> PathBuf {
    let mut name = db.as_os_str().to_os_string();
    name.push(".lock");
    PathBuf::from(name)
}

/// Takes the exclusive lock of `db` without waiting, and writes this process's pid into it.
pub fn lock(db: &Path) -> Result<DbLock, LockError> {
    let path = lock_path(db);
    let io = |source| LockError::Io {
        lock: path.clone(),
        source,
    };
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io)?;
    match file.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut text = String::new();
            let _ = file.read_to_string(&mut text);
            let pid = match text.trim() {
                "" => "unknown".to_string(),
                t => t.chars().take(20).collect(),
            };
            return Err(LockError::InUse {
                db: db.to_path_buf(),
                lock: path,
                pid,
            });
        }
        Err(TryLockError::Error(e)) => return Err(io(e)),
    }
    file.set_len(0).map_err(io)?;
    file.seek(SeekFrom::Start(0)).map_err(io)?;
    writeln!(file, "{}", std::process::id()).map_err(io)?;
    file.flush().map_err(io)?;
    Ok(DbLock { _file: file, path })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_the_same_file_is_refused_with_the_holders_pid() {
        let dir = std::env::temp_dir().join(format!("db-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("db.sqlite");
        let first = lock(&db).expect("the first lock");
        // A second open file description of the same process conflicts like another process.
        match lock(&db) {
            Err(LockError::InUse { pid, .. }) => {
                assert_eq!(pid, std::process::id().to_string())
            }
            other => panic!("expected InUse, got {other:?}"),
        }
        drop(first);
        // Released with its descriptor: the next one takes it.
        let again = lock(&db).expect("the lock after release");
        drop(again);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
