//! One claimed job, from claim to an acknowledged outcome: the packing fetched or prepared
//! and uploaded, dem on the slot's rayon pool, heartbeats with progress, and the result or
//! failure reported until the coordinator answers, the completion claiming the slot's next
//! job when it may ([`ask_next`]); [`JobWatch`] is what the drain looks at.
//!
//! Its calls to the coordinator other than the completion (heartbeats, retried reports,
//! the packing fetch, an unreadable job's failure) are [`calls`]'s.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dem::{packing, uplift, Control, DemError, Packing};
use protocol::{ClaimNext, ClaimedJob, CompleteRequest, FailRequest, Measured, PackedSeries, Work};
use tracing::{info, warn, Instrument};

mod calls;
mod frames;

pub(crate) use calls::report_unreadable;
use calls::{heartbeat_loop, packing_for, remember, send_until_answered};

use crate::threads::Held;
use crate::{cputime, Pools, Shared};

/// The job a completion claimed for this worker (`next`), with the cores its slot holds for
/// it: the slot runs it without a claim of its own.
pub(crate) struct NextJob {
    pub(crate) job: ClaimedJob,
    pub(crate) held: Held,
}

/// How a claimed job ended for this worker.
pub(crate) enum Outcome {
    /// The coordinator acknowledged its result or failure; seconds spent in dem.
    Acked(f64),
    /// Handed back unfinished (`release`).
    Released,
    /// Dropped: the lease was lost or the report refused.
    Dropped,
}

/// Why a running job stopped early.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StopReason {
    None,
    /// The coordinator asked (sweep cancelled).
    CancelRequested,
    /// The lease is no longer ours (expired and re-claimed).
    LeaseLost,
    /// The worker is draining and the job cannot finish in time: hand it back.
    Drain,
}

pub(crate) struct JobWatch {
    pub(crate) id: i64,
    pub(crate) cancel: AtomicBool,
    progress: AtomicU64,
    reason: Mutex<StopReason>,
    /// When dem started on it (None before).
    dem_started: Mutex<Option<Instant>>,
    /// The coordinator's estimate of its grain-steps.
    pub(crate) est_grain_steps: Option<f64>,
}

impl JobWatch {
    pub(crate) fn stop(&self, reason: StopReason) {
        if let Ok(mut r) = self.reason.lock() {
            if *r == StopReason::None {
                *r = reason;
            }
        }
        self.cancel.store(true, Ordering::SeqCst);
    }
    pub(crate) fn reason(&self) -> StopReason {
        self.reason.lock().map(|r| *r).unwrap_or(StopReason::None)
    }
    pub(crate) fn progress(&self) -> f64 {
        f64::from_bits(self.progress.load(Ordering::Relaxed))
    }
    /// Seconds dem has run on it [s].
    pub(crate) fn ran_s(&self) -> f64 {
        self.dem_started
            .lock()
            .ok()
            .and_then(|t| *t)
            .map_or(0.0, |t| t.elapsed().as_secs_f64())
    }
}

/// What a job produced.
enum Output {
    Packing(Arc<Packing>, Vec<u8>),
    /// The result, and its frames when its scene set `frame_interval`.
    Uplift(Box<dem::UpliftResult>, Option<frames::Recorded>),
}

/// Runs one job to an acknowledged outcome (or hands it back while draining); with the next
/// job when its completion claimed one ([`ask_next`]).
pub(crate) async fn run_job(
    shared: &Arc<Shared>,
    pools: &mut Pools,
    held: Held,
    job: ClaimedJob,
) -> (Outcome, Option<NextJob>) {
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
    let outcome = run_watched(shared, pools, held, job, &watch, started).await;
    if let Ok(mut r) = shared.running.lock() {
        r.remove(&watch.id);
    }
    outcome
}

/// Cores for the next job, when its completion may claim it (`next`, one request instead
/// of a completion and a claim): while the worker is not stopping, has no deadline (a claim
/// near one names the time left, which `next` cannot) and the slot's cores are free now.
fn ask_next(shared: &Shared) -> Option<Held> {
    if shared.stopping() || shared.config.deadline.is_some() {
        return None;
    }
    shared.cores.try_acquire(shared.first_cores())
}

/// The `next` of a completion that holds `cores` for the next job.
fn next_request(shared: &Shared, cores: &Option<Held>) -> Option<ClaimNext> {
    cores.as_ref().map(|_| ClaimNext {
        worker: shared.config.name.clone(),
    })
}

/// The job a completion's answer claimed, when it asked with `cores` held for it; a job this
/// worker cannot read is reported at once, as after a claim.
async fn next_of(
    shared: &Arc<Shared>,
    answer: reqwest::Response,
    cores: Option<Held>,
) -> Option<NextJob> {
    let held = cores?;
    let answer: serde_json::Value = answer.json().await.ok()?;
    match protocol::read_claim(answer.get("next").filter(|n| n.is_object())?)? {
        Ok(job) => Some(NextJob { job, held }),
        Err(unreadable) => {
            drop(held);
            report_unreadable(shared, unreadable).await;
            None
        }
    }
}

