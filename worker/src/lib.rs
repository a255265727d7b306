//! `worker`: a pull worker. It claims jobs from the coordinator over HTTP, runs `dem` off the
//! async runtime, heartbeats, and reports results until they are acknowledged.
//!
//! Main items: [`Config`], [`run`] (the worker until shutdown), [`Stats`] (what it did and how
//! much of its busy time was spent outside `dem`), [`http`] (the TLS client and the token
//! file), [`slurm`] (what a worker learns from Slurm), [`sbatch`] (the job-array script of
//! `worker sbatch`) and [`submit`] (its talk with the coordinator and `sbatch`). The wire
//! types are the `protocol` crate's, shared with the server.
//!
//! Each slot runs one job at a time on its own rayon pool of `threads_per_slot` threads, so
//! slots x threads stays within the cores. A finished result is retried until the
//! coordinator acknowledges it (or rejects it as stale): a brief outage never loses work.
//! With a deadline (the end of a Slurm allocation) a slot claims only jobs whose estimate
//! fits in the time left. The worker stops claiming on SIGTERM, at its deadline less
//! `drain_before`, or after `exit_when_idle` without work; then it drains (see [`drain`]):
//! running jobs that cannot finish within the grace are handed back at once (`release`: no
//! attempt charged), the others may finish.

use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dem::{packing, uplift, Control, DemError, Packing};
use protocol::{
    ClaimRequest, ClaimedJob, CompleteRequest, FailRequest, HeartbeatRequest, HeartbeatResponse,
    UnreadableJob, Work,
};
use reqwest::StatusCode;
use serde::Serialize;
use tokio::sync::Notify;
use tracing::{info, info_span, warn, Instrument};

pub mod drain;
pub mod http;
pub mod sbatch;
pub mod slurm;
pub mod submit;

use drain::Stop;

