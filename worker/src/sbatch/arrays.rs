//! Job arrays under Slurm's `MaxArraySize`: a plan's tasks cut into as few arrays as
//! possible, of sizes differing by at most one, with the throttle shared among them.

use std::fmt::Write as _;

/// One job array of the plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chunk {
    /// Tasks (indices 0 to size - 1).
    pub size: u64,
    /// Its share of the throttle.
    pub throttle: Option<u64>,
}

impl Chunk {
    /// The `--array` value: `0-N` and `%K`.
    pub fn spec(&self) -> String {
        let mut s = format!("0-{}", self.size - 1);
        if let Some(k) = self.throttle {
            let _ = write!(s, "%{k}");
        }
        s
    }
}

/// Splits `tasks` into as few arrays of at most `cap` as possible, of sizes differing by at
/// most one, and shares the throttle among them in proportion (at least 1 each).
pub fn split(tasks: u64, cap: u64, throttle: Option<u64>) -> Vec<Chunk> {
    let n = tasks.div_ceil(cap).max(1);
    let (base, extra) = (tasks / n, tasks % n);
    let sizes: Vec<u64> = (0..n).map(|i| base + u64::from(i < extra)).collect();
    let shares: Vec<Option<u64>> = match throttle {
        None => vec![None; sizes.len()],
        Some(k) => {
            let mut shares: Vec<u64> = sizes.iter().map(|sz| (k * sz / tasks).max(1)).collect();
            let mut left = k.saturating_sub(shares.iter().sum());
            for (share, sz) in shares.iter_mut().zip(&sizes) {
                if left == 0 {
                    break;
                }
                if *share < *sz {
                    *share += 1;
                    left -= 1;
                }
            }
            shares
                .into_iter()
                .zip(&sizes)
                .map(|(sh, sz)| (sh < *sz).then_some(sh))
                .collect()
        }
    };
    sizes
        .into_iter()
        .zip(shares)
        .map(|(size, throttle)| Chunk { size, throttle })
        .collect()
}
