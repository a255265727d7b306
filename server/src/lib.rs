//! `server`: the sweep coordinator.
//!
//! Users submit sweeps over REST; the server validates and expands them into packing and
//! uplift jobs ([`sweep`], [`submission`]), stores everything in SQLite ([`store`]: the sqlx
//! pools and the job writer thread; migrations in `migrations/`), and hands jobs to pull
//! workers under leases with fencing tokens ([`leases`], [`completion`]; the wire types are
//! the `protocol` crate's). Results land in `results` ([`results`]) and the `runs` view
//! ([`runs`]), fits in `fits` ([`fits`]); [`status`] reports progress; the SQL console
//! ([`sql`]) lets users query them read-only; [`convergence`] compares a sweep's runs across
//! the numerical knobs it varies. The HTTP handlers ([`routes`]) parse, call these, answer.
//!
//! Main types: [`Config`] (also the command line), [`AppState`], [`app`] (the router, for
//! tests), [`start`] (bind, migrate, spawn the background tasks, serve).
//!
//! Background tasks (`tasks.rs`, [`feed`]): the lease reaper (requeues expired leases), the
//! sweep watcher (marks sweeps done, refreshes their fits as results land) and the progress
//! feed (one snapshot of every sweep's progress for all event streams).
//!
//! At start-up, before serving: sweeps whose submission a crash interrupted are removed and
//! the leases that were live get one lease period of grace ([`leases::grant_grace`]).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use axum::extract::DefaultBodyLimit;
use axum::Router;
use tokio::sync::Notify;
use tower_http::compression::CompressionLayer;
use tower_http::trace::TraceLayer;

pub mod analysis;
pub mod api;
pub mod config;
pub mod definition;
pub mod error;
pub mod jobs;
pub mod store;
mod tasks;

pub use config::{
    Config, DEFAULT_GRAIN_STEPS_PER_CORE_SECOND, DEFAULT_PACKING_GRAIN_STEPS_PER_CORE_SECOND,
};

/// Body limit of ordinary JSON requests [bytes].
pub const BODY_LIMIT: usize = 1 << 20;
/// Body limit of packing uploads and job completions (which carry the F series) [bytes].
pub const LARGE_BODY_LIMIT: usize = 64 << 20;

/// Shared state of the handlers.
#[derive(Clone)]
pub struct AppState(Arc<Inner>);

/// What [`AppState`] holds.
pub struct Inner {
    /// The database pools.
    pub db: store::Db,
    /// Start-up configuration.
    pub config: Config,
    /// Woken whenever a job may have become claimable.
    pub work: Notify,
    /// Set when the server shuts down: long polls answer at once.
    pub stopping: AtomicBool,
    /// Woken when `stopping` is set.
    pub stop: Notify,
    /// The SQL console (one child process per statement, capped).
    pub sql: store::console::Console,
    /// The progress snapshot every event stream reads.
    pub feed: analysis::feed::Feed,
    /// The cap on open event streams.
    pub streams: analysis::feed::Streams,
    /// Convergence studies, kept until the sweep's finished runs change.
    pub studies: analysis::convergence::Cache,
    /// Each sweep's measured cost, kept between requests ([`analysis::status::ActualCache`]).
    pub actuals: analysis::status::ActualCache,
    /// The jobs leased out, as their claims answered them (what completions check).
    pub leased: jobs::lease_cache::Leased,
    /// The memory bound of sweep expansions (estimates and submissions).
    pub expansions: analysis::estimate::ExpansionBudget,
}

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// State over an opened database.
    pub fn new(db: store::Db, config: Config) -> Self {
        let sql = store::console::Console::new(
            config
                .sql_console_exe
                .clone()
                .unwrap_or_else(store::console::default_exe),
            config.db.clone(),
            config.sql_concurrency,
            store::console::Limits {
                max_rows: config.sql_max_rows,
                max_bytes: config.sql_max_mib << 20,
                time_limit_ms: config.sql_time_limit.as_millis() as u64,
                max_value_bytes: store::console::MAX_VALUE_BYTES,
                heap_bytes: (config.sql_memory_mib as i64) << 20,
            },
        );
        let config_streams = config.max_streams;
        AppState(Arc::new(Inner {
            db,
            sql,
            config,
            work: Notify::new(),
            stopping: AtomicBool::new(false),
            stop: Notify::new(),
            feed: analysis::feed::Feed::new(),
            streams: analysis::feed::Streams::new(config_streams),
            studies: analysis::convergence::Cache::default(),
            actuals: analysis::status::ActualCache::default(),
            leased: jobs::lease_cache::Leased::default(),
            expansions: analysis::estimate::ExpansionBudget::default(),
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
        .merge(api::sweeps::router(&state))
        .merge(api::sweep_runs::router())
        .merge(api::events::router())
        .merge(api::jobs::router(&state))
        .merge(api::packings::router(&state))
        .merge(api::runs::router())
        .merge(api::frames::router(&state))
        .merge(api::sql::router(&state))
        .merge(api::meta::router())
        .merge(api::openapi::router())
        .merge(api::web::router())
        // Every body is within BODY_LIMIT unless its route says more (packings, completions):
        // a route's own DefaultBodyLimit, set closer to the handler, wins.
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        // gzip for clients that ask (browsers): the plotting library shrinks from 1.1 MB to
        // about 0.37 MB. Event streams are never compressed (tower-http's default predicate).
        .layer(CompressionLayer::new())
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Errors that stop the server from starting.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// A token that is empty would let every request in.
    #[error("--token must not be empty")]
    EmptyToken,
    /// Off loopback, every write and worker call must need a token.
    #[error(
        "refusing to listen on {0} (not loopback) without a token: pass --token or set SWEEP_TOKEN"
    )]
    NoTokenOffLoopback(SocketAddr),
    /// The database file cannot be opened or created.
    #[error("database {path}: {source}")]
    Database {
        path: PathBuf,
        #[source]
        source: sqlx::Error,
    },
    /// Another coordinator runs on the same database file (or its lock failed).
    #[error(transparent)]
    Lock(store::lock::LockError),
    /// A migration failed.
    #[error("database {path}: migrations: {source}")]
    Migrate {
        path: PathBuf,
        #[source]
        source: sqlx::migrate::MigrateError,
    },
    /// The start-up recovery (interrupted submissions, lease grace) failed.
    #[error("database: start-up recovery: {0}")]
    Recover(String),
    /// The address cannot be bound.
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
    if config.token.as_deref() == Some("") {
        return Err(StartError::EmptyToken);
    }
    if config.token.is_none() && !config.listen.ip().is_loopback() {
        return Err(StartError::NoTokenOffLoopback(config.listen));
    }
    let db = store::open(&config.db).await.map_err(|e| match e {
        store::OpenError::Sqlx(source) => StartError::Database {
            path: config.db.clone(),
            source,
        },
        store::OpenError::Migrate(source) => StartError::Migrate {
            path: config.db.clone(),
            source,
        },
        store::OpenError::Lock(e) => StartError::Lock(e),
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
    let lease_ms = config.lease.as_millis() as i64;
    let recovered = async {
        jobs::submission::recover(&db).await?;
        store::group_keys::sync(&db).await?;
        jobs::leases::grant_grace(&db, lease_ms).await
    };
    if let Err(e) = recovered.await {
        return Err(StartError::Recover(e.to_string()));
    }
    let state = AppState::new(db, config);
    tokio::spawn(tasks::reaper(state.clone()));
    tokio::spawn(analysis::feed::run(state.clone()));
    tokio::spawn(tasks::sweep_watcher(state.clone()));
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
