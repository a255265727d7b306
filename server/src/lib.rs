//! `server`: the sweep coordinator.
//!
//! Users submit sweeps over REST; the server validates and expands them into packing and
//! uplift jobs (see [`sweep`]), stores everything in SQLite ([`db`], migrations in
//! `migrations/`), and hands jobs to pull workers under leases with fencing tokens
//! ([`jobs`]). Results land in the `runs` view and the `fits` table ([`fits`]); the SQL
//! console ([`sql`]) lets users query them read-only; [`convergence`] compares a sweep's
//! runs across the numerical knobs it varies.
//!
//! Main types: [`Config`], [`AppState`], [`app`] (the router, for tests), [`start`] (bind,
//! migrate, spawn the background tasks, serve).
//!
//! Background tasks: the lease reaper (requeues expired leases) and the sweep watcher (marks
//! sweeps done and refreshes their fits).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use tokio::sync::Notify;
use tower_http::compression::CompressionLayer;
use tower_http::trace::TraceLayer;

pub mod auth;
pub mod convergence;
pub mod db;
pub mod error;
pub mod extract;
pub mod fits;
pub mod jobs;
pub mod openapi;
pub mod routes;
pub mod sql;
pub mod sweep;

/// Body limit of ordinary JSON requests [bytes].
pub const BODY_LIMIT: usize = 1 << 20;
/// Body limit of packing uploads and job completions (which carry the F series) [bytes].
pub const LARGE_BODY_LIMIT: usize = 64 << 20;

/// Everything the server can be told at start-up.
#[derive(Clone, Debug)]
pub struct Config {
    /// SQLite database file (created with its folder if missing).
    pub db: PathBuf,
    /// Address to listen on; port 0 picks a free port (see [`Running::addr`]).
    pub listen: SocketAddr,
    /// Bearer token required by every write and worker endpoint; None: no auth (loopback only).
    pub token: Option<String>,
    /// Lease length of a claimed job.
    pub lease: Duration,
    /// Claims after which a failure or expiry is final.
    pub max_attempts: i64,
    /// Most uplift tests one sweep may expand to.
    pub max_jobs: u64,
    /// Grain-steps per core-second used for the estimates (a `dem bench --threads 1` figure).
    pub grain_steps_per_core_second: f64,
    /// Time limit of one SQL console statement.
    pub sql_time_limit: Duration,
    /// Row cap of one SQL console answer.
    pub sql_max_rows: usize,
    /// Longest a claim long-polls before answering 204.
    pub max_claim_wait: Duration,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            db: PathBuf::from("data/sweeps.sqlite"),
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: None,
            lease: Duration::from_secs(30),
            max_attempts: 3,
            max_jobs: 100_000,
            grain_steps_per_core_second: DEFAULT_GRAIN_STEPS_PER_CORE_SECOND,
            sql_time_limit: Duration::from_secs(2),
            sql_max_rows: 10_000,
            max_claim_wait: Duration::from_secs(30),
        }
    }
}

/// `dem bench --threads 1 --grains 1000` on the development machine gave 1.8e7 grain-steps
/// per second on a dense packing; uplift tests run a little slower per grain (plate, list
/// rebuilds), so estimates use 1.5e7. Override with `--grain-steps-per-core-second`.
pub const DEFAULT_GRAIN_STEPS_PER_CORE_SECOND: f64 = 1.5e7;

/// Shared state of the handlers.
#[derive(Clone)]
pub struct AppState(Arc<Inner>);

/// What [`AppState`] holds.
pub struct Inner {
    /// The database pools.
    pub db: db::Db,
    /// Start-up configuration.
    pub config: Config,
    /// Woken whenever a job may have become claimable.
    pub work: Notify,
    /// Set when the server shuts down: long polls answer at once.
    pub stopping: AtomicBool,
    /// Woken when `stopping` is set.
    pub stop: Notify,
}

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// State over an opened database.
    pub fn new(db: db::Db, config: Config) -> Self {
        AppState(Arc::new(Inner {
            db,
            config,
            work: Notify::new(),
            stopping: AtomicBool::new(false),
            stop: Notify::new(),
        }))
    }

    /// Whether shutdown has begun.
    pub fn is_stopping(&self) -> bool {
        self.stopping.load(Ordering::Relaxed)
    }
}

