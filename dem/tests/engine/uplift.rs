//! The uplift test against the paper: the static plate, the quasi-static capacity F_s, time
//! step convergence of the dynamic peak, and the extremes of the paper's parameter range.

use dem::analysis::WindowIntegral;
use dem::{uplift, Control, Scene, UpliftResult};

use crate::fixtures::{packing_for, scene};

fn run(s: &Scene) -> UpliftResult {
    s.validate(&dem::Limits::default()).expect("valid scene");
    let p = packing_for(s);
    uplift::run(s, &p, &Control::none()).expect("uplift runs")
}

#[test]
fn plate_held_still_carries_its_weight() {
    let r = run(&scene(serde_json::json!({"v_inf": 0.0, "stop_time": 2.0})));
    let weight = r.plate.mass;
    assert!(r.series.len() > 100);
    for (t, f) in r.series.t.iter().zip(&r.series.f) {
        assert!(
            (f + weight).abs() < 0.05 * weight,
            "t = {t}: F = {f}, expected -M_plate g = {}",
            -weight
        );
    }
}

#[test]
fn quasi_static_drag_matches_the_uplift_capacity() {
    // B = 10 d, H/B = 1, v_inf = 0.1: F_s = N_gamma M_h g, N_gamma = 1 + (H/B) tan 15 deg.
    let r = run(&scene(serde_json::json!({
        "v_inf": 0.1, "stop_displacement": 2.0, "sample_interval": 0.01
    })));
    let mut w = WindowIntegral::new(1.0, 2.0);
    let s = &r.series;
    for k in 1..s.len() {
        w.add(s.delta_y[k - 1], s.f[k - 1], s.delta_y[k], s.f[k]);
    }
    let mean = w.mean();
    assert!(
        (mean - r.f_s).abs() < 0.15 * r.f_s,
        "mean drag over [1 d, 2 d] = {mean:.2} mg, F_s = {:.2} mg",
        r.f_s
    );
    assert!(
        r.f0 >= r.f_s && r.f0 <= 1.7 * r.f_s,
        "F0 = {:.2} outside [1, 1.7] F_s = {:.2}",
        r.f0,
        r.f_s
    );
    assert!(
        r.ledger.closure < 0.02,
        "ledger closure {}",
        r.ledger.closure
    );
}

#[test]
fn halving_the_time_step_keeps_the_dynamic_peak() {
    // Where both runs find the same, early dynamic peak (same t_peak), F0 must agree within
    // 0.5 %. A run may instead find its maximum later on the chaotic plateau (the peaks are
    // close in height); such maxima only need to agree statistically, within 10 %.
    let mut same_peak = 0;
    for v_inf in [2.0, 3.0, 5.0] {
        for tau in [0.03, 0.3, 1.0] {
            let base = serde_json::json!({"v_inf": v_inf, "tau": tau, "stop_displacement": 2.0});
            let coarse = run(&scene(base.clone()));
            let mut fine_scene = scene(base);
            fine_scene.dt_fraction = 0.025;
            let fine = run(&fine_scene);
            let change = (coarse.f0 - fine.f0).abs() / fine.f0;
            let same = (coarse.t_peak - fine.t_peak).abs() < 0.02 * fine.t_peak + 10.0 * coarse.dt;
            let bound = if same { 0.005 } else { 0.10 };
            assert!(
                change < bound,
                "v_inf = {v_inf}, tau = {tau}: F0 {:.3} (t_peak {:.4}) at dt/20 vs {:.3} (t_peak {:.4}) at dt/40: {:.2} %",
                coarse.f0,
                coarse.t_peak,
                fine.f0,
                fine.t_peak,
                100.0 * change
            );
            same_peak += same as usize;
        }
    }
    assert!(
        same_peak >= 7,
        "only {same_peak} of 9 cases kept their early peak"
    );
}

#[test]
fn extremes_of_the_paper_range_finish_cleanly() {
    // Overlap bound: a plate at v_inf hitting a grain at rest compresses the contact by about
    // v_inf t_c (effective mass m); allow twice that on the smallest grain (d = 0.7), plus
    // 0.02 for the static load of the packing.
    // Ledger bound: the run conserves energy to second order in dt; measured closures are
    // about 1e-4, the bound is ten times that.
    let cases = [
        serde_json::json!({"tau": 0.01, "v_inf": 5.0, "stop_displacement": 2.0}),
        serde_json::json!({"youngs_modulus": 1000.0, "v_inf": 5.0, "stop_displacement": 2.0}),
        serde_json::json!({"restitution": 0.3, "v_inf": 3.0, "stop_displacement": 2.0}),
        serde_json::json!({"restitution": 0.7, "v_inf": 3.0, "stop_displacement": 2.0}),
        serde_json::json!({"tau": 4.0, "v_inf": 0.1, "stop_displacement": 0.5}),
    ];
    for overrides in cases {
        let s = scene(overrides.clone());
        let r = run(&s);
        let bound = 2.0 * s.v_inf * s.collision_time() / 0.7 + 0.02;
        assert!(r.f0.is_finite() && r.f0 > 0.0, "{overrides}: F0 = {}", r.f0);
        assert!(
            r.max_overlap < bound,
            "{overrides}: max overlap {:.4} of the smaller diameter, bound {bound:.4}",
            r.max_overlap
        );
        assert!(
            r.ledger.closure < 1e-3,
            "{overrides}: energy ledger closure {:.2e}",
            r.ledger.closure
        );
    }
}
