//! How many threads a job runs on, and the cores the slots share.
//!
//! A worker has `cores` cores and `slots` slots (jobs at once). Unless `--threads` fixes the
//! threads per job, each job runs on [`for_grains`] threads, chosen from its grain count: one
//! thread per [`GRAINS_PER_THREAD`] grains, at least one, at most `cores`. A job holds one core
//! per thread ([`Cores`]) and waits for them, so a worker with 2 cores runs two tests side by
//! side, one per core, unless a test is large enough to be worth both.
//!
//! The rule is measured (`bench/threads-per-slot.sh`, docs/performance.md "Threads per
//! slot"): tests per hour of 2 slots x 1 thread against 1 slot x 2 threads, same uplift tests,
//! on a 2-core machine. Two tests side by side win below about 40,000 grains (1.35-1.69x the
//! tests per hour at 1,800-5,700 grains, 1.16-1.25x at 15,100, 1.18-1.28x at 22,400; the
//! engine's thread scaling is below 2 and two processes share nothing but the caches), and
//! break even around 40,000 (0.96-1.11x at 39,600, 0.91-1.01x at 61,600). So every test of the paper's Table 1 (1,800-15,000 grains)
//! runs on one thread. Results do not depend on the thread count (the engine's sums are cut
//! by fixed blocks of grains), so the rule changes only speed.

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// Grains per thread of a job [-]: a job of N grains runs on N / GRAINS_PER_THREAD threads
/// (at least 1, at most the cores), so two threads from 40,000 grains, where one test on both
/// cores of the measured 2-core machine starts to finish more tests per hour than two tests
/// side by side. Above two threads (more cores) the same share per thread is an
/// extrapolation, not a measurement.
pub const GRAINS_PER_THREAD: usize = 20_000;

/// Threads for a job of `grains` grains on a worker of `cores` cores (at least 1, at most
/// `cores`). Below `dem::par::MIN_PARALLEL_ITEMS` grains the engine keeps its loops on one
/// thread anyway.
pub fn for_grains(grains: usize, cores: usize) -> usize {
    if grains < dem::par::MIN_PARALLEL_ITEMS {
        return 1;
    }
    (grains / GRAINS_PER_THREAD).clamp(1, cores.max(1))
}

/// The worker's cores, shared by its slots: a job holds one per thread it runs.
///
/// Waiters are served first come, first served (tokio's semaphore is fair), and a slot never
/// waits while holding cores (it gives its core back before asking for more), so a job that
/// needs every core gets them as soon as the jobs before it end, and nothing deadlocks.
#[derive(Clone, Debug)]
pub struct Cores {
    sem: Arc<Semaphore>,
    total: usize,
}

/// Cores held by one slot; given back when dropped.
#[derive(Debug)]
pub struct Held {
    _permit: OwnedSemaphorePermit,
    /// How many [-].
    pub count: usize,
}

impl Cores {
    /// `total` cores (at least 1).
    pub fn new(total: usize) -> Self {
        let total = total.max(1);
        Cores {
            sem: Arc::new(Semaphore::new(total)),
            total,
        }
    }

    /// How many cores in all.
    pub fn total(&self) -> usize {
        self.total
    }

    /// Waits for `n` cores (1 to total), first come, first served.
    pub async fn acquire(&self, n: usize) -> Held {
        let n = n.clamp(1, self.total);
        let permit = self
            .sem
            .clone()
            .acquire_many_owned(n as u32)
            .await
            .expect("the semaphore is never closed");
        Held {
            _permit: permit,
            count: n,
        }
    }

    /// `n` cores (1 to total) if they are free now and nobody waits for cores, else None.
    pub fn try_acquire(&self, n: usize) -> Option<Held> {
        let n = n.clamp(1, self.total);
        let permit = self.sem.clone().try_acquire_many_owned(n as u32).ok()?;
        Some(Held {
            _permit: permit,
            count: n,
        })
    }

    /// Trades `held` for `n` cores: keeps them when `n` is no more, else gives them back and
    /// waits for `n` (so that no slot waits while holding cores).
    pub async fn grow(&self, held: Held, n: usize) -> Held {
        let n = n.clamp(1, self.total);
        if n <= held.count {
            return held;
        }
        drop(held);
        self.acquire(n).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn tests_run_on_one_thread_below_40_000_grains_and_on_more_above() {
        // Table 1's tests, B = 10 (1,800-4,300 grains) to B = 30, H/B = 1 (15,100): one
        // thread each, two side by side on a 2-core worker (1.16-1.69x the tests per hour of
        // one after the other on both cores, as measured).
        for grains in [1_783, 3_405, 5_716, 6_810, 10_054, 15_080, 22_379] {
            assert_eq!(for_grains(grains, 2), 1, "{grains} grains on 2 cores");
        }
        // From 40,000 grains (measured: break-even at 39,600, see the module doc) both cores.
        assert_eq!(for_grains(39_999, 2), 1);
        assert_eq!(for_grains(40_000, 2), 2);
        assert_eq!(for_grains(170_000, 2), 2);
        // One core: always one thread; many cores: one per 20,000 grains.
        assert_eq!(for_grains(170_000, 1), 1);
        assert_eq!(for_grains(170_000, 16), 8);
        assert_eq!(for_grains(usize::MAX, 0), 1);
        assert_eq!(for_grains(0, 4), 1);
        // Never fewer threads for more grains, always within 1..=cores.
        let mut last = 1;
        for g in (0..400_000).step_by(1_000) {
            let t = for_grains(g, 8);
            assert!(t >= last && (1..=8).contains(&t), "{g} grains: {t} threads");
            last = t;
        }
    }

    #[tokio::test]
    async fn a_job_that_needs_both_cores_waits_for_the_running_one_and_goes_first() {
        let cores = Cores::new(2);
        // Slot A runs a small job on one core.
        let a = cores.acquire(1).await;
        // Slot B claimed a large job: it gives back its core and waits for two.
        let b1 = cores.acquire(1).await;
        let c = cores.clone();
        let b = tokio::spawn(async move { c.grow(b1, 2).await });
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(!b.is_finished(), "B must wait for A's core");
        // A's job ends; A asks for a core for its next claim, after B.
        drop(a);
        let c = cores.clone();
        let a_next = tokio::spawn(async move { c.acquire(1).await });
        let b = tokio::time::timeout(Duration::from_secs(5), b)
            .await
            .expect("B gets both cores once A's job ends")
            .unwrap();
        assert_eq!(b.count, 2);
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(!a_next.is_finished(), "A waits while B runs on both cores");
        drop(b);
        let a_next = tokio::time::timeout(Duration::from_secs(5), a_next)
            .await
            .expect("A gets a core once B ends")
            .unwrap();
        assert_eq!(a_next.count, 1);
        // More than there are is clamped, not a deadlock.
        drop(a_next);
        assert_eq!(cores.acquire(5).await.count, 2);
    }
}
