//! The scene: every parameter of one uplift test, with the paper's defaults, in reduced units.
//!
//! A scene is what a user writes (JSON) and what the service stores. It is validated once
//! ([`Scene::validate`]) before anything runs; every rule names the field and the range it
//! allows. Unknown fields are rejected by serde (`deny_unknown_fields`).

use serde::{Deserialize, Serialize};

use crate::contact::ContactLaw;

pub(crate) mod declaration;
mod expected;
mod validate;

pub use declaration::{PackingParams, Scene};

pub use expected::{
    Estimate, PEAK_GUARD_DISPLACEMENT, PEAK_GUARD_FACTOR, QUASI_STATIC_PEAK_DISPLACEMENT,
};

/// Caps that keep a scene from asking for absurd work; the service may set its own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Most grains a scene may need (estimated before the packing is built) [-].
    pub max_grains: usize,
    /// Most time steps an uplift test may need [-].
    pub max_steps: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_grains: 2_000_000,
            max_steps: 200_000_000,
        }
    }
}

/// Hard cap on `dt_fraction`, even with `allow_unsafe`: beyond it every scene of the paper's
/// range blows up within a few steps (measured: overlap > 0.35 d by step 20 at 0.7-1.0).
pub const MAX_DT_FRACTION: f64 = 1.0;

/// Margin between the measured onset of instability and the largest `dt_fraction` accepted
/// without `allow_unsafe` [-].
pub const SAFE_MARGIN: f64 = 0.8;

/// Measured onset of instability of the time integration, as `dt_fraction`, against the
/// restitution e_r, at polydispersity 0.3: the largest dt_fraction at which uplift tests
/// (B = 10 d, H/B = 1, tau = 1, to 2 d, v_inf = 1 and 3) still close their energy ledger to
/// 1e-2 (the smallest over the scans and packings measured); 0.025 more makes the closure jump to ~0.04-0.9 (examples
/// `stability_scan` and `accuracy_study`, docs/accuracy.md). The dashpot is what limits it:
/// the stronger the damping, the lower the limit.
const STABILITY_ONSET: [(f64, f64); 8] = [
    (0.15, 0.125),
    (0.2, 0.15),
    (0.3, 0.2),
    (0.4, 0.275),
    (0.5, 0.35),
    (0.6, 0.425),
    (0.7, 0.475),
    (0.9, 0.575),
];

/// Onset of instability as dt_fraction for restitution `e_r` and polydispersity `p` [-]:
/// the table [`STABILITY_ONSET`] interpolated linearly in e_r (flat beyond 0.9), times
/// min(1, (1 - p) / 0.7) for the smaller grains of a wider size range (measured at p = 0.5:
/// 0.25, predicted 0.25; at p = 0 the onset, 0.35, is that of p = 0.3).
pub fn stability_limit(e_r: f64, p: f64) -> f64 {
    let t = &STABILITY_ONSET;
    let base = if e_r <= t[0].0 {
        t[0].1
    } else if e_r >= t[t.len() - 1].0 {
        t[t.len() - 1].1
    } else {
        let k = t.iter().position(|&(e, _)| e > e_r).unwrap_or(t.len() - 1);
        let ((e0, f0), (e1, f1)) = (t[k - 1], t[k]);
        f0 + (f1 - f0) * (e_r - e0) / (e1 - e0)
    };
    base * ((1.0 - p) / 0.7).min(1.0)
}

/// Named settings of the fidelity knobs; docs/accuracy.md measures what each gives up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's settings: dt_fraction 1/20, no early stop, 5 realisations.
    Paper,
    /// dt_fraction 1/10, early stop 1 d after the peak (no F_post), 3 realisations.
    Draft,
}

impl Preset {
    /// The preset called `name` ("paper" or "draft").
    pub fn from_name(name: &str) -> Option<Preset> {
        match name {
            "paper" => Some(Preset::Paper),
            "draft" => Some(Preset::Draft),
            _ => None,
        }
    }

    /// Sets this preset's knobs on `scene`; the physics (geometry, material, motion) stays.
    pub fn apply(self, scene: &mut Scene) {
        match self {
            Preset::Paper => {
                scene.dt_fraction = 0.05;
                scene.stop_after_peak = None;
            }
            Preset::Draft => {
                scene.dt_fraction = 0.1;
                scene.stop_after_peak = Some(1.0);
            }
        }
    }

    /// Realisations per setting that the preset recommends [-].
    pub fn realisations(self) -> u32 {
        match self {
            Preset::Paper => 5,
            Preset::Draft => 3,
        }
    }
}

/// Largest dt_fraction accepted without `allow_unsafe` for restitution `e_r` and
/// polydispersity `p`: [`SAFE_MARGIN`] times the measured [`stability_limit`] [-].
pub fn safe_dt_fraction(e_r: f64, p: f64) -> f64 {
    SAFE_MARGIN * stability_limit(e_r, p)
}

/// Fraction of the neighbour skin that the fastest grain may cross in one step [-].
pub const SKIN_STEP_FRACTION: f64 = 0.5;

/// Largest seed a scene may have [-]: `i64::MAX`, the largest integer SQLite stores (a
/// sweep's realisation r runs seed + r, so its last seed must be within it too).
pub const MAX_SEED: u64 = i64::MAX as u64;

