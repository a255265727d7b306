//! Analysis of uplift results: the quasi-static capacity F_s, fits of F0 = F_s + alpha v_inf,
//! and the elasto-inertial model alpha = (M_h / t_w) / (tau / (beta t_w) + 1).

use serde::{Deserialize, Serialize};

/// Internal friction angle of the packing, phi = 15 deg (the paper's measured value) [rad].
pub const FRICTION_ANGLE: f64 = 15.0 * std::f64::consts::PI / 180.0;

/// N_gamma = 1 + (H/B) tan(phi) [-].
pub fn n_gamma(depth_ratio: f64) -> f64 {
    1.0 + depth_ratio * FRICTION_ANGLE.tan()
}

/// Hydrostatic mass M_h = rho B H d for density rho [m/d^3], width B [d], depth H [d] [m].
pub fn hydrostatic_mass(rho: f64, width: f64, depth: f64) -> f64 {
    rho * width * depth
}

/// Quasi-static capacity F_s = N_gamma M_h g [mg].
pub fn quasi_static_capacity(rho: f64, width: f64, depth: f64) -> f64 {
    n_gamma(depth / width) * hydrostatic_mass(rho, width, depth)
}

/// The model's alpha = (M_h / t_w) / (tau / (beta t_w) + 1) [m sqrt(g/d)], with M_h [m],
/// t_w [t_g], tau [t_g].
pub fn model_alpha(m_h: f64, t_w: f64, tau: f64, beta: f64) -> f64 {
    m_h / t_w / (tau / (beta * t_w) + 1.0)
}

/// Trapezoidal integral of F d(delta_y) restricted to a window [a, b] of displacement, fed one
/// step (segment) at a time; segments straddling a bound are cut by linear interpolation.
#[derive(Clone, Copy, Debug)]
pub struct WindowIntegral {
    a: f64,
    b: f64,
    sum: f64,
}

impl WindowIntegral {
    /// An empty integral over [a, b] [d].
    pub fn new(a: f64, b: f64) -> Self {
        WindowIntegral { a, b, sum: 0.0 }
    }
    /// Adds the segment from (x0, f0) to (x1, f1).
    pub fn add(&mut self, x0: f64, f0: f64, x1: f64, f1: f64) {
        let (lo, hi) = (x0.max(self.a), x1.min(self.b));
        if hi <= lo || x1 <= x0 {
            return;
        }
        let at = |x: f64| f0 + (f1 - f0) * (x - x0) / (x1 - x0);
        self.sum += 0.5 * (at(lo) + at(hi)) * (hi - lo);
    }
    /// The integral divided by the window length: the mean F over the window [mg].
    pub fn mean(&self) -> f64 {
        self.sum / (self.b - self.a)
    }
}

/// A least-squares line fit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LineFit {
    /// Slope [units of y per unit x].
    pub slope: f64,
    /// Intercept [units of y].
    pub intercept: f64,
    /// Standard error of the slope [units of y per unit x].
    pub slope_error: f64,
}

/// Residual sum of squares of the line y = a + b x.
fn residual_sum(xs: &[f64], ys: &[f64], a: f64, b: f64) -> f64 {
    xs.iter()
        .zip(ys)
        .map(|(x, y)| (y - a - b * x).powi(2))
        .sum()
}

/// Slope of y = intercept + slope x with the intercept fixed: sum x (y - c) / sum x^2.
pub fn fit_slope_fixed_intercept(xs: &[f64], ys: &[f64], intercept: f64) -> Option<LineFit> {
    let sxx: f64 = xs.iter().map(|x| x * x).sum();
    if xs.is_empty() || sxx <= 0.0 {
        return None;
    }
    let slope = xs
        .iter()
        .zip(ys)
        .map(|(x, y)| x * (y - intercept))
        .sum::<f64>()
        / sxx;
    let n = xs.len() as f64;
    let rss = residual_sum(xs, ys, intercept, slope);
    let slope_error = if n > 1.0 {
        (rss / (n - 1.0) / sxx).sqrt()
    } else {
        0.0
    };
    Some(LineFit {
        slope,
        intercept,
        slope_error,
    })
}

/// Ordinary least squares y = a + b x (free intercept).
pub fn fit_line(xs: &[f64], ys: &[f64]) -> Option<LineFit> {
    let n = xs.len() as f64;
    if xs.len() < 2 {
        return None;
    }
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let rss = residual_sum(xs, ys, intercept, slope);
    let slope_error = if n > 2.0 {
        (rss / (n - 2.0) / sxx).sqrt()
    } else {
        0.0
    };
    Some(LineFit {
        slope,
        intercept,
        slope_error,
    })
}

/// Fits beta of the model to measured (alpha, M_h, t_w, tau) groups by least squares on
/// log(alpha) (golden-section search over beta in [0.01, 100]).
pub fn fit_beta(groups: &[(f64, f64, f64, f64)]) -> Option<f64> {
    let usable: Vec<_> = groups.iter().filter(|g| g.0 > 0.0).collect();
    if usable.is_empty() {
        return None;
    }
    let cost = |lb: f64| -> f64 {
        let beta = lb.exp();
        usable
            .iter()
            .map(|&&(alpha, m_h, t_w, tau)| {
                (alpha.ln() - model_alpha(m_h, t_w, tau, beta).ln()).powi(2)
            })
            .sum()
    };
    let (mut a, mut b) = (0.01f64.ln(), 100f64.ln());
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..100 {
        let c = b - phi * (b - a);
        let d = a + phi * (b - a);
        if cost(c) < cost(d) {
            b = d;
        } else {
            a = c;
        }
    }
    Some((0.5 * (a + b)).exp())
}

/// Two-sided 95 % quantile of Student's t distribution with `df` degrees of freedom (the
/// factor by which a standard error of `df + 1` paired seeds is multiplied for a 95 %
/// confidence interval): tabulated for 1-30, 1.96 beyond, infinite for 0.
pub fn student_t_975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => T[df - 1],
        _ => 1.96,
    }
}

/// Mean and sample standard deviation.
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = xs.iter().sum::<f64>() / n;
    let v = if xs.len() > 1 {
        xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, v.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_reproduces_paper_figure() {
        // physics.md: rho ~ 1.02, B = 10, H = 30, tau = 1, beta = 2 gives alpha ~ 380.
        let m_h = hydrostatic_mass(1.02, 10.0, 30.0);
        let alpha = model_alpha(m_h, 30.0 * 0.01, 1.0, 2.0);
        assert!((alpha - 380.0).abs() < 10.0, "alpha = {alpha}");
    }

    #[test]
    fn window_integral_of_linear_force_is_exact() {
        let mut w = WindowIntegral::new(4.0, 8.0);
        let xs: Vec<f64> = (0..=97).map(|k| k as f64 * 0.0937).collect();
        for p in xs.windows(2) {
            w.add(p[0], 2.0 * p[0] + 1.0, p[1], 2.0 * p[1] + 1.0);
        }
        // Mean of 2x + 1 over [4, 8] is 13.
        assert!((w.mean() - 13.0).abs() < 1e-12, "{}", w.mean());
    }

    #[test]
    fn beta_fit_recovers_beta() {
        let groups: Vec<_> = [0.01, 0.1, 0.3, 1.0, 3.0]
            .iter()
            .map(|&tau| (model_alpha(100.0, 0.1, tau, 2.0), 100.0, 0.1, tau))
            .collect();
        let beta = fit_beta(&groups).unwrap_or(f64::NAN);
        assert!((beta - 2.0).abs() < 1e-4, "beta = {beta}");
    }
}
