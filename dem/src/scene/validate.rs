//! [`Scene::validate`]: every field against its declared range (generated from
//! scene/declaration.rs), then the rules that involve several fields, then the cost against
//! the [`Limits`]; the first violation names the field.

use super::{stability_limit, Limits, Scene};
use crate::error::SceneError;

impl Scene {
    /// Checks every field against its allowed range, then the cost against `limits`.
    ///
    /// Returns the first violation; its `field` is the scene field's JSON name.
    pub fn validate(&self, limits: &Limits) -> Result<(), SceneError> {
        use crate::error::SceneError as E;
        // Each field on its own, by its declared range (scene/declaration.rs).
        self.check_field_ranges()?;
        // The rules that involve two or more fields.
        if self.depth_ratio * self.plate_width < 2.0 {
            return Err(E::OutOfRange {
                field: "depth_ratio",
                value: self.depth_ratio,
                allowed: "H = depth_ratio * plate_width >= 2 d".into(),
            });
        }
        if self.width_ratio * self.plate_width < 12.0 {
            return Err(E::OutOfRange {
                field: "width_ratio",
                value: self.width_ratio,
                allowed: "L = width_ratio * plate_width >= 12 d".into(),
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
        if self.stop_time.is_none() && self.v_inf == 0.0 {
            return Err(E::Missing {
                field: "stop_time",
                why: "v_inf = 0 never reaches stop_displacement",
            });
        }
        if self.stop_after_peak_not_before.is_some() && self.stop_after_peak.is_none() {
            return Err(E::Missing {
                field: "stop_after_peak",
                why: "stop_after_peak_not_before guards the early stop, which is off",
            });
        }
        if let Some(s) = self.sample_interval {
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
