//! Convergence studies: how far the measured F0, F_post and alpha move when a numerical knob
//! (time step, stiffness, domain size, stop rule) or the number of realisations is traded
//! for speed, against what that saves, and whether the difference stands out of the
//! realisation noise.
//!
//! Pure computation over [`RunRecord`]s (one per finished uplift test); the service builds
//! them from its `runs` view, an offline study from [`record`]. Nothing here runs the engine.
//!
//! # Definitions
//! A *point* is a (group, v_inf) pair, where the group is the scene less the knob, v_inf and
//! seed ([`group_of`]). At knob value k and point c, with n_k seeds:
//! - m_k = mean F0 [mg], s_k = sample standard deviation (n - 1; 0 for a single seed);
//! - against the finest value f of the knob ([`Knob::finest`]) at the same point:
//!   dev_c = m_k / m_f - 1, and the realisation noise of the answer there,
//!   noise_c = s_f / sqrt(n_f) / |m_f| (the standard error of the user's answer);
//! - over the points present at both: `deviation` = rms(dev_c), `bias` = mean(dev_c),
//!   `noise` = rms(noise_c).
//!
//! Every knob value runs on the same packings (the same seeds), so the two settings are
//! compared seed by seed: for each seed s present at both, the paired difference at point c
//! is d_cs = (F0_k(c, s) - F0_f(c, s)) / |m_f|, and D_s = mean over c of d_cs. Their mean is
//! `paired_bias` (the bias itself when both settings have the same seeds) and its standard
//! error `paired_noise` = sd(D_s) / sqrt(n_seeds): the realisation scatter common to both
//! settings cancels in it, so it is usually far smaller than `noise`.
//!
//! Two verdicts, for two questions:
//! - `within_noise` (does a user's answer change beyond its realisation noise?):
//!   deviation <= noise. A shift smaller than the answer's own standard error raises its
//!   total error, sqrt(noise^2 + deviation^2), by at most a factor sqrt(2).
//! - `detectable` (is the bias real at this number of seeds?): |paired_bias| > t
//!   paired_noise, with
//!   t the two-sided 95 % Student quantile for n_seeds - 1 degrees of freedom
//!   ([`crate::analysis::student_t_975`]); None with fewer than two paired seeds.
//!
//! A knob value can be within the noise and its bias detectable (a 1 % shift measured to
//! 0.2 % that no user of 5 realisations would notice), or beyond the noise and undetectable
//! (few seeds, large scatter of the differences).
//!
//! F_post uses only the runs whose F_post exists (tests that reached delta_y = 8 d). alpha is
//! compared per group by the one group fit ([`crate::group_fit`]): alpha = sum v (F0 - F_s) /
//! sum v^2 over the group's runs with v > 0 (the paper's fit with F_s fixed by each run's own
//! formula value), its noise the finest's jackknife standard error over seeds relative to its
//! alpha (sd / sqrt(n_seeds) of the per-seed alphas on a balanced grid), and its paired
//! differences those of the per-seed alphas.
//!
//! The finest value compared with itself has deviation 0, paired noise 0 and, as its noise,
//! the standard error of its own means: the band within which the other values' deviations
//! do not change a user's answer.
//!
//! Every deviation and noise is relative (dimensionless); costs are in steps, grain-steps
//! and wall seconds.

use std::cmp::Ordering;
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::scene::Scene;
use crate::uplift::UpliftResult;

mod compare;
mod knob;
mod realisations;

pub use compare::alpha_estimate;
use compare::alpha_of;
use compare::{compare_stats, f0s, f_posts, mean_cost, relative, seed_alphas, Comparison, Stats};
pub use knob::Knob;
pub use realisations::{realisation_counts, realisations_study};

