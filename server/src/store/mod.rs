//! The SQLite store: one file in WAL mode, reached two ways, each for what it is best at.
//!
//! - The **job writer thread** ([`Db::write`], [`writer`]): one rusqlite connection that runs
//!   every state change of jobs and the only code that writes `jobs` and `job_events`
//!   ([`events`]): submission, claims, heartbeats, completions, failures, expiry,
//!   cancellation. Calls that arrive together are committed together (group commit), each
//!   atomic (a failing call rolls back alone: [`writer`]), and answered after the commit. The lease path is the hot path
//!   (thousands of round trips a second): one hand-off per call and cached statements beat
//!   sqlx's one hand-off per statement, and one writer means no `database is locked` between
//!   two writers of the same rows.
//!   Every other write (packing uploads, fits, a sweep's end) goes through it too, so
//!   every write is answered only after its COMMIT, and after a failed COMMIT (a full
//!   disk) the thread checks with SQLite that no transaction is left open.
//! - **a sqlx pool** (async): `reader`, a few connections for the GET endpoints, the sweep
//!   watcher and the convergence studies. At start-up one sqlx connection applies the
//!   migrations and is closed.
//!
//! Why no sqlx connection writes at run time (a sqlx-sqlite 0.8.6 bug): sqlx counts a
//! connection's transaction depth itself and lowers it only when its COMMIT or ROLLBACK
//! statement succeeds. When SQLite has already rolled a transaction back on its own (it may
//! on `SQLITE_FULL`), the COMMIT fails, the ROLLBACK sqlx sends on drop fails too ("no
//! transaction is active"), and the depth stays at 1. The next `begin()` then sends
//! `SAVEPOINT _sqlx_savepoint_1`, which in autocommit mode opens a transaction; if that one
//! fails as well, sqlx answers with `ROLLBACK TO SAVEPOINT`, which leaves the transaction
//! open. From then on every statement of the connection runs inside it, is never committed,
//! and holds the write lock: the job writer gets "database is locked" until a restart.
//! Minimal reproduction (the test `sqlx_leaves_a_transaction_open_after_sqlite_rolled_one_back`
//! below): `begin()`, a `ROLLBACK` sent through the transaction behind sqlx's back (standing
//! in for SQLite's own), `commit()` fails; `begin()`, an INSERT, drop without commit; then
//! a plain INSERT on the connection succeeds, yet another connection never sees it and
//! cannot write.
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

pub mod backup;
pub mod columns;
pub mod console;
pub mod events;
pub mod field_columns;
pub mod frames;
pub mod group_keys;
pub mod lock;
pub mod packings;
pub mod runs;
pub mod writer;

/// The migrations, embedded in the binary at build time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

/// The connections over one database file.
#[derive(Clone, Debug)]
pub struct Db {
    /// Readers for GET endpoints.
    pub reader: SqlitePool,
    /// The job writer thread.
    jobs: writer::JobWriter,
    /// Unix ms of the last probe that passed ([`Db::probe`]).
    probed_ms: Arc<AtomicI64>,
    /// This process's exclusive lock of the file ([`lock`]), held while any clone lives.
    _lock: Arc<lock::DbLock>,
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

/// What the WAL file is cut back to when SQLite starts it over [bytes] (`journal_size_limit`,
/// on every connection that writes). Under a steady stream of commits the WAL starts over
/// only once the load pauses and a checkpoint has copied every frame (store::writer); a
/// burst can grow it by about 24 kB a round trip, and without the limit the file would keep
/// that size for good.
pub(crate) const WAL_SIZE_LIMIT_BYTES: i64 = 64 << 20;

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
            .pragma("journal_size_limit", WAL_SIZE_LIMIT_BYTES.to_string())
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
    /// Another coordinator holds the file, or its lock cannot be taken.
    #[error(transparent)]
    Lock(#[from] lock::LockError),
}

/// Takes the file's exclusive lock ([`lock`]), then opens (creating if needed) the database
/// at `path`, applies the migrations and starts the job writer thread.
pub async fn open(path: &Path) -> Result<Db, OpenError> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir).map_err(sqlx::Error::Io)?;
        }
    }
    let held = lock::lock(path)?;
    {
        // The migrations, on a connection of their own that is closed before anything runs.
        let migrator = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options(path)?)
            .await?;
        // Then the columns and the view that come from dem::fields (store::field_columns).
        let added = async {
            MIGRATOR.run(&migrator).await?;
            let mut conn = migrator.acquire().await?;
            Ok::<_, OpenError>(field_columns::sync(&mut conn).await?)
        }
        .await;
        migrator.close().await;
        for column in added? {
            tracing::info!(%column, "added the column of a new field");
        }
    }
    let reader = SqlitePoolOptions::new()
        .max_connections(4)
        .test_before_acquire(false)
        .connect_with(options(path)?)
        .await?;
    let jobs = writer::start(path).map_err(sqlx::Error::Io)?;
    Ok(Db {
        reader,
        jobs,
        probed_ms: Arc::new(AtomicI64::new(0)),
        _lock: Arc::new(held),
    })
}

