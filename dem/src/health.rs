//! Numerical health: stability thresholds checked while a run goes, and the energy ledger that
//! says how well the run conserved energy.
//!
//! Ledger: the work W done by the plate must equal the change of kinetic, gravitational and
//! elastic energy plus what the normal dashpots and sliding friction dissipated:
//!   W = (E_k + E_g + E_el)(t) - (E_k + E_g + E_el)(0) + D_n + D_t.
//! Its closure |W - dE - D| / max(|W|, |dE|, D) measures the time-integration error.

use serde::{Deserialize, Serialize};

/// Thresholds beyond which a run stops with an error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HealthLimits {
    /// Largest overlap allowed, as a fraction of the smaller diameter of the pair [-].
    pub max_overlap: f64,
    /// Steps between two scans of the grain state for NaN and escapes [-].
    pub check_every: u64,
    /// Lowest y a free grain may reach (it has fallen through the floor below it) [d].
    pub floor: f64,
    /// Highest y a free grain may reach [d].
    pub ceiling: f64,
}

impl Default for HealthLimits {
    fn default() -> Self {
        HealthLimits {
            max_overlap: 0.35,
            check_every: 50,
            floor: -1.0,
            ceiling: f64::INFINITY,
        }
    }
}

/// Energy bookkeeping over a run [m g d].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EnergyLedger {
    /// Total energy E_k + E_g + E_el when the ledger was reset [m g d].
    pub initial_energy: f64,
    /// Work done by the plate on the grains, integral of F v dt [m g d].
    pub work_plate: f64,
    /// Energy dissipated by the normal dashpots [m g d].
    pub dissipated_normal: f64,
    /// Energy dissipated by sliding friction and by opening contacts [m g d].
    pub dissipated_tangential: f64,
}

/// The ledger's verdict at the end of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LedgerReport {
    /// Work by the plate [m g d].
    pub work_plate: f64,
    /// Change of kinetic + gravitational + elastic energy [m g d].
    pub energy_change: f64,
    /// Dissipated energy, dashpots plus friction [m g d].
    pub dissipated: f64,
    /// |W - dE - D| / max(|W|, |dE|, D) [-].
    pub closure: f64,
}

impl EnergyLedger {
    /// Starts a new ledger from the current total energy.
    pub fn reset(&mut self, energy: f64) {
        *self = EnergyLedger {
            initial_energy: energy,
            ..Default::default()
        };
    }

    /// The balance at total energy `energy` [m g d].
    pub fn report(&self, energy: f64) -> LedgerReport {
        let de = energy - self.initial_energy;
        let dissipated = self.dissipated_normal + self.dissipated_tangential;
        let residual = self.work_plate - de - dissipated;
        let scale = self.work_plate.abs().max(de.abs()).max(dissipated);
        LedgerReport {
            work_plate: self.work_plate,
            energy_change: de,
            dissipated,
            closure: if scale > 0.0 {
                residual.abs() / scale
            } else {
                0.0
            },
        }
    }
}
