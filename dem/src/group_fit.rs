//! The one group fit: alpha of F0 = F_s + alpha v_inf over the runs of one group (runs that
//! differ only by v_inf and seed), as the service's fits, its convergence studies, the
//! validation report and the depth study all compute it.
//!
//! # Definitions
//! Over the group's runs r with v_r > 0 (seed s_r, peak drag F0_r [mg], the run's own
//! formula capacity F_s,r = N_gamma M_h,r g [mg]):
//! - **alpha** (the paper's convention, F_s fixed by its formula):
//!   alpha = sum_r v_r (F0_r - F_s,r) / sum_r v_r^2 [m sqrt(g/d)]. Every run counts with the
//!   weight v^2 of a least-squares slope through the origin, so an unbalanced grid (a seed
//!   with fewer velocities, a sweep still running) needs no special case. On a balanced grid
//!   it is the mean of the per-seed alphas.
//! - **alpha_error**: the delete-one-seed jackknife standard error of alpha,
//!   sqrt((n - 1) / n sum_s (alpha_(-s) - mean alpha_(-.))^2) over the n >= 2 seeds, where
//!   alpha_(-s) is alpha without seed s's runs. A seed's runs share one packing, so the seed,
//!   not the run, is the independent unit; on a balanced grid the jackknife is exactly the
//!   standard error of the mean of the per-seed alphas, sd / sqrt(n).
//! - **alpha_spread**: the sample standard deviation of the per-seed alphas (each the same
//!   formula over one seed's runs).
//! - **alpha_qs** (the second convention): the intercept is each seed's measured
//!   quasi-static F0 instead of the formula: alpha_qs = sum v (F0 - F0_qs,s) / sum v^2 over
//!   the runs with v > `QUASI_STATIC_V` of the seeds that have a quasi-static F0, with its
//!   own jackknife error. The quasi-static F0 of a seed is the mean F0 of its runs at
//!   v <= `QUASI_STATIC_V` in the group, or one the caller measured elsewhere.
//! - **alpha_free**: the ordinary least-squares line F0 = a + alpha_free v over all runs,
//!   with its least-squares standard error.
//! - **beta** and **the 1/alpha line** over groups that differ by tau:
//!   1/alpha = t_w' / M_h + tau / (beta M_h) ([`fit_inverse_alpha`], jackknifed over the
//!   seeds the groups share) and the model's beta fitted on log alpha ([`fit_beta`]).
//!
//! Units: forces [mg], masses [m], times [t_g], velocities [sqrt(g d)], alpha [m sqrt(g/d)].

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::analysis::{self, fit_line, mean_std, model_alpha};

/// The largest v_inf whose F0 is a quasi-static capacity (the paper's slowest pull, where
/// alpha v_inf is below 0.5 % of F0) [sqrt(g d)].
pub const QUASI_STATIC_V: f64 = 0.1;

/// One finished uplift test, as the group fit needs it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupRun {
    /// Packing realisation seed [-].
    pub seed: u64,
    /// Final plate velocity v_inf [sqrt(g d)].
    pub v_inf: f64,
    /// Peak drag F0 [mg].
    pub f0: f64,
    /// The run's formula capacity F_s = N_gamma M_h g [mg].
    pub f_s: f64,
    /// Hydrostatic mass M_h [m].
    pub m_h: f64,
    /// Wave time t_w [t_g].
    pub t_w: f64,
}

/// What one seed gives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedAlpha {
    /// Runs of this seed with v_inf > 0 [-].
    pub runs: usize,
    /// alpha with F_s fixed by the formula, over this seed's runs; None without v > 0.
    pub alpha: Option<f64>,
    /// alpha with this seed's quasi-static F0 as intercept; None without one.
    pub alpha_qs: Option<f64>,
    /// The seed's quasi-static F0 [mg], when it has one.
    pub f0_qs: Option<f64>,
    /// Slope of the free-intercept line through this seed's runs; None with fewer than two
    /// velocities.
    pub alpha_free: Option<f64>,
}

/// Which intercept alpha is measured with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Intercept {
    /// F_s fixed by its formula, each run's own (the paper's convention): `alpha`.
    Formula,
    /// Each seed's measured quasi-static F0: `alpha_qs`.
    QuasiStatic,
}

