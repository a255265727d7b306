//! Bad scenes: one case per validation rule, each naming its field.

use dem::{Limits, Scene, SceneError};

fn check(mutate: impl FnOnce(&mut Scene), field: &str) -> SceneError {
    let mut s = Scene::default();
    mutate(&mut s);
    let err = s
        .validate(&Limits::default())
        .expect_err("the scene should be refused");
    assert_eq!(err.field(), field, "wrong field in: {err}");
    assert!(
        err.to_string().starts_with(field),
        "message must name the field: {err}"
    );
    err
}

#[test]
fn defaults_and_the_paper_corners_are_valid() {
    Scene::default()
        .validate(&Limits::default())
        .expect("defaults valid");
    for (b, hb, e, er, v, tau) in [
        (10.0, 4.0, 1e4, 0.3, 0.1, 0.01),
        (30.0, 1.0, 1e4, 0.7, 5.0, 4.0),
        (20.0, 1.0, 1e3, 0.5, 5.0, 0.01),
    ] {
        let s = Scene {
            plate_width: b,
            depth_ratio: hb,
            youngs_modulus: e,
            restitution: er,
            v_inf: v,
            tau,
            ..Scene::default()
        };
        s.validate(&Limits::default()).expect("paper corner valid");
    }
}

#[test]
fn non_finite_values_are_refused() {
    assert!(matches!(
        check(|s| s.v_inf = f64::NAN, "v_inf"),
        SceneError::NotFinite { .. }
    ));
    assert!(matches!(
        check(|s| s.tau = f64::INFINITY, "tau"),
        SceneError::NotFinite { .. }
    ));
    check(|s| s.youngs_modulus = f64::NEG_INFINITY, "youngs_modulus");
    check(|s| s.polydispersity = f64::NAN, "polydispersity");
    check(|s| s.dt_fraction = f64::NAN, "dt_fraction");
}

#[test]
fn negative_or_zero_sizes_are_refused() {
    check(|s| s.plate_width = -10.0, "plate_width");
    check(|s| s.plate_width = 0.0, "plate_width");
    check(|s| s.depth_ratio = 0.0, "depth_ratio");
    check(|s| s.width_ratio = -8.0, "width_ratio");
    check(|s| s.clearance_ratio = 0.0, "clearance_ratio");
    check(|s| s.stop_displacement = 0.0, "stop_displacement");
    check(|s| s.tau = 0.0, "tau");
    check(|s| s.v_inf = -1.0, "v_inf");
    check(|s| s.youngs_modulus = 0.0, "youngs_modulus");
    check(|s| s.stop_time = Some(-1.0), "stop_time");
    check(|s| s.sample_interval = Some(-0.1), "sample_interval");
}

#[test]
fn restitution_outside_zero_one_is_refused() {
    check(|s| s.restitution = 0.0, "restitution");
    check(|s| s.restitution = 1.5, "restitution");
    check(|s| s.restitution = -0.5, "restitution");
    // Below what an underdamped clipped contact can reach.
    check(|s| s.restitution = 0.05, "restitution");
}

#[test]
fn negative_friction_is_refused() {
    check(|s| s.friction = -0.1, "friction");
}

#[test]
fn polydispersity_outside_its_range_is_refused() {
    check(|s| s.polydispersity = -0.1, "polydispersity");
    check(|s| s.polydispersity = 1.0, "polydispersity");
}

#[test]
fn unstable_time_steps_are_refused_with_the_limit_of_the_contact_law() {
    // e_r = 0.5, p = 0.3: measured onset 0.35, safe limit 0.8 * 0.35 = 0.28.
    let err = check(|s| s.dt_fraction = 0.5, "dt_fraction");
    let text = err.to_string();
    assert!(text.contains("stability limit ~0.350"), "{text}");
    assert!(text.contains("allow_unsafe"), "{text}");
    let ok = Scene {
        dt_fraction: 0.27,
        ..Scene::default()
    };
    assert!(ok.validate(&Limits::default()).is_ok());
    // A stiffer dashpot (e_r = 0.3) lowers the limit: 0.27 is refused there.
    check(
        |s| {
            s.restitution = 0.3;
            s.dt_fraction = 0.27;
        },
        "dt_fraction",
    );
    check(|s| s.dt_fraction = 0.0, "dt_fraction");
}