/// How a worker runs.
#[derive(Clone, Debug)]
pub struct Config {
    /// Base URL of the coordinator, e.g. `http://127.0.0.1:8080` or `https://proxy:8443`.
    pub server: String,
    /// Jobs run at once.
    pub slots: usize,
    /// Rayon threads per slot.
    pub threads_per_slot: usize,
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
    /// A config for `slots` slots sharing the machine's cores.
    pub fn new(server: impl Into<String>, slots: usize) -> Self {
        let slots = slots.max(1);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        Config {
            server: server.into().trim_end_matches('/').to_string(),
            slots,
            threads_per_slot: (cores / slots).max(1),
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
}

/// Shutdown state shared by the slots.
struct Shutdown {
    /// Stop claiming.
    stopping: AtomicBool,
    /// Cancel running jobs and hand them back.
    abandon: AtomicBool,
    /// The coordinator answered 401.
    unauthorized: Notify,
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
}

/// Most packings kept in memory.
const PACKING_CACHE: usize = 8;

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
            wake: Notify::new(),
        },
        packings: Mutex::new(HashMap::new()),
        stats: Mutex::new(Stats::default()),
        running: Mutex::new(HashMap::new()),
        busy: AtomicUsize::new(0),
        idle_since: Mutex::new(Instant::now()),
        measured_rate: Mutex::new(None),
    });
    let mut slots = Vec::new();
    for slot in 0..config.slots {
        let pool = Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(config.threads_per_slot)
                .thread_name(move |i| format!("dem-{slot}-{i}"))
                .build()?,
        );
        let shared = shared.clone();
        slots.push(tokio::spawn(
            slot_loop(shared, pool).instrument(info_span!("slot", slot)),
        ));
    }
    info!(server = %config.server, slots = config.slots, threads_per_slot = config.threads_per_slot,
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
    let stop = stop.lock().map(|s| *s).unwrap_or(Stop::Signal);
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

async fn slot_loop(shared: Arc<Shared>, pool: Arc<rayon::ThreadPool>) {
    let mut backoff = Backoff::new();
    let mut unreachable = false;
    while !shared.stopping() {
        let sent = Instant::now();
        let seconds_left = shared.seconds_left();
        let mut wait_s = shared.config.claim_wait_s;
        if let Some(idle) = shared.config.exit_when_idle {
            wait_s = wait_s.min(idle.as_secs_f64().max(0.5));
        }
        let req = ClaimRequest {
            worker: shared.config.name.clone(),
            wait_s: Some(wait_s),
            seconds_left,
            grain_steps_per_s: seconds_left.and(shared.rate()),
        };
        let call = shared
            .client
            .post(shared.url("/api/jobs/claim"))
            .timeout(Duration::from_secs_f64(wait_s + 15.0))
            .json(&req)
            .send();
        let woken = shared.shutdown.wake.notified();
        let resp = tokio::select! {
            r = call => r,
            _ = woken => break,
        };
        let job: ClaimedJob = match resp {
            Ok(r) if r.status() == StatusCode::NO_CONTENT => {
                backoff = Backoff::new();
                continue;
            }
            Ok(r) if r.status().is_success() => {
                match r
                    .json::<serde_json::Value>()
                    .await
                    .ok()
                    .as_ref()
                    .and_then(protocol::read_claim)
                {
                    Some(Ok(job)) => job,
                    Some(Err(unreadable)) => {
                        // A job this worker cannot run (a scene of a newer coordinator, say):
                        // say so at once rather than holding the lease until it expires.
                        report_unreadable(&shared, unreadable).await;
                        continue;
                    }
                    None => {
                        warn!("unreadable claim answer");
                        backoff.wait().await;
                        continue;
                    }
                }
            }
            Ok(r) if r.status() == StatusCode::UNAUTHORIZED => {
                warn!("the coordinator refused the token (401)");
                shared.shutdown.unauthorized.notify_one();
                break;
            }
            Ok(r) => {
                let status = r.status();
                let text = r.text().await.unwrap_or_default();
                warn!(%status, body = %text, "claim refused");
                backoff.wait().await;
                continue;
            }
            Err(e) => {
                if !unreachable {
                    warn!(error = %e, "coordinator unreachable; backing off");
                    unreachable = true;
                }
                backoff.wait().await;
                continue;
            }
        };
        if unreachable {
            info!("coordinator reachable again");
            unreachable = false;
        }
        backoff = Backoff::new();
        shared.busy.fetch_add(1, Ordering::SeqCst);
        let span = info_span!(
            "job",
            id = job.id,
            kind = job.kind().as_str(),
            attempt = job.attempt
        );
        let outcome = run_job(&shared, &pool, job).instrument(span).await;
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

/// How a claimed job ended for this worker.
enum Outcome {
    /// The coordinator acknowledged its result or failure; seconds spent in dem.
    Acked(f64),
    /// Handed back unfinished (`release`).
    Released,
    /// Dropped: the lease was lost or the report refused.
    Dropped,
}

/// Why a running job stopped early.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StopReason {
    None,
    /// The coordinator asked (sweep cancelled).
    CancelRequested,
    /// The lease is no longer ours (expired and re-claimed).
    LeaseLost,
    /// The worker is draining and the job cannot finish in time: hand it back.
    Drain,
}

struct JobWatch {
    id: i64,
    cancel: AtomicBool,
    progress: AtomicU64,
    reason: Mutex<StopReason>,
    /// When dem started on it (None before).
    dem_started: Mutex<Option<Instant>>,
    /// The coordinator's estimate of its grain-steps.
    est_grain_steps: Option<f64>,
}

impl JobWatch {
    fn stop(&self, reason: StopReason) {
        if let Ok(mut r) = self.reason.lock() {
            if *r == StopReason::None {
                *r = reason;
            }
        }
        self.cancel.store(true, Ordering::SeqCst);
    }
    fn reason(&self) -> StopReason {
        self.reason.lock().map(|r| *r).unwrap_or(StopReason::None)
    }
    fn progress(&self) -> f64 {
        f64::from_bits(self.progress.load(Ordering::Relaxed))
    }
    /// Seconds dem has run on it [s].
    fn ran_s(&self) -> f64 {
        self.dem_started
            .lock()
            .ok()
            .and_then(|t| *t)
            .map_or(0.0, |t| t.elapsed().as_secs_f64())
    }
}

async fn heartbeat_loop(
    shared: Arc<Shared>,
    id: i64,
    token: i64,
    lease_s: f64,
    watch: Arc<JobWatch>,
) {
    let period = Duration::from_secs_f64((lease_s / 3.0).max(0.05));
    loop {
        let woken = shared.shutdown.wake.notified();
        tokio::select! {
            _ = tokio::time::sleep(period) => {}
            _ = woken => {}
        }
        if shared.abandoning() {
            watch.cancel.store(true, Ordering::SeqCst);
        }
        let progress = watch.progress();
        let resp = shared
            .client
            .post(shared.url(&format!("/api/jobs/{id}/heartbeat")))
            .timeout(period.max(Duration::from_secs(2)))
            .json(&HeartbeatRequest { token, progress })
            .send()
            .await;
        match resp {
            Ok(r) if r.status().is_success() => {
                if let Ok(h) = r.json::<HeartbeatResponse>().await {
                    if h.cancel {
                        info!("coordinator asked to cancel");
                        watch.stop(StopReason::CancelRequested);
                    }
                }
            }
            Ok(r) if r.status() == StatusCode::CONFLICT || r.status() == StatusCode::NOT_FOUND => {
                warn!("lease lost; stopping the job");
                watch.stop(StopReason::LeaseLost);
                return;
            }
            Ok(r) => warn!(status = %r.status(), "heartbeat refused"),
            Err(e) => warn!(error = %e, "heartbeat failed; retrying"),
        }
    }
}

/// Sends a request until the coordinator answers: Ok on 2xx, Err with the status on 4xx.
/// Network errors and 5xx are retried with backoff, without end: a finished result is never
/// dropped because the coordinator was briefly down.
async fn send_until_answered(
    what: &str,
    build: impl Fn() -> reqwest::RequestBuilder,
) -> Result<reqwest::Response, (StatusCode, String)> {
    let mut backoff = Backoff::new();
    loop {
        match build().timeout(Duration::from_secs(60)).send().await {
            Ok(r) if r.status().is_success() => return Ok(r),
            Ok(r) if r.status().is_client_error() => {
                let status = r.status();
                return Err((status, r.text().await.unwrap_or_default()));
            }
            Ok(r) => warn!(status = %r.status(), "{what}: server error; retrying"),
            Err(e) => warn!(error = %e, "{what}: coordinator unreachable; retrying"),
        }
        backoff.wait().await;
    }
}

/// The packing an uplift job needs: from the cache, else fetched (retrying).
async fn packing_for(shared: &Arc<Shared>, hash: &str) -> Result<Arc<Packing>, String> {
    if let Some(p) = shared
        .packings
        .lock()
        .ok()
        .and_then(|c| c.get(hash).cloned())
    {
        return Ok(p);
    }
    let url = shared.url(&format!("/api/packings/{hash}"));
    let resp = send_until_answered("fetch packing", || shared.client.get(&url))
        .await
        .map_err(|(s, t)| format!("packing {hash}: {s} {t}"))?;
    let bytes = resp
        .bytes()
        .await
        .map_err(|e| format!("packing {hash}: {e}"))?;
    let packing = tokio::task::spawn_blocking(move || Packing::from_bytes(&bytes))
        .await
        .map_err(|e| e.to_string())?
        .map_err(|e| format!("packing {hash}: {e}"))?;
    let packing = Arc::new(packing);
    remember(shared, hash, packing.clone());
    Ok(packing)
}

fn remember(shared: &Shared, hash: &str, packing: Arc<Packing>) {
    if let Ok(mut cache) = shared.packings.lock() {
        if cache.len() >= PACKING_CACHE {
            if let Some(k) = cache.keys().next().cloned() {
                cache.remove(&k);
            }
        }
        cache.insert(hash.to_string(), packing);
    }
}

/// What a job produced.
enum Output {
    Packing(Arc<Packing>, Vec<u8>),
    Uplift(Box<dem::UpliftResult>),
}

/// Reports a claimed job that this worker cannot read as failed, with the reason.
async fn report_unreadable(shared: &Arc<Shared>, job: UnreadableJob) {
    warn!(job = job.id, error = %job.error, "claimed a job this worker cannot read");
    let body = FailRequest {
        token: job.token,
        error: job.error,
        release: false,
    };
    let url = shared.url(&format!("/api/jobs/{}/fail", job.id));
    if let Err((status, text)) =
        send_until_answered("report failure", || shared.client.post(&url).json(&body)).await
    {
        warn!(%status, %text, "failure report refused");
    }
}

/// Runs one job to an acknowledged outcome (or hands it back while draining).
async fn run_job(shared: &Arc<Shared>, pool: &Arc<rayon::ThreadPool>, job: ClaimedJob) -> Outcome {
    let started = Instant::now();
    let watch = Arc::new(JobWatch {
        id: job.id,
        cancel: AtomicBool::new(false),
        progress: AtomicU64::new(0f64.to_bits()),
        reason: Mutex::new(StopReason::None),
        dem_started: Mutex::new(None),
        est_grain_steps: job.est_grain_steps,
    });
    if let Ok(mut r) = shared.running.lock() {
        r.insert(job.id, watch.clone());
    }
    let outcome = run_watched(shared, pool, job, &watch, started).await;
    if let Ok(mut r) = shared.running.lock() {
        r.remove(&watch.id);
    }
    outcome
}

async fn run_watched(
    shared: &Arc<Shared>,
    pool: &Arc<rayon::ThreadPool>,
    job: ClaimedJob,
    watch: &Arc<JobWatch>,
    started: Instant,
) -> Outcome {
    let heartbeat = tokio::spawn(
        heartbeat_loop(
            shared.clone(),
            job.id,
            job.token,
            job.lease_s,
            watch.clone(),
        )
        .instrument(tracing::Span::current()),
    );
    let computed = compute(shared, pool, &job, watch).await;
    heartbeat.abort();
    let (result, dem_s) = match computed {
        Ok(x) => x,
        Err(message) => {
            let reason = watch.reason();
            if reason == StopReason::LeaseLost {
                warn!(%message, "dropped: the lease was lost");
                return Outcome::Dropped;
            }
            let release =
                reason == StopReason::Drain || (reason == StopReason::None && shared.abandoning());
            let body = FailRequest {
                token: job.token,
                error: message.clone(),
                release,
            };
            let url = shared.url(&format!("/api/jobs/{}/fail", job.id));
            return match send_until_answered("report failure", || {
                shared.client.post(&url).json(&body)
            })
            .await
            {
                Ok(_) if release => {
                    info!(%message, "handed back (release: no attempt charged)");
                    Outcome::Released
                }
                Ok(_) => {
                    info!(%message, "reported failure");
                    Outcome::Acked(0.0)
                }
                Err((status, text)) => {
                    warn!(%status, %text, "failure report refused");
                    Outcome::Dropped
                }
            };
        }
    };
    let url = shared.url(&format!("/api/jobs/{}/complete", job.id));
    let acked = match result {
        Output::Packing(packing, bytes) => {
            let put = shared.url(&format!("/api/packings/{}", job.packing_hash));
            let uploaded = send_until_answered("upload packing", || {
                shared
                    .client
                    .put(&put)
                    .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
                    .body(bytes.clone())
            })
            .await;
            remember(shared, &job.packing_hash, packing);
            match uploaded {
                Err((status, text)) => Err((status, text)),
                Ok(_) => {
                    let body = CompleteRequest {
                        token: job.token,
                        result: None,
                        next: None,
                    };
                    send_until_answered("complete", || shared.client.post(&url).json(&body)).await
                }
            }
        }
        Output::Uplift(result) => {
            // Serialised straight from the result, without a JSON value tree.
            let body = CompleteRequest {
                token: job.token,
                result: Some(*result),
                next: None,
            };
            send_until_answered("complete", || shared.client.post(&url).json(&body)).await
        }
    };
    let total = started.elapsed().as_secs_f64();
    match acked {
        Ok(_) => {
            info!(
                dem_s,
                total_s = total,
                overhead_pct = 100.0 * (1.0 - dem_s / total.max(1e-9)),
                "job done"
            );
            shared.record_rate(job.est_grain_steps, dem_s);
            Outcome::Acked(dem_s)
        }
        Err((status, text)) => {
            warn!(%status, %text, "result rejected (stale lease or duplicate); dropped");
            Outcome::Dropped
        }
    }
}

/// Runs dem for the job on the slot's pool, off the async runtime.
async fn compute(
    shared: &Arc<Shared>,
    pool: &Arc<rayon::ThreadPool>,
    job: &ClaimedJob,
    watch: &Arc<JobWatch>,
) -> Result<(Output, f64), String> {
    match &job.work {
        Work::Packing(params) => {
            let params = params.clone();
            let (out, dem_s) =
                on_pool(pool, watch, move |ctl| packing::prepare(&params, ctl)).await?;
            let packing = Arc::new(out.map_err(describe)?);
            // Serialising is the worker's work, not dem's: off the timed part, still off the
            // async threads.
            let to_encode = packing.clone();
            let bytes = tokio::task::spawn_blocking(move || to_encode.to_bytes())
                .await
                .map_err(|e| format!("worker thread: {e}"))?;
            Ok((Output::Packing(packing, bytes), dem_s))
        }
        Work::Uplift(scene) => {
            let scene = scene.clone();
            let packing = packing_for(shared, &job.packing_hash).await?;
            let (out, dem_s) =
                on_pool(pool, watch, move |ctl| uplift::run(&scene, &packing, ctl)).await?;
            let result = out.map_err(describe)?;
            Ok((Output::Uplift(Box::new(result)), dem_s))
        }
    }
}

/// Runs `work` on the job's rayon pool from a blocking thread, with a [`Control`] that reports
/// progress into `watch` and honours its cancel flag; returns what `work` returned and the
/// seconds it took [s].
async fn on_pool<T: Send + 'static>(
    pool: &Arc<rayon::ThreadPool>,
    watch: &Arc<JobWatch>,
    work: impl FnOnce(&Control) -> T + Send + 'static,
) -> Result<(T, f64), String> {
    let (pool, watch) = (pool.clone(), watch.clone());
    tokio::task::spawn_blocking(move || {
        let t = Instant::now();
        if let Ok(mut s) = watch.dem_started.lock() {
            *s = Some(t);
        }
        let out = pool.install(|| {
            let report = |f: f64| watch.progress.store(f.to_bits(), Ordering::Relaxed);
            let ctl = Control {
                progress: Some(&report),
                cancel: Some(&watch.cancel),
            };
            work(&ctl)
        });
        (out, t.elapsed().as_secs_f64())
    })
    .await
    .map_err(|e| format!("worker thread: {e}"))
}

fn describe(e: DemError) -> String {
    e.to_string()
}