async fn run_watched(
    shared: &Arc<Shared>,
    pools: &mut Pools,
    held: Held,
    job: ClaimedJob,
    watch: &Arc<JobWatch>,
    started: Instant,
) -> (Outcome, Option<NextJob>) {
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
    let computed = compute(shared, pools, held, &job, watch).await;
    heartbeat.abort();
    let (result, ran) = match computed {
        Ok(x) => x,
        Err(JobFailure {
            message,
            deterministic,
        }) => {
            let reason = watch.reason();
            if reason == StopReason::LeaseLost {
                warn!(%message, "dropped: the lease was lost");
                return (Outcome::Dropped, None);
            }
            let release =
                reason == StopReason::Drain || (reason == StopReason::None && shared.abandoning());
            let body = FailRequest {
                token: job.token,
                error: message.clone(),
                release,
                deterministic: deterministic && !release,
            };
            let url = shared.url(&format!("/api/jobs/{}/fail", job.id));
            let outcome = match send_until_answered("report failure", || {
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
            return (outcome, None);
        }
    };
    let dem_s = ran.wall_s;
    let threads = ran.threads;
    let measured = job.report_measured.then(|| measured_of(&result, &ran));
    let url = shared.url(&format!("/api/jobs/{}/complete", job.id));
    // Taken right before the completion is sent (after a packing's upload), so that they
    // are not held idle while the bytes go up.
    let mut next_cores = None;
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
                    next_cores = ask_next(shared);
                    let body = CompleteRequest {
                        token: job.token,
                        result: None,
                        next: next_request(shared, &next_cores),
                        job_hash: Some(job.hash.clone()),
                        measured,
                        series_f32: None,
                    };
                    send_until_answered("complete", || shared.client.post(&url).json(&body)).await
                }
            }
        }
        Output::Uplift(mut result, recorded) => {
            // The frames first, so that a run is never seen done without them.
            if let Some(rec) = recorded {
                frames::send(shared, &job, rec).await;
            }
            // The series packed as the coordinator stores it when it takes it so: a tenth of
            // the bytes, and no decimal floats to format here or to parse there.
            let series_f32 = job.packed_series.then(|| {
                let packed = PackedSeries::pack(&result.series);
                result.series = dem::uplift::Series::default();
                packed
            });
            // Serialised straight from the result, without a JSON value tree.
            next_cores = ask_next(shared);
            let body = CompleteRequest {
                token: job.token,
                result: Some(*result),
                next: next_request(shared, &next_cores),
                job_hash: Some(job.hash.clone()),
                measured,
                series_f32,
            };
            send_until_answered("complete", || shared.client.post(&url).json(&body)).await
        }
    };
    let total = started.elapsed().as_secs_f64();
    match acked {
        Ok(answer) => {
            info!(
                dem_s,
                threads,
                total_s = total,
                overhead_pct = 100.0 * (1.0 - dem_s / total.max(1e-9)),
                "job done"
            );
            shared.record_rate(job.est_grain_steps, dem_s);
            let next = next_of(shared, answer, next_cores).await;
            (Outcome::Acked(dem_s), next)
        }
        Err((status, text)) => {
            warn!(%status, %text, "result rejected (stale lease or duplicate); dropped");
            (Outcome::Dropped, None)
        }
    }
}

/// What running dem on a job took.
#[derive(Clone, Copy, Debug)]
struct Ran {
    /// Wall time [s].
    wall_s: f64,
    /// CPU time of the pool's threads [s]; None where the thread clocks cannot be read.
    cpu_s: Option<f64>,
    /// Threads of the pool.
    threads: usize,
}

/// The measurement a completion reports: grain-steps from what dem did (an uplift test's
/// steps, plus the replay to the peak when it took a snapshot; a packing's settling steps)
/// and the pool's CPU time (wall x threads where the clocks cannot be read).
fn measured_of(output: &Output, ran: &Ran) -> Measured {
    let (grains, steps) = match output {
        Output::Packing(p, _) => (p.grains.len() as f64, p.stats.settle_steps as f64),
        Output::Uplift(r, _) => {
            let replay = if r.snapshot.is_some() && r.dt > 0.0 {
                (r.t_peak / r.dt).round()
            } else {
                0.0
            };
            (r.grains as f64, r.steps as f64 + replay)
        }
    };
    Measured {
        grain_steps: grains * steps,
        grains: grains as u64,
        core_seconds: ran.cpu_s.unwrap_or(ran.wall_s * ran.threads as f64),
        wall_seconds: ran.wall_s,
        threads: u32::try_from(ran.threads).unwrap_or(u32::MAX),
    }
}

