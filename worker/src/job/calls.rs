//! A job's calls to the coordinator besides its completion: heartbeats with progress while
//! it runs (and what their answers say: cancel, lease lost), sending a report until the
//! coordinator answers, the packing fetched (or taken from the worker's cache), and a job
//! this worker cannot read reported as failed.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use dem::Packing;
use protocol::{FailRequest, HeartbeatRequest, HeartbeatResponse, UnreadableJob};
use reqwest::StatusCode;
use tracing::{info, warn};

use super::{JobWatch, StopReason};
use crate::{Backoff, Shared, PACKING_CACHE};

pub(super) async fn heartbeat_loop(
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
            .json(&HeartbeatRequest {
                token,
                progress: progress.clamp(0.0, 1.0),
            })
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
pub(super) async fn send_until_answered(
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
pub(super) async fn packing_for(shared: &Arc<Shared>, hash: &str) -> Result<Arc<Packing>, String> {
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

pub(super) fn remember(shared: &Shared, hash: &str, packing: Arc<Packing>) {
    if let Ok(mut cache) = shared.packings.lock() {
        if cache.len() >= PACKING_CACHE {
            if let Some(k) = cache.keys().next().cloned() {
                cache.remove(&k);
            }
        }
        cache.insert(hash.to_string(), packing);
    }
}

/// Reports a claimed job that this worker cannot read as failed, with the reason.
pub(crate) async fn report_unreadable(shared: &Arc<Shared>, job: UnreadableJob) {
    warn!(job = job.id, error = %job.error, "claimed a job this worker cannot read");
    let body = FailRequest {
        token: job.token,
        error: job.error,
        release: false,
        deterministic: false,
    };
    let url = shared.url(&format!("/api/jobs/{}/fail", job.id));
    if let Err((status, text)) =
        send_until_answered("report failure", || shared.client.post(&url).json(&body)).await
    {
        warn!(%status, %text, "failure report refused");
    }
}