/// The largest polydispersity accepted: the smallest pair, of diameters 1 - p, collides in
/// t_c sqrt((1-p)^2 / 2), and dt is set from the mean grain's t_c.
pub const MAX_POLYDISPERSITY: f64 = 0.6;

impl PackingParams {
    /// Domain width L = (L/B) B [d].
    pub fn domain_width(&self) -> f64 {
        self.width_ratio * self.plate_width
    }
    /// Plate depth H = (H/B) B [d].
    pub fn plate_depth(&self) -> f64 {
        self.depth_ratio * self.plate_width
    }
    /// Height of the free surface the preparation aims for, above the floor's centre line [d]:
    /// clearance + H, plus one diameter of margin so that the clearance is at least what was
    /// asked for despite the spread of the settled height.
    pub fn target_surface_height(&self) -> f64 {
        self.clearance_ratio * self.plate_width + self.plate_depth() + 1.5
    }
    /// Mean disk area for diameters uniform in [1-p, 1+p]: (pi/4) E[D^2] = (pi/4)(1 + p^2/3) [d^2].
    pub fn mean_grain_area(&self) -> f64 {
        std::f64::consts::FRAC_PI_4 * (1.0 + self.polydispersity * self.polydispersity / 3.0)
    }
    /// Number of free grains needed to fill L x (target height) at packing fraction 0.82 [-].
    pub fn free_grain_count(&self) -> usize {
        let area = self.domain_width() * (self.target_surface_height() - 0.5);
        (0.82 * area / self.mean_grain_area()).ceil() as usize
    }
    /// Expected simulated settling time of the default preparation protocol [t_g]: the fall
    /// and quench take about 8 t_g plus 0.5 t_g per d of packing height (measured on
    /// B = 10 d, H/B = 1-3: 16-30 t_g). An estimate for planning, not a bound.
    pub fn estimated_settle_time(&self) -> f64 {
        8.0 + 0.5 * self.target_surface_height()
    }

    /// The contact law of this material.
    pub fn contact_law(&self) -> ContactLaw {
        ContactLaw::new(self.youngs_modulus, self.restitution, self.friction)
    }
}

impl Scene {
    /// Collision time t_c = sqrt(m / (E d)) [t_g].
    pub fn collision_time(&self) -> f64 {
        (1.0 / self.youngs_modulus).sqrt()
    }

    /// Plate displacement time t_p = d / v_inf [t_g] (infinite when v_inf = 0).
    pub fn displacement_time(&self) -> f64 {
        1.0 / self.v_inf
    }

    /// Largest dt_fraction accepted without `allow_unsafe` for this contact law
    /// ([`safe_dt_fraction`]) [-].
    pub fn safe_dt_fraction(&self) -> f64 {
        safe_dt_fraction(self.restitution, self.polydispersity)
    }

    /// Expected speed of the fastest grain [sqrt(g d)]: grains hit by the plate leave at up
    /// to (1 + e_r) v_inf, plus 1 sqrt(g d) for grains falling back into the hole.
    pub fn fastest_grain_speed(&self) -> f64 {
        (1.0 + self.restitution) * self.v_inf + 1.0
    }

    /// Time step [t_g]: dt = dt_fraction * min(t_c, tau, t_p), and no larger than
    /// SKIN_STEP_FRACTION * skin / v_max, so that the fastest grain crosses at most half the
    /// neighbour skin per step (the list is checked every step; this keeps one rebuild enough).
    pub fn time_step(&self) -> f64 {
        let by_scales = self.dt_fraction
            * self
                .collision_time()
                .min(self.tau)
                .min(self.displacement_time());
        let by_skin = SKIN_STEP_FRACTION * crate::system::DEFAULT_SKIN / self.fastest_grain_speed();
        by_scales.min(by_skin)
    }

    /// Warnings a valid scene carries into its result: a dt_fraction beyond the safe limit,
    /// run because `allow_unsafe` is set. Empty for scenes within the limits.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let safe = self.safe_dt_fraction();
        if self.dt_fraction > safe {
            w.push(format!(
                "dt_fraction {} exceeds the safe limit {safe:.3} (instability from ~{:.3}) for restitution {} and polydispersity {}; run because allow_unsafe is set: F0 and the energy ledger may be wrong",
                self.dt_fraction,
                stability_limit(self.restitution, self.polydispersity),
                self.restitution,
                self.polydispersity
            ));
        }
        w
    }

    /// Elastic wave time to the surface t_w = (H/d) t_c [t_g].
    pub fn wave_time(&self) -> f64 {
        self.depth_ratio * self.plate_width * self.collision_time()
    }

    /// Duration of the test [t_g]: the time at which delta_y(t) = stop_displacement, or
    /// `stop_time` if that comes first.
    pub fn duration(&self) -> f64 {
        let by_displacement = if self.v_inf > 0.0 {
            crate::motion::PlateMotion::new(self.v_inf, self.tau).time_at(self.stop_displacement)
        } else {
            f64::INFINITY
        };
        match self.stop_time {
            Some(t) => by_displacement.min(t),
            None => by_displacement,
        }
    }
}
