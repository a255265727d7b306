//! When and how a worker stops: on a signal (SIGTERM from the user, from `scancel`, or from
//! Slurm's `--signal=B:TERM@SECONDS` before the time limit), at its own deadline less its
//! drain margin, or after `exit_when_idle` without a job.
//!
//! Draining: the worker stops claiming at once; a running job keeps its slot only while its
//! projected finish fits within the grace left (the `grace`, cut to the time before the
//! deadline less [`HANDBACK_MARGIN`]); any other is cancelled and handed back with `release`
//! (queued again, no attempt charged) straight away, so that another worker starts it now
//! instead of after a lease expiry. Finished results keep being uploaded until acknowledged.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tracing::{info, warn};

use crate::job::StopReason;
use crate::Shared;

/// Time kept before the hard deadline for handing leases back and exiting [s].
pub const HANDBACK_MARGIN: Duration = Duration::from_secs(5);

/// A projected finish is stretched by this factor before it is compared with the grace left.
const PROJECTION_SAFETY: f64 = 1.25;

/// Why the worker stopped claiming.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    /// SIGTERM or SIGINT (a user, `scancel`, or Slurm's `--signal` before the limit).
    Signal,
    /// The deadline less the drain margin came.
    Deadline,
    /// No job for `exit_when_idle`.
    Idle,
    /// The coordinator refused the token.
    Unauthorized,
    /// The coordinator speaks an incompatible protocol version.
    Incompatible,
}

impl Stop {
    /// The word in the worker's stats line.
    pub fn as_str(self) -> &'static str {
        match self {
            Stop::Signal => "signal",
            Stop::Deadline => "deadline",
            Stop::Idle => "idle",
            Stop::Unauthorized => "unauthorized",
            Stop::Incompatible => "incompatible",
        }
    }
}

/// Resolves when no job has run for `idle` (checked every 100 ms).
pub(crate) async fn idle(shared: &Shared, idle: Duration) {
    loop {
        tokio::time::sleep(Duration::from_millis(100)).await;
        if shared.busy.load(Ordering::SeqCst) == 0 {
            let since = shared
                .idle_since
                .lock()
                .map(|t| *t)
                .unwrap_or_else(|_| Instant::now());
            if since.elapsed() >= idle {
                return;
            }
        }
    }
}

/// Seconds a running job still needs, projected from its progress and the time it has run;
/// None when it cannot be told yet (below 1 % done and no speed known).
pub fn projected_remaining_s(
    progress: f64,
    ran_s: f64,
    est_grain_steps: Option<f64>,
    rate: Option<f64>,
) -> Option<f64> {
    if progress >= 0.01 && ran_s > 0.0 {
        return Some(ran_s * (1.0 - progress.min(1.0)) / progress);
    }
    match (est_grain_steps, rate) {
        (Some(gs), Some(r)) if r > 0.0 => Some((gs / r - ran_s).max(0.0)),
        _ => None,
    }
}

/// Should a running job be handed back now rather than left to finish within `left`?
pub fn hand_back_now(projected_s: Option<f64>, left: Duration) -> bool {
    match projected_s {
        Some(p) => p * PROJECTION_SAFETY > left.as_secs_f64(),
        None => true,
    }
}

/// The drain after the worker stopped claiming: lets the jobs that fit in the grace finish,
/// hands the others back at once, and at the end of the grace hands back whatever still runs.
pub(crate) async fn drain(shared: Arc<Shared>, stop: Stop) {
    let mut grace = shared.config.grace;
    if let Some(deadline) = shared.config.deadline {
        let before_end = deadline
            .saturating_duration_since(Instant::now())
            .saturating_sub(HANDBACK_MARGIN);
        grace = grace.min(before_end);
    }
    if matches!(stop, Stop::Unauthorized | Stop::Incompatible) {
        grace = Duration::ZERO;
    }
    info!(
        reason = stop.as_str(),
        grace_s = grace.as_secs_f64(),
        "draining: no new claims; running jobs that fit in the grace may finish"
    );
    let end = Instant::now() + grace;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        let rate = shared.rate();
        let running: Vec<_> = shared
            .running
            .lock()
            .map(|r| r.values().cloned().collect())
            .unwrap_or_default();
        for watch in running {
            if watch.reason() != StopReason::None {
                continue;
            }
            let projected =
                projected_remaining_s(watch.progress(), watch.ran_s(), watch.est_grain_steps, rate);
            if hand_back_now(projected, left) {
                info!(job = watch.id, projected_s = ?projected, left_s = left.as_secs_f64(),
                      "cannot finish within the grace: handing it back");
                watch.stop(StopReason::Drain);
            }
        }
        if left.is_zero() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100).min(left)).await;
    }
    if shared.busy.load(Ordering::SeqCst) > 0 {
        warn!("grace period over: cancelling running jobs and handing them back");
    }
    shared.shutdown.abandon.store(true, Ordering::SeqCst);
    shared.shutdown.wake.notify_waiters();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_is_kept_only_when_its_projected_finish_fits() {
        // 40 % done after 10 s: 15 s to go.
        let p = projected_remaining_s(0.4, 10.0, None, None);
        assert!((p.unwrap() - 15.0).abs() < 1e-9);
        assert!(!hand_back_now(p, Duration::from_secs(20)));
        assert!(hand_back_now(p, Duration::from_secs(18))); // 15 x 1.25 > 18
                                                            // Just started: from the estimate and the speed, else unknown (hand back).
        let p = projected_remaining_s(0.0, 1.0, Some(3e6), Some(1e6));
        assert!((p.unwrap() - 2.0).abs() < 1e-9);
        assert!(hand_back_now(
            projected_remaining_s(0.0, 1.0, Some(3e6), None),
            Duration::from_secs(1000)
        ));
    }
}