/// Now, in Unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use rusqlite::Connection;

    /// The sqlx-sqlite bug of the module documentation, reproduced: while it holds, no sqlx
    /// connection may write at run time. When this test fails, sqlx has fixed it.
    #[tokio::test]
    async fn sqlx_leaves_a_transaction_open_after_sqlite_rolled_one_back() {
        use sqlx::{Connection as _, Executor as _};
        let dir = std::env::temp_dir().join(format!("sqlx-depth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("db.sqlite");
        let _ = std::fs::remove_file(&path);
        let mut conn = sqlx::SqliteConnection::connect_with(&super::options(&path).unwrap())
            .await
            .unwrap();
        conn.execute("CREATE TABLE t (x INTEGER)").await.unwrap();
        // 1. SQLite rolls the transaction back on its own; sqlx's COMMIT then fails.
        let mut tx = conn.begin().await.unwrap();
        tx.execute("ROLLBACK").await.unwrap();
        assert!(
            tx.commit().await.is_err(),
            "COMMIT without a transaction fails"
        );
        // 2. The next transaction fails too and is dropped (sqlx: ROLLBACK TO SAVEPOINT).
        let mut tx = conn.begin().await.unwrap();
        tx.execute("INSERT INTO t VALUES (1)").await.unwrap();
        drop(tx);
        // 3. A plain write "succeeds", but runs inside a transaction nobody will commit.
        conn.execute("INSERT INTO t VALUES (2)").await.unwrap();
        let other = Connection::open(&path).unwrap();
        let seen: i64 = other
            .query_row("SELECT COUNT(*) FROM t", [], |r| r.get(0))
            .unwrap();
        assert_eq!(seen, 0, "the acknowledged INSERT is not committed");
        other.busy_timeout(std::time::Duration::ZERO).unwrap();
        let locked = other.execute("INSERT INTO t VALUES (3)", []).unwrap_err();
        assert!(locked.to_string().contains("locked"), "{locked}");
        drop(other);
        drop(conn);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The migrations' SQL up to and including `last`, in order.
    fn migrations(last: i64) -> Vec<String> {
        super::MIGRATOR
            .iter()
            .filter(|m| m.version <= last)
            .map(|m| m.sql.to_string())
            .collect()
    }

    /// A result row as 0001-0003 stored it: the fit group with v_inf and seed written as 0.
    fn old_group_key(scene: &dem::Scene) -> String {
        let mut s = scene.clone();
        s.v_inf = 0.0;
        s.seed = 0;
        serde_json::to_string(&s).unwrap()
    }

    #[test]
    fn a_database_of_0003_migrates_forward_with_every_scene_field() {
        let conn = Connection::open_in_memory().unwrap();
        // Rows of `results`, `sweep_jobs` and `fits` alone: their jobs and sweeps do not matter.
        conn.execute_batch("PRAGMA foreign_keys = OFF").unwrap();
        for sql in migrations(3) {
            conn.execute_batch(&sql).unwrap();
        }
        let scenes = [
            dem::Scene::default(),
            dem::Scene {
                clearance_ratio: 0.75,
                youngs_modulus: 1e5,
                polydispersity: 0.0,
                dt_fraction: 0.025,
                stop_time: Some(12.5),
                sample_interval: Some(1e-3),
                stop_after_peak: Some(0.5),
                snapshot_at_peak: true,
                allow_unsafe: true,
                seed: 12,
                v_inf: 2.5,
                ..dem::Scene::default()
            },
        ];
        for (k, s) in scenes.iter().enumerate() {
            let id = k as i64 + 1;
            conn.execute(
                "INSERT INTO results (job_id, token, group_key, plate_width, depth_ratio,
                    width_ratio, clearance_ratio, youngs_modulus, restitution, friction,
                    polydispersity, v_inf, tau, dt_fraction, seed, stop_displacement, f0,
                    t_peak, delta_y_peak, f_s, m_h, n_gamma, t_w, rho, plate_grains,
                    plate_mass, f_initial, steps, dt, grains, max_overlap, wall_s, result,
                    series_len, series, finished_ms, stop_after_peak)
                 VALUES (?1, 1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15,
                    1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, '{}', 0, x'', 0, ?16)",
                rusqlite::params![
                    id,
                    old_group_key(s),
                    s.plate_width,
                    s.depth_ratio,
                    s.width_ratio,
                    s.clearance_ratio,
                    s.youngs_modulus,
                    s.restitution,
                    s.friction,
                    s.polydispersity,
                    s.v_inf,
                    s.tau,
                    s.dt_fraction,
                    s.seed as i64,
                    s.stop_displacement,
                    s.stop_after_peak,
                ],
            )
            .unwrap();
            conn.execute(
                "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
                 VALUES ('s', ?1, 0, 0, 0)",
                [id],
            )
            .unwrap();
            conn.execute(
                "INSERT INTO fits (sweep_id, group_key, plate_width, depth_ratio, width_ratio,
                    youngs_modulus, restitution, friction, polydispersity, tau, dt_fraction,
                    stop_displacement, runs, velocities, realizations, f_s, m_h, t_w,
                    model_alpha, updated_ms)
                 VALUES ('s', ?1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0)",
                [old_group_key(s)],
            )
            .unwrap();
        }
        for sql in migrations(i64::MAX).iter().skip(3) {
            conn.execute_batch(sql).unwrap();
        }
        let names: Vec<&str> = dem::fields::SCENE_FIELDS.iter().map(|f| f.name).collect();
        for (k, s) in scenes.iter().enumerate() {
            let id = k as i64 + 1;
            let (key, values): (String, String) = conn
                .query_row(
                    &format!(
                        "SELECT group_key, json_array({}) FROM runs WHERE run_id = ?",
                        names.join(", ")
                    ),
                    [id],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .unwrap();
            // The migrated key is byte for byte the key this build writes.
            assert_eq!(key, dem::fields::group_key(s, None), "scene {k}");
            // Every field of the row is the scene's (flags 0/1, unset NULL).
            let values: Vec<serde_json::Value> = serde_json::from_str(&values).unwrap();
            let expect = dem::fields::scene_values(s);
            for (name, v) in names.iter().zip(&values) {
                let want = match &expect[*name] {
                    serde_json::Value::Bool(b) => serde_json::json!(i64::from(*b)),
                    other => other.clone(),
                };
                assert_eq!(*v, want, "scene {k}: {name}");
            }
            let (fit_key, clearance, stop_time, flag): (String, f64, Option<f64>, i64) = conn
                .query_row(
                    "SELECT group_key, clearance_ratio, stop_time, allow_unsafe FROM fits
                     WHERE group_key = ?",
                    [&key],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )
                .unwrap();
            assert_eq!(fit_key, key);
            assert_eq!(clearance, s.clearance_ratio);
            assert_eq!(stop_time, s.stop_time);
            assert_eq!(flag, i64::from(s.allow_unsafe));
        }
    }
}
