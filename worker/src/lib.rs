//! `worker`: a pull worker. It claims jobs from the coordinator over HTTP, runs `dem` off the
//! async runtime, heartbeats, and reports results until they are acknowledged.
//!
//! Main items: [`Config`], [`run`] (the worker until shutdown), [`Stats`] (what it did and how
//! much of its busy time was spent outside `dem`), `job` (one claimed job to its outcome),
//! [`http`] (the TLS client and the token file), [`slurm`] (what a worker learns from Slurm),
//! [`sbatch`] (the job-array script of `worker sbatch`) and [`submit`] (its talk with the
//! coordinator and `sbatch`). The wire types are the `protocol` crate's, shared with the
//! server.
//!
//! Each slot runs one job at a time on a rayon pool of its own. The slots share the worker's
//! cores ([`threads::Cores`]): a job holds one core per thread and waits for them, and runs on
//! the threads `--threads` fixes or, by default, on as many as its grain count calls for
//! ([`threads::for_grains`]: one for a small test, the cores for a large one). A finished
//! result is retried until the coordinator acknowledges it (or rejects it as stale): a brief outage never loses work.
//! A completion also claims the slot's next job (`next`: one request a job instead of a
//! completion and a claim) when the slot's cores are free at once, the worker is not
//! stopping and has no deadline; otherwise, and when the queue was empty, the slot claims on
//! its own. With a deadline (the end of a Slurm allocation) a slot claims only jobs whose
//! estimate fits in the time left. The worker stops claiming on SIGTERM, at its deadline less
//! `drain_before`, or after `exit_when_idle` without work; then it drains (see [`drain`]):
//! running jobs that cannot finish within the grace are handed back at once (`release`: no
//! attempt charged), the others may finish.

use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dem::Packing;
use serde::Serialize;
use tokio::sync::Notify;
use tracing::{info, info_span, Instrument};

mod claim;
mod cputime;
pub mod drain;
pub mod http;
mod job;
pub mod sbatch;
pub mod slurm;
pub mod submit;
pub mod threads;

use claim::{claim, Claimed};
use drain::Stop;
use job::{run_job, JobWatch, Outcome};

/// How a worker runs.
#[derive(Clone, Debug)]
pub struct Config {
    /// Base URL of the coordinator, e.g. `http://127.0.0.1:8080` or `https://proxy:8443`.
    pub server: String,
    /// Jobs run at once.
    pub slots: usize,
    /// Cores the slots share: a job holds one per thread [-].
    pub cores: usize,
    /// Threads per job: fixed, or `None` for [`threads::for_grains`] of the job's grains.
    pub threads_per_job: Option<usize>,
    /// Bearer token, when the coordinator has one.
    pub token: Option<String>,
    /// PEM file of CA certificates trusted besides the system's (for https).
    pub ca_file: Option<PathBuf>,
    /// Name reported with claims (host-pid, or host-slurm-JOB_TASK in Slurm, by default).
    pub name: String,
    /// How long running jobs may finish after draining begins before being handed back.
    pub grace: Duration,
    /// Long-poll length of a claim [s].
    pub claim_wait_s: f64,
    /// Exit (successfully) once no job has run for this long.
    pub exit_when_idle: Option<Duration>,
    /// When the allocation ends. Jobs are claimed only when their estimate fits before
    /// `deadline - drain_before`, and draining starts then.
    pub deadline: Option<Instant>,
    /// How long before the deadline to stop claiming and drain.
    pub drain_before: Duration,
    /// Speed of one slot for deadline-aware claims [estimated grain-steps/s]; None: measured
    /// from this worker's finished jobs (the coordinator's one-core rate until the first).
    pub rate: Option<f64>,
}

impl Config {
    /// A config for `slots` slots sharing the machine's cores, threads per job by grain
    /// count.
    pub fn new(server: impl Into<String>, slots: usize) -> Self {
        let slots = slots.max(1);
        Config {
            server: server.into().trim_end_matches('/').to_string(),
            slots,
            cores: available_cores(),
            threads_per_job: None,
            token: None,
            ca_file: None,
            name: default_name(),
            grace: Duration::from_secs(60),
            claim_wait_s: 20.0,
            exit_when_idle: None,
            deadline: None,
            drain_before: Duration::ZERO,
            rate: None,
        }
    }
}

