//! Statistics of the depth study: the one group fit (`dem::group_fit`) per depth and tau and
//! its per-seed alphas (three intercepts), means with standard errors over seeds, paired
//! differences between variants on the same seeds, the 1/alpha against tau fits with
//! jackknife errors, and the joint fit of beta and the wave-time factor.

use std::collections::BTreeMap;

use dem::analysis::{mean_std, model_alpha};
use dem::group_fit::{fit_group, fit_inverse_alpha, GroupFit, GroupRun, Intercept};
use rand::{Rng, SeedableRng};

use super::plan::{V_INF, V_QS};
use super::Record;

/// A variant of the set-up: everything but the seed, v_inf and tau that tells runs apart.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Variant {
    /// Plate rule label.
    pub plate: String,
    /// Packing protocol.
    pub protocol: String,
    /// L/B and clearance / B, as text.
    pub domain: String,
}

impl Variant {
    /// The variant of a run.
    pub fn of(r: &Record) -> Variant {
        Variant {
            plate: r.job.options.plate.label(),
            protocol: r.job.protocol.clone(),
            domain: format!(
                "L/B {}, clearance {} B",
                r.job.scene.width_ratio, r.job.scene.clearance_ratio
            ),
        }
    }
    /// physics.md's set-up: band 1 d, default protocol, L/B 8, clearance B.
    pub fn baseline() -> Variant {
        Variant {
            plate: "band 1 d".into(),
            protocol: "default".into(),
            domain: "L/B 8, clearance 1 B".into(),
        }
    }
    /// What differs from the baseline, in words.
    pub fn describe(&self) -> String {
        let b = Variant::baseline();
        let mut parts = Vec::new();
        if self.plate != b.plate {
            parts.push(format!("plate: {}", self.plate));
        }
        if self.protocol != b.protocol {
            parts.push(format!("packing: {}", self.protocol));
        }
        if self.domain != b.domain {
            parts.push(self.domain.clone());
        }
        if parts.is_empty() {
            "baseline (band 1 d, default packing, L/B 8, clearance B)".into()
        } else {
            parts.join(", ")
        }
    }
}

/// What one seed gives at one (variant, depth, tau).
#[derive(Clone, Debug, Default)]
pub struct SeedFit {
    /// alpha with F_s fixed by its formula (each run's own f_s) [m sqrt(g/d)].
    pub alpha: f64,
    /// alpha of the free-intercept fit [m sqrt(g/d)].
    pub alpha_free: f64,
    /// alpha with the intercept fixed at this seed's quasi-static F0 (v_inf = 0.1, tau = 1)
    /// [m sqrt(g/d)]; NaN when there is none.
    pub alpha_qs: f64,
    /// The model's alpha with beta = 2 from this seed's M_h and t_w [m sqrt(g/d)].
    pub model: f64,
    /// Mean F_s, M_h, t_w of the runs [mg, m, t_g].
    pub f_s: f64,
    pub m_h: f64,
    pub t_w: f64,
    /// Plate grains [-].
    pub plate_grains: f64,
}

/// Key of a fit: (variant, H/B, tau as bits).
pub type FitKey = (Variant, u64, u64);

fn bits(x: f64) -> u64 {
    x.to_bits()
}

/// The one group fit (`dem::group_fit`) per (variant, H/B, tau) over all its runs, as the
/// service would fit the same runs; each seed's quasi-static F0 (v_inf = 0.1, tau = 1) is the
/// intercept of `alpha_qs` at every tau.
pub fn group_fits(runs: &[Record]) -> BTreeMap<FitKey, GroupFit> {
    let mut groups: BTreeMap<FitKey, Vec<GroupRun>> = BTreeMap::new();
    let mut qs: BTreeMap<(Variant, u64), BTreeMap<u64, f64>> = BTreeMap::new();
    for r in runs {
        let s = &r.job.scene;
        let v = Variant::of(r);
        if s.v_inf <= V_QS {
            qs.entry((v.clone(), bits(s.depth_ratio)))
                .or_default()
                .insert(s.seed, r.f0);
        }
        groups
            .entry((v, bits(s.depth_ratio), bits(s.tau)))
            .or_default()
            .push(GroupRun {
                seed: s.seed,
                v_inf: s.v_inf,
                f0: r.f0,
                f_s: r.f_s,
                m_h: r.m_h,
                t_w: r.t_w,
            });
    }
    groups
        .into_iter()
        .map(|((variant, depth, tau), rs)| {
            let none = BTreeMap::new();
            let q = qs.get(&(variant.clone(), depth)).unwrap_or(&none);
            let fit = fit_group(&rs, f64::from_bits(tau), q);
            ((variant, depth, tau), fit)
        })
        .collect()
}

