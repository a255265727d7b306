//! What the depth study runs: the paper's B = 10 d plate at H/B = 1-4 over five acceleration
//! times (8 realisations each), the quasi-static plateau, the modelling choices the paper
//! leaves open (plate construction, packing protocol, domain width and floor clearance), and
//! the wave pulse.

use dem::plate::PlateRule;
use dem::uplift::Options;
use dem::Scene;
use serde::{Deserialize, Serialize};

/// Realisations (packing seeds) per point [-].
pub const SEEDS: [u64; 8] = [1, 2, 3, 4, 5, 6, 7, 8];
/// Embedment ratios H/B [-].
pub const DEPTHS: [f64; 4] = [1.0, 2.0, 3.0, 4.0];
/// Acceleration times [t_g] of the 1/alpha against tau fits.
pub const TAUS: [f64; 5] = [0.03, 0.1, 0.3, 1.0, 3.0];
/// Final velocities [sqrt(g d)] of the alpha fits.
pub const V_INF: [f64; 3] = [1.0, 2.0, 3.0];
/// The quasi-static velocity [sqrt(g d)], run to 2 d.
pub const V_QS: f64 = 0.1;

/// What a job measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Work {
    /// One uplift test.
    Uplift,
    /// The wave pulse ([`dem::wave::measure`]).
    Wave,
}

/// One job of the study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// The part of the study it belongs to ("depth", "plate", "protocol", "domain", "wave").
    pub part: String,
    /// What it measures.
    pub work: Work,
    /// The scene (for a wave job, only its packing and time step matter).
    pub scene: Scene,
    /// The modelling choices (the plate rule).
    pub options: Options,
    /// The packing protocol: "default" or "straightforward".
    pub protocol: String,
}

impl Job {
    /// Canonical key (its JSON less the part: two parts asking the same test share it).
    pub fn key(&self) -> String {
        serde_json::to_string(&(&self.work, &self.scene, &self.options, &self.protocol))
            .expect("a job serialises")
    }
    /// Key of the packing it needs.
    pub fn packing_key(&self) -> String {
        serde_json::to_string(&(&self.scene.packing_params(), &self.protocol))
            .expect("packing params serialise")
    }
}

/// The scene of B = 10 d at `depth_ratio` with `seed`, `tau`, `v_inf`: alpha runs stop 1 d
/// after the peak; the quasi-static run goes to 2 d. No series.
pub fn scene(depth_ratio: f64, seed: u64, tau: f64, v_inf: f64) -> Scene {
    let qs = v_inf <= V_QS;
    Scene {
        depth_ratio,
        seed,
        tau,
        v_inf,
        stop_displacement: if qs { 2.0 } else { 8.0 },
        stop_after_peak: if qs { None } else { Some(1.0) },
        sample_interval: Some(0.0),
        ..Scene::default()
    }
}

/// The plate rules compared with physics.md's band one d thick.
pub fn plate_rules() -> Vec<PlateRule> {
    vec![
        PlateRule::Band {
            half_thickness: 1.0,
        },
        PlateRule::Crossing,
        PlateRule::Row,
    ]
}

fn job(part: &str, work: Work, scene: Scene, plate: PlateRule, protocol: &str) -> Job {
    Job {
        part: part.into(),
        work,
        scene,
        options: Options { plate },
        protocol: protocol.into(),
    }
}

/// The tau = 1 alpha runs and the quasi-static run of one seed and depth.
fn tau1(depth: f64, seed: u64) -> Vec<Scene> {
    let mut v: Vec<Scene> = V_INF.iter().map(|&v| scene(depth, seed, 1.0, v)).collect();
    v.push(scene(depth, seed, 1.0, V_QS));
    v
}

/// Every job, the most important parts first.
pub fn jobs() -> Vec<Job> {
    let base = PlateRule::default();
    let mut out = Vec::new();
    for &seed in &SEEDS {
        for &depth in &DEPTHS {
            for s in tau1(depth, seed) {
                out.push(job("depth", Work::Uplift, s, base, "default"));
            }
            for &tau in TAUS.iter().filter(|&&t| t != 1.0) {
                for &v in &V_INF {
                    out.push(job(
                        "depth",
                        Work::Uplift,
                        scene(depth, seed, tau, v),
                        base,
                        "default",
                    ));
                }
            }
        }
    }
    for &seed in &SEEDS[..4] {
        for &depth in &DEPTHS {
            out.push(job(
                "wave",
                Work::Wave,
                scene(depth, seed, 1.0, 1.0),
                base,
                "default",
            ));
        }
        out.push(job(
            "wave",
            Work::Wave,
            scene(3.0, seed, 1.0, 1.0),
            base,
            "straightforward",
        ));
        let soft = Scene {
            youngs_modulus: 1e3,
            ..scene(3.0, seed, 1.0, 1.0)
        };
        out.push(job("wave", Work::Wave, soft, base, "default"));
    }
    for &seed in &SEEDS {
        for &depth in &[1.0, 3.0] {
            for rule in plate_rules() {
                for s in tau1(depth, seed) {
                    out.push(job("plate", Work::Uplift, s, rule, "default"));
                }
            }
            for s in tau1(depth, seed) {
                out.push(job("protocol", Work::Uplift, s, base, "straightforward"));
            }
        }
        for s in tau1(3.0, seed) {
            let wide = Scene {
                width_ratio: 16.0,
                ..s.clone()
            };
            out.push(job("domain", Work::Uplift, wide, base, "default"));
            let deep = Scene {
                clearance_ratio: 2.0,
                ..s
            };
            out.push(job("domain", Work::Uplift, deep, base, "default"));
        }
    }
    // The deepest plate in a domain twice as wide (alpha runs only: the quasi-static run of
    // 8,400 grains costs as much as the rest).
    for &seed in &SEEDS {
        for &v in &V_INF {
            let wide = Scene {
                width_ratio: 16.0,
                ..scene(4.0, seed, 1.0, v)
            };
            out.push(job("domain", Work::Uplift, wide, base, "default"));
        }
    }
    out
}