/// The cores this process may use (1 when unknown).
pub fn available_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The host name, from /etc/hostname (`worker` when unknown).
pub fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "worker".into())
}

/// `host-slurm-ARRAYJOB_TASK` (or `host-slurm-JOB`) inside a Slurm allocation, else
/// `host-pid`.
pub fn default_name() -> String {
    slurm::worker_name(
        &host_name(),
        std::process::id(),
        &slurm::SlurmIds::from_env(),
    )
}

/// What a worker did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Stats {
    /// Jobs whose outcome the coordinator acknowledged.
    pub jobs: u64,
    /// Jobs handed back unfinished (`release`: queued again, no attempt charged).
    pub released: u64,
    /// Time from sending a successful claim to the acknowledgement of its outcome, summed
    /// over jobs [s].
    pub busy_s: f64,
    /// Of that, time inside `dem` (packing preparation, uplift test) [s].
    pub dem_s: f64,
    /// 1 - dem_s / busy_s: the share of busy time spent outside `dem`.
    pub overhead: f64,
    /// Why it stopped claiming: `signal`, `deadline`, `idle` (or `unauthorized`).
    pub stopped: String,
    /// From start to exit [s].
    pub wall_s: f64,
}

/// Errors that end the worker.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Client(#[from] http::ClientError),
    #[error("cannot build the rayon pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    #[error("the coordinator refused the token (401): set SWEEP_TOKEN, --token or --token-file")]
    Unauthorized,
    /// The coordinator speaks a protocol version this worker cannot talk to.
    #[error("incompatible coordinator: {0}")]
    Protocol(String),
}

/// Shutdown state shared by the slots.
struct Shutdown {
    /// Stop claiming.
    stopping: AtomicBool,
    /// Cancel running jobs and hand them back.
    abandon: AtomicBool,
    /// The coordinator answered 401.
    unauthorized: Notify,
    /// The coordinator's protocol version is incompatible; why, once known.
    incompatible: Notify,
    mismatch: Mutex<Option<String>>,
    wake: Notify,
}

struct Shared {
    config: Config,
    client: reqwest::Client,
    shutdown: Shutdown,
    packings: Mutex<HashMap<String, Arc<Packing>>>,
    stats: Mutex<Stats>,
    /// Jobs running now, by id.
    running: Mutex<HashMap<i64, Arc<JobWatch>>>,
    /// Slots holding a job.
    busy: AtomicUsize,
    /// When the last job ended (or the worker started).
    idle_since: Mutex<Instant>,
    /// Measured speed of one slot [estimated grain-steps/s]: a running mean of finished jobs.
    measured_rate: Mutex<Option<f64>>,
    /// The cores the slots share.
    cores: threads::Cores,
}

/// A slot's rayon pools, one per thread count it has run a job on (built when first needed).
pub(crate) struct Pools {
    slot: usize,
    by_threads: HashMap<usize, Arc<rayon::ThreadPool>>,
}

impl Pools {
    fn new(slot: usize) -> Self {
        Pools {
            slot,
            by_threads: HashMap::new(),
        }
    }

    /// The slot's pool of `threads` threads.
    pub(crate) fn get(
        &mut self,
        threads: usize,
    ) -> Result<Arc<rayon::ThreadPool>, rayon::ThreadPoolBuildError> {
        if let Some(p) = self.by_threads.get(&threads) {
            return Ok(p.clone());
        }
        let slot = self.slot;
        let pool = Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(move |i| format!("dem-{slot}-{threads}-{i}"))
                .build()?,
        );
        self.by_threads.insert(threads, pool.clone());
        Ok(pool)
    }
}

/// Most packings kept in memory.
pub(crate) const PACKING_CACHE: usize = 8;

