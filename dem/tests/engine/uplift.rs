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
        serde_json::json!({"restitution": 0.3, "tau": 0.01, "v_inf": 5.0, "stop_displacement": 1.0}),
        serde_json::json!({"tau": 4.0, "v_inf": 0.1, "stop_displacement": 0.5}),
        // The widest plate of the paper's table, shallow (B = 30 d, H/B = 1: 14,000 grains),
        // with soft grains (E = 1e3, the paper's other stiffness) and the sharpest start.
        serde_json::json!({"plate_width": 30.0, "youngs_modulus": 1000.0, "tau": 0.01,
                           "v_inf": 5.0, "stop_displacement": 1.0}),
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

#[test]
fn progress_is_reported_and_cancellation_stops_the_run() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Mutex;
    let s = scene(serde_json::json!({"v_inf": 2.0, "stop_displacement": 1.0}));
    let p = packing_for(&s);
    let seen = Mutex::new(Vec::new());
    let report = |f: f64| seen.lock().expect("lock").push(f);
    let ctl = Control {
        progress: Some(&report),
        cancel: None,
    };
    uplift::run(&s, &p, &ctl).expect("runs");
    let seen = seen.into_inner().expect("lock");
    assert!(seen.len() >= 50, "only {} progress reports", seen.len());
    assert!(
        seen.windows(2).all(|w| w[1] >= w[0]),
        "progress went backwards"
    );
    assert!((seen[seen.len() - 1] - 1.0).abs() < 1e-12);

    let cancel = AtomicBool::new(false);
    let stop_half_way = |f: f64| {
        if f >= 0.5 {
            cancel.store(true, Ordering::Relaxed);
        }
    };
    let ctl = Control {
        progress: Some(&stop_half_way),
        cancel: Some(&cancel),
    };
    match uplift::run(&s, &p, &ctl) {
        Err(dem::DemError::Cancelled { step, .. }) => assert!(step > 0),
        other => panic!("expected a cancellation, got {other:?}"),
    }
}

#[test]
fn an_unstable_run_fails_loudly_naming_quantity_step_and_time() {
    // dt_fraction 2 is far beyond the stability limit (validation refuses it; run it anyway).
    let mut s = scene(serde_json::json!({"v_inf": 1.0, "stop_displacement": 1.0}));
    let p = packing_for(&s);
    s.dt_fraction = 2.0;
    let err = uplift::run(&s, &p, &Control::none()).expect_err("must blow up");
    let text = err.to_string();
    assert!(text.starts_with("unstable:"), "{text}");
    assert!(text.contains("at step") && text.contains("t_g"), "{text}");
    assert!(matches!(
        err,
        dem::DemError::Overlap { .. }
            | dem::DemError::NonFinite { .. }
            | dem::DemError::Escaped { .. }
    ));
    // Deterministic: a second run fails identically, so a worker does not retry it.
    assert!(err.is_deterministic());
    let again = uplift::run(&s, &p, &Control::none()).expect_err("must blow up again");
    assert_eq!(again, err);
}

#[test]
fn the_measured_stability_limit_separates_sound_runs_from_blown_ones() {
    // At the safe limit (0.8 of the measured onset) the ledger closes to 1e-2; at 1.3 times
    // the onset the run either fails loudly or its ledger no longer closes (closure > 0.1).
    for e_r in [0.3, 0.7] {
        let base = scene(serde_json::json!({"restitution": e_r, "v_inf": 3.0,
                                            "stop_displacement": 2.0, "allow_unsafe": true}));
        let p = packing_for(&base);
        let onset = dem::scene::stability_limit(e_r, base.polydispersity);
        let safe = Scene {
            dt_fraction: base.safe_dt_fraction(),
            ..base.clone()
        };
        let r = uplift::run(&safe, &p, &Control::none()).expect("safe run");
        assert!(
            r.ledger.closure < 1e-2,
            "e_r {e_r} at dt_fraction {}: closure {:.2e}",
            safe.dt_fraction,
            r.ledger.closure
        );
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        let beyond = Scene {
            dt_fraction: 1.3 * onset,
            ..base
        };
        match uplift::run(&beyond, &p, &Control::none()) {
            Ok(r) => {
                assert!(
                    r.ledger.closure > 0.1,
                    "e_r {e_r} at dt_fraction {}: closure {:.2e} should have blown up",
                    beyond.dt_fraction,
                    r.ledger.closure
                );
                assert!(r.warnings.len() == 2, "{:?}", r.warnings);
            }
            Err(err) => assert!(err.to_string().starts_with("unstable:"), "{err}"),
        }
    }
}

