//! What the study runs: the paper's reference scenes on two systems, and one family of scenes
//! per knob, each differing from the reference in that knob only.

use dem::Scene;

/// The systems: B = 10 d with H/B = 1 and 2.
pub const SYSTEMS: [(&str, f64); 2] = [("H/B = 1", 1.0), ("H/B = 2", 2.0)];
/// Realisations (packing seeds) of every setting [-].
pub const SEEDS: [u64; 5] = [1, 2, 3, 4, 5];
/// Final plate velocities [sqrt(g d)]; alpha is fitted over them with F_s fixed.
pub const V_INF: [f64; 3] = [1.0, 2.0, 3.0];

/// A knob and the values the study gives it; the paper's value is among them.
pub struct KnobPlan {
    /// Scene field name.
    pub field: &'static str,
    /// Values; `None` is "off" for optional fields. The finest (taken as exact) is the
    /// smallest dt_fraction, the stiffest E, the widest domain, no early stop, the longest run.
    pub values: Vec<Option<f64>>,
}

/// The knobs of the study.
pub fn knobs() -> Vec<KnobPlan> {
    vec![
        KnobPlan {
            field: "dt_fraction",
            values: [1.0 / 80.0, 1.0 / 40.0, 1.0 / 20.0, 1.0 / 10.0, 1.0 / 5.0]
                .map(Some)
                .to_vec(),
        },
        KnobPlan {
            field: "youngs_modulus",
            values: [1e3, 3e3, 1e4].map(Some).to_vec(),
        },
        KnobPlan {
            field: "width_ratio",
            values: [4.0, 8.0, 12.0].map(Some).to_vec(),
        },
        KnobPlan {
            field: "stop_after_peak",
            values: vec![None, Some(1.0)],
        },
        KnobPlan {
            field: "stop_displacement",
            values: vec![Some(2.0), Some(8.0)],
        },
    ]
}

/// The paper's reference scene for a system, seed and velocity, without series.
pub fn base(depth_ratio: f64, seed: u64, v_inf: f64) -> Scene {
    Scene {
        depth_ratio,
        seed,
        v_inf,
        sample_interval: Some(0.0),
        ..Scene::default()
    }
}

/// `scene` with `field` set to `value`.
pub fn with(scene: &Scene, field: &str, value: Option<f64>) -> Scene {
    let mut j = serde_json::to_value(scene).expect("scene serialises");
    j[field] = match value {
        Some(v) => serde_json::json!(v),
        None => serde_json::Value::Null,
    };
    serde_json::from_value(j).expect("the study's scenes are valid")
}

/// The extra scenes of the "only what is required" measurements, on H/B = 1, seed 1,
/// v_inf = 1: default series (1,000 samples), a dense series (every 0.001 t_g), and the
/// snapshot at t_peak (both systems).
pub fn extras() -> Vec<(String, Scene)> {
    let mut out = Vec::new();
    let b = base(1.0, 1, 1.0);
    out.push((
        SYSTEMS[0].0.to_string(),
        Scene {
            sample_interval: None,
            ..b.clone()
        },
    ));
    out.push((
        SYSTEMS[0].0.to_string(),
        Scene {
            sample_interval: Some(0.001),
            ..b.clone()
        },
    ));
    for (name, depth) in SYSTEMS {
        out.push((
            name.to_string(),
            Scene {
                snapshot_at_peak: true,
                ..base(depth, 1, 1.0)
            },
        ));
    }
    out
}

/// `scene` with the draft preset's knobs.
pub fn draft(scene: &Scene) -> Scene {
    let mut s = scene.clone();
    dem::scene::Preset::Draft.apply(&mut s);
    s
}

/// Every distinct scene of the study with its system's name.
pub fn jobs() -> Vec<(String, Scene)> {
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    let mut add = |name: &str, s: Scene| {
        if seen.insert(super::key(&s)) {
            out.push((name.to_string(), s));
        }
    };
    for (name, depth) in SYSTEMS {
        for seed in SEEDS {
            for v in V_INF {
                let b = base(depth, seed, v);
                for k in knobs() {
                    for &val in &k.values {
                        add(name, with(&b, k.field, val));
                    }
                }
            }
        }
    }
    for (name, s) in extras() {
        add(&name, s);
    }
    for (name, depth) in SYSTEMS {
        for seed in SEEDS {
            for v in V_INF {
                add(name, draft(&base(depth, seed, v)));
            }
        }
    }
    // Costliest first, so that the parallel tail is short.
    out.sort_by(|a, b| {
        let cost = |s: &Scene| s.estimate().steps as f64 * s.estimate().grains as f64;
        cost(&b.1).total_cmp(&cost(&a.1))
    });
    out
}