/// Runs the worker until `shutdown` resolves, its deadline less `drain_before` comes, or it
/// has been idle for `exit_when_idle` (then drains as described in the crate doc).
pub async fn run(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<Stats, WorkerError> {
    let started = Instant::now();
    let client = http::client(config.token.as_deref(), config.ca_file.as_deref())?;
    let shared = Arc::new(Shared {
        config: config.clone(),
        client,
        shutdown: Shutdown {
            stopping: AtomicBool::new(false),
            abandon: AtomicBool::new(false),
            unauthorized: Notify::new(),
            incompatible: Notify::new(),
            mismatch: Mutex::new(None),
            wake: Notify::new(),
        },
        packings: Mutex::new(HashMap::new()),
        stats: Mutex::new(Stats::default()),
        running: Mutex::new(HashMap::new()),
        busy: AtomicUsize::new(0),
        idle_since: Mutex::new(Instant::now()),
        measured_rate: Mutex::new(None),
        cores: threads::Cores::new(config.cores),
    });
    let mut slots = Vec::new();
    for slot in 0..config.slots {
        let mut pools = Pools::new(slot);
        // The pool most jobs run on, built now so that a failure shows at start.
        pools.get(config.threads_per_job.unwrap_or(1).min(config.cores.max(1)))?;
        let shared = shared.clone();
        slots.push(tokio::spawn(
            slot_loop(shared, pools).instrument(info_span!("slot", slot)),
        ));
    }
    info!(server = %config.server, slots = config.slots, cores = config.cores,
          threads_per_job = config.threads_per_job.map_or("by grain count".to_string(), |t| t.to_string()),
          name = %config.name,
          deadline_in_s = config.deadline.map(|d| d.saturating_duration_since(Instant::now()).as_secs_f64()),
          drain_before_s = config.drain_before.as_secs_f64(),
          exit_when_idle_s = config.exit_when_idle.map(|d| d.as_secs_f64()),
          "worker started");
    let stop = Arc::new(Mutex::new(Stop::Signal));
    let watcher = {
        let shared = shared.clone();
        let stop = stop.clone();
        tokio::spawn(async move {
            let drain_at = shared
                .config
                .deadline
                .map(|d| d.checked_sub(shared.config.drain_before).unwrap_or(d));
            let idle_after = shared.config.exit_when_idle;
            let reason = tokio::select! {
                _ = shutdown => Stop::Signal,
                _ = shared.shutdown.unauthorized.notified() => Stop::Unauthorized,
                _ = shared.shutdown.incompatible.notified() => Stop::Incompatible,
                _ = sleep_until(drain_at), if drain_at.is_some() => Stop::Deadline,
                _ = drain::idle(&shared, idle_after.unwrap_or_default()), if idle_after.is_some() => Stop::Idle,
            };
            if let Ok(mut s) = stop.lock() {
                *s = reason;
            }
            shared.shutdown.stopping.store(true, Ordering::SeqCst);
            shared.shutdown.wake.notify_waiters();
            drain::drain(shared, reason).await;
        })
    };
    for s in slots {
        let _ = s.await;
    }
    watcher.abort();
    let mut stop = stop.lock().map(|s| *s).unwrap_or(Stop::Signal);
    if shared.shutdown.mismatch.lock().is_ok_and(|m| m.is_some()) {
        stop = Stop::Incompatible;
    }
    let mut stats = shared.stats.lock().map(|s| s.clone()).unwrap_or_default();
    stats.overhead = if stats.busy_s > 0.0 {
        1.0 - stats.dem_s / stats.busy_s
    } else {
        0.0
    };
    stats.stopped = stop.as_str().to_string();
    stats.wall_s = started.elapsed().as_secs_f64();
    info!(
        jobs = stats.jobs,
        released = stats.released,
        busy_s = stats.busy_s,
        dem_s = stats.dem_s,
        overhead_pct = 100.0 * stats.overhead,
        stopped = %stats.stopped,
        "worker stopped"
    );
    if stop == Stop::Unauthorized {
        return Err(WorkerError::Unauthorized);
    }
    // Read the reason itself rather than `stop`: the slots may end before the watcher has
    // seen the notification.
    if let Some(why) = shared.shutdown.mismatch.lock().ok().and_then(|m| m.clone()) {
        return Err(WorkerError::Protocol(why));
    }
    Ok(stats)
}

/// Sleeps until `at` (forever when None).
async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

impl Shared {
    fn url(&self, path: &str) -> String {
        format!("{}{}", self.config.server, path)
    }
    fn stopping(&self) -> bool {
        self.shutdown.stopping.load(Ordering::SeqCst)
    }
    fn abandoning(&self) -> bool {
        self.shutdown.abandon.load(Ordering::SeqCst)
    }
    /// Cores a slot takes before it knows its job's grain count (for a claim, or for the job
    /// a completion may claim): `--threads`, else one.
    fn first_cores(&self) -> usize {
        self.config.threads_per_job.unwrap_or(1)
    }
    /// Threads for a job of `grains` free grains: fixed, or by grain count
    /// ([`threads::for_grains`]), within the worker's cores.
    fn threads_for(&self, grains: usize) -> usize {
        let cores = self.cores.total();
        match self.config.threads_per_job {
            Some(t) => t.clamp(1, cores),
            None => threads::for_grains(grains, cores),
        }
    }
    /// The speed used for deadline-aware claims: given, else measured [grain-steps/s].
    fn rate(&self) -> Option<f64> {
        self.config
            .rate
            .or_else(|| self.measured_rate.lock().ok().and_then(|r| *r))
    }
    /// Folds a finished job's speed into the running mean (weight 0.3 for the newest).
    fn record_rate(&self, est_grain_steps: Option<f64>, dem_s: f64) {
        let Some(gs) = est_grain_steps.filter(|g| *g > 0.0) else {
            return;
        };
        if dem_s < 1e-3 {
            return;
        }
        let r = gs / dem_s;
        if let Ok(mut m) = self.measured_rate.lock() {
            *m = Some(m.map_or(r, |old| 0.7 * old + 0.3 * r));
        }
    }
    /// Seconds before the worker must have handed its jobs back: to the deadline less the
    /// drain margin.
    fn seconds_left(&self) -> Option<f64> {
        self.config.deadline.map(|d| {
            d.saturating_duration_since(Instant::now())
                .saturating_sub(self.config.drain_before)
                .as_secs_f64()
        })
    }
}

/// Backoff while the coordinator is unreachable: doubles from 100 ms up to 5 s.
struct Backoff(Duration);

impl Backoff {
    fn new() -> Self {
        Backoff(Duration::from_millis(100))
    }
    async fn wait(&mut self) {
        tokio::time::sleep(self.0).await;
        self.0 = (self.0 * 2).min(Duration::from_secs(5));
    }
}

async fn slot_loop(shared: Arc<Shared>, mut pools: Pools) {
    let mut backoff = Backoff::new();
    let mut unreachable = false;
    // The id of the claim being made: kept across retries (an answer lost on the way is
    // answered again with the same lease), renewed once an answer arrived.
    let mut request_id: Option<String> = None;
    // The job the last completion claimed (`next`), with the cores held for it.
    let mut carried: Option<job::NextJob> = None;
    loop {
        let (held, job, sent) = match carried.take() {
            // Run as if claimed now: while draining, the drain decides whether it may run.
            Some(next) => (next.held, next.job, Instant::now()),
            None => {
                if shared.stopping() {
                    break;
                }
                match claim(&shared, &mut request_id, &mut backoff, &mut unreachable).await {
                    Claimed::Job(held, job, sent) => (held, *job, sent),
                    Claimed::Retry => continue,
                    Claimed::Stop => break,
                }
            }
        };
        shared.busy.fetch_add(1, Ordering::SeqCst);
        let span = info_span!(
            "job",
            id = job.id,
            kind = job.kind().as_str(),
            attempt = job.attempt
        );
        let (outcome, next) = run_job(&shared, &mut pools, held, job)
            .instrument(span)
            .await;
        carried = next;
        if let Ok(mut t) = shared.idle_since.lock() {
            *t = Instant::now();
        }
        shared.busy.fetch_sub(1, Ordering::SeqCst);
        let mut stats = shared.stats.lock().unwrap_or_else(|p| p.into_inner());
        match outcome {
            Outcome::Acked(dem_s) => {
                stats.jobs += 1;
                stats.busy_s += sent.elapsed().as_secs_f64();
                stats.dem_s += dem_s;
            }
            Outcome::Released => stats.released += 1,
            Outcome::Dropped => {}
        }
    }
}
