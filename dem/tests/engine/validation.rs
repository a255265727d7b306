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
fn unstable_time_steps_are_refused() {
    let err = check(|s| s.dt_fraction = 0.5, "dt_fraction");
    assert!(err.to_string().contains("unstable"), "{err}");
    check(|s| s.dt_fraction = 0.0, "dt_fraction");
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