/// One finished uplift test, as a convergence study needs it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Value of the studied knob in this run's scene (None: an optional field left unset,
    /// such as `stop_after_peak` off). Unused by [`realisations_study`].
    pub knob_value: Option<f64>,
    /// The run's group: the scene less the knob, v_inf and seed ([`group_of`]). Runs of one
    /// group and one knob value differ only by v_inf and seed.
    pub group: String,
    /// Final plate velocity v_inf [sqrt(g d)].
    pub v_inf: f64,
    /// Packing realisation seed [-].
    pub seed: u64,
    /// Peak drag F0 [mg].
    pub f0: f64,
    /// Mean drag over delta_y in [4 d, 8 d] [mg]; None when the test stopped before 8 d.
    pub f_post: Option<f64>,
    /// Quasi-static capacity F_s = N_gamma M_h g of this run [mg].
    pub f_s: f64,
    /// Time steps taken [-].
    pub steps: u64,
    /// Grains in the system [-].
    pub grains: usize,
    /// Wall time of the uplift test [s].
    pub wall_s: f64,
}

/// How far one knob value's measurements lie from the finest value's, relative to them (see
/// the module doc for the formulas and the two verdicts).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metric {
    /// rms over the compared points of dev_c = m_k / m_f - 1 [-].
    pub deviation: f64,
    /// mean over the compared points of dev_c [-]: the systematic part of the deviation.
    pub bias: f64,
    /// rms over the compared points of the finest's standard error s_f / sqrt(n_f) / |m_f|
    /// [-]: the realisation noise of a user's answer.
    pub noise: f64,
    /// deviation <= noise: a user's answer does not change beyond its realisation noise
    /// (false when noise is 0 and deviation is not).
    pub within_noise: bool,
    /// Mean of the per-seed paired differences D_s [-]: the bias over the seeds both settings
    /// have (equal to `bias` when they have the same seeds); None without pairs.
    #[serde(default)]
    pub paired_bias: Option<f64>,
    /// Standard error of `paired_bias`, sd(D_s) / sqrt(n_seeds) [-]; None with fewer than two
    /// paired seeds.
    #[serde(default)]
    pub paired_noise: Option<f64>,
    /// |paired_bias| > t_{0.975, n-1} paired_noise: the bias is detectable at this number of
    /// seeds; None with fewer than two paired seeds.
    #[serde(default)]
    pub detectable: Option<bool>,
    /// Seeds present at both settings (the pairs) [-].
    #[serde(default)]
    pub seeds: usize,
    /// Points (F0, F_post) or groups (alpha) compared [-].
    pub points: usize,
}

/// What the runs at one knob value cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cost {
    /// Mean time steps per run [-].
    pub steps: f64,
    /// Mean steps x grains per run [grain-steps].
    pub grain_steps: f64,
    /// Mean wall time per run [s].
    pub wall_s: f64,
    /// grain_steps relative to the finest value's [-] (1 for the finest).
    pub relative: f64,
}

/// One value of a knob in a study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KnobPoint {
    /// The knob's value (in the field's unit; None: an optional field left unset).
    pub value: Option<f64>,
    /// Whether this is the finest value (the reference).
    pub is_finest: bool,
    /// Runs at this value [-].
    pub runs: usize,
    /// Peak drag F0 against the finest; None when no point is shared with it.
    pub f0: Option<Metric>,
    /// F_post against the finest; None when no shared point has an F_post on both sides.
    pub f_post: Option<Metric>,
    /// alpha against the finest, per group; None when no group has runs with v_inf > 0 on
    /// both sides.
    pub alpha: Option<Metric>,
    /// What the runs cost.
    pub cost: Cost,
}

/// A convergence study of one knob: its values from first to last (None first, then
/// ascending).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KnobStudy {
    /// The knob's field name (`dt_fraction`, ...), or `realizations`.
    pub knob: String,
    /// The finest value (None: `stop_after_peak` off, or no runs).
    pub finest: Option<f64>,
    /// One entry per value.
    pub points: Vec<KnobPoint>,
}

/// The group of a scene for a study of `knob` (None: the fit group): its canonical JSON
/// with the knob's field, v_inf and seed left out ([`crate::fields::group_key`]).
pub fn group_of(scene: &Scene, knob: Option<Knob>) -> String {
    crate::fields::group_key(scene, knob.map(|k| k.field()))
}

