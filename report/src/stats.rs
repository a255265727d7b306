//! Statistics over realisations: means with standard deviations and errors, the one group fit
//! of alpha (F0 = F_s + alpha v_inf with F_s fixed by each run's formula value, the paper's
//! fit; `dem::group_fit`), and
//! the verdict rule of the report.

use std::collections::BTreeMap;

use dem::analysis::mean_std;
use dem::group_fit::{fit_group, GroupFit, GroupRun};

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
    /// The estimate of k x (mean, sd and se scaled by k).
    pub fn scaled(self, k: f64) -> Est {
        Est {
            mean: self.mean * k,
            sd: self.sd * k.abs(),
            se: self.se * k.abs(),
            n: self.n,
        }
    }
    /// "mean ± se" with `k` decimals; "-" when there is no mean (no run gives one).
    pub fn pm(&self, k: usize) -> String {
        if self.mean.is_nan() {
            return "-".into();
        }
        format!("{:.*} ± {:.*}", k, self.mean, k, self.se)
    }
}

/// A float as a map key.
pub fn key(x: f64) -> u64 {
    x.to_bits()
}

/// The one group fit ([`dem::group_fit::fit_group`]) of `runs` (one group), over the runs
/// with v_inf >= `v_min` [sqrt(g d)]: the same alpha the service's fits, its convergence
/// studies and the depth study give for the same runs.
pub fn group_fit(runs: &[&Run], v_min: f64) -> GroupFit {
    let rs: Vec<GroupRun> = runs
        .iter()
        .filter(|r| r.v_inf >= v_min)
        .map(|r| GroupRun {
            seed: r.seed as u64,
            v_inf: r.v_inf,
            f0: r.f0,
            f_s: r.f_s,
            m_h: r.m_h,
            t_w: r.t_w,
        })
        .collect();
    let tau = runs.first().map_or(f64::NAN, |r| r.tau);
    fit_group(&rs, tau, &BTreeMap::new())
}

/// The group fit of every (sweep, fit group) of `runs`, for `--fits-json`: the sweep's name,
/// the group key, alpha and its jackknife error, alpha_qs, the seeds and the runs.
pub fn fits_by_group(runs: &[Run]) -> Vec<serde_json::Value> {
    let mut by: BTreeMap<(&str, &str), Vec<&Run>> = BTreeMap::new();
    for r in runs {
        by.entry((&r.sweep, &r.group_key)).or_default().push(r);
    }
    by.into_iter()
        .map(|((sweep, key), rs)| {
            let fit = group_fit(&rs, 0.0);
            serde_json::json!({
                "sweep": sweep,
                "group_key": key,
                "alpha": fit.alpha,
                "alpha_error": fit.alpha_error,
                "alpha_qs": fit.alpha_qs,
                "realizations": fit.realizations,
                "runs": fit.runs,
            })
        })
        .collect()
}

/// alpha of a group fit as an estimate: alpha ± its jackknife error over the seeds, with the
/// spread of the per-seed alphas as sd [m sqrt(g/d)].
pub fn alpha_est(fit: &GroupFit) -> Est {
    Est {
        mean: fit.alpha.unwrap_or(f64::NAN),
        sd: fit.alpha_spread.unwrap_or(f64::NAN),
        se: fit.alpha_error.unwrap_or(f64::NAN),
        n: fit.realizations,
    }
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
