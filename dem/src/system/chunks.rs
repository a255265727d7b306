//! The cut of the force loop's blocks into the chunks the threads run: one chunk per thread,
//! recut from the chunks' measured times every [`REBALANCE_EVERY`] evaluations. The cut
//! changes which thread does what, never a result.

use super::{System, BLOCK};
use crate::par;

/// Chunks of blocks the per-step loops over `n_free` free grains are cut into: one per thread
/// when they run in parallel, at most one per block.
pub(super) fn chunk_count(n_free: usize) -> usize {
    par::tasks(n_free).clamp(1, n_free.div_ceil(BLOCK).max(1))
}

/// Force evaluations between two cuts of the blocks into chunks from measured times.
const REBALANCE_EVERY: usize = 50;

impl System {
    /// Cuts the blocks into `chunks` chunks and marks the free grains on which a block of
    /// another chunk lists a force; kept until the list is rebuilt or the number of chunks
    /// changes, and recut every [`REBALANCE_EVERY`] evaluations from the chunks' measured
    /// times. The cut changes which thread does what, never a result.
    pub(super) fn cut_chunks(&mut self, chunks: usize) {
        let n_free = self.grains.n_free;
        let n_blocks = n_free.div_ceil(BLOCK);
        let weighted = self.block_contacts.len() == n_blocks;
        let key = (self.pairs.builds, chunks, weighted);
        let timed = chunks > 1
            && self.chunk_steps >= REBALANCE_EVERY
            && self.chunk_time.len() == chunks
            && self.bounds.len() == chunks + 1;
        if self.deferred_for == Some(key) && !timed {
            return;
        }
        // A block costs about one unit per listed pair and one more per contact (at the last
        // evaluation, when known).
        let first = &self.pairs.first;
        let mut cost = Vec::with_capacity(n_blocks + 1);
        cost.push(0.0f64);
        for b in 0..n_blocks {
            let pairs = (first[((b + 1) * BLOCK).min(n_free)] - first[b * BLOCK]) as f64;
            let contacts = if weighted {
                self.block_contacts[b] as f64
            } else {
                0.0
            };
            cost.push(cost[b] + pairs + contacts);
        }
        // Each chunk gets work in proportion to its thread's measured speed (work per second
        // over the last evaluations): cores of a shared machine do not run equally fast.
        let mut speed = vec![1.0f64; chunks];
        if timed {
            for (c, v) in speed.iter_mut().enumerate() {
                let work = cost[self.bounds[c + 1]] - cost[self.bounds[c]];
                let t = self.chunk_time[c];
                if work > 0.0 && t > 0.0 {
                    *v = work / t;
                }
            }
            let mean = speed.iter().sum::<f64>() / chunks as f64;
            speed.iter_mut().for_each(|v| *v /= mean);
        }
        self.chunk_time.iter_mut().for_each(|t| *t = 0.0);
        self.chunk_steps = 0;
        let total_speed: f64 = speed.iter().sum();
        let mut bounds = vec![0];
        let mut share = 0.0;
        for c in 1..chunks {
            share += speed[c - 1] / total_speed;
            let target = share * cost[n_blocks];
            let mut b = *bounds.last().unwrap_or(&0) + 1;
            // The first block past the target, or the one before it when that is nearer.
            while b < n_blocks - (chunks - c) && cost[b] < target {
                b += 1;
            }
            if b > bounds[c - 1] + 1 && target - cost[b - 1] < cost[b] - target {
                b -= 1;
            }
            bounds.push(b);
        }
        bounds.push(n_blocks);
        if self.deferred_for == Some(key) && bounds == self.bounds {
            return;
        }
        let mut chunk_of = Vec::with_capacity(n_free.div_ceil(BLOCK));
        for c in 0..chunks {
            chunk_of.extend(std::iter::repeat_n(c, bounds[c + 1] - bounds[c]));
        }
        self.is_deferred.clear();
        self.is_deferred.resize(n_free, false);
        for p in &self.pairs.pairs {
            let (i, j) = (p.i as usize, p.j as usize);
            if j < n_free && chunk_of[i / BLOCK] != chunk_of[j / BLOCK] {
                self.is_deferred[j] = true;
            }
        }
        self.deferred.clear();
        self.deferred
            .extend((0..n_free as u32).filter(|&g| self.is_deferred[g as usize]));
        self.block_deferred.clear();
        self.block_deferred.resize(n_free.div_ceil(BLOCK), false);
        for &g in &self.deferred {
            self.block_deferred[g as usize / BLOCK] = true;
        }
        self.bounds = bounds;
        self.deferred_for = Some(key);
    }
}
