//! Whether curves of several systems collapse onto one (the paper's Fig. 6: its (a) and (b)
//! do not, its (c) does).
//!
//! Each curve is one system's points (x, y, se_y) with x, y > 0. Every point of a curve is
//! compared with every other curve whose x-range holds its x: that curve is interpolated
//! linearly in (ln x, ln y) between its two neighbouring points, and the residual is
//! r = ln y - ln y_interp, with variance s^2 = (se / y)^2 + s_interp^2, s_interp the larger
//! relative error of the two neighbours. Collapse is accepted when
//! chi^2 = sum r^2 / s^2 / 2 (each pair of curves is compared both ways, so halved) does not
//! pass the 95 % point of chi^2 with m / 2 degrees of freedom (m comparisons), by the
//! Wilson-Hilferty approximation q = k (1 - 2 / (9k) + 1.645 sqrt(2 / (9k)))^3. The rms of r
//! says by how much the curves lie apart, whatever their errors.

/// The outcome of [`collapse_test`].
#[derive(Clone, Debug, PartialEq)]
pub struct Collapse {
    /// Comparisons made (points of one curve inside another's x-range) [-].
    pub comparisons: usize,
    /// chi^2 of the comparisons, halved (module doc) [-].
    pub chi2: f64,
    /// Its degrees of freedom, m / 2 [-].
    pub dof: f64,
    /// The 95 % point of chi^2 with `dof` degrees of freedom [-].
    pub q95: f64,
    /// rms of the log residuals, as a percentage (100 (exp(rms) - 1)) [%].
    pub rms_pct: f64,
    /// chi2 <= q95: the curves are one within their errors.
    pub collapses: bool,
}

/// The 95 % point of chi^2 with `k` degrees of freedom (Wilson-Hilferty; within 1 % of
/// the exact value for k >= 3).
pub fn chi2_q95(k: f64) -> f64 {
    let h = 2.0 / (9.0 * k);
    k * (1.0 - h + 1.645 * h.sqrt()).powi(3)
}

/// ln y of `curve` at `x` (interpolated in ln x, ln y) and the larger relative error of the
/// two neighbours; None outside its x-range.
fn interpolate(curve: &[(f64, f64, f64)], x: f64) -> Option<(f64, f64)> {
    let rel = |p: &(f64, f64, f64)| if p.2.is_finite() { p.2 / p.1 } else { 0.0 };
    curve.windows(2).find_map(|w| {
        let (a, b) = (&w[0], &w[1]);
        if x < a.0 || x > b.0 {
            return None;
        }
        let f = if b.0 > a.0 {
            (x.ln() - a.0.ln()) / (b.0.ln() - a.0.ln())
        } else {
            0.0
        };
        Some((
            a.1.ln() + f * (b.1.ln() - a.1.ln()),
            rel(a).abs().max(rel(b).abs()),
        ))
    })
}

/// Tests whether `curves` collapse (module doc); None with fewer than one comparison.
pub fn collapse_test(curves: &[Vec<(f64, f64, f64)>]) -> Option<Collapse> {
    let clean: Vec<Vec<(f64, f64, f64)>> = curves
        .iter()
        .map(|c| {
            let mut c: Vec<(f64, f64, f64)> = c
                .iter()
                .copied()
                .filter(|p| p.0 > 0.0 && p.1 > 0.0 && p.0.is_finite() && p.1.is_finite())
                .collect();
            c.sort_by(|a, b| a.0.total_cmp(&b.0));
            c
        })
        .collect();
    let (mut chi2, mut sum_r2, mut m) = (0.0, 0.0, 0usize);
    for (i, c) in clean.iter().enumerate() {
        for (j, other) in clean.iter().enumerate() {
            if i == j {
                continue;
            }
            for p in c {
                let Some((ln_y, s_other)) = interpolate(other, p.0) else {
                    continue;
                };
                let s_own = if p.2.is_finite() { p.2 / p.1 } else { 0.0 };
                let var = s_own * s_own + s_other * s_other;
                let r = p.1.ln() - ln_y;
                if var > 0.0 {
                    chi2 += r * r / var;
                }
                sum_r2 += r * r;
                m += 1;
            }
        }
    }
    if m == 0 {
        return None;
    }
    let dof = (m as f64 / 2.0).max(1.0);
    let chi2 = chi2 / 2.0;
    let q95 = chi2_q95(dof);
    Some(Collapse {
        comparisons: m,
        chi2,
        dof,
        q95,
        rms_pct: 100.0 * ((sum_r2 / m as f64).sqrt().exp() - 1.0),
        collapses: chi2 <= q95,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three systems on y = 1 / (x / 2 + 1) with 5 % errors and +-3 % scatter.
    fn curves(offsets: [f64; 3]) -> Vec<Vec<(f64, f64, f64)>> {
        let scatter = [0.03, -0.02, 0.01, -0.03, 0.02, 0.0, -0.01];
        offsets
            .iter()
            .enumerate()
            .map(|(s, k)| {
                (0..7)
                    .map(|i| {
                        let x = 0.01 * 10f64.powf(i as f64 * 0.6 + s as f64 * 0.2);
                        let y = k / (x / 2.0 + 1.0) * (1.0 + scatter[(i + 2 * s) % 7]);
                        (x, y, 0.05 * y)
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn the_critical_value_is_chi_square_s() {
        // Tables: chi^2_0.95 = 18.31 (10 dof), 43.77 (30 dof), 124.34 (100 dof).
        for (k, q) in [(10.0, 18.307), (30.0, 43.773), (100.0, 124.342)] {
            assert!((chi2_q95(k) / q - 1.0).abs() < 0.01, "{k}: {}", chi2_q95(k));
        }
    }

    #[test]
    fn curves_on_one_law_collapse_and_curves_a_factor_apart_do_not() {
        let one = collapse_test(&curves([1.0, 1.0, 1.0])).unwrap();
        assert!(one.collapses, "{one:?}");
        assert!(one.rms_pct < 6.0, "{one:?}");
        assert!(one.comparisons >= 12, "{one:?}");
        // The same shape, one system 30 % higher (6 of its errors): no collapse.
        let apart = collapse_test(&curves([1.0, 1.3, 1.0])).unwrap();
        assert!(!apart.collapses, "{apart:?}");
        assert!(apart.rms_pct > 15.0, "{apart:?}");
    }

    #[test]
    fn curves_that_never_overlap_give_no_verdict() {
        let a = vec![(0.1, 1.0, 0.1), (0.2, 0.9, 0.1)];
        let b = vec![(1.0, 0.5, 0.05), (2.0, 0.4, 0.05)];
        assert_eq!(collapse_test(&[a, b]), None);
    }
}