/// The whole HTTP API.
pub fn app(state: AppState) -> Router {
    Router::new()
        .merge(routes::sweeps::router(&state))
        .merge(routes::jobs::router(&state))
        .merge(routes::packings::router(&state))
        .merge(routes::runs::router())
        .merge(routes::sql::router())
        .merge(routes::meta::router())
        .merge(routes::web::router())
        // gzip for clients that ask (browsers): the plotting library shrinks from 1.1 MB to
        // about 0.37 MB. Event streams are never compressed (tower-http's default predicate).
        .layer(CompressionLayer::new())
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Errors that stop the server from starting.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(
        "refusing to listen on {0} (not loopback) without a token: pass --token or set SWEEP_TOKEN"
    )]
    NoTokenOffLoopback(SocketAddr),
    #[error("database {path}: {source}")]
    Database {
        path: PathBuf,
        #[source]
        source: sqlx::Error,
    },
    #[error("database {path}: migrations: {source}")]
    Migrate {
        path: PathBuf,
        #[source]
        source: sqlx::migrate::MigrateError,
    },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

/// A started server.
pub struct Running {
    /// The address actually bound (the real port when asked for port 0).
    pub addr: SocketAddr,
    /// The shared state (for in-process callers).
    pub state: AppState,
    /// Resolves when the server has stopped.
    pub task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl Running {
    /// Begins a graceful shutdown: long polls answer, in-flight requests finish.
    pub fn shutdown(&self) {
        self.state.stopping.store(true, Ordering::Relaxed);
        self.state.stop.notify_waiters();
        self.state.work.notify_waiters();
    }
}

/// Opens the database (applying migrations), binds, spawns the background tasks and serves
/// until [`Running::shutdown`].
pub async fn start(config: Config) -> Result<Running, StartError> {
    if config.token.is_none() && !config.listen.ip().is_loopback() {
        return Err(StartError::NoTokenOffLoopback(config.listen));
    }
    let db = db::open(&config.db).await.map_err(|e| match e {
        db::OpenError::Sqlx(source) => StartError::Database {
            path: config.db.clone(),
            source,
        },
        db::OpenError::Migrate(source) => StartError::Migrate {
            path: config.db.clone(),
            source,
        },
    })?;
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .map_err(|source| StartError::Bind {
            addr: config.listen,
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| StartError::Bind {
        addr: config.listen,
        source,
    })?;
    let state = AppState::new(db, config);
    tokio::spawn(reaper(state.clone()));
    tokio::spawn(sweep_watcher(state.clone()));
    let router = app(state.clone());
    let stopping = state.clone();
    let task = tokio::spawn(async move {
        axum::serve(listener, router)
            .with_graceful_shutdown(async move {
                loop {
                    let stop = stopping.stop.notified();
                    if stopping.is_stopping() {
                        break;
                    }
                    stop.await;
                }
            })
            .await
    });
    Ok(Running { addr, state, task })
}

/// Requeues expired leases, a few times per lease length.
async fn reaper(state: AppState) {
    let period = (state.config.lease / 4).clamp(Duration::from_millis(50), Duration::from_secs(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !state.is_stopping() {
        tick.tick().await;
        match jobs::reap_expired(&state.db).await {
            Ok(0) => {}
            Ok(_) => state.work.notify_waiters(),
            Err(e) => tracing::error!(error = %e, "lease reaper"),
        }
    }
}

/// Marks sweeps whose jobs have all ended as done and refreshes their fits.
async fn sweep_watcher(state: AppState) {
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !state.is_stopping() {
        tick.tick().await;
        if let Err(e) = finish_sweeps(&state).await {
            tracing::error!(error = %e, "sweep watcher");
        }
    }
}

async fn finish_sweeps(state: &AppState) -> Result<(), error::ApiError> {
    let ended: Vec<(String,)> = sqlx::query_as(
        "SELECT s.id FROM sweeps s WHERE s.state = 'active' AND NOT EXISTS (
             SELECT 1 FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
             WHERE sj.sweep_id = s.id AND j.state IN ('waiting', 'queued', 'leased'))",
    )
    .fetch_all(&state.db.reader)
    .await?;
    for (id,) in ended {
        fits::refresh(&state.db, &id).await?;
        sqlx::query(
            "UPDATE sweeps SET state = 'done', finished_ms = ? WHERE id = ? AND state = 'active'",
        )
        .bind(db::now_ms())
        .bind(&id)
        .execute(&state.db.writer)
        .await?;
        tracing::info!(sweep = %id, "sweep done");
    }
    Ok(())
}
