//! A team of helper threads that spin between the per-step parallel loops.
//!
//! A time step runs two short parallel loops (the drift and the force loop, 0.1-0.5 ms each at
//! 17,000 grains on two threads). Handing such a loop to rayon's pool costs 25-45 us on this
//! kind of virtual machine, mostly the wake-up of a worker that went to sleep (measured: a
//! `rayon::broadcast` of 100 us of work per thread takes 127 us), which is a third of the
//! loop. The team's helpers instead spin on an epoch counter between loops, so a loop starts
//! on every thread within a microsecond or so; a helper that sees no work for [`SPIN_FOR`]
//! yields its core between looks (other threads may need it), and after [`WAIT_FOR`] parks
//! until the next loop. Each calling thread has its own team, as many
//! threads as the rayon pool it runs in, and task k always runs on the same thread (the
//! caller runs task 0), so a thread finds its chunk's data in its core's cache.

use std::cell::RefCell;
use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a thread of the team spins on the others (a helper for work, the caller for the
/// helpers to finish) before it yields its core between looks [s].
const SPIN_FOR: Duration = Duration::from_micros(50);

/// How long a helper waits for work (spinning, then yielding) before it parks [s]: longer
/// than the serial part of a step, so that a stepping loop never parks its helpers.
const WAIT_FOR: Duration = Duration::from_micros(300);

/// A loop body: called with the task index 1..n on the helpers.
type Job = dyn Fn(usize) + Sync;

/// What the caller and its helpers share.
struct Shared {
    /// Incremented for every loop; helpers run the loop when it changes.
    epoch: AtomicU64,
    /// The current loop's body, with its lifetime erased (see [`Team::run`]).
    job: Mutex<Option<&'static Job>>,
    /// Helpers that finished the current loop.
    done: AtomicUsize,
    /// Whether a helper's task panicked in the current loop.
    panicked: AtomicBool,
    /// Helpers parked; the caller wakes them only when there are some.
    parked: AtomicUsize,
    /// Guards parking (the epoch is re-read under it).
    lock: Mutex<()>,
    wake: Condvar,
    quit: AtomicBool,
}

/// The caller's helpers (one fewer than the team's threads).
pub struct Team {
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
}

impl Team {
    /// A team of `threads` threads: this one and `threads - 1` helpers.
    fn new(threads: usize) -> Team {
        let shared = Arc::new(Shared {
            epoch: AtomicU64::new(0),
            job: Mutex::new(None),
            done: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            parked: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
            quit: AtomicBool::new(false),
        });
        let helpers = (1..threads)
            .map(|index| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("dem-team-{index}"))
                    .spawn(move || helper(&shared, index))
                    .expect("spawning a team thread")
            })
            .collect();
        Team { shared, helpers }
    }

    /// Threads in the team, the caller included.
    fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Runs `f(k)` for k in 0..threads, k = 0 on this thread, and returns once every call has
    /// returned; a panic in any call is raised here after all have finished.
    fn run<'a>(&self, f: &'a (dyn Fn(usize) + Sync + 'a)) {
        let s = &*self.shared;
        // SAFETY: the reference is used by the helpers only between the epoch increment below
        // and their increment of `done`, and this function waits for every helper's `done`
        // before it returns or unwinds, so `f` outlives every use.
        let erased: &'static Job =
            unsafe { std::mem::transmute::<&'a (dyn Fn(usize) + Sync + 'a), &'static Job>(f) };
        *lock(&s.job) = Some(erased);
        s.done.store(0, Ordering::Relaxed);
        s.panicked.store(false, Ordering::Relaxed);
        s.epoch.fetch_add(1, Ordering::SeqCst);
        if s.parked.load(Ordering::SeqCst) > 0 {
            let _guard = lock(&s.lock);
            s.wake.notify_all();
        }
        let own = panic::catch_unwind(AssertUnwindSafe(|| f(0)));
        let helpers = self.helpers.len();
        // Spin, then yield: a helper that lost its core (more threads than cores) gets one.
        let since = Instant::now();
        let mut spins = 0u32;
        while s.done.load(Ordering::Acquire) < helpers {
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(64) || since.elapsed() < SPIN_FOR {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        *lock(&s.job) = None;
        if let Err(payload) = own {
            panic::resume_unwind(payload);
        }
        if s.panicked.load(Ordering::Relaxed) {
            panic!("a task of the force loop panicked on a team thread");
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::SeqCst);
        {
            let _guard = lock(&self.shared.lock);
            self.shared.wake.notify_all();
        }
        for h in self.helpers.drain(..) {
            let _ = h.join();
        }
    }
}

/// Locks a mutex whose data stays valid if a holder panicked.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A helper's life: wait for a new epoch (spinning, then parked), run task `index`, count it
/// done.
fn helper(s: &Shared, index: usize) {
    let mut seen = 0u64;
    loop {
        let since = Instant::now();
        let mut spins = 0u32;
        loop {
            if s.quit.load(Ordering::Relaxed) {
                return;
            }
            let e = s.epoch.load(Ordering::Acquire);
            if e != seen {
                seen = e;
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(64) {
                std::hint::spin_loop();
                continue;
            }
            let waited = since.elapsed();
            if waited < SPIN_FOR {
                continue;
            }
            if waited < WAIT_FOR {
                std::thread::yield_now();
                continue;
            }
            let guard = lock(&s.lock);
            s.parked.fetch_add(1, Ordering::SeqCst);
            let guard = s
                .wake
                .wait_while(guard, |_| {
                    s.epoch.load(Ordering::SeqCst) == seen && !s.quit.load(Ordering::SeqCst)
                })
                .unwrap_or_else(|e| e.into_inner());
            s.parked.fetch_sub(1, Ordering::SeqCst);
            drop(guard);
        }
        let job = *lock(&s.job);
        if let Some(job) = job {
            if panic::catch_unwind(AssertUnwindSafe(|| job(index))).is_err() {
                s.panicked.store(true, Ordering::Relaxed);
            }
        }
        s.done.fetch_add(1, Ordering::Release);
    }
}

thread_local! {
    /// This thread's team, made on first use and remade when the thread count changes.
    static TEAM: RefCell<Option<Team>> = const { RefCell::new(None) };
}

/// Runs `f(k)` for k in 0..threads on this thread's team of `threads` threads (task 0 on this
/// thread); see the module documentation.
pub fn run<'a>(threads: usize, f: &'a (dyn Fn(usize) + Sync + 'a)) {
    TEAM.with(|cell| {
        let mut team = cell.borrow_mut();
        if team.as_ref().map(Team::threads) != Some(threads) {
            *team = None;
            *team = Some(Team::new(threads));
        }
        if let Some(team) = team.as_ref() {
            team.run(f);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Task k runs on the same thread every call, results come back in task order, and a
    /// panic on a helper reaches the caller after every task has finished, leaving the team
    /// usable.
    #[test]
    fn tasks_keep_their_threads_and_panics_reach_the_caller() {
        let threads = 3;
        let ids: Vec<Mutex<Option<std::thread::ThreadId>>> =
            (0..threads).map(|_| Mutex::new(None)).collect();
        let finished = AtomicUsize::new(0);
        for call in 0..200 {
            run(threads, &|k| {
                let me = std::thread::current().id();
                let mut id = lock(&ids[k]);
                assert!(
                    id.is_none_or(|t| t == me),
                    "task {k} moved thread at call {call}"
                );
                *id = Some(me);
                finished.fetch_add(1, Ordering::Relaxed);
            });
        }
        assert_eq!(finished.load(Ordering::Relaxed), 200 * threads);
        let distinct: std::collections::HashSet<_> =
            ids.iter().map(|m| lock(m).expect("ran")).collect();
        assert_eq!(distinct.len(), threads, "each task has its own thread");
        assert_eq!(lock(&ids[0]).expect("ran"), std::thread::current().id());

        let done = AtomicUsize::new(0);
        let caught = panic::catch_unwind(AssertUnwindSafe(|| {
            run(threads, &|k| {
                if k == 2 {
                    panic!("task 2 fails");
                }
                std::thread::sleep(Duration::from_millis(5));
                done.fetch_add(1, Ordering::Relaxed);
            })
        }));
        assert!(caught.is_err(), "the helper's panic reaches the caller");
        assert_eq!(
            done.load(Ordering::Relaxed),
            2,
            "the other tasks finished first"
        );
        let after = AtomicUsize::new(0);
        run(threads, &|_| {
            after.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(
            after.load(Ordering::Relaxed),
            threads,
            "the team still works"
        );
    }
}
