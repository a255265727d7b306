//! Sampling to a precision: how many realisations (packing seeds) a unit of a sweep needs
//! before its answer is known to a stated relative standard error.
//!
//! A *unit* is what a target is stated for: a fit group for alpha (its relative standard
//! error the group fit's jackknife error over |alpha|, [`crate::group_fit`]), a grid point
//! for F0 or F_post (s / sqrt(n) / |mean| over its seeds). A unit runs `min` seeds first;
//! whenever every test of its current seeds has ended, [`decide`] looks at the achieved
//! relative error e_n at n seeds against the target t:
//! - e_n u(n) <= t, with u(n) the 80 % upper confidence factor of a standard error read off
//!   n seeds ([`upper_bound_factor`]): the target is met, no more work;
//! - n >= max: the target is out of reach within `max`, the results are kept as they are;
//! - otherwise the unit grows to n' seeds. A standard error falls as 1 / sqrt(n), so the
//!   seeds that reach the target are n_t = ceil(n (e_n / t)^2); n' = clamp(n_t, n + 1,
//!   min(2 n, max)). The doubling cap keeps one noisy early estimate of e_n from ordering
//!   many seeds at once: the next decision, at n', sees a better estimate.
//!
//! The decision is a function of the unit's finished results alone, taken only when all of
//! them are in, so the same sweep on the same results gets the same seeds whatever order the
//! tests finish in.
//!
//! The expected number of seeds before anything is run ([`expected_seeds`]) comes from a
//! relative per-seed standard deviation s (a noise model): the fewest n in [min, max] with
//! s u(n) / sqrt(n) <= t, the seeds at which the policy would call such a unit met.

use serde::{Deserialize, Serialize};

/// What [`decide`] concludes for a unit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "decision", rename_all = "snake_case")]
pub enum Decision {
    /// The achieved relative error is at most the target.
    Met,
    /// `max` seeds ran and the target is not met.
    MaxReached,
    /// Nothing can be said: no finished result (every test of the unit failed).
    NoResult,
    /// Run more seeds, up to `to` in all.
    Grow {
        /// Seeds the unit is to have [-].
        to: u32,
    },
}

/// The decision for a unit at `seeds` seeds whose achieved relative standard error is
/// `achieved` (None: no result to judge), against `target` [-], with at most `max` seeds.
/// An achieved error that is not finite (alpha or a mean of 0 with scatter) counts as
/// unmet.
pub fn decide(seeds: u32, achieved: Option<f64>, target: f64, max: u32) -> Decision {
    let Some(e) = achieved else {
        return Decision::NoResult;
    };
    if e * upper_bound_factor(seeds) <= target {
        return Decision::Met;
    }
    if seeds >= max {
        return Decision::MaxReached;
    }
    let wanted = if e.is_finite() {
        (f64::from(seeds) * (e / target).powi(2)).ceil()
    } else {
        f64::INFINITY
    };
    let cap = seeds.saturating_mul(2).min(max);
    let to = wanted.min(f64::from(cap)).max(f64::from(seeds + 1)) as u32;
    Decision::Grow { to: to.min(max) }
}

/// The one-sided 80 % upper confidence factor of a standard error estimated from n seeds:
/// sqrt((n - 1) / chi2_0.2(n - 1)), chi2's 20 % quantile by Wilson and Hilferty (2.12 at 3
/// seeds, 1.56 at 5, 1.35 at 8, 1 as n grows; 1 for n <= 1). A unit is met only when this
/// bound of its error is below the target: a scatter read off 3 seeds is itself uncertain
/// by a factor of about 2, and a rule that stopped on the estimate alone stopped early
/// exactly the groups whose first seeds happened to agree (docs/precision.md).
pub fn upper_bound_factor(seeds: u32) -> f64 {
    if seeds <= 1 {
        return 1.0;
    }
    let k = f64::from(seeds - 1);
    let z = -0.8416; // the standard normal's 20 % quantile
    let a = 2.0 / (9.0 * k);
    let q = k * (1.0 - a + z * a.sqrt()).powi(3);
    (k / q.max(1e-9)).sqrt()
}

/// Seeds expected for a target `target` given a relative per-seed standard deviation
/// `relative_sd` [-]: the fewest n in [min, max] at which the policy would call the unit met
/// if its scatter came out as the noise model says, s u(n) / sqrt(n) <= t
/// ([`upper_bound_factor`]); `max` when none is.
pub fn expected_seeds(relative_sd: f64, target: f64, min: u32, max: u32) -> u32 {
    (min..=max)
        .find(|&n| relative_sd * upper_bound_factor(n) / f64::from(n).sqrt() <= target)
        .unwrap_or(max)
}

/// The relative standard error of a mean over per-seed values: s / sqrt(n) / |mean|
/// (0 when s is 0, even for a mean of 0); None with fewer than two values.
pub fn relative_error_of_mean(values: &[f64]) -> Option<f64> {
    if values.len() < 2 {
        return None;
    }
    let (mean, sd) = crate::analysis::mean_std(values);
    let se = sd / (values.len() as f64).sqrt();
    Some(if se == 0.0 { 0.0 } else { se / mean.abs() })
}

/// The relative standard error of alpha in a group fit: alpha_error / |alpha| (0 when the
/// error is 0); None without alpha or its error (fewer than two seeds).
pub fn relative_error_of_alpha(fit: &crate::group_fit::GroupFit) -> Option<f64> {
    let (alpha, se) = (fit.alpha?, fit.alpha_error?);
    Some(if se == 0.0 { 0.0 } else { se / alpha.abs() })
}

