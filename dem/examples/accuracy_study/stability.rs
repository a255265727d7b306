//! The dt_fraction scan towards instability: from 0.1 upward in steps of 0.025 until the
//! energy ledger no longer closes (closure > 0.1) or the run fails, for several restitutions.

use dem::{packing, uplift, Control, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Restitutions scanned [-].
pub const RESTITUTIONS: [f64; 5] = [0.15, 0.3, 0.5, 0.7, 0.9];

/// One probe of the scan.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Probe {
    /// Restitution e_r [-].
    pub restitution: f64,
    /// dt_fraction probed [-].
    pub dt_fraction: f64,
    /// Energy ledger closure, when the run finished [-].
    pub closure: Option<f64>,
    /// F0 relative to the run at dt_fraction 0.05 [-].
    pub f0_rel: Option<f64>,
    /// Largest overlap / smaller diameter [-].
    pub max_overlap: Option<f64>,
    /// The error, when the run failed.
    pub error: Option<String>,
}

/// The scene of the scan: B = 10 d, H/B = 1, v_inf = 1, tau = 1, to 2 d, seed 1.
pub fn scene(e_r: f64) -> Scene {
    Scene {
        restitution: e_r,
        stop_displacement: 2.0,
        sample_interval: Some(0.0),
        allow_unsafe: true,
        ..Scene::default()
    }
}

/// Runs the scan for every restitution (in parallel over restitutions).
pub fn scan() -> Vec<Probe> {
    RESTITUTIONS
        .par_iter()
        .flat_map_iter(|&e| {
            let s = scene(e);
            let p = packing::prepare(&s.packing_params(), &Control::none())
                .unwrap_or_else(|err| panic!("packing for e_r {e}: {err}"));
            let reference = uplift::run(&s, &p, &Control::none())
                .unwrap_or_else(|err| panic!("reference run at e_r {e}: {err}"));
            let mut probes = Vec::new();
            let mut k = 0;
            loop {
                let f = 0.1 + 0.025 * k as f64;
                k += 1;
                let run = Scene {
                    dt_fraction: f,
                    ..s.clone()
                };
                match uplift::run(&run, &p, &Control::none()) {
                    Ok(r) => {
                        let blown = r.ledger.closure > 0.1;
                        probes.push(Probe {
                            restitution: e,
                            dt_fraction: f,
                            closure: Some(r.ledger.closure),
                            f0_rel: Some(r.f0 / reference.f0 - 1.0),
                            max_overlap: Some(r.max_overlap),
                            error: None,
                        });
                        if blown {
                            break;
                        }
                    }
                    Err(err) => {
                        probes.push(Probe {
                            restitution: e,
                            dt_fraction: f,
                            closure: None,
                            f0_rel: None,
                            max_overlap: None,
                            error: Some(err.to_string()),
                        });
                        break;
                    }
                }
                if f > 1.0 {
                    break;
                }
            }
            probes
        })
        .collect()
}
