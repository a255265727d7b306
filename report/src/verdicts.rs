//! The verdicts of the report: each tests what the paper states (its formula, exponent or
//! figure), can pass and can fail, and writes its sentence from the numbers.
//!
//! - [`friction_angle`]: N_gamma = 1 + (H/B) tan phi through the paper's intercept 1 (the
//!   main row), or a free line (the second row), against phi = 15 deg.
//! - [`exponent`]: the log-log slope of alpha against tau over tau >= 0.1 t_g (the paper's
//!   "tau >~ 0.1") against its -1.
//! - [`t_peak_against_guide`]: t_peak against the paper's t_peak / t_g = (tau / t_g) /
//!   (1 + tau / t_g), within a stated factor.
//! - [`linearity`]: F_post against v_inf is linear when a quadratic does not fit it
//!   significantly better (an F test on the residuals).
//! - [`uniform`]: whether values agree with one common value (chi-square), for sentences
//!   such as "at every depth".
//!
//! - [`collapse_test`]: whether several systems' curves fall on one within their errors
//!   (the paper's Fig. 6a, 6b and 6c), in `verdicts/collapse.rs`.
//!
//! Agreement is within 2 standard errors (about 95 %) unless a function says otherwise.

use dem::analysis::{fit_line, student_t_975};

mod collapse;
pub use collapse::collapse_test;

/// A verdict: whether the measurement agrees with the statement tested, how many
/// standard errors it lies off (where that applies), and its sentence.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    pub agrees: bool,
    pub z: f64,
    pub text: String,
}

impl Verdict {
    /// "agrees: ..." or "differs: ...".
    fn new(agrees: bool, z: f64, detail: String) -> Verdict {
        let word = if agrees { "agrees" } else { "differs" };
        Verdict {
            agrees,
            z,
            text: format!("{word}: {detail}"),
        }
    }
}

/// A measured `value` ± `se` against the stated `expected`: agrees within 2 se.
pub fn against(value: f64, se: f64, expected: f64, unit: &str) -> Verdict {
    let z = (value - expected) / se;
    let agrees = z.abs() <= 2.0;
    Verdict::new(
        agrees,
        z,
        format!("{value:.2} ± {se:.2}{unit} against {expected}{unit} ({z:+.1} se)"),
    )
}

/// The friction angle of N_gamma = 1 + (H/B) tan phi from (H/B, N_gamma) points: through
/// the formula's intercept 1 (`free` false: tan phi = sum x (N - 1) / sum x^2) or by a
/// free line (`free` true; then the intercept too). Returns (phi [deg], its se [deg],
/// intercept).
pub fn friction_angle(xs: &[f64], n_gamma: &[f64], free: bool) -> Option<(f64, f64, f64)> {
    let ys: Vec<f64> = n_gamma.iter().map(|n| n - 1.0).collect();
    let (tan, tan_se, intercept) = if free {
        let l = fit_line(xs, &ys)?;
        (l.slope, l.slope_error, 1.0 + l.intercept)
    } else {
        let l = dem::analysis::fit_slope_fixed_intercept(xs, &ys, 0.0)?;
        (l.slope, l.slope_error, 1.0)
    };
    let deg = 180.0 / std::f64::consts::PI;
    Some((
        tan.atan() * deg,
        tan_se / (1.0 + tan * tan) * deg,
        intercept,
    ))
}

