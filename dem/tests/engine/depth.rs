//! alpha against the elasto-inertial model at H/B = 1 and 2, and the quasi-static capacity F_s
//! at H/B = 1-3, on a few packings of the paper's B = 10 d plate.
//!
//! The bands come from the depth study (docs/validation/depth.md, 8 seeds per depth): there
//! alpha / model (beta = 2, F_s fixed by its formula, v_inf = 1, 2, 3, tau = 1) is 0.89 ± 0.03
//! at H/B = 1 and 0.95 ± 0.03 at H/B = 2, with a per-seed standard deviation of about 0.1, so
//! the mean of 4 seeds has a standard error of about 0.05; the band 1 ± 0.2 holds the
//! measured means with two such errors to spare, is never crossed by realisation noise alone
//! and catches alpha off by a fifth. These seeds are fixed, so the test is deterministic: it
//! fails when the engine's physics moves, not at random.

use dem::analysis::{fit_slope_fixed_intercept, model_alpha, WindowIntegral};
use dem::{uplift, Control, Scene, UpliftResult};

use crate::fixtures::packing_for;

fn run(s: &Scene) -> UpliftResult {
    s.validate(&dem::Limits::default()).expect("valid scene");
    uplift::run(s, &packing_for(s), &Control::none()).expect("uplift runs")
}

/// Mean over seeds 1-4 of alpha / model at H/B = `depth_ratio`, tau = 1.
fn alpha_over_model(depth_ratio: f64) -> (f64, Vec<f64>) {
    let ratios: Vec<f64> = (1..=4)
        .map(|seed| {
            let (mut vs, mut excess, mut model) = (Vec::new(), Vec::new(), 0.0);
            for v_inf in [1.0, 2.0, 3.0] {
                let r = run(&Scene {
                    depth_ratio,
                    seed,
                    v_inf,
                    stop_after_peak: Some(1.0),
                    sample_interval: Some(0.0),
                    ..Scene::default()
                });
                vs.push(v_inf);
                excess.push(r.f0 - r.f_s);
                model = model_alpha(r.m_h, r.t_w, 1.0, 2.0);
            }
            let alpha = fit_slope_fixed_intercept(&vs, &excess, 0.0)
                .expect("fit")
                .slope;
            alpha / model
        })
        .collect();
    (ratios.iter().sum::<f64>() / ratios.len() as f64, ratios)
}

#[test]
fn alpha_follows_the_elasto_inertial_model_at_h_over_b_1_and_2() {
    for depth_ratio in [1.0, 2.0] {
        let (mean, ratios) = alpha_over_model(depth_ratio);
        assert!(
            (mean - 1.0).abs() < 0.2,
            "H/B = {depth_ratio}: alpha / model = {mean:.3} (per seed {ratios:.3?}), expected 1 ± 0.2"
        );
    }
}

#[test]
fn the_quasi_static_drag_is_the_uplift_capacity_at_h_over_b_1_to_3() {
    // v_inf = 0.1 sqrt(gd), tau = 1, to 2 d, seeds 1 and 2. The paper: F0 = F_s = N_gamma M_h g
    // with N_gamma = 1 + (H/B) tan 15 deg in the quasi-static regime. The mean drag over the
    // plateau (1 d to 2 d) must match F_s within 20 %, and the peak F0 lie between F_s and
    // 1.6 F_s (it adds alpha x 0.1 and the fluctuations of the plateau, measured 1.2-1.4 F_s).
    for depth_ratio in [1.0, 2.0, 3.0] {
        for seed in [1, 2] {
            let r = run(&Scene {
                depth_ratio,
                seed,
                v_inf: 0.1,
                stop_displacement: 2.0,
                sample_interval: Some(0.01),
                ..Scene::default()
            });
            let s = &r.series;
            let mut w = WindowIntegral::new(1.0, 2.0);
            for k in 1..s.len() {
                w.add(s.delta_y[k - 1], s.f[k - 1], s.delta_y[k], s.f[k]);
            }
            let plateau = w.mean() / r.f_s;
            let peak = r.f0 / r.f_s;
            println!("H/B = {depth_ratio} seed {seed}: plateau / F_s = {plateau:.3}, F0 / F_s = {peak:.3}");
            assert!(
                (plateau - 1.0).abs() < 0.2,
                "H/B = {depth_ratio}, seed {seed}: mean drag over [1 d, 2 d] = {plateau:.3} F_s"
            );
            assert!(
                (1.0..1.6).contains(&peak),
                "H/B = {depth_ratio}, seed {seed}: F0 = {peak:.3} F_s"
            );
        }
    }
}
