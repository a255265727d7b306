//! A slot's claim of its next job (`POST /api/jobs/claim`): its cores first, the request
//! under an id kept across retries, the coordinator's answer read (a job, nothing yet, a
//! refused token) and its protocol version checked on every answer ([`check_protocol`]).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use protocol::{ClaimRequest, ClaimedJob};
use reqwest::StatusCode;
use tracing::{info, warn};

use crate::job::report_unreadable;
use crate::{threads, Backoff, Shared};

/// A fresh claim request id: the worker's name, a per-process nonce and a counter.
fn new_request_id(name: &str) -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    static NONCE: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let nonce = NONCE.get_or_init(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        t ^ (u64::from(std::process::id()) << 32)
    });
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let mut id = format!("{name}/{nonce:016x}/{n}");
    if id.len() > 200 {
        id = format!("{nonce:016x}/{n}");
    }
    id
}

/// What a claim came to.
pub(crate) enum Claimed {
    /// A job, with the cores held for it and when the claim was sent.
    Job(threads::Held, Box<ClaimedJob>, Instant),
    /// Nothing this time: claim again (after the backoff already waited).
    Retry,
    /// The slot stops (shutdown, or the token was refused).
    Stop,
}

/// Claims a job for the slot: cores first, then `POST /api/jobs/claim` under `request_id`
/// (kept across retries, renewed once answered); `backoff` and `unreachable` carry the
/// slot's state of a coordinator that does not answer.
pub(crate) async fn claim(
    shared: &Arc<Shared>,
    request_id: &mut Option<String>,
    backoff: &mut Backoff,
    unreachable: &mut bool,
) -> Claimed {
    // A core before claiming, so that a claimed job never waits for its first one (a
    // job that needs more trades it for them once its grain count is known).
    let woken = shared.shutdown.wake.notified();
    let held = tokio::select! {
        h = shared.cores.acquire(shared.first_cores()) => h,
        _ = woken => return Claimed::Stop,
    };
    if shared.stopping() {
        return Claimed::Stop;
    }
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
        request_id: Some(
            request_id
                .get_or_insert_with(|| new_request_id(&shared.config.name))
                .clone(),
        ),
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
        _ = woken => return Claimed::Stop,
    };
    if matches!(&resp, Ok(r) if !r.status().is_server_error()) {
        *request_id = None;
    }
    if let Ok(r) = &resp {
        if let Err(why) = check_protocol(r) {
            warn!(error = %why, "incompatible coordinator; stopping");
            if let Ok(mut m) = shared.shutdown.mismatch.lock() {
                m.get_or_insert(why);
            }
            shared.shutdown.incompatible.notify_one();
            return Claimed::Stop;
        }
    }
    let job: ClaimedJob = match resp {
        Ok(r) if r.status() == StatusCode::NO_CONTENT => {
            *backoff = Backoff::new();
            return Claimed::Retry;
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
                    report_unreadable(shared, unreadable).await;
                    return Claimed::Retry;
                }
                None => {
                    warn!("unreadable claim answer");
                    backoff.wait().await;
                    return Claimed::Retry;
                }
            }
        }
        Ok(r) if r.status() == StatusCode::UNAUTHORIZED => {
            warn!("the coordinator refused the token (401)");
            shared.shutdown.unauthorized.notify_one();
            return Claimed::Stop;
        }
        Ok(r) => {
            let status = r.status();
            let text = r.text().await.unwrap_or_default();
            warn!(%status, body = %text, "claim refused");
            backoff.wait().await;
            return Claimed::Retry;
        }
        Err(e) => {
            if !*unreachable {
                warn!(error = %e, "coordinator unreachable; backing off");
                *unreachable = true;
            }
            backoff.wait().await;
            return Claimed::Retry;
        }
    };
    if *unreachable {
        info!("coordinator reachable again");
        *unreachable = false;
    }
    *backoff = Backoff::new();
    Claimed::Job(held, Box::new(job), sent)
}

/// Whether the coordinator that sent `r` speaks a protocol this worker can talk to
/// (`protocol::version`); why not, in words naming both versions and the URL to fix.
fn check_protocol(r: &reqwest::Response) -> Result<(), String> {
    use protocol::version::{self, Mismatch, HEADER, OLDEST_HEADER};
    let header = |name| r.headers().get(name).map(|v| v.to_str().unwrap_or("?"));
    let origin = r.url().origin().ascii_serialization();
    let said = |e: Mismatch| {
        let fix = match e {
            Mismatch::WorkerTooOld { .. } => "upgrade this worker",
            Mismatch::TooOld { .. } => "upgrade the coordinator",
            Mismatch::Unreadable { .. } => "is the URL a sweep coordinator?",
        };
        format!("{origin}: {e}; {fix}")
    };
    if r.status() == StatusCode::UPGRADE_REQUIRED {
        return Err(format!(
            "{origin} refused this worker's protocol v{} (426 Upgrade Required); upgrade this worker",
            version::CURRENT
        ));
    }
    let coordinator = version::parse(HEADER, header(HEADER)).map_err(said)?;
    let oldest = version::parse(OLDEST_HEADER, header(OLDEST_HEADER)).map_err(said)?;
    version::worker_accepts(coordinator, oldest).map_err(said)
}