/// Runs dem for the job on the slot's pool, off the async runtime, on as many threads as the
/// job's grain count calls for (holding as many of the worker's cores); returns what it
/// produced and what it took ([`Ran`]: its threads are the pool's).
async fn compute(
    shared: &Arc<Shared>,
    pools: &mut Pools,
    held: Held,
    job: &ClaimedJob,
    watch: &Arc<JobWatch>,
) -> Result<(Output, Ran), JobFailure> {
    match &job.work {
        Work::Packing(params) => {
            let params = params.clone();
            let grains = params.free_grain_count();
            let (pool, held, _threads) = cores_for(shared, pools, held, grains, watch).await?;
            let (out, ran) =
                on_pool(&pool, watch, move |ctl| packing::prepare(&params, ctl)).await?;
            drop(held);
            let packing = Arc::new(out.map_err(describe)?);
            // Serialising is the worker's work, not dem's: off the timed part, still off the
            // async threads.
            let to_encode = packing.clone();
            let bytes = tokio::task::spawn_blocking(move || to_encode.to_bytes())
                .await
                .map_err(|e| format!("worker thread: {e}"))?;
            Ok((Output::Packing(packing, bytes), ran))
        }
        Work::Uplift(scene) => {
            let scene = scene.clone();
            let packing = packing_for(shared, &job.packing_hash).await?;
            let grains = packing.grains.n_free;
            let (pool, held, _threads) = cores_for(shared, pools, held, grains, watch).await?;
            let (out, ran) = on_pool(&pool, watch, move |ctl| match scene.frame_interval {
                Some(dt) => frames::run_recording(&scene, &packing, ctl, dt)
                    .map(|(result, rec)| (result, Some(rec))),
                None => uplift::run(&scene, &packing, ctl).map(|result| (result, None)),
            })
            .await?;
            drop(held);
            let (result, recorded) = out.map_err(describe)?;
            Ok((Output::Uplift(Box::new(result), recorded), ran))
        }
    }
}

/// The cores and the slot's pool for a job of `grains` free grains: `held` traded for
/// [`Shared::threads_for`] cores (waiting, first come first served, for the jobs before it to
/// end), unless the job is cancelled meanwhile; and the threads the pool has.
async fn cores_for(
    shared: &Arc<Shared>,
    pools: &mut Pools,
    held: Held,
    grains: usize,
    watch: &Arc<JobWatch>,
) -> Result<(Arc<rayon::ThreadPool>, Held, usize), String> {
    let want = shared.threads_for(grains);
    let held = if want > held.count {
        let cancelled = async {
            while !watch.cancel.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        };
        tokio::select! {
            h = shared.cores.grow(held, want) => h,
            _ = cancelled => return Err("cancelled while waiting for cores".into()),
        }
    } else {
        held
    };
    // A pool that cannot be built (out of threads): run on the one built at start.
    match pools.get(held.count) {
        Ok(pool) => {
            let threads = held.count;
            Ok((pool, held, threads))
        }
        Err(e) => {
            warn!(error = %e, threads = held.count, "cannot build a pool; running on one thread");
            let pool = pools.get(1).map_err(|e| format!("worker pool: {e}"))?;
            Ok((pool, held, 1))
        }
    }
}

/// Runs `work` on the job's rayon pool from a blocking thread, with a [`Control`] that reports
/// progress into `watch` and honours its cancel flag; returns what `work` returned and what
/// it took ([`Ran`]: wall seconds, the pool threads' CPU seconds).
async fn on_pool<T: Send + 'static>(
    pool: &Arc<rayon::ThreadPool>,
    watch: &Arc<JobWatch>,
    work: impl FnOnce(&Control) -> T + Send + 'static,
) -> Result<(T, Ran), String> {
    let (pool, watch) = (pool.clone(), watch.clone());
    tokio::task::spawn_blocking(move || {
        let cpu_before = cputime::pool_cpu_seconds(&pool);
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
        let wall_s = t.elapsed().as_secs_f64();
        let cpu_s = cputime::pool_cpu_seconds(&pool)
            .zip(cpu_before)
            .map(|(after, before)| (after - before).max(0.0));
        let ran = Ran {
            wall_s,
            cpu_s,
            threads: pool.current_num_threads(),
        };
        (out, ran)
    })
    .await
    .map_err(|e| format!("worker thread: {e}"))
}

/// Why a job produced no output: the message for `jobs.error`, and whether every attempt
/// would fail the same way ([`DemError::is_deterministic`]).
pub(crate) struct JobFailure {
    message: String,
    deterministic: bool,
}

impl From<String> for JobFailure {
    fn from(message: String) -> Self {
        JobFailure {
            message,
            deterministic: false,
        }
    }
}

fn describe(e: DemError) -> JobFailure {
    JobFailure {
        deterministic: e.is_deterministic(),
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn engine_instabilities_are_reported_as_deterministic_and_the_rest_is_retried() {
        let unstable = describe(DemError::Overlap {
            overlap: 0.4,
            limit: 0.35,
            step: 12,
            time: 0.006,
        });
        assert!(unstable.deterministic);
        assert!(unstable.message.starts_with("unstable: overlap 0.4000"));
        let cancelled = describe(DemError::Cancelled {
            step: 3,
            time: 0.0015,
        });
        assert!(
            !cancelled.deterministic,
            "a cancellation is not the scene's"
        );
        let lost = JobFailure::from("packing abc: 404 from the coordinator".to_string());
        assert!(
            !lost.deterministic,
            "failures outside the engine are retried"
        );
    }
}
