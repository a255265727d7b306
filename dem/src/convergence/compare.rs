//! The statistics of a study: a sample's mean and standard error ([`Stats`]), alpha over a
//! set of runs, the measured values of runs by seed, and [`Comparison`], which accumulates
//! the deviation, bias and noise of one knob value against the finest over the points.

use std::collections::BTreeMap;

use super::{Metric, RunRecord};
use crate::group_fit::{GroupFit, GroupRun};

/// Mean, sample standard deviation and count.
#[derive(Clone, Copy, Debug)]
pub(super) struct Stats {
    pub(super) mean: f64,
    pub(super) sd: f64,
    pub(super) n: usize,
}

impl Stats {
    pub(super) fn of(xs: &[f64]) -> Option<Stats> {
        if xs.is_empty() {
            return None;
        }
        let (mean, sd) = crate::analysis::mean_std(xs);
        Some(Stats {
            mean,
            sd,
            n: xs.len(),
        })
    }

    /// Standard error of the mean, s / sqrt(n).
    pub(super) fn se(&self) -> f64 {
        self.sd / (self.n as f64).sqrt()
    }
}

/// The one group fit ([`crate::group_fit::fit_group`]) of a set of runs. M_h and t_w are
/// not recorded here: the fit's alpha and its errors do not use them.
fn group_fit<'a>(runs: impl IntoIterator<Item = &'a RunRecord>) -> GroupFit {
    let runs: Vec<GroupRun> = runs
        .into_iter()
        .map(|r| GroupRun {
            seed: r.seed,
            v_inf: r.v_inf,
            f0: r.f0,
            f_s: r.f_s,
            m_h: f64::NAN,
            t_w: f64::NAN,
        })
        .collect();
    crate::group_fit::fit_group(&runs, f64::NAN, &BTreeMap::new())
}

/// alpha of the group fit, sum v (F0 - F_s) / sum v^2 over the runs with v_inf > 0
/// [m sqrt(g/d)]; None when there is none.
pub(super) fn alpha_of<'a>(runs: impl IntoIterator<Item = &'a RunRecord>) -> Option<f64> {
    group_fit(runs).alpha
}

/// alpha over `runs` and its standard error, both from the group fit: the jackknife over
/// seeds (0 for one seed) [m sqrt(g/d)].
pub fn alpha_estimate(runs: &[&RunRecord]) -> Option<(f64, f64)> {
    let fit = group_fit(runs.iter().copied());
    fit.alpha.map(|a| (a, fit.alpha_error.unwrap_or(0.0)))
}

/// Collects dev_c and noise_c over the points of one comparison, and the paired
/// differences d_cs by seed.
#[derive(Default)]
pub(super) struct Comparison {
    pub(super) devs: Vec<f64>,
    pub(super) noises: Vec<f64>,
    pub(super) paired: BTreeMap<u64, Vec<f64>>,
}

impl Comparison {
    /// Adds a point where the value is `value` and the reference `reference` ±
    /// `reference_se`, with the per-seed values of both (seed, value). A reference of 0 (or
    /// not finite) has no relative deviation: skipped.
    pub(super) fn add(
        &mut self,
        value: f64,
        reference: f64,
        reference_se: f64,
        per_seed: &[(u64, f64)],
        reference_per_seed: &[(u64, f64)],
    ) {
        if reference == 0.0 || !reference.is_finite() || !value.is_finite() {
            return;
        }
        self.devs.push(value / reference - 1.0);
        self.noises.push(reference_se / reference.abs());
        let by_seed = seed_means(reference_per_seed);
        for (seed, v) in seed_means(per_seed) {
            if let Some(r) = by_seed.get(&seed) {
                if v.is_finite() && r.is_finite() {
                    self.paired
                        .entry(seed)
                        .or_default()
                        .push((v - r) / reference.abs());
                }
            }
        }
    }

    pub(super) fn metric(&self) -> Option<Metric> {
        if self.devs.is_empty() {
            return None;
        }
        let n = self.devs.len() as f64;
        let rms = |xs: &[f64]| (xs.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        let deviation = rms(&self.devs);
        let noise = rms(&self.noises);
        let bias = self.devs.iter().sum::<f64>() / n;
        let per_seed: Vec<f64> = self
            .paired
            .values()
            .map(|d| d.iter().sum::<f64>() / d.len() as f64)
            .collect();
        let seeds = per_seed.len();
        let (paired_mean, paired_sd) = crate::analysis::mean_std(&per_seed);
        let paired_bias = (seeds >= 1).then_some(paired_mean);
        let paired_noise = (seeds >= 2).then(|| paired_sd / (seeds as f64).sqrt());
        let detectable = paired_noise
            .map(|se| paired_mean.abs() > crate::analysis::student_t_975(seeds - 1) * se);
        Some(Metric {
            deviation,
            bias,
            noise,
            within_noise: deviation <= noise,
            paired_bias,
            paired_noise,
            detectable,
            seeds,
            points: self.devs.len(),
        })
    }
}

/// Mean value per seed of (seed, value) pairs.
pub(super) fn seed_means(xs: &[(u64, f64)]) -> BTreeMap<u64, f64> {
    let mut m: BTreeMap<u64, (f64, usize)> = BTreeMap::new();
    for &(s, v) in xs {
        let e = m.entry(s).or_insert((0.0, 0));
        e.0 += v;
        e.1 += 1;
    }
    m.into_iter().map(|(s, (v, k))| (s, v / k as f64)).collect()
}

pub(super) fn f0s(runs: &[&RunRecord]) -> Vec<(u64, f64)> {
    runs.iter().map(|r| (r.seed, r.f0)).collect()
}

pub(super) fn f_posts(runs: &[&RunRecord]) -> Vec<(u64, f64)> {
    runs.iter()
        .filter_map(|r| r.f_post.map(|f| (r.seed, f)))
        .collect()
}

/// alpha per seed of a group's runs, from the group fit: (seed, alpha).
pub(super) fn seed_alphas(runs: &[&RunRecord]) -> Vec<(u64, f64)> {
    group_fit(runs.iter().copied())
        .per_seed
        .into_iter()
        .filter_map(|(s, a)| a.alpha.map(|a| (s, a)))
        .collect()
}

/// Mean steps, grain-steps and wall time per run.
pub(super) fn mean_cost(runs: &[&RunRecord]) -> (f64, f64, f64) {
    if runs.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    let n = runs.len() as f64;
    let sum = |f: &dyn Fn(&RunRecord) -> f64| runs.iter().map(|r| f(r)).sum::<f64>() / n;
    (
        sum(&|r| r.steps as f64),
        sum(&|r| r.steps as f64 * r.grains as f64),
        sum(&|r| r.wall_s),
    )
}

pub(super) fn relative(x: f64, reference: f64) -> f64 {
    if reference > 0.0 {
        x / reference
    } else {
        1.0
    }
}

/// Adds one point's comparison of the means of `values` and `reference` (seed, value), with
/// the reference's standard error and the per-seed pairs.
pub(super) fn compare_stats(c: &mut Comparison, values: &[(u64, f64)], reference: &[(u64, f64)]) {
    let plain = |xs: &[(u64, f64)]| xs.iter().map(|x| x.1).collect::<Vec<f64>>();
    if let (Some(v), Some(f)) = (Stats::of(&plain(values)), Stats::of(&plain(reference))) {
        c.add(v.mean, f.mean, f.se(), values, reference);
    }
}
