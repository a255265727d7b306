//! The one switch between serial and rayon-parallel loops (feature `parallel`).
//!
//! Every helper splits work into chunks of a fixed size and combines chunk results in chunk
//! order, so results are bit-identical whatever the number of threads (or none).

#[cfg(feature = "parallel")]
use rayon::prelude::*;

/// Applies `f` to matching fixed-size chunks of `a` and `b` (chunk index, a-chunk, b-chunk) and
/// returns the per-chunk results in chunk order.
pub fn map_chunks2<A, B, R, F>(a: &mut [A], b: &mut [B], chunk: usize, f: F) -> Vec<R>
where
    A: Send,
    B: Send,
    R: Send,
    F: Fn(usize, &mut [A], &mut [B]) -> R + Sync + Send,
{
    #[cfg(feature = "parallel")]
    {
        a.par_chunks_mut(chunk)
            .zip(b.par_chunks_mut(chunk))
            .enumerate()
            .map(|(k, (x, y))| f(k, x, y))
            .collect()
    }
    #[cfg(not(feature = "parallel"))]
    {
        a.chunks_mut(chunk)
            .zip(b.chunks_mut(chunk))
            .enumerate()
            .map(|(k, (x, y))| f(k, x, y))
            .collect()
    }
}

/// Maps `f` over owned items, results in item order.
pub fn map_vec<T, R, F>(items: Vec<T>, f: F) -> Vec<R>
where
    T: Send,
    R: Send,
    F: Fn(T) -> R + Sync + Send,
{
    #[cfg(feature = "parallel")]
    {
        items.into_par_iter().map(f).collect()
    }
    #[cfg(not(feature = "parallel"))]
    {
        items.into_iter().map(f).collect()
    }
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
