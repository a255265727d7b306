//! The contact law: a linear spring-dashpot in the normal direction that never pulls, and a
//! Cundall-Strack tangential spring capped by Coulomb friction. Pure functions only.
//!
//! Normal force on a pair with overlap delta > 0 and approach rate delta_dot:
//!   f_n = max(0, k_n delta + gamma_n delta_dot),  k_n = E d,  gamma_n = 2 zeta sqrt(k_n m*).
//! The damping ratio zeta is solved once from e_r so that the *clipped* oscillator rebounds with
//! exactly e_r (the textbook formula assumes the dashpot may pull and overshoots e_r).
//!
//! Tangential force: f_t = -k_t xi with k_t = k_n / 2, xi the stored tangential stretch
//! (xi += v_t dt while in contact), rescaled so that |f_t| <= mu f_n on sliding. No tangential
//! dashpot: physics.md names none, and sliding friction and the normal dashpot dissipate enough.

use std::f64::consts::PI;

/// Smallest restitution the underdamped clipped law reaches (zeta -> 1 gives e^-2 = 0.135).
pub const MIN_RESTITUTION: f64 = 0.15;

/// Ratio of tangential to normal stiffness k_t / k_n [-] (physics.md: "choose and document").
pub const TANGENTIAL_STIFFNESS_RATIO: f64 = 0.5;

/// The material's contact law in reduced units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactLaw {
    /// Normal stiffness k_n = E d [mg/d].
    pub k_n: f64,
    /// Tangential stiffness k_t = k_n / 2 [mg/d].
    pub k_t: f64,
    /// Normal damping ratio zeta [-] that yields restitution e_r with the no-pull clip.
    pub zeta: f64,
    /// Coulomb friction coefficient mu [-].
    pub mu: f64,
    /// mu / k_t [d/mg], precomputed so that the Coulomb cap on the stretch is mu f_n / k_t
    /// without a division in the force loop.
    pub mu_over_k_t: f64,
}

impl ContactLaw {
    /// Builds the law for Young's modulus E [mg/d^2], restitution e_r and friction mu.
    pub fn new(youngs_modulus: f64, restitution: f64, friction: f64) -> Self {
        let k_n = youngs_modulus;
        let k_t = TANGENTIAL_STIFFNESS_RATIO * k_n;
        ContactLaw {
            k_n,
            k_t,
            zeta: damping_ratio_for_restitution(restitution),
            mu: friction,
            mu_over_k_t: friction / k_t,
        }
    }

    /// Normal damping coefficient gamma_n = 2 zeta sqrt(k_n m*) for effective mass m* [m]
    /// [m sqrt(g/d)].
    #[inline]
    pub fn gamma_n(&self, effective_mass: f64) -> f64 {
        2.0 * self.zeta * (self.k_n * effective_mass).sqrt()
    }

    /// Analytic duration of a binary collision with effective mass m* [m], ending where the
    /// clipped force vanishes [t_g].
    pub fn contact_duration(&self, effective_mass: f64) -> f64 {
        let omega = (self.k_n / effective_mass).sqrt();
        clipped_end_phase(self.zeta) / (omega * (1.0 - self.zeta * self.zeta).sqrt())
    }
}

/// Phase omega_d t* at which the clipped force k delta + c delta_dot first vanishes, for the
/// damped oscillator delta = (v0/omega_d) e^{-zeta omega t} sin(omega_d t).
///
/// Setting omega^2 delta + 2 zeta omega delta_dot = 0 gives
///   (1 - 2 zeta^2) sin(theta) + 2 zeta s cos(theta) = 0,  s = sqrt(1 - zeta^2),
/// whose first positive root is theta* = pi - atan2(2 zeta s, 1 - 2 zeta^2).
fn clipped_end_phase(zeta: f64) -> f64 {
    let s = (1.0 - zeta * zeta).sqrt();
    PI - (2.0 * zeta * s).atan2(1.0 - 2.0 * zeta * zeta)
}