/// The record of one finished test of `scene`, for a study of `knob` (None: a realisations
/// study, no knob value).
pub fn record(knob: Option<Knob>, scene: &Scene, result: &UpliftResult) -> RunRecord {
    RunRecord {
        knob_value: knob.and_then(|k| k.value_of(scene)),
        group: group_of(scene, knob),
        v_inf: scene.v_inf,
        seed: scene.seed,
        f0: result.f0,
        f_post: result.f_post,
        f_s: result.f_s,
        steps: result.steps,
        grains: result.grains,
        wall_s: result.wall_s,
    }
}

/// A float ordered by `total_cmp`, for map keys.
#[derive(Clone, Copy, Debug)]
struct Key(f64);

impl PartialEq for Key {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Key {}
impl PartialOrd for Key {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Key {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// A point: (group, v_inf).
type Point<'a> = (&'a str, Key);

/// The runs of a set grouped by point.
fn by_point<'a>(runs: &[&'a RunRecord]) -> BTreeMap<Point<'a>, Vec<&'a RunRecord>> {
    let mut m: BTreeMap<Point<'a>, Vec<&'a RunRecord>> = BTreeMap::new();
    for r in runs {
        m.entry((r.group.as_str(), Key(r.v_inf)))
            .or_default()
            .push(r);
    }
    m
}

/// The runs of a set grouped by group.
fn by_group<'a>(runs: &[&'a RunRecord]) -> BTreeMap<&'a str, Vec<&'a RunRecord>> {
    let mut m: BTreeMap<&'a str, Vec<&'a RunRecord>> = BTreeMap::new();
    for r in runs {
        m.entry(r.group.as_str()).or_default().push(r);
    }
    m
}

fn cmp_value(a: &Option<f64>, b: &Option<f64>) -> Ordering {
    match (a, b) {
        (None, None) => Ordering::Equal,
        (None, Some(_)) => Ordering::Less,
        (Some(_), None) => Ordering::Greater,
        (Some(x), Some(y)) => x.total_cmp(y),
    }
}

fn same_value(a: Option<f64>, b: Option<f64>) -> bool {
    cmp_value(&a, &b) == Ordering::Equal
}

