//! The health checks after a step ([`System::check`]): the overlap against its limit, finite
//! positions and velocities, grains that escaped the domain, a finite plate force.

use super::System;
use crate::error::DemError;

impl System {
    /// Health checks after a step: finite state, overlap, escapes.
    pub(super) fn check(&self) -> Result<(), DemError> {
        let (step, time) = (self.step, self.time);
        if self.sums.max_overlap > self.health.max_overlap || !self.sums.max_overlap.is_finite() {
            return Err(DemError::Overlap {
                overlap: self.sums.max_overlap,
                limit: self.health.max_overlap,
                step,
                time,
            });
        }
        if step.is_multiple_of(self.health.check_every) {
            let gr = &self.grains;
            for g in 0..gr.n_free {
                let (p, v, w) = (gr.pos[g], gr.vel[g], gr.spin[g]);
                if !(p.is_finite()) {
                    return Err(DemError::NonFinite {
                        quantity: "position",
                        grain: g,
                        step,
                        time,
                    });
                }
                if !(v.is_finite() && w.is_finite()) {
                    return Err(DemError::NonFinite {
                        quantity: "velocity",
                        grain: g,
                        step,
                        time,
                    });
                }
                if self.domain.height.is_none()
                    && (p.y < self.health.floor || p.y > self.health.ceiling)
                {
                    return Err(DemError::Escaped {
                        grain: g,
                        y: p.y,
                        step,
                        time,
                    });
                }
            }
            if !self.sums.plate_force.is_finite() {
                return Err(DemError::NonFinite {
                    quantity: "plate force",
                    grain: 0,
                    step,
                    time,
                });
            }
        }
        Ok(())
    }
}