/// The fit of one group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupFit {
    /// Runs [-].
    pub runs: usize,
    /// Distinct v_inf values [-].
    pub velocities: usize,
    /// Distinct seeds [-].
    pub realizations: usize,
    /// Mean formula F_s of the runs [mg].
    pub f_s: f64,
    /// alpha with F_s fixed by the formula (module doc); None without a run at v > 0.
    pub alpha: Option<f64>,
    /// Its jackknife standard error over seeds; None with fewer than two seeds.
    pub alpha_error: Option<f64>,
    /// Standard deviation of the per-seed alphas; None with fewer than two seeds.
    pub alpha_spread: Option<f64>,
    /// alpha with each seed's quasi-static F0 as intercept [m sqrt(g/d)].
    pub alpha_qs: Option<f64>,
    /// Its jackknife standard error over seeds [m sqrt(g/d)].
    pub alpha_qs_error: Option<f64>,
    /// Slope of the free-intercept line [m sqrt(g/d)].
    pub alpha_free: Option<f64>,
    /// Intercept of the free-intercept line [mg].
    pub intercept_free: Option<f64>,
    /// Least-squares standard error of the free line's slope [m sqrt(g/d)].
    pub alpha_free_error: Option<f64>,
    /// Mean M_h of the runs [m].
    pub m_h: f64,
    /// Mean t_w of the runs [t_g].
    pub t_w: f64,
    /// The model's alpha with beta = 2 at the group's tau [m sqrt(g/d)].
    pub model_alpha: f64,
    /// Per seed.
    pub per_seed: BTreeMap<u64, SeedAlpha>,
    /// alpha without each seed (the jackknife's leave-one-out values), by the seed left out.
    pub leave_one_out: BTreeMap<u64, f64>,
    /// alpha_qs without each seed.
    pub leave_one_out_qs: BTreeMap<u64, f64>,
}

