//! The prescribed motion of the plate: v(t) = v_inf (1 - exp(-t/tau)) and its displacement.
//! Used by the scene (the test's duration) and the uplift test; depends on nothing else.

use crate::system::PlateState;

/// Prescribed plate motion (Eq. Vinfi): v(t) = v_inf (1 - e^{-t/tau}),
/// delta_y(t) = v_inf (t - tau (1 - e^{-t/tau})).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlateMotion {
    /// Final velocity v_inf [sqrt(g d)].
    pub v_inf: f64,
    /// Acceleration time tau [t_g].
    pub tau: f64,
}

impl PlateMotion {
    /// The motion of final velocity `v_inf` [sqrt(g d)] and acceleration time `tau` [t_g].
    pub fn new(v_inf: f64, tau: f64) -> Self {
        PlateMotion { v_inf, tau }
    }
    /// Velocity v(t) [sqrt(g d)].
    pub fn velocity(&self, t: f64) -> f64 {
        self.v_inf * (-(-t / self.tau).exp_m1())
    }
    /// Acceleration a(t) = (v_inf / tau) e^{-t/tau} [g].
    pub fn acceleration(&self, t: f64) -> f64 {
        self.v_inf / self.tau * (-t / self.tau).exp()
    }
    /// Displacement delta_y(t) = v_inf (t - tau (1 - e^{-t/tau})) [d], written with expm1 so
    /// that it stays exact for t << tau.
    pub fn displacement(&self, t: f64) -> f64 {
        self.v_inf * (t + self.tau * (-t / self.tau).exp_m1())
    }
    /// State at time t.
    pub fn state(&self, t: f64) -> PlateState {
        PlateState {
            displacement: self.displacement(t),
            velocity: self.velocity(t),
        }
    }
    /// Time at which delta_y reaches `target` [t_g] (bisection on the monotone displacement,
    /// at most 200 halvings).
    ///
    /// The bisection stops once a halving leaves the bracket as it was (lo and hi adjacent
    /// floats, after about 60 halvings): from there every further halving would leave it so
    /// too, so the answer is bit for bit that of all 200.
    pub fn time_at(&self, target: f64) -> f64 {
        if self.v_inf <= 0.0 {
            return f64::INFINITY;
        }
        // delta_y(t) >= v_inf (t - tau), so t = target / v_inf + tau is an upper bound.
        let (mut lo, mut hi) = (0.0, target / self.v_inf + self.tau);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.displacement(mid) < target {
                if mid == lo {
                    break;
                }
                lo = mid;
            } else {
                if mid == hi {
                    break;
                }
                hi = mid;
            }
        }
        hi
    }
}

#[cfg(test)]
mod tests {
    use super::PlateMotion;

    /// The bisection as it was: all 200 halvings.
    fn time_at_200(m: &PlateMotion, target: f64) -> f64 {
        let (mut lo, mut hi) = (0.0, target / m.v_inf + m.tau);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if m.displacement(mid) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        hi
    }

    #[test]
    fn time_at_stops_early_with_the_bits_of_all_200_halvings() {
        // The paper's range and past it: v_inf 0.01-5 sqrt(gd), tau 0.01-100 t_g, delta_y
        // from a thousandth of a grain to 100 d.
        for v_inf in [0.01, 0.1, 0.37, 1.0, 2.5, 5.0] {
            for tau in [0.01, 0.1, 1.0, 7.3, 100.0] {
                let m = PlateMotion::new(v_inf, tau);
                for target in [1e-3, 0.1, 1.0, 2.0, 8.0, 33.3, 100.0] {
                    let t = m.time_at(target);
                    assert_eq!(
                        t.to_bits(),
                        time_at_200(&m, target).to_bits(),
                        "{m:?} {target}"
                    );
                    // And it is the time: delta_y(t) = target to a few ulps.
                    let err = (m.displacement(t) - target).abs() / target;
                    assert!(err < 1e-13, "{m:?} {target}: relative error {err}");
                }
            }
        }
    }
}
