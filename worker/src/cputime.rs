//! CPU time of a slot's threads: what a job cost in core-seconds, whatever else the machine
//! runs (wall time x threads would count the time other processes took the cores).

/// CPU time of the calling thread [s]; None where the clock cannot be read.
#[cfg(target_os = "linux")]
pub(crate) fn thread_cpu_seconds() -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_THREAD_CPUTIME_ID reads the calling
    // thread's own clock and has no other effect.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// CPU time of the calling thread [s]; None where the clock cannot be read.
#[cfg(not(target_os = "linux"))]
pub(crate) fn thread_cpu_seconds() -> Option<f64> {
    None
}

/// Summed CPU time of every thread of `pool` [s]: each thread reads its own clock
/// (`broadcast` runs the reading once on each). None if one cannot be read.
pub(crate) fn pool_cpu_seconds(pool: &rayon::ThreadPool) -> Option<f64> {
    pool.broadcast(|_| thread_cpu_seconds())
        .into_iter()
        .sum::<Option<f64>>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_pool_counts_the_cpu_time_of_all_its_threads() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        let Some(before) = pool_cpu_seconds(&pool) else {
            return; // no thread clock on this platform
        };
        let t = std::time::Instant::now();
        // Each of the two threads spins for 0.2 s of its own CPU time.
        pool.broadcast(|_| {
            let start = thread_cpu_seconds().unwrap_or(0.0);
            let mut x = 0u64;
            while thread_cpu_seconds().unwrap_or(1.0) - start < 0.2 {
                x = x.wrapping_add(1);
            }
            std::hint::black_box(x);
        });
        let used = pool_cpu_seconds(&pool).unwrap_or(0.0) - before;
        assert!(
            (0.4..0.6).contains(&used),
            "two threads x 0.2 s of CPU, measured {used:.3} s in {:.3} s of wall time",
            t.elapsed().as_secs_f64()
        );
    }
}