impl GroupFit {
    /// alpha with `intercept` [m sqrt(g/d)].
    pub fn alpha_with(&self, intercept: Intercept) -> Option<f64> {
        match intercept {
            Intercept::Formula => self.alpha,
            Intercept::QuasiStatic => self.alpha_qs,
        }
    }
    /// The leave-one-out values of alpha with `intercept`, by the seed left out.
    pub fn leave_one_out_with(&self, intercept: Intercept) -> &BTreeMap<u64, f64> {
        match intercept {
            Intercept::Formula => &self.leave_one_out,
            Intercept::QuasiStatic => &self.leave_one_out_qs,
        }
    }
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// sum v (F0 - c) / sum v^2 over `runs` (v > 0), with c the intercept a run is given.
fn slope_through(runs: &[&GroupRun], intercept: impl Fn(&GroupRun) -> Option<f64>) -> Option<f64> {
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for r in runs.iter().filter(|r| r.v_inf > 0.0) {
        if let Some(c) = intercept(r) {
            sxy += r.v_inf * (r.f0 - c);
            sxx += r.v_inf * r.v_inf;
        }
    }
    (sxx > 0.0).then(|| sxy / sxx).and_then(finite)
}

/// The delete-one-seed jackknife of `estimate` over the seeds of `runs`: the leave-one-out
/// values by seed and the standard error (None with fewer than two usable seeds).
fn jackknife(
    runs: &[&GroupRun],
    estimate: impl Fn(&[&GroupRun]) -> Option<f64>,
) -> (BTreeMap<u64, f64>, Option<f64>) {
    let mut seeds: Vec<u64> = runs.iter().map(|r| r.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let loo: BTreeMap<u64, f64> = seeds
        .iter()
        .filter_map(|&s| {
            let rest: Vec<&GroupRun> = runs.iter().copied().filter(|r| r.seed != s).collect();
            estimate(&rest).map(|a| (s, a))
        })
        .collect();
    (loo.clone(), jackknife_error(loo.values().copied()))
}

/// The jackknife standard error of leave-one-out values x_(-s):
/// sqrt((n - 1) / n sum (x_(-s) - mean)^2); None with fewer than two.
pub fn jackknife_error(leave_one_out: impl IntoIterator<Item = f64>) -> Option<f64> {
    let xs: Vec<f64> = leave_one_out.into_iter().collect();
    let n = xs.len() as f64;
    if xs.len() < 2 {
        return None;
    }
    let m = xs.iter().sum::<f64>() / n;
    finite(((n - 1.0) / n * xs.iter().map(|x| (x - m).powi(2)).sum::<f64>()).sqrt())
}

/// Each seed's quasi-static F0 within `runs`: the mean F0 of its runs at
/// v_inf <= [`QUASI_STATIC_V`] [mg].
pub fn quasi_static_of(runs: &[GroupRun]) -> BTreeMap<u64, f64> {
    let mut by: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.v_inf <= QUASI_STATIC_V) {
        by.entry(r.seed).or_default().push(r.f0);
    }
    by.into_iter().map(|(s, f)| (s, mean_std(&f).0)).collect()
}

/// The fit of one group's `runs` at its `tau` [t_g] (module doc). `quasi_static`: each
/// seed's quasi-static F0 [mg] when measured outside the group; the group's own runs at
/// v <= [`QUASI_STATIC_V`] give it otherwise (and win when both exist).
pub fn fit_group(runs: &[GroupRun], tau: f64, quasi_static: &BTreeMap<u64, f64>) -> GroupFit {
    let refs: Vec<&GroupRun> = runs.iter().collect();
    let mut qs = quasi_static.clone();
    qs.extend(quasi_static_of(runs));
    let formula = |rs: &[&GroupRun]| slope_through(rs, |r| Some(r.f_s));
    let dynamic: Vec<&GroupRun> = refs
        .iter()
        .copied()
        .filter(|r| r.v_inf > QUASI_STATIC_V)
        .collect();
    let measured = |rs: &[&GroupRun]| slope_through(rs, |r| qs.get(&r.seed).copied());
    let mut by_seed: BTreeMap<u64, Vec<&GroupRun>> = BTreeMap::new();
    for r in &refs {
        by_seed.entry(r.seed).or_default().push(r);
    }
    let per_seed: BTreeMap<u64, SeedAlpha> = by_seed
        .iter()
        .map(|(&s, rs)| {
            let fast: Vec<&GroupRun> = rs
                .iter()
                .copied()
                .filter(|r| r.v_inf > QUASI_STATIC_V)
                .collect();
            let xs: Vec<f64> = rs.iter().map(|r| r.v_inf).collect();
            let ys: Vec<f64> = rs.iter().map(|r| r.f0).collect();
            let seed = SeedAlpha {
                runs: rs.iter().filter(|r| r.v_inf > 0.0).count(),
                alpha: formula(rs),
                alpha_qs: measured(&fast),
                f0_qs: qs.get(&s).copied(),
                alpha_free: fit_line(&xs, &ys).and_then(|f| finite(f.slope)),
            };
            (s, seed)
        })
        .collect();
    let seed_alphas: Vec<f64> = per_seed.values().filter_map(|s| s.alpha).collect();
    let (leave_one_out, alpha_error) = jackknife(&refs, formula);
    let with_qs: Vec<&GroupRun> = dynamic
        .iter()
        .copied()
        .filter(|r| qs.contains_key(&r.seed))
        .collect();
    let (leave_one_out_qs, alpha_qs_error) = jackknife(&with_qs, measured);
    let xs: Vec<f64> = runs.iter().map(|r| r.v_inf).collect();
    let ys: Vec<f64> = runs.iter().map(|r| r.f0).collect();
    let free = fit_line(&xs, &ys);
    let mut velocities = xs.clone();
    velocities.sort_by(f64::total_cmp);
    velocities.dedup();
    let mean = |f: fn(&GroupRun) -> f64| mean_std(&runs.iter().map(f).collect::<Vec<_>>()).0;
    let (m_h, t_w) = (mean(|r| r.m_h), mean(|r| r.t_w));
    GroupFit {
        runs: runs.len(),
        velocities: velocities.len(),
        realizations: by_seed.len(),
        f_s: mean(|r| r.f_s),
        alpha: formula(&refs),
        alpha_error,
        alpha_spread: (seed_alphas.len() >= 2)
            .then(|| mean_std(&seed_alphas).1)
            .and_then(finite),
        alpha_qs: measured(&with_qs),
        alpha_qs_error,
        alpha_free: free.and_then(|f| finite(f.slope)),
        intercept_free: free.and_then(|f| finite(f.intercept)),
        alpha_free_error: free.and_then(|f| finite(f.slope_error)),
        m_h,
        t_w,
        model_alpha: model_alpha(m_h, t_w, tau, 2.0),
        per_seed,
        leave_one_out,
        leave_one_out_qs,
    }
}

/// beta of the model fitted over groups (tau [t_g], fit) on log alpha
/// ([`analysis::fit_beta`]); None without a group with alpha > 0.
pub fn fit_beta(groups: &[(f64, &GroupFit)]) -> Option<f64> {
    let measured: Vec<(f64, f64, f64, f64)> = groups
        .iter()
        .filter_map(|(tau, f)| f.alpha.map(|a| (a, f.m_h, f.t_w, *tau)))
        .collect();
    analysis::fit_beta(&measured)
}

/// The line 1/alpha = t_w' / M_h + tau / (beta M_h) through groups that differ by tau.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InverseAlphaFit {
    /// beta = 1 / (slope M_h) [-].
    pub beta: f64,
    /// Its jackknife error over the shared seeds [-].
    pub beta_error: Option<f64>,
    /// The effective wave time t_w' = intercept M_h [t_g].
    pub t_w_eff: f64,
    /// Its jackknife error [t_g].
    pub t_w_eff_error: Option<f64>,
    /// Mean M_h over the groups [m].
    pub m_h: f64,
    /// Mean t_w over the groups [t_g].
    pub t_w: f64,
    /// Groups (taus) fitted [-].
    pub groups: usize,
    /// Seeds that every group has (the jackknife's units) [-].
    pub seeds: usize,
}