/// Per-seed fits, by (variant, H/B, tau), then seed, of the seeds that ran every v_inf of
/// [`V_INF`]: each seed's values of its group fit ([`group_fits`]), with the seed's own means
/// of F_s, M_h, t_w and plate grains over its runs at v_inf > 0.1.
pub fn seed_fits(runs: &[Record]) -> BTreeMap<FitKey, BTreeMap<u64, SeedFit>> {
    let fits = group_fits(runs);
    let mut by: BTreeMap<(FitKey, u64), Vec<&Record>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.job.scene.v_inf > V_QS) {
        let s = &r.job.scene;
        by.entry(((Variant::of(r), bits(s.depth_ratio), bits(s.tau)), s.seed))
            .or_default()
            .push(r);
    }
    let mut out: BTreeMap<FitKey, BTreeMap<u64, SeedFit>> = BTreeMap::new();
    for ((key, seed), rs) in by {
        if rs.len() < V_INF.len() {
            continue;
        }
        let Some(seed_alpha) = fits.get(&key).and_then(|f| f.per_seed.get(&seed)) else {
            continue;
        };
        let n = rs.len() as f64;
        let mean = |f: &dyn Fn(&Record) -> f64| rs.iter().map(|r| f(r)).sum::<f64>() / n;
        let (f_s, m_h, t_w) = (mean(&|r| r.f_s), mean(&|r| r.m_h), mean(&|r| r.t_w));
        let tau = f64::from_bits(key.2);
        let fit = SeedFit {
            alpha: seed_alpha.alpha.unwrap_or(f64::NAN),
            alpha_free: seed_alpha.alpha_free.unwrap_or(f64::NAN),
            alpha_qs: seed_alpha.alpha_qs.unwrap_or(f64::NAN),
            model: model_alpha(m_h, t_w, tau, 2.0),
            f_s,
            m_h,
            t_w,
            plate_grains: mean(&|r| r.plate_grains as f64),
        };
        out.entry(key).or_default().insert(seed, fit);
    }
    out
}

/// Quasi-static F0 (v_inf = 0.1, 2 d) per (variant, H/B), then seed: (F0, F_s) [mg].
pub fn quasi_static(runs: &[Record]) -> BTreeMap<(Variant, u64), BTreeMap<u64, (f64, f64)>> {
    let mut out: BTreeMap<(Variant, u64), BTreeMap<u64, (f64, f64)>> = BTreeMap::new();
    for r in runs.iter().filter(|r| r.job.scene.v_inf <= V_QS) {
        out.entry((Variant::of(r), bits(r.job.scene.depth_ratio)))
            .or_default()
            .insert(r.job.scene.seed, (r.f0, r.f_s));
    }
    out
}

/// Mean ± standard error over seeds, and the count.
#[derive(Clone, Copy, Debug)]
pub struct Est {
    pub mean: f64,
    pub se: f64,
    pub n: usize,
}

impl Est {
    /// Of the finite values of `xs`.
    pub fn of(xs: impl IntoIterator<Item = f64>) -> Est {
        let v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        let (m, sd) = mean_std(&v);
        Est {
            mean: m,
            se: if v.len() > 1 {
                sd / (v.len() as f64).sqrt()
            } else {
                f64::NAN
            },
            n: v.len(),
        }
    }
    /// "m ± se".
    pub fn text(&self, digits: usize) -> String {
        format!("{:.*} ± {:.*}", digits, self.mean, digits, self.se)
    }
}

/// Paired difference of `f` between `a` and `b` over the seeds both have: mean ± se of
/// f(a_s) - f(b_s).
pub fn paired<T>(a: &BTreeMap<u64, T>, b: &BTreeMap<u64, T>, f: impl Fn(&T) -> f64) -> Est {
    Est::of(a.iter().filter_map(|(s, x)| b.get(s).map(|y| f(x) - f(y))))
}

