//! Statistics over realisations: means with standard deviations and errors, alpha per seed
//! (F0 = F_s + alpha v_inf with F_s fixed by each run's formula value, the paper's fit), and
//! the verdict rule of the report.

use std::collections::BTreeMap;

use dem::analysis::{fit_line, fit_slope_fixed_intercept, mean_std};

use crate::data::Run;

/// Mean, sample standard deviation and standard error of a set of realisations.
#[derive(Clone, Copy, Debug)]
pub struct Est {
    pub mean: f64,
    pub sd: f64,
    pub se: f64,
    pub n: usize,
}

impl Est {
    /// Of the finite values.
    pub fn of(xs: impl IntoIterator<Item = f64>) -> Est {
        let v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        let (mean, sd) = mean_std(&v);
        let n = v.len();
        Est {
            mean,
            sd,
            se: if n > 1 {
                sd / (n as f64).sqrt()
            } else {
                f64::NAN
            },
            n,
        }
    }
    /// "mean ± se" with `k` decimals.
    pub fn pm(&self, k: usize) -> String {
        format!("{:.*} ± {:.*}", k, self.mean, k, self.se)
    }
}

/// A float as a map key.
pub fn key(x: f64) -> u64 {
    x.to_bits()
}

/// alpha per seed of `runs` (one group): the fixed-intercept slope of F0 - F_s against v_inf
/// over the runs with v_inf >= `v_min` [m sqrt(g/d)].
pub fn alpha_per_seed(runs: &[&Run], v_min: f64) -> BTreeMap<i64, f64> {
    let mut by: BTreeMap<i64, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.v_inf >= v_min) {
        let e = by.entry(r.seed).or_default();
        e.0.push(r.v_inf);
        e.1.push(r.f0 - r.f_s);
    }
    by.into_iter()
        .filter(|(_, (v, _))| v.len() >= 2)
        .filter_map(|(s, (v, y))| fit_slope_fixed_intercept(&v, &y, 0.0).map(|f| (s, f.slope)))
        .collect()
}

/// Slope and its standard error of the free line through (x, y).
pub fn line(xs: &[f64], ys: &[f64]) -> Option<(f64, f64, f64)> {
    fit_line(xs, ys).map(|f| (f.slope, f.slope_error, f.intercept))
}

/// The verdict of a measured value against the paper's: agreement when the difference is
/// within twice the combined uncertainty, ours (its standard error) and the paper's (the
/// standard error of 5 realisations scattered like ours, sd / sqrt(5): the paper averages 5
/// and gives no error of its own figure).
pub fn verdict(ours: Est, paper: f64) -> String {
    let sigma = (ours.se.powi(2) + ours.sd.powi(2) / 5.0).sqrt();
    let d = ours.mean - paper;
    let z = d / sigma;
    if z.abs() <= 2.0 {
        format!(
            "agrees within the paper's scatter ({:+.0} %, {z:+.1} σ; σ = {sigma:.1} from our {} realisations and the paper's 5)",
            100.0 * d / paper,
            ours.n
        )
    } else {
        format!(
            "differs: {:+.0} % ({d:+.1}), {z:+.1} σ (σ = {sigma:.1} from our {} realisations and the paper's 5)",
            100.0 * d / paper,
            ours.n
        )
    }
}
