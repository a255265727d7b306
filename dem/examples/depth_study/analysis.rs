//! Statistics of the depth study: alpha per seed (three intercepts), means with standard
//! errors over seeds, paired differences between variants on the same seeds, the 1/alpha
//! against tau fits with bootstrap errors, and the joint fit of beta and the wave-time factor.

use std::collections::BTreeMap;

use dem::analysis::{fit_line, fit_slope_fixed_intercept, mean_std, model_alpha};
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

/// Per-seed fits, by (variant, H/B, tau), then seed.
pub fn seed_fits(runs: &[Record]) -> BTreeMap<FitKey, BTreeMap<u64, SeedFit>> {
    let mut by: BTreeMap<(Variant, u64, u64, u64), Vec<&Record>> = BTreeMap::new();
    let mut qs: BTreeMap<(Variant, u64, u64), f64> = BTreeMap::new();
    for r in runs {
        let s = &r.job.scene;
        let v = Variant::of(r);
        if s.v_inf <= V_QS {
            qs.insert((v, bits(s.depth_ratio), s.seed), r.f0);
        } else {
            by.entry((v, bits(s.depth_ratio), bits(s.tau), s.seed))
                .or_default()
                .push(r);
        }
    }
    let mut out: BTreeMap<FitKey, BTreeMap<u64, SeedFit>> = BTreeMap::new();
    for ((variant, depth, tau, seed), mut rs) in by {
        if rs.len() < V_INF.len() {
            continue;
        }
        rs.sort_by(|a, b| a.job.scene.v_inf.total_cmp(&b.job.scene.v_inf));
        let vs: Vec<f64> = rs.iter().map(|r| r.job.scene.v_inf).collect();
        let f0: Vec<f64> = rs.iter().map(|r| r.f0).collect();
        let excess: Vec<f64> = rs.iter().map(|r| r.f0 - r.f_s).collect();
        let n = rs.len() as f64;
        let mean = |f: &dyn Fn(&Record) -> f64| rs.iter().map(|r| f(r)).sum::<f64>() / n;
        let (f_s, m_h, t_w) = (mean(&|r| r.f_s), mean(&|r| r.m_h), mean(&|r| r.t_w));
        let free = fit_line(&vs, &f0);
        let alpha_qs = qs
            .get(&(variant.clone(), depth, seed))
            .and_then(|&q| fit_slope_fixed_intercept(&vs, &f0, q))
            .map_or(f64::NAN, |f| f.slope);
        let fit = SeedFit {
            alpha: fit_slope_fixed_intercept(&vs, &excess, 0.0).map_or(f64::NAN, |f| f.slope),
            alpha_free: free.map_or(f64::NAN, |f| f.slope),
            alpha_qs,
            model: model_alpha(m_h, t_w, f64::from_bits(tau), 2.0),
            f_s,
            m_h,
            t_w,
            plate_grains: mean(&|r| r.plate_grains as f64),
        };
        out.entry((variant, depth, tau))
            .or_default()
            .insert(seed, fit);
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

/// The 1/alpha = t_w'/M_h + tau/(beta M_h) fit of one depth over its taus: beta, the
/// effective t_w' [t_g] and its ratio to the model's H t_c, with bootstrap standard errors
/// over seeds (1000 resamples of the seeds, the same resample at every tau).
#[derive(Clone, Copy, Debug)]
pub struct TauFit {
    pub beta: Est,
    pub t_w_eff: Est,
    pub ratio: Est,
    /// Mean M_h [m].
    pub m_h: f64,
}

/// Fits 1/alpha against tau. `per_tau`: (tau, per-seed alpha by seed, per-seed M_h, t_w).
pub fn tau_fit(
    per_tau: &[(f64, BTreeMap<u64, SeedFit>)],
    pick: fn(&SeedFit) -> f64,
) -> Option<TauFit> {
    let seeds: Vec<u64> = per_tau.first()?.1.keys().copied().collect();
    let m_h = Est::of(per_tau.iter().flat_map(|(_, m)| m.values().map(|f| f.m_h))).mean;
    let t_w = Est::of(per_tau.iter().flat_map(|(_, m)| m.values().map(|f| f.t_w))).mean;
    let fit = |sample: &[u64]| -> Option<(f64, f64)> {
        let mut taus = Vec::new();
        let mut inv = Vec::new();
        for (tau, m) in per_tau {
            let a = Est::of(sample.iter().filter_map(|s| m.get(s)).map(pick)).mean;
            if a.is_finite() && a > 0.0 {
                taus.push(*tau);
                inv.push(1.0 / a);
            }
        }
        let line = fit_line(&taus, &inv)?;
        (line.slope > 0.0).then(|| (1.0 / (line.slope * m_h), line.intercept * m_h))
    };
    let (beta, t_w_eff) = fit(&seeds)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2024);
    let (mut betas, mut tws) = (Vec::new(), Vec::new());
    for _ in 0..1000 {
        let sample: Vec<u64> = (0..seeds.len())
            .map(|_| seeds[rng.gen_range(0..seeds.len())])
            .collect();
        if let Some((b, t)) = fit(&sample) {
            betas.push(b);
            tws.push(t);
        }
    }
    let sd = |xs: &[f64]| mean_std(xs).1;
    Some(TauFit {
        beta: Est {
            mean: beta,
            se: sd(&betas),
            n: seeds.len(),
        },
        t_w_eff: Est {
            mean: t_w_eff,
            se: sd(&tws),
            n: seeds.len(),
        },
        ratio: Est {
            mean: t_w_eff / t_w,
            se: sd(&tws) / t_w,
            n: seeds.len(),
        },
        m_h,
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