/// The 1/alpha = t_w'/M_h + tau/(beta M_h) fit of one depth over its taus
/// (`dem::group_fit::fit_inverse_alpha`): beta, the effective t_w' [t_g] and its ratio to the
/// model's H t_c, with jackknife standard errors over the seeds every tau has.
#[derive(Clone, Copy, Debug)]
pub struct TauFit {
    pub beta: Est,
    pub t_w_eff: Est,
    pub ratio: Est,
    /// Mean M_h [m].
    pub m_h: f64,
}

/// Fits 1/alpha against `taus` for the baseline at `depth` [-], alpha with `intercept`.
pub fn tau_fit(
    fits: &BTreeMap<FitKey, GroupFit>,
    depth: f64,
    taus: &[f64],
    intercept: Intercept,
) -> Option<TauFit> {
    let groups: Vec<(f64, &GroupFit)> = taus
        .iter()
        .filter_map(|&t| {
            fits.get(&(Variant::baseline(), bits(depth), bits(t)))
                .map(|f| (t, f))
        })
        .collect();
    let f = fit_inverse_alpha(&groups, intercept)?;
    let est = |mean: f64, se: Option<f64>| Est {
        mean,
        se: se.unwrap_or(f64::NAN),
        n: f.seeds,
    };
    Some(TauFit {
        beta: est(f.beta, f.beta_error),
        t_w_eff: est(f.t_w_eff, f.t_w_eff_error),
        ratio: est(f.t_w_eff / f.t_w, f.t_w_eff_error.map(|e| e / f.t_w)),
        m_h: f.m_h,
    })
}

/// The joint fit over depths and taus of 1/alpha = tau / (beta M_h) + f (H t_c) / M_h:
/// (beta, f) by least squares on the per-(depth, tau) mean alphas, each weighted by its
/// relative standard error; bootstrap over seeds for the errors.
pub fn joint_fit(
    groups: &[(f64, BTreeMap<u64, SeedFit>)],
    pick: fn(&SeedFit) -> f64,
) -> Option<(Est, Est)> {
    let seeds: Vec<u64> = groups.first()?.1.keys().copied().collect();
    let fit = |sample: &[u64]| -> Option<(f64, f64)> {
        // Normal equations of y = c1 x1 + c2 x2 with weights w.
        let (mut s11, mut s12, mut s22, mut s1y, mut s2y) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (tau, m) in groups {
            let fits: Vec<&SeedFit> = sample.iter().filter_map(|s| m.get(s)).collect();
            let a = Est::of(fits.iter().map(|f| pick(f)));
            if a.mean.is_nan() || a.mean <= 0.0 {
                continue;
            }
            let m_h = Est::of(fits.iter().map(|f| f.m_h)).mean;
            let t_w = Est::of(fits.iter().map(|f| f.t_w)).mean;
            let (x1, x2, y) = (tau / m_h, t_w / m_h, 1.0 / a.mean);
            // Relative error of alpha is that of 1/alpha; weight 1/(y rel)^2, floored.
            let rel = (a.se / a.mean).max(0.02);
            let w = 1.0 / (y * rel).powi(2);
            s11 += w * x1 * x1;
            s12 += w * x1 * x2;
            s22 += w * x2 * x2;
            s1y += w * x1 * y;
            s2y += w * x2 * y;
        }
        let det = s11 * s22 - s12 * s12;
        if det.abs() < 1e-300 {
            return None;
        }
        let c1 = (s1y * s22 - s2y * s12) / det;
        let c2 = (s11 * s2y - s12 * s1y) / det;
        (c1 > 0.0).then(|| (1.0 / c1, c2))
    };
    let (beta, f) = fit(&seeds)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (mut bs, mut fs) = (Vec::new(), Vec::new());
    for _ in 0..1000 {
        let sample: Vec<u64> = (0..seeds.len())
            .map(|_| seeds[rng.gen_range(0..seeds.len())])
            .collect();
        if let Some((b, x)) = fit(&sample) {
            bs.push(b);
            fs.push(x);
        }
    }
    Some((
        Est {
            mean: beta,
            se: mean_std(&bs).1,
            n: seeds.len(),
        },
        Est {
            mean: f,
            se: mean_std(&fs).1,
            n: seeds.len(),
        },
    ))
}
