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

/// One corner of the paper's parameter range, run to completion.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Corner {
    /// The scene's overrides of the reference (JSON object as text).
    pub case: String,
    /// Grains [-].
    pub grains: usize,
    /// Steps [-].
    pub steps: u64,
    /// Largest overlap / smaller diameter [-].
    pub max_overlap: f64,
    /// The test's bound on it: 2 v_inf t_c / 0.7 + 0.02 [-].
    pub overlap_bound: f64,
    /// Energy ledger closure [-].
    pub closure: f64,
    /// F0 / F_s [-].
    pub f0_over_f_s: f64,
}

/// The corners of the paper's table, as the test `extremes_of_the_paper_range_finish_cleanly`
/// runs them (and the strongest dashpot at the sharpest start).
pub fn corner_cases() -> Vec<serde_json::Value> {
    vec![
        serde_json::json!({"tau": 0.01, "v_inf": 5.0, "stop_displacement": 2.0}),
        serde_json::json!({"youngs_modulus": 1000.0, "v_inf": 5.0, "stop_displacement": 2.0}),
        serde_json::json!({"restitution": 0.3, "v_inf": 3.0, "stop_displacement": 2.0}),
        serde_json::json!({"restitution": 0.7, "v_inf": 3.0, "stop_displacement": 2.0}),
        serde_json::json!({"restitution": 0.3, "tau": 0.01, "v_inf": 5.0, "stop_displacement": 1.0}),
        serde_json::json!({"tau": 4.0, "v_inf": 0.1, "stop_displacement": 0.5}),
        serde_json::json!({"plate_width": 30.0, "youngs_modulus": 1000.0, "tau": 0.01,
                           "v_inf": 5.0, "stop_displacement": 1.0}),
    ]
}

/// Runs every corner (in parallel).
pub fn corners() -> Vec<Corner> {
    corner_cases()
        .par_iter()
        .map(|over| {
            let mut j = serde_json::to_value(Scene::default()).expect("scene serialises");
            for (k, v) in over.as_object().into_iter().flatten() {
                j[k] = v.clone();
            }
            j["sample_interval"] = serde_json::json!(0.0);
            let s: Scene = serde_json::from_value(j).expect("valid corner");
            let p = packing::prepare(&s.packing_params(), &Control::none())
                .unwrap_or_else(|e| panic!("packing for {over}: {e}"));
            let r = uplift::run(&s, &p, &Control::none())
                .unwrap_or_else(|e| panic!("corner {over}: {e}"));
            Corner {
                case: over.to_string(),
                grains: r.grains,
                steps: r.steps,
                max_overlap: r.max_overlap,
                overlap_bound: 2.0 * s.v_inf * s.collision_time() / 0.7 + 0.02,
                closure: r.ledger.closure,
                f0_over_f_s: r.f0 / r.f_s,
            }
        })
        .collect()
}