/// The log-log slope of y against x over the points with x >= `x_min`, with its standard
/// error and the number of points; None with fewer than 3.
pub fn exponent(points: &[(f64, f64)], x_min: f64) -> Option<(f64, f64, usize)> {
    let (lx, ly): (Vec<f64>, Vec<f64>) = points
        .iter()
        .filter(|(x, y)| *x >= x_min && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .unzip();
    if lx.len() < 3 {
        return None;
    }
    let l = fit_line(&lx, &ly)?;
    Some((l.slope, l.slope_error, lx.len()))
}

/// t_peak against the paper's guide: each point (tau [t_g], mean t_peak [t_g]) as a factor
/// of the guide (tau / (1 + tau)); agrees when every factor lies within [1/f, f] for the
/// stated tolerance `factor` (the guide is drawn "for visual reference", so a band, not a
/// fit). The sentence names the worst point.
pub fn t_peak_against_guide(points: &[(f64, f64)], factor: f64) -> Verdict {
    let ratios: Vec<(f64, f64)> = points
        .iter()
        .map(|&(tau, t)| (tau, t / (tau / (1.0 + tau))))
        .collect();
    let worst = ratios
        .iter()
        .copied()
        .max_by(|a, b| a.1.ln().abs().total_cmp(&b.1.ln().abs()));
    let inside = ratios
        .iter()
        .filter(|(_, r)| r.ln().abs() <= factor.ln())
        .count();
    let agrees = !ratios.is_empty() && inside == ratios.len();
    let detail = match worst {
        Some((tau, r)) => format!(
            "{inside} of {} taus within a factor {factor} of (tau / t_g) / (1 + tau / t_g); the farthest, tau = {tau}, at {r:.2} times it",
            ratios.len()
        ),
        None => "no point".into(),
    };
    Verdict::new(agrees, f64::NAN, detail)
}

/// Whether y(x) is linear: the F statistic of adding a quadratic term,
/// F = (RSS_line - RSS_quad) / (RSS_quad / (n - 3)), against the 95 % quantile of F(1, n -
/// 3) (the square of Student's two-sided t). Agrees (linear) when F is below it. Also
/// returns the line's slope and its standard error.
pub fn linearity(xs: &[f64], ys: &[f64]) -> Option<(Verdict, f64, f64)> {
    let n = xs.len();
    if n < 4 {
        return None;
    }
    let l = fit_line(xs, ys)?;
    let rss_line: f64 = xs
        .iter()
        .zip(ys)
        .map(|(x, y)| (y - l.intercept - l.slope * x).powi(2))
        .sum();
    let rss_quad = quadratic_rss(xs, ys)?;
    let df = n - 3;
    let f = (rss_line - rss_quad) / (rss_quad / df as f64).max(1e-300);
    let crit = student_t_975(df).powi(2);
    let agrees = f <= crit;
    let detail = if agrees {
        format!("a quadratic term does not fit significantly better (F = {f:.1} against {crit:.1} for 95 %)")
    } else {
        format!("F_post curves: a quadratic fits significantly better than a line (F = {f:.1} against {crit:.1} for 95 %)")
    };
    Some((
        Verdict::new(agrees, f64::NAN, detail),
        l.slope,
        l.slope_error,
    ))
}

/// Residual sum of squares of the least-squares quadratic a + b x + c x^2 (normal
/// equations on centred x); None when they are singular (fewer than 3 distinct x).
fn quadratic_rss(xs: &[f64], ys: &[f64]) -> Option<f64> {
    let n = xs.len() as f64;
    let mx = xs.iter().sum::<f64>() / n;
    let u: Vec<f64> = xs.iter().map(|x| x - mx).collect();
    let s = |k: i32| u.iter().map(|x| x.powi(k)).sum::<f64>();
    let t = |k: i32| u.iter().zip(ys).map(|(x, y)| x.powi(k) * y).sum::<f64>();
    let m = [[n, s(1), s(2)], [s(1), s(2), s(3)], [s(2), s(3), s(4)]];
    let r = [t(0), t(1), t(2)];
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    if d.abs() < 1e-12 * m[0][0] * m[2][2] {
        return None;
    }
    let coef: Vec<f64> = (0..3)
        .map(|i| {
            let mut mi = m;
            for (row, rv) in mi.iter_mut().zip(&r) {
                row[i] = *rv;
            }
            det(&mi) / d
        })
        .collect();
    Some(
        u.iter()
            .zip(ys)
            .map(|(x, y)| (y - coef[0] - coef[1] * x - coef[2] * x * x).powi(2))
            .sum(),
    )
}

/// Whether `values` (each ± its se) agree with one common value: chi-square of their
/// inverse-variance weighted mean against the 95 % point of chi-square with k - 1 degrees
/// of freedom (Wilson-Hilferty). Returns the verdict and the weighted mean.
pub fn uniform(values: &[(f64, f64)]) -> Option<(Verdict, f64)> {
    if values.len() < 2 {
        return None;
    }
    let w: Vec<f64> = values.iter().map(|(_, se)| 1.0 / (se * se)).collect();
    let m = values.iter().zip(&w).map(|((v, _), w)| v * w).sum::<f64>() / w.iter().sum::<f64>();
    let chi2: f64 = values.iter().map(|(v, se)| ((v - m) / se).powi(2)).sum();
    let k = (values.len() - 1) as f64;
    // 95 % point of chi-square(k): k (1 - 2/(9k) + 1.645 sqrt(2/(9k)))^3.
    let crit = k * (1.0 - 2.0 / (9.0 * k) + 1.645 * (2.0 / (9.0 * k)).sqrt()).powi(3);
    let agrees = chi2 <= crit;
    let detail = format!(
        "chi-square {chi2:.1} against {crit:.1} (95 %, {} values) about their mean {m:.3}",
        values.len()
    );
    Some((Verdict::new(agrees, f64::NAN, detail), m))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic scatter in [-1, 1], of mean 0 over every 12 points and
    /// uncorrelated with any period of 2, 3, 4 or 6 in x.
    fn jitter(i: usize) -> f64 {
        [
            0.8, -0.3, 1.0, -0.8, 0.3, -1.0, -0.8, 0.3, -1.0, 0.8, -0.3, 1.0,
        ][i % 12]
    }

    #[test]
    fn n_gamma_through_one_finds_15_degrees_and_tells_22_apart() {
        let tan15 = 15f64.to_radians().tan();
        let xs: Vec<f64> = (0..30).map(|i| 1.0 + (i % 3) as f64).collect();
        let agree: Vec<f64> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| 1.0 + x * tan15 + 0.02 * jitter(i))
            .collect();
        let (phi, se, c) = friction_angle(&xs, &agree, false).unwrap();
        assert_eq!(c, 1.0);
        assert!(against(phi, se, 15.0, " deg").agrees, "{phi} ± {se}");
        let tan22 = 22f64.to_radians().tan();
        let differ: Vec<f64> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| 1.0 + x * tan22 + 0.02 * jitter(i))
            .collect();
        let (phi, se, _) = friction_angle(&xs, &differ, false).unwrap();
        let v = against(phi, se, 15.0, " deg");
        assert!(!v.agrees && v.text.starts_with("differs"), "{v:?}");
        // A free line with the slope of 15 deg but an intercept of 1.3 agrees on the slope.
        let shifted: Vec<f64> = xs.iter().map(|x| 1.3 + x * tan15).collect();
        let (phi, _, c) = friction_angle(&xs, &shifted, true).unwrap();
        assert!((phi - 15.0).abs() < 1e-9 && (c - 1.3).abs() < 1e-9);
    }

    #[test]
    fn the_exponent_of_one_over_tau_agrees_and_the_models_does_not() {
        // alpha = 100 / tau over tau >= 0.1: exponent -1.
        let taus = [0.03, 0.1, 0.3, 1.0, 2.0, 4.0];
        let pts: Vec<(f64, f64)> = taus
            .iter()
            .enumerate()
            .map(|(i, &t)| (t, 100.0 / t * (1.0 + 0.02 * jitter(i))))
            .collect();
        let (s, se, n) = exponent(&pts, 0.1).unwrap();
        assert_eq!(n, 5, "tau = 0.03 is left out");
        assert!(against(s, se, -1.0, "").agrees, "{s} ± {se}");
        // The model with beta t_w = 0.6 flattens at small tau: its exponent over the same
        // taus is far from -1.
        let model: Vec<(f64, f64)> = taus
            .iter()
            .enumerate()
            .map(|(i, &t)| (t, 100.0 / (t / 0.6 + 1.0) * (1.0 + 0.02 * jitter(i))))
            .collect();
        let (s, se, _) = exponent(&model, 0.1).unwrap();
        assert!(!against(s, se, -1.0, "").agrees, "{s} ± {se}");
    }

    #[test]
    fn t_peak_within_the_guides_band_agrees_and_a_factor_three_does_not() {
        let guide = |t: f64| t / (1.0 + t);
        let on: Vec<(f64, f64)> = [0.1, 0.3, 1.0, 4.0]
            .iter()
            .map(|&t| (t, 1.3 * guide(t)))
            .collect();
        assert!(t_peak_against_guide(&on, 2.0).agrees);
        let mut off = on.clone();
        off[0].1 = 3.0 * guide(0.1);
        let v = t_peak_against_guide(&off, 2.0);
        assert!(!v.agrees && v.text.contains("tau = 0.1"), "{v:?}");
    }

    #[test]
    fn a_line_passes_the_linearity_test_and_a_curve_fails_it() {
        let xs: Vec<f64> = (0..24)
            .map(|i| [0.5, 1.0, 2.0, 3.0, 4.0, 5.0][i % 6])
            .collect();
        let line: Vec<f64> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| 100.0 + 50.0 * x + 5.0 * jitter(i))
            .collect();
        let (v, slope, _) = linearity(&xs, &line).unwrap();
        assert!(v.agrees, "{v:?}");
        assert!((slope - 50.0).abs() < 3.0);
        // Growth that saturates: 300 (1 - exp(-x)), plus the same scatter.
        let curve: Vec<f64> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| 100.0 + 300.0 * (1.0 - (-x).exp()) + 5.0 * jitter(i))
            .collect();
        let (v, slope, se) = linearity(&xs, &curve).unwrap();
        assert!(!v.agrees, "{v:?}");
        assert!(
            slope > 2.0 * se,
            "it grows, which the old test alone would pass"
        );
    }

    #[test]
    fn values_alike_are_uniform_and_one_outlier_is_not() {
        let alike: Vec<(f64, f64)> = (0..4).map(|i| (0.3 + 0.01 * jitter(i), 0.02)).collect();
        assert!(uniform(&alike).unwrap().0.agrees);
        let mut out = alike.clone();
        out[3].0 = 0.5;
        assert!(!uniform(&out).unwrap().0.agrees);
    }
}