/// Fits 1/alpha against tau over `groups` (tau [t_g], fit) whose alpha with `intercept` is
/// positive, by least squares on 1/alpha; jackknifed over the seeds every group has (each group's
/// alpha without the seed, [`GroupFit::leave_one_out_with`]). None with fewer than two taus
/// or a slope <= 0.
pub fn fit_inverse_alpha(
    groups: &[(f64, &GroupFit)],
    intercept: Intercept,
) -> Option<InverseAlphaFit> {
    let usable: Vec<&(f64, &GroupFit)> = groups
        .iter()
        .filter(|(_, f)| f.alpha_with(intercept).is_some_and(|a| a > 0.0))
        .collect();
    let m_h = mean_std(&usable.iter().map(|(_, f)| f.m_h).collect::<Vec<_>>()).0;
    let t_w = mean_std(&usable.iter().map(|(_, f)| f.t_w).collect::<Vec<_>>()).0;
    let line = |alphas: &[f64]| -> Option<(f64, f64)> {
        let taus: Vec<f64> = usable.iter().map(|(t, _)| *t).collect();
        let inv: Vec<f64> = alphas.iter().map(|a| 1.0 / a).collect();
        let l = fit_line(&taus, &inv)?;
        (l.slope > 0.0).then(|| (1.0 / (l.slope * m_h), l.intercept * m_h))
    };
    let alphas: Vec<f64> = usable
        .iter()
        .filter_map(|(_, f)| f.alpha_with(intercept))
        .collect();
    let (beta, t_w_eff) = line(&alphas)?;
    let shared: Vec<u64> = usable
        .first()
        .map(|(_, f)| {
            f.leave_one_out_with(intercept)
                .keys()
                .copied()
                .collect::<Vec<_>>()
        })
        .unwrap_or_default()
        .into_iter()
        .filter(|s| {
            usable
                .iter()
                .all(|(_, f)| f.leave_one_out_with(intercept).contains_key(s))
        })
        .collect();
    let loo: Vec<(f64, f64)> = shared
        .iter()
        .filter_map(|s| {
            let a: Vec<f64> = usable
                .iter()
                .filter_map(|(_, f)| f.leave_one_out_with(intercept).get(s).copied())
                .collect();
            line(&a)
        })
        .collect();
    let complete = loo.len() == shared.len();
    Some(InverseAlphaFit {
        beta,
        beta_error: complete
            .then(|| jackknife_error(loo.iter().map(|x| x.0)))
            .flatten(),
        t_w_eff,
        t_w_eff_error: complete
            .then(|| jackknife_error(loo.iter().map(|x| x.1)))
            .flatten(),
        m_h,
        t_w,
        groups: usable.len(),
        seeds: shared.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(seed: u64, v: f64, f0: f64) -> GroupRun {
        GroupRun {
            seed,
            v_inf: v,
            f0,
            f_s: 100.0,
            m_h: 100.0,
            t_w: 0.3,
        }
    }

    /// Seeds 1..=4 on a balanced grid, seed s with alpha 300 + 10 s (exact lines).
    fn balanced() -> Vec<GroupRun> {
        (1..=4u64)
            .flat_map(|s| [0.5, 1.0, 2.0].map(|v| run(s, v, 100.0 + (300.0 + 10.0 * s as f64) * v)))
            .collect()
    }

    #[test]
    fn balanced_grid_alpha_is_the_mean_of_the_seeds_and_its_error_their_standard_error() {
        let fit = fit_group(&balanced(), 1.0, &BTreeMap::new());
        // Per-seed alphas 310, 320, 330, 340: mean 325, sd 12.910, se 6.455.
        assert!((fit.alpha.unwrap() - 325.0).abs() < 1e-9);
        assert!((fit.alpha_spread.unwrap() - 12.909_944).abs() < 1e-5);
        assert!((fit.alpha_error.unwrap() - 12.909_944 / 2.0).abs() < 1e-5);
        assert_eq!((fit.runs, fit.velocities, fit.realizations), (12, 3, 4));
    }

    #[test]
    fn unbalanced_grid_weights_each_run_by_v_squared() {
        // Seed 1 at v = 1, 2 (alpha 310); seed 2 at v = 2 only (alpha 330): the pooled slope
        // is (1*310 + 4*310 + 4*330) / (1 + 4 + 4) = 318.9, not the seeds' mean 320.
        let runs = vec![
            run(1, 1.0, 100.0 + 310.0),
            run(1, 2.0, 100.0 + 620.0),
            run(2, 2.0, 100.0 + 660.0),
        ];
        let fit = fit_group(&runs, 1.0, &BTreeMap::new());
        let pooled = (310.0 + 4.0 * 310.0 + 4.0 * 330.0) / 9.0;
        assert!((fit.alpha.unwrap() - pooled).abs() < 1e-9);
        // Leave-one-out: 330 without seed 1, 310 without seed 2; se = sqrt(1/2 * 200) = 10.
        assert!((fit.alpha_error.unwrap() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn quasi_static_intercept_is_each_seeds_slow_pull() {
        // F0 = 120 + 300 v with F_s = 100 by the formula. The measured intercept is F0 at
        // v = 0.1, 150 mg (30 of it inertial): alpha_qs = 300 - 30 sum v / sum v^2 over
        // v = 1, 2, 3. The formula convention's slope absorbs the 20 mg offset instead.
        let runs: Vec<GroupRun> = [1u64, 2]
            .iter()
            .flat_map(|&s| [0.1, 1.0, 2.0, 3.0].map(|v| run(s, v, 120.0 + 300.0 * v)))
            .collect();
        let fit = fit_group(&runs, 1.0, &BTreeMap::new());
        let qs = fit.per_seed[&1].f0_qs.expect("seed 1's quasi-static F0");
        assert!((qs - 150.0).abs() < 1e-9, "{qs}");
        assert!((fit.alpha_qs.unwrap() - (300.0 - 30.0 * 6.0 / 14.0)).abs() < 1e-9);
        let formula = 300.0 + 20.0 * (0.1 + 1.0 + 2.0 + 3.0) / (0.01 + 1.0 + 4.0 + 9.0);
        assert!((fit.alpha.unwrap() - formula).abs() < 1e-9);
        // A quasi-static F0 measured elsewhere is used when the group has none of its own.
        let fast: Vec<GroupRun> = runs.iter().copied().filter(|r| r.v_inf > 0.5).collect();
        let outside = BTreeMap::from([(1, 120.0), (2, 120.0)]);
        let fit = fit_group(&fast, 1.0, &outside);
        assert!((fit.alpha_qs.unwrap() - 300.0).abs() < 1e-9);
        assert!(fit.alpha_qs_error.unwrap() < 1e-9);
    }

    #[test]
    fn inverse_alpha_line_recovers_beta_and_the_wave_time() {
        // Groups at the model's alpha with beta = 2, t_w = 0.3: 1/alpha is exactly linear.
        let fits: Vec<(f64, GroupFit)> = [0.1, 0.3, 1.0, 3.0]
            .iter()
            .map(|&tau| {
                let a = model_alpha(100.0, 0.3, tau, 2.0);
                let runs: Vec<GroupRun> = (1..=3u64)
                    .flat_map(|s| [1.0, 2.0].map(|v| run(s, v, 100.0 + a * v)))
                    .collect();
                (tau, fit_group(&runs, tau, &BTreeMap::new()))
            })
            .collect();
        let refs: Vec<(f64, &GroupFit)> = fits.iter().map(|(t, f)| (*t, f)).collect();
        let line = fit_inverse_alpha(&refs, Intercept::Formula).expect("line");
        assert!((line.beta - 2.0).abs() < 1e-9, "{line:?}");
        assert!((line.t_w_eff - 0.3).abs() < 1e-9);
        assert!(line.beta_error.unwrap() < 1e-9);
        assert_eq!((line.groups, line.seeds), (4, 3));
        assert!((fit_beta(&refs).unwrap() - 2.0).abs() < 1e-4);
    }
}
