//! What a scene will cost and when its drag peaks, known before it runs: the expected peak
//! time, the guard of the early stop the service derives, the expected duration and steps
//! with the early stop, and the [`Estimate`] that planning and the service's limits use.

use serde::{Deserialize, Serialize};

use super::Scene;

/// Plate displacement by which a slow test's drag peaks [d]: the failure mechanism takes
/// that much travel to mobilise. Measured through the service on Table 1's B = 20 d,
/// H/B = 1, E = 1e3 sweep: delta_y at the peak 0.8-1.7 d at v_inf = 0.1, 0.84-0.93 d at 0.2,
/// 0.5-0.67 d at 0.5 (the dynamic peak of faster tests comes earlier in time but at
/// 0.05-1.4 d). Used for estimates only.
pub const QUASI_STATIC_PEAK_DISPLACEMENT: f64 = 0.8;

/// Factor on [`Scene::expected_peak_time`] of the early stop's guard that the service derives
/// (`stop_after_peak_not_before`) [-]: the measured t_peak is at most 0.78 of t_w + tau on
/// average (Fig. 12), so twice the scale leaves room for its scatter.
pub const PEAK_GUARD_FACTOR: f64 = 2.0;

/// Plate displacement before which the service's early stop does not fire [d]: the second
/// half of its guard ([`Scene::peak_guard_time`]). A slow test's drag can have a local
/// maximum before the failure mechanism has mobilised and its real peak later: on Table 1's
/// B = 20 d, H/B = 1, E = 1e3 system at v_inf = 0.5 the full runs peak at delta_y = 1.3-2.2 d
/// after a maximum near 0.5 d, and the time guard alone lost 3-12 % of F0 in 7 of 9 runs;
/// a guard at 2.0 d still lost 3.5 % once, at 2.5 d none (bench/peak-guard-study.py,
/// docs/table1.md).
pub const PEAK_GUARD_DISPLACEMENT: f64 = 2.5;

/// What a scene will cost, known before it runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// Grains in the domain, free and fixed [-].
    pub grains: usize,
    /// Time steps of the uplift test [-].
    pub steps: u64,
    /// Time step dt [t_g].
    pub dt: f64,
    /// Simulated duration of the uplift test [t_g].
    pub duration: f64,
}

impl Scene {
    /// Time scale by which the drag peaks [t_g]: t_w + tau, the elastic wave's travel to the
    /// surface plus the acceleration time of the plate. The measured t_peak lies below it
    /// (docs/validation.md, Fig. 12, B = 30 d, H/B = 1, t_w = 0.3 t_g: mean t_peak 0.09 t_g
    /// at tau = 0.01 up to 1.8 t_g at tau = 4, i.e. 0.28-0.78 of t_w + tau).
    pub fn expected_peak_time(&self) -> f64 {
        self.wave_time() + self.tau
    }

    /// The early stop's guard that the service derives [t_g]: the later of
    /// [`PEAK_GUARD_FACTOR`] x [`Scene::expected_peak_time`] (the time scale of a fast test's
    /// peak) and the time at which the plate has risen [`PEAK_GUARD_DISPLACEMENT`] (a slow
    /// test's peak waits for the failure mechanism), delta_y(t) = v_inf (t - tau (1 -
    /// exp(-t/tau))); never past [`Scene::duration`].
    pub fn peak_guard_time(&self) -> f64 {
        let by_time = PEAK_GUARD_FACTOR * self.expected_peak_time();
        let by_travel = if self.v_inf > 0.0 {
            crate::uplift::PlateMotion::new(self.v_inf, self.tau).time_at(PEAK_GUARD_DISPLACEMENT)
        } else {
            0.0
        };
        by_time.max(by_travel).min(self.duration())
    }

    /// Expected duration of the test [t_g]: [`Scene::duration`], or with `stop_after_peak`
    /// the time the plate has risen that far past its displacement at the peak (that at
    /// [`Scene::expected_peak_time`], at least [`QUASI_STATIC_PEAK_DISPLACEMENT`]), and not
    /// before `stop_after_peak_not_before`. An estimate for planning (the peak scatters);
    /// [`Scene::duration`] bounds it.
    pub fn expected_duration(&self) -> f64 {
        let full = self.duration();
        let Some(after) = self.stop_after_peak else {
            return full;
        };
        if self.v_inf <= 0.0 {
            return full;
        }
        let motion = crate::uplift::PlateMotion::new(self.v_inf, self.tau);
        let peak = self.expected_peak_time().min(full);
        let peak_displacement = motion
            .displacement(peak)
            .max(QUASI_STATIC_PEAK_DISPLACEMENT);
        let stop = motion.time_at(peak_displacement + after);
        stop.max(self.stop_after_peak_not_before.unwrap_or(0.0))
            .min(full)
    }

    /// Expected time steps of the test [-]: [`Scene::expected_duration`] / dt.
    pub fn expected_steps(&self) -> u64 {
        let steps = (self.expected_duration() / self.time_step()).ceil();
        if steps.is_finite() {
            steps as u64
        } else {
            u64::MAX
        }
    }

    /// Grains and steps this scene needs, estimated without building anything.
    pub fn estimate(&self) -> Estimate {
        let p = self.packing_params();
        let floor = p.domain_width().round().max(1.0) as usize;
        let dt = self.time_step();
        let duration = self.duration();
        let steps = (duration / dt).ceil();
        Estimate {
            grains: p.free_grain_count() + floor,
            steps: if steps.is_finite() {
                steps as u64
            } else {
                u64::MAX
            },
            dt,
            duration,
        }
    }
}
