//! [`Scene::validate`]: every field against its allowed range, then the cost against the
//! [`Limits`]; the first violation names the field.

use super::{stability_limit, Limits, Scene, MAX_DT_FRACTION, MAX_POLYDISPERSITY, MAX_SEED};
use crate::error::SceneError;

impl Scene {
    /// Checks every field against its allowed range, then the cost against `limits`.
    ///
    /// Returns the first violation; its `field` is the scene field's JSON name.
    pub fn validate(&self, limits: &Limits) -> Result<(), SceneError> {
        use crate::error::SceneError as E;
        fn range(field: &'static str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), E> {
            if !v.is_finite() {
                return Err(E::NotFinite { field, value: v });
            }
            if v < lo || v > hi {
                return Err(E::OutOfRange {
                    field,
                    value: v,
                    allowed: allowed.to_string(),
                });
            }
            Ok(())
        }
        fn positive(field: &'static str, v: f64, hi: f64) -> Result<(), E> {
            if !v.is_finite() {
                return Err(E::NotFinite { field, value: v });
            }
            if v <= 0.0 || v > hi {
                return Err(E::OutOfRange {
                    field,
                    value: v,
                    allowed: format!("(0, {hi}]"),
                });
            }
            Ok(())
        }
        range("plate_width", self.plate_width, 2.0, 1000.0, "[2, 1000] d")?;
        // The seed is stored as SQLite's signed 64-bit integer and printed in runs.csv: a
        // larger one would come back negative, and the run could not be reproduced.
        if self.seed > MAX_SEED {
            return Err(E::OutOfRange {
                field: "seed",
                value: self.seed as f64,
                allowed: format!("[0, {MAX_SEED}] (a signed 64-bit integer)"),
            });
        }
        positive("depth_ratio", self.depth_ratio, 100.0)?;
        if self.depth_ratio * self.plate_width < 2.0 {
            return Err(E::OutOfRange {
                field: "depth_ratio",
                value: self.depth_ratio,
                allowed: "H = depth_ratio * plate_width >= 2 d".into(),
            });
        }
        range("width_ratio", self.width_ratio, 1.5, 100.0, "[1.5, 100]")?;
        if self.width_ratio * self.plate_width < 12.0 {
            return Err(E::OutOfRange {
                field: "width_ratio",
                value: self.width_ratio,
                allowed: "L = width_ratio * plate_width >= 12 d".into(),
            });
        }
        range(
            "clearance_ratio",
            self.clearance_ratio,
            0.1,
            100.0,
            "[0.1, 100]",
        )?;
        range(
            "youngs_modulus",
            self.youngs_modulus,
            1e2,
            1e8,
            "[1e2, 1e8] mg/d^2",
        )?;
        positive("restitution", self.restitution, 1.0)?;
        if self.restitution < crate::contact::MIN_RESTITUTION {
            return Err(E::OutOfRange {
                field: "restitution",
                value: self.restitution,
                allowed: format!(
                    "[{}, 1]: lower values need an overdamped contact",
                    crate::contact::MIN_RESTITUTION
                ),
            });
        }
        range("friction", self.friction, 0.0, 10.0, "[0, 10]")?;
        if !self.polydispersity.is_finite() {
            return Err(E::NotFinite {
                field: "polydispersity",
                value: self.polydispersity,
            });
        }
        if !(0.0..=MAX_POLYDISPERSITY).contains(&self.polydispersity) {
            return Err(E::OutOfRange {
                field: "polydispersity",
                value: self.polydispersity,
                allowed: format!(
                    "[0, {MAX_POLYDISPERSITY}]: smaller grains would collide faster than the time step resolves"
                ),
            });
        }
        range("v_inf", self.v_inf, 0.0, 100.0, "[0, 100] sqrt(g d)")?;
        positive("tau", self.tau, 1e4)?;
        if !self.dt_fraction.is_finite() {
            return Err(E::NotFinite {
                field: "dt_fraction",
                value: self.dt_fraction,
            });
        }
        if self.dt_fraction <= 0.0 || self.dt_fraction > MAX_DT_FRACTION {
            return Err(E::OutOfRange {
                field: "dt_fraction",
                value: self.dt_fraction,
                allowed: format!(
                    "(0, {MAX_DT_FRACTION}]: beyond {MAX_DT_FRACTION} the explicit integrator blows up within a few steps"
                ),
            });
        }
        let safe = self.safe_dt_fraction();
        if self.dt_fraction > safe && !self.allow_unsafe {
            return Err(E::OutOfRange {
                field: "dt_fraction",
                value: self.dt_fraction,
                allowed: format!(
                    "(0, {safe:.3}]: dt_fraction {} exceeds the stability limit ~{:.3} for this contact law (restitution {}, polydispersity {}); set allow_unsafe to run it anyway with a warning",
                    self.dt_fraction,
                    stability_limit(self.restitution, self.polydispersity),
                    self.restitution,
                    self.polydispersity
                ),
            });
        }
        positive("stop_displacement", self.stop_displacement, 1e4)?;
        if let Some(t) = self.stop_time {
            positive("stop_time", t, 1e6)?;
        } else if self.v_inf == 0.0 {
            return Err(E::Missing {
                field: "stop_time",
                why: "v_inf = 0 never reaches stop_displacement",
            });
        }
        if let Some(a) = self.stop_after_peak {
            positive("stop_after_peak", a, 1e4)?;
        }
        if let Some(t) = self.stop_after_peak_not_before {
            range("stop_after_peak_not_before", t, 0.0, 1e6, "[0, 1e6] t_g")?;
            if self.stop_after_peak.is_none() {
                return Err(E::Missing {
                    field: "stop_after_peak",
                    why: "stop_after_peak_not_before guards the early stop, which is off",
                });
            }
        }
        if let Some(s) = self.sample_interval {
            range("sample_interval", s, 0.0, 1e6, "[0, 1e6] t_g")?;
            if s > 0.0 && self.duration() / s > 1e7 {
                return Err(E::OutOfRange {
                    field: "sample_interval",
                    value: s,
                    allowed: "at most 1e7 samples per test".into(),
                });
            }
        }
        let est = self.estimate();
        if est.grains > limits.max_grains {
            return Err(E::TooLarge {
                field: "plate_width",
                what: "grains",
                needed: est.grains as f64,
                limit: limits.max_grains as f64,
            });
        }
        if est.steps > limits.max_steps {
            return Err(E::TooLarge {
                field: if self.stop_time.is_some() {
                    "stop_time"
                } else {
                    "stop_displacement"
                },
                what: "time steps",
                needed: est.steps as f64,
                limit: limits.max_steps as f64,
            });
        }
        Ok(())
    }
}
