//! The one switch between serial and parallel loops (feature `parallel`): rayon's pool for the
//! pair search, a team of threads (`team.rs`) for the per-step loops ([`on_each`]).
//!
//! Results come back in chunk or task order, and the callers cut work so that no sum depends
//! on the cut, so results are bit-identical whatever the number of threads (or none).

#[cfg(feature = "parallel")]
use rayon::prelude::*;

use std::sync::atomic::{AtomicUsize, Ordering};

/// Below this many items (grains) the helpers run on the calling thread by default: the work
/// is too small to pay for waking the pool. The chunks are the same either way, and so are the
/// results.
pub const MIN_PARALLEL_ITEMS: usize = 4096;

static MIN_PARALLEL: AtomicUsize = AtomicUsize::new(MIN_PARALLEL_ITEMS);

/// Sets the size from which loops use the rayon pool (tuning, and tests that must exercise
/// the parallel path on small systems). Results do not depend on it.
pub fn set_min_parallel_items(items: usize) {
    MIN_PARALLEL.store(items, Ordering::Relaxed);
}

#[cfg(feature = "parallel")]
fn parallel(items: usize) -> bool {
    items >= MIN_PARALLEL.load(Ordering::Relaxed)
}

/// How many tasks a loop over `items` grains should be cut into to use the pool: its thread
/// count when the loop runs in parallel, else 1.
pub fn tasks(items: usize) -> usize {
    #[cfg(feature = "parallel")]
    if parallel(items) {
        return rayon::current_num_threads();
    }
    let _ = items;
    1
}

/// Runs task k on thread k of this thread's team (`team.rs`), every call the same, so that
/// data a thread touched in one call is still in its core's cache in the next; results in
/// task order. With no pool (or a loop below the parallel size, see [`tasks`]) the tasks run
/// in order on this thread.
pub fn on_each<T, R, F>(tasks: Vec<T>, items: usize, f: F) -> Vec<R>
where
    T: Send,
    R: Send,
    F: Fn(T) -> R + Sync + Send,
{
    #[cfg(feature = "parallel")]
    if parallel(items) && tasks.len() > 1 {
        use std::sync::Mutex;
        let n = tasks.len();
        let slots: Vec<Mutex<Option<T>>> = tasks.into_iter().map(|t| Mutex::new(Some(t))).collect();
        let results: Vec<Mutex<Option<R>>> = (0..n).map(|_| Mutex::new(None)).collect();
        fn lock<X>(m: &Mutex<X>) -> std::sync::MutexGuard<'_, X> {
            m.lock().unwrap_or_else(|e| e.into_inner())
        }
        crate::team::run(n, &|k| {
            if let Some(task) = lock(&slots[k]).take() {
                *lock(&results[k]) = Some(f(task));
            }
        });
        return results
            .into_iter()
            .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()))
            .map(|r| r.expect("every task ran"))
            .collect();
    }
    let _ = items;
    tasks.into_iter().map(f).collect()
}

/// Concatenates `f(i)` for i in 0..n, in index order.
pub fn flat_map_range<T, F>(n: usize, chunk: usize, f: F) -> Vec<T>
where
    T: Send,
    F: Fn(usize) -> Vec<T> + Sync + Send,
{
    let starts: Vec<usize> = (0..n).step_by(chunk.max(1)).collect();
    let run = |&s: &usize| -> Vec<T> {
        let mut out = Vec::new();
        for i in s..(s + chunk).min(n) {
            out.extend(f(i));
        }
        out
    };
    #[cfg(feature = "parallel")]
    let parts: Vec<Vec<T>> = starts.par_iter().map(run).collect();
    #[cfg(not(feature = "parallel"))]
    let parts: Vec<Vec<T>> = starts.iter().map(run).collect();
    parts.into_iter().flatten().collect()
}