#[test]
fn early_stop_after_the_peak_keeps_f0_and_saves_the_rest() {
    let full = run(&scene(
        serde_json::json!({"v_inf": 2.0, "sample_interval": 0.0}),
    ));
    let early = run(&scene(
        serde_json::json!({"v_inf": 2.0, "sample_interval": 0.0,
                                              "stop_after_peak": 1.0}),
    ));
    assert_eq!(full.stop_reason, uplift::StopReason::Displacement);
    assert_eq!(early.stop_reason, uplift::StopReason::AfterPeak);
    assert!(full.f_post.is_some() && early.f_post.is_none());
    // Same trajectory up to the stop (deterministic): the early F0 is the full run's maximum
    // whenever that maximum came before the stop, and never more than it.
    let stop_at = early.delta_y_peak + 1.0;
    if full.delta_y_peak < stop_at {
        assert_eq!(early.f0.to_bits(), full.f0.to_bits());
        assert_eq!(early.t_peak, full.t_peak);
    } else {
        assert!(early.f0 <= full.f0);
    }
    // The stop comes one step after delta_y passes the peak's displacement + 1 d.
    let travelled =
        dem::uplift::PlateMotion::new(2.0, 1.0).displacement(early.steps as f64 * early.dt);
    assert!(
        travelled >= stop_at && travelled < stop_at + 2.0 * 2.0 * early.dt,
        "{travelled}"
    );
    assert!(
        (early.steps as f64) < 0.5 * full.steps as f64,
        "early {} steps vs full {}",
        early.steps,
        full.steps
    );
}

#[test]
fn the_service_guard_holds_a_slow_early_stop_until_the_plate_has_risen_its_displacement() {
    // A slow test (v_inf = 0.5, tau = 0.1): 2 (t_w + tau) = 0.4 t_g is only 0.15 d of travel,
    // so the guard is the time to rise PEAK_GUARD_DISPLACEMENT: the drag's local maxima
    // before then cannot end the test.
    let full = run(&scene(
        serde_json::json!({"v_inf": 0.5, "tau": 0.1, "sample_interval": 0.0}),
    ));
    let mut guarded = scene(serde_json::json!({"v_inf": 0.5, "tau": 0.1,
                                               "sample_interval": 0.0, "stop_after_peak": 1.0}));
    let guard = guarded.peak_guard_time();
    let motion = dem::uplift::PlateMotion::new(0.5, 0.1);
    assert!(
        (motion.displacement(guard) - dem::scene::PEAK_GUARD_DISPLACEMENT).abs() < 1e-9,
        "guard {guard} t_g is {} d of travel",
        motion.displacement(guard)
    );
    assert!(guard > 2.0 * guarded.expected_peak_time());
    guarded.stop_after_peak_not_before = Some(guard);
    let early = run(&guarded);
    assert_eq!(early.stop_reason, uplift::StopReason::AfterPeak);
    let t_stop = early.steps as f64 * early.dt;
    assert!(
        t_stop >= guard - early.dt,
        "stopped at {t_stop} before {guard}"
    );
    let travelled = motion.displacement(t_stop);
    assert!(
        travelled >= dem::scene::PEAK_GUARD_DISPLACEMENT.max(early.delta_y_peak + 1.0) - 1e-6,
        "stopped after {travelled} d"
    );
    // Same trajectory up to the stop: the full run's peak, when it came before the stop, is
    // the guarded run's F0 to the bit; a later one is at least as large.
    if full.delta_y_peak < travelled {
        assert_eq!(early.f0.to_bits(), full.f0.to_bits());
    } else {
        assert!(early.f0 <= full.f0);
    }
    assert!(
        (early.steps as f64) < 0.6 * full.steps as f64,
        "guarded {} steps vs full {}",
        early.steps,
        full.steps
    );
}

#[test]
fn the_snapshot_at_the_peak_is_the_state_of_the_peak_step() {
    let s = scene(serde_json::json!({"v_inf": 2.0, "stop_displacement": 1.5,
                                     "snapshot_at_peak": true}));
    let r = run(&s);
    let snap = r.snapshot.as_ref().expect("snapshot asked for");
    // The replay is bit-identical to the run: same time, same drag.
    assert_eq!(snap.t, r.t_peak);
    assert_eq!(snap.f.to_bits(), r.f0.to_bits());
    assert_eq!(snap.len(), r.grains);
    let plates = snap.grains.kind.iter().filter(|&&k| k == 2).count();
    assert_eq!(plates, r.plate.grains);
    // The drag recomputed from the contact network (vertical force of free grains on plate
    // grains, positive downward) matches F0; the dashpots see v_{n+1} here rather than the
    // predicted velocity of the step, a difference of order dt * da, well below 1 %.
    let mut drag = 0.0;
    for k in 0..snap.contacts.i.len() {
        let (i, j) = (snap.contacts.i[k] as usize, snap.contacts.j[k] as usize);
        if snap.grains.kind[j] != 2 || snap.grains.kind[i] != 0 {
            continue;
        }
        let dx = snap.grains.x[j] - snap.grains.x[i];
        let dx = dx - snap.width * (dx / snap.width).round();
        let dy = snap.grains.y[j] - snap.grains.y[i];
        let l = (dx * dx + dy * dy).sqrt();
        let (nx, ny) = (dx / l, dy / l);
        // Force on j (the plate) = f_n n - f_t t, t = (-n_y, n_x); its -y component is drag.
        let fy = snap.contacts.f_n[k] * ny - snap.contacts.f_t[k] * nx;
        drag -= fy;
    }
    assert!(
        (drag - r.f0).abs() < 0.01 * r.f0,
        "drag from the network {drag:.2} vs F0 {:.2}",
        r.f0
    );
    let none = run(&scene(
        serde_json::json!({"v_inf": 2.0, "stop_displacement": 1.5}),
    ));
    assert!(none.snapshot.is_none());
    assert_eq!(none.f0.to_bits(), r.f0.to_bits());
}