#[test]
fn allow_unsafe_runs_beyond_the_safe_limit_with_a_warning_but_not_beyond_the_hard_cap() {
    let s = Scene {
        dt_fraction: 0.5,
        allow_unsafe: true,
        ..Scene::default()
    };
    assert!(s.validate(&Limits::default()).is_ok());
    let w = s.warnings();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].contains("dt_fraction 0.5 exceeds the safe limit 0.280"),
        "{w:?}"
    );
    assert!(Scene::default().warnings().is_empty());
    check(
        |s| {
            s.allow_unsafe = true;
            s.dt_fraction = 1.5;
        },
        "dt_fraction",
    );
}

#[test]
fn the_time_step_keeps_the_fastest_grain_within_half_the_skin() {
    // v_inf = 100 with tau = 1: t_p = 0.01 = t_c, dt by the scales 5e-4; the fastest grain,
    // (1 + e_r) v_inf + 1 = 151, would cross 0.0755 d, which is below 0.15 d: no cap.
    let s = Scene {
        v_inf: 100.0,
        ..Scene::default()
    };
    assert!((s.time_step() - 5e-4).abs() < 1e-12);
    assert!(s.fastest_grain_speed() * s.time_step() <= 0.5 * dem::system::DEFAULT_SKIN);
    // Soft grains (E = 1e2, t_c = 0.1) at dt_fraction 0.25 and v_inf = 100: the scales give
    // 0.25 * t_p = 2.5e-3, the skin rule 0.15 / 151 = 9.9e-4, which wins.
    let soft = Scene {
        youngs_modulus: 1e2,
        dt_fraction: 0.25,
        ..s
    };
    let dt = soft.time_step();
    assert!((dt - 0.15 / 151.0).abs() < 1e-12, "{dt}");
}

#[test]
fn an_early_stop_must_be_a_positive_displacement() {
    check(|s| s.stop_after_peak = Some(0.0), "stop_after_peak");
    check(|s| s.stop_after_peak = Some(f64::NAN), "stop_after_peak");
}

#[test]
fn a_still_plate_needs_a_stop_time() {
    check(|s| s.v_inf = 0.0, "stop_time");
}

#[test]
fn absurd_sizes_exceed_the_limits() {
    let err = check(
        |s| {
            s.plate_width = 1000.0;
            s.depth_ratio = 10.0;
        },
        "plate_width",
    );
    assert!(
        matches!(err, SceneError::TooLarge { what: "grains", .. }),
        "{err}"
    );
    let err = check(
        |s| {
            s.v_inf = 1e-3;
            s.stop_displacement = 1e3;
        },
        "stop_displacement",
    );
    assert!(
        matches!(
            err,
            SceneError::TooLarge {
                what: "time steps",
                ..
            }
        ),
        "{err}"
    );
    // A tighter, caller-configured limit.
    let tight = Limits {
        max_grains: 1000,
        max_steps: u64::MAX,
    };
    let err = Scene::default()
        .validate(&tight)
        .expect_err("over the grain limit");
    assert_eq!(err.field(), "plate_width");
}

#[test]
fn unknown_fields_are_refused_by_name() {
    let err = serde_json::from_str::<Scene>(r#"{"plate_widht": 10}"#).expect_err("unknown field");
    assert!(err.to_string().contains("plate_widht"), "{err}");
    let err = serde_json::from_str::<Scene>(r#"{"v_inf": "fast"}"#).expect_err("wrong type");
    assert!(err.to_string().contains("invalid type"), "{err}");
}