/// Restitution of a binary collision under the clipped linear spring-dashpot with damping
/// ratio zeta in [0, 1): e = e^{-zeta theta*/s} |cos theta* - (zeta/s) sin theta*|.
pub fn restitution_for_damping_ratio(zeta: f64) -> f64 {
    let s = (1.0 - zeta * zeta).sqrt();
    let theta = clipped_end_phase(zeta);
    (-zeta * theta / s).exp() * (theta.cos() - zeta / s * theta.sin()).abs()
}

/// The damping ratio zeta that gives restitution e_r with the no-pull clip, by bisection on the
/// monotone map zeta -> e (60 halvings: exact to round-off). e_r = 1 gives zeta = 0.
pub fn damping_ratio_for_restitution(restitution: f64) -> f64 {
    if restitution >= 1.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0_f64, 1.0 - 1e-12);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if restitution_for_damping_ratio(mid) > restitution {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Normal force magnitude max(0, k_n delta + gamma_n delta_dot) [mg] for overlap delta [d]
/// and approach rate delta_dot [sqrt(g d)] (positive while the grains approach).
#[inline(always)]
pub fn normal_force(k_n: f64, gamma_n: f64, overlap: f64, approach_rate: f64) -> f64 {
    (k_n * overlap + gamma_n * approach_rate).max(0.0)
}

/// One step of the Cundall-Strack tangential spring.
///
/// `mu_over_k_t` is mu / k_t [d/mg]; `xi` is the stored stretch [d] before the step, `slip_rate` the tangential velocity of
/// grain i relative to j at the contact [sqrt(g d)], `dt` the step [t_g], `f_n` the normal force
/// [mg]. Returns (f_t on grain i along the tangent [mg], the new stretch [d], the energy the
/// rescale dissipated by sliding [m g d]).
#[inline(always)]
pub fn tangential_force(
    k_t: f64,
    mu_over_k_t: f64,
    f_n: f64,
    xi: f64,
    slip_rate: f64,
    dt: f64,
) -> (f64, f64, f64) {
    let trial = xi + slip_rate * dt;
    let cap = mu_over_k_t * f_n;
    // trial.clamp(-cap, cap) without its check that -cap <= cap (cap = mu f_n / k_t >= 0).
    let mut stretch = trial;
    if stretch < -cap {
        stretch = -cap;
    }
    if stretch > cap {
        stretch = cap;
    }
    // Energy lost when the stretch is cut back to the Coulomb cap: the work the grains did on
    // the spring, trapezoidal as velocity Verlet applies forces, (xi + xi')/2 * (trial - xi)
    // times k_t, minus the energy it stored, k_t (xi'^2 - xi^2)/2. Zero while sticking.
    let dissipated = 0.5 * k_t * (xi + stretch) * (trial - stretch);
    (-k_t * stretch, stretch, dissipated)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damping_ratio_inverts_restitution() {
        for &e in &[0.15, 0.3, 0.5, 0.7, 0.95, 1.0] {
            let z = damping_ratio_for_restitution(e);
            let back = restitution_for_damping_ratio(z);
            assert!((back - e).abs() < 1e-12, "e = {e}: zeta = {z} gives {back}");
        }
    }

    #[test]
    fn clipped_law_needs_more_damping_than_textbook() {
        // physics.md: the textbook zeta gives 0.40 / 0.55 / 0.72 for e = 0.3 / 0.5 / 0.7.
        for &(e, clipped) in &[(0.3, 0.40), (0.5, 0.55), (0.7, 0.72)] {
            let ln = f64::ln(e);
            let textbook = -ln / (PI * PI + ln * ln).sqrt();
            let got = restitution_for_damping_ratio(textbook);
            assert!(
                (got - clipped).abs() < 0.01,
                "e = {e}: textbook gives {got}"
            );
            assert!(damping_ratio_for_restitution(e) > textbook);
        }
    }
}