/// The convergence study of `knob` over `runs`: one [`KnobPoint`] per distinct knob value,
/// each compared with the finest value point by point (F0, F_post) and group by group
/// (alpha), with its cost relative to the finest. See the module doc for the formulas.
pub fn study(knob: Knob, runs: &[RunRecord]) -> KnobStudy {
    let mut values: Vec<Option<f64>> = runs.iter().map(|r| r.knob_value).collect();
    values.sort_by(cmp_value);
    values.dedup_by(|a, b| same_value(*a, *b));
    let finest = knob.finest(&values);
    let at = |v: Option<f64>| -> Vec<&RunRecord> {
        runs.iter()
            .filter(|r| same_value(r.knob_value, v))
            .collect()
    };
    let reference = at(finest);
    let ref_points = by_point(&reference);
    let ref_groups = by_group(&reference);
    let ref_cost = mean_cost(&reference).1;
    let points = values
        .iter()
        .map(|&value| {
            let here = at(value);
            let is_finest = same_value(value, finest) && !reference.is_empty();
            let (mut f0, mut f_post, mut alpha) = <(Comparison, Comparison, Comparison)>::default();
            for (point, rs) in by_point(&here) {
                let Some(ref_rs) = ref_points.get(&point) else {
                    continue;
                };
                compare_stats(&mut f0, &f0s(&rs), &f0s(ref_rs));
                compare_stats(&mut f_post, &f_posts(&rs), &f_posts(ref_rs));
            }
            for (group, rs) in by_group(&here) {
                let Some(ref_rs) = ref_groups.get(group) else {
                    continue;
                };
                if let (Some((a, _)), Some((a_f, a_f_se))) =
                    (alpha_estimate(&rs), alpha_estimate(ref_rs))
                {
                    alpha.add(a, a_f, a_f_se, &seed_alphas(&rs), &seed_alphas(ref_rs));
                }
            }
            let (steps, grain_steps, wall_s) = mean_cost(&here);
            KnobPoint {
                value,
                is_finest,
                runs: here.len(),
                f0: f0.metric(),
                f_post: f_post.metric(),
                alpha: alpha.metric(),
                cost: Cost {
                    steps,
                    grain_steps,
                    wall_s,
                    relative: relative(grain_steps, ref_cost),
                },
            }
        })
        .collect();
    KnobStudy {
        knob: knob.field().to_string(),
        finest,
        points,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn run(knob: Option<f64>, v: f64, seed: u64, f0: f64) -> RunRecord {
        RunRecord {
            knob_value: knob,
            group: "g".into(),
            v_inf: v,
            seed,
            f0,
            f_post: None,
            f_s: 100.0,
            steps: 1000,
            grains: 100,
            wall_s: 0.5,
        }
    }

    pub(super) fn close(a: f64, b: f64, what: &str) {
        assert!(
            (a - b).abs() <= 1e-9 * b.abs().max(1.0),
            "{what}: {a} != {b}"
        );
    }

    #[test]
    fn groups_leave_out_the_knob_v_inf_and_seed() {
        let a = Scene::default();
        let b = Scene {
            dt_fraction: 0.1,
            v_inf: 2.0,
            seed: 7,
            ..Scene::default()
        };
        let c = Scene {
            tau: 0.5,
            ..b.clone()
        };
        let knob = Some(Knob::DtFraction);
        assert_eq!(group_of(&a, knob), group_of(&b, knob));
        assert_ne!(
            group_of(&a, knob),
            group_of(&c, knob),
            "tau separates groups"
        );
        assert_ne!(
            group_of(&a, None),
            group_of(&b, None),
            "dt_fraction is kept"
        );
        assert!(!group_of(&a, knob).contains("dt_fraction"));
        assert!(!group_of(&a, knob).contains("v_inf"));
    }

    /// Finest dt 0.05: F0 at v = 1 over seeds 1, 2 is 200, 210 (mean 205, s = 7.0711);
    /// dt 0.1: 220, 230 (mean 225, s = 7.0711), and half the steps.
    fn two_values() -> Vec<RunRecord> {
        let mut runs = vec![
            run(Some(0.05), 1.0, 1, 200.0),
            run(Some(0.05), 1.0, 2, 210.0),
            run(Some(0.1), 1.0, 1, 220.0),
            run(Some(0.1), 1.0, 2, 230.0),
        ];
        for r in &mut runs[2..] {
            r.steps = 500;
            r.wall_s = 0.25;
        }
        runs
    }

    #[test]
    fn deviation_noise_and_cost_of_one_point_by_hand() {
        let s = study(Knob::DtFraction, &two_values());
        assert_eq!(s.knob, "dt_fraction");
        assert_eq!(s.finest, Some(0.05));
        assert_eq!(s.points.len(), 2);
        let (fine, coarse) = (&s.points[0], &s.points[1]);
        assert!(fine.is_finest && !coarse.is_finest);
        assert_eq!((fine.runs, coarse.runs), (2, 2));

        // Finest: deviation 0, noise its own standard error 7.0711 / sqrt(2) / 205.
        let m = fine.f0.as_ref().unwrap();
        close(m.deviation, 0.0, "finest deviation");
        close(m.noise, 5.0 / 205.0, "finest noise");
        assert!(m.within_noise);
        close(fine.cost.relative, 1.0, "finest relative cost");
        close(fine.cost.grain_steps, 1000.0 * 100.0, "grain-steps");

        // dt 0.1: dev = 225/205 - 1; noise = the finest's standard error 5 / 205.
        let m = coarse.f0.as_ref().unwrap();
        let dev = 225.0 / 205.0 - 1.0;
        close(m.deviation, dev, "deviation");
        close(m.bias, dev, "bias");
        close(m.noise, 5.0 / 205.0, "noise");
        assert_eq!(m.points, 1);
        // 0.0976 > 0.0244: outside the noise.
        assert!(!m.within_noise);
        // Paired: both seeds +20 (220 - 200, 230 - 210): the differences do not scatter, so
        // the bias is detectable however small the noise.
        assert_eq!(m.seeds, 2);
        close(m.paired_noise.unwrap(), 0.0, "paired noise");
        assert_eq!(m.detectable, Some(true));
        let f = fine.f0.as_ref().unwrap();
        assert_eq!((f.paired_noise, f.detectable), (Some(0.0), Some(false)));
        close(coarse.cost.relative, 0.5, "relative cost");
        close(coarse.cost.steps, 500.0, "steps");
        close(coarse.cost.wall_s, 0.25, "wall");
        // No run reached 8 d.
        assert!(coarse.f_post.is_none());
    }

    #[test]
    fn a_small_deviation_is_within_the_noise_and_zero_noise_is_strict() {
        // Means 205 and 207 with s = 7.07 each: dev 0.0098 < 0.0244.
        let mut runs = two_values();
        runs[2].f0 = 202.0;
        runs[3].f0 = 212.0;
        let s = study(Knob::DtFraction, &runs);
        let m = s.points[1].f0.as_ref().unwrap();
        close(m.deviation, 207.0 / 205.0 - 1.0, "deviation");
        assert!(m.within_noise, "{m:?}");
        // Paired differences +2 and +2: detectable though within the noise.
        assert_eq!(m.detectable, Some(true), "{m:?}");
        // Differences +12 and -8 (mean +2, sd 14.14, se 10 = 0.0488 relative): t(1) = 12.7,
        // far from detectable.
        runs[2].f0 = 212.0;
        runs[3].f0 = 202.0;
        let s = study(Knob::DtFraction, &runs);
        let m = s.points[1].f0.as_ref().unwrap();
        close(m.paired_noise.unwrap(), 10.0 / 205.0, "paired noise");
        assert_eq!(m.detectable, Some(false), "{m:?}");

        // One seed each: no scatter, noise 0, so any deviation is outside it.
        let runs = vec![
            run(Some(0.05), 1.0, 1, 200.0),
            run(Some(0.1), 1.0, 1, 201.0),
        ];
        let s = study(Knob::DtFraction, &runs);
        let m = s.points[1].f0.as_ref().unwrap();
        close(m.noise, 0.0, "noise");
        close(m.deviation, 0.005, "deviation");
        assert!(!m.within_noise);
        let m = s.points[0].f0.as_ref().unwrap();
        assert!(m.within_noise, "the finest, deviation 0 and noise 0");
    }

    #[test]
    fn deviation_is_rms_and_bias_the_mean_over_points() {
        // Two velocities, one seed: devs +0.1 at v = 1 and -0.2 at v = 2.
        let runs = vec![
            run(Some(0.05), 1.0, 1, 200.0),
            run(Some(0.05), 2.0, 1, 300.0),
            run(Some(0.1), 1.0, 1, 220.0),
            run(Some(0.1), 2.0, 1, 240.0),
            // A point only the coarse value has is not compared.
            run(Some(0.1), 3.0, 1, 999.0),
        ];
        let s = study(Knob::DtFraction, &runs);
        let m = s.points[1].f0.as_ref().unwrap();
        assert_eq!(m.points, 2);
        close(m.deviation, ((0.01 + 0.04) / 2.0f64).sqrt(), "rms");
        close(m.bias, -0.05, "bias");
        assert_eq!(s.points[1].runs, 3);
    }

    #[test]
    fn f_post_compares_only_runs_that_have_it() {
        let mut runs = two_values();
        runs[0].f_post = Some(50.0);
        runs[1].f_post = Some(70.0); // finest mean 60, s = 14.142
        runs[2].f_post = Some(66.0); // coarse: one run with F_post
        let s = study(Knob::DtFraction, &runs);
        let m = s.points[1].f_post.as_ref().unwrap();
        close(m.deviation, 0.1, "deviation");
        // sqrt(0 / 1 + 200 / 2) / 60.
        close(m.noise, 10.0 / 60.0, "noise");
        assert!(m.within_noise);
    }

    #[test]
    fn alpha_is_the_fixed_intercept_slope_with_per_seed_noise() {
        // F_s = 100. Finest, seed 1: v = 1 -> 400, v = 2 -> 700 (alpha 300 exactly);
        // seed 2: 420, 740: alpha = (1*320 + 2*640) / 5 = 320. Pooled: (300*5 + 320*5)/10 = 310.
        // v = 0 runs do not enter the fit.
        let mut runs = vec![
            run(Some(0.05), 1.0, 1, 400.0),
            run(Some(0.05), 2.0, 1, 700.0),
            run(Some(0.05), 1.0, 2, 420.0),
            run(Some(0.05), 2.0, 2, 740.0),
            run(Some(0.05), 0.0, 1, 5000.0),
            // Coarse: alpha 350 for both seeds.
            run(Some(0.1), 1.0, 1, 450.0),
            run(Some(0.1), 2.0, 1, 800.0),
            run(Some(0.1), 1.0, 2, 450.0),
            run(Some(0.1), 2.0, 2, 800.0),
        ];
        // The fit uses each run's own F_s: F0 - F_s is still 350 x v.
        runs[5].f0 = 500.0;
        runs[5].f_s = 150.0;
        let s = study(Knob::DtFraction, &runs);
        let fine = s.points[0].alpha.as_ref().unwrap();
        // Per-seed alphas 300, 320: s = 14.142, se = 10, relative to 310.
        close(fine.deviation, 0.0, "finest");
        close(fine.noise, 10.0 / 310.0, "finest noise");
        let m = s.points[1].alpha.as_ref().unwrap();
        close(m.deviation, 350.0 / 310.0 - 1.0, "alpha deviation");
        // Coarse per-seed alphas agree: se 0; noise = 10 / 310.
        close(m.noise, 10.0 / 310.0, "alpha noise");
        assert_eq!(m.points, 1);
        assert!(!m.within_noise, "0.129 > 2 x 0.032");
    }

    #[test]
    fn groups_are_compared_apart() {
        let mut runs = two_values();
        let mut other = two_values();
        for r in &mut other {
            r.group = "h".into();
            r.f0 *= 2.0;
        }
        runs.extend(other);
        let s = study(Knob::DtFraction, &runs);
        let m = s.points[1].f0.as_ref().unwrap();
        assert_eq!(m.points, 2);
        // The same relative deviation in both groups.
        close(m.deviation, 225.0 / 205.0 - 1.0, "deviation");
        assert_eq!(s.points[1].alpha.as_ref().unwrap().points, 2);
    }

    #[test]
    fn stop_after_peak_off_is_the_finest_and_listed_first() {
        let runs = vec![
            run(Some(1.0), 1.0, 1, 190.0),
            run(None, 1.0, 1, 200.0),
            run(Some(0.5), 1.0, 1, 180.0),
        ];
        let s = study(Knob::StopAfterPeak, &runs);
        assert_eq!(s.finest, None);
        let values: Vec<Option<f64>> = s.points.iter().map(|p| p.value).collect();
        assert_eq!(values, vec![None, Some(0.5), Some(1.0)]);
        assert!(s.points[0].is_finest);
        close(
            s.points[1].f0.as_ref().unwrap().bias,
            -0.1,
            "0.5 d after the peak",
        );
        // The study reads back from its JSON (None as null).
        let json = serde_json::to_string(&s).unwrap();
        assert!(json.contains(r#""value":null"#), "{json}");
        let back: KnobStudy = serde_json::from_str(&json).unwrap();
        assert_eq!(back.finest, None);
        let values: Vec<Option<f64>> = back.points.iter().map(|p| p.value).collect();
        assert_eq!(values, vec![None, Some(0.5), Some(1.0)]);
        assert!(back.points[0].is_finest);
    }

    #[test]
    fn empty_runs_give_empty_studies() {
        let s = study(Knob::DtFraction, &[]);
        assert!(s.points.is_empty() && s.finest.is_none());
        let s = realisations_study(&[], &[1, 3]);
        assert!(s.points.is_empty() && s.finest.is_none());
    }
}