/// The value of growing a unit from `seeds` to `to` seeds at relative error `achieved`,
/// for the claim order: the expected fall of the error, e (1 - sqrt(n / n')), per
/// core-second of the added tests `core_seconds` [1/s].
pub fn value_per_core_second(seeds: u32, to: u32, achieved: f64, core_seconds: f64) -> f64 {
    let fall = achieved * (1.0 - (f64::from(seeds) / f64::from(to)).sqrt());
    fall / core_seconds.max(1e-9)
}

/// The claim priority of added work of value `value` [1/s] (lower is claimed first):
/// 2 + 100 (6 - log10 value), clamped to [2, 2000], so that tests of the first seeds
/// (priority 1) and packings (0) stay ahead, and between added batches a tenfold value is
/// 100 steps earlier.
pub fn priority_of_value(value: f64) -> i64 {
    if value.is_nan() || value <= 0.0 || value.is_infinite() {
        return 2000;
    }
    (2.0 + 100.0 * (6.0 - value.log10()))
        .round()
        .clamp(2.0, 2000.0) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_unit_grows_by_the_square_of_its_error_ratio_at_most_doubling() {
        // 3 seeds at 6 % against 3 %: n_t = 3 x 4 = 12, capped at 6.
        assert_eq!(decide(3, Some(0.06), 0.03, 20), Decision::Grow { to: 6 });
        // 6 seeds at 3.3 %: n_t = ceil(6 x 1.21) = 8.
        assert_eq!(decide(6, Some(0.033), 0.03, 20), Decision::Grow { to: 8 });
        // Just above the target: one more seed.
        assert_eq!(decide(8, Some(0.0301), 0.03, 20), Decision::Grow { to: 9 });
        // The cap is max.
        assert_eq!(decide(15, Some(0.06), 0.03, 20), Decision::Grow { to: 20 });
    }

    #[test]
    fn met_max_and_no_result_end_the_unit() {
        // Met only when the 80 % upper bound of the error is within the target: 3 seeds at
        // 1.4 % (bound 2.97 %) meet 3 %, at 3 % (bound 6.4 %) they do not.
        assert_eq!(decide(3, Some(0.014), 0.03, 20), Decision::Met);
        assert_eq!(decide(3, Some(0.03), 0.03, 20), Decision::Grow { to: 4 });
        assert_eq!(decide(3, Some(0.0), 0.03, 20), Decision::Met, "zero noise");
        assert_eq!(decide(20, Some(0.05), 0.03, 20), Decision::MaxReached);
        assert_eq!(decide(3, None, 0.03, 20), Decision::NoResult);
        // A mean of 0 with scatter: never met, grows to the cap.
        assert_eq!(
            decide(3, Some(f64::INFINITY), 0.03, 20),
            Decision::Grow { to: 6 }
        );
    }

    #[test]
    fn the_upper_bound_factor_is_chi_squares_and_tends_to_one() {
        // Exact: sqrt(2 / 0.4463) = 2.117 at 3 seeds, sqrt(4 / 1.6488) = 1.558 at 5.
        assert!(
            (upper_bound_factor(3) - 2.117).abs() < 0.01,
            "{}",
            upper_bound_factor(3)
        );
        assert!(
            (upper_bound_factor(5) - 1.558).abs() < 0.01,
            "{}",
            upper_bound_factor(5)
        );
        assert!(upper_bound_factor(200) < 1.07 && upper_bound_factor(200) > 1.0);
        assert_eq!(upper_bound_factor(1), 1.0);
    }

    #[test]
    fn expected_seeds_follow_the_noise_model() {
        // s = 10 %, t = 3 %: (s/t)^2 = 11.1 seeds on the estimate alone; with the bound of the
        // policy's "met", the fewest n with 0.1 u(n) / sqrt(n) <= 0.03.
        let n = expected_seeds(0.10, 0.03, 3, 40);
        let met = |n: u32| 0.10 * upper_bound_factor(n) / f64::from(n).sqrt() <= 0.03;
        assert!(met(n) && !met(n - 1), "{n}");
        assert!((12..=20).contains(&n), "{n}");
        assert_eq!(expected_seeds(0.01, 0.03, 3, 20), 3, "min");
        assert_eq!(expected_seeds(0.5, 0.03, 3, 20), 20, "max");
    }

    #[test]
    fn relative_errors() {
        // 9, 10, 11: s = 1, se = 0.577, relative 0.0577.
        let e = relative_error_of_mean(&[9.0, 10.0, 11.0]).unwrap();
        assert!((e - 1.0 / 3f64.sqrt() / 10.0).abs() < 1e-12);
        assert_eq!(relative_error_of_mean(&[0.0, 0.0]), Some(0.0));
        assert_eq!(relative_error_of_mean(&[1.0]), None);
    }

    #[test]
    fn more_value_is_claimed_earlier() {
        let a = priority_of_value(value_per_core_second(3, 6, 0.06, 10.0));
        let b = priority_of_value(value_per_core_second(3, 6, 0.06, 100.0));
        assert!(a < b, "{a} {b}");
        assert!(a >= 2 && b <= 2000);
        assert_eq!(priority_of_value(0.0), 2000);
    }
}
