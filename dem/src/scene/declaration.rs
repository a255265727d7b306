//! The one declaration of the scene's fields: name, kind, default, label, symbol, unit, doc,
//! range and roles of each. [`scene_fields!`](crate::fields::declare) makes of it
//! [`Scene`], its `Default`, [`SCENE_FIELDS`], the single-field range checks,
//! [`PackingParams`] and [`Scene::packing_params`]; the service makes of the table the
//! columns of `results`, `runs` and `fits`, the runs API and CSV, and the page's form.
//!
//! Adding a field is one entry here plus its physics (ARCHITECTURE.md, "How to add a scene
//! field"). A field added after sweeps were stored keeps their content hashes only if serde
//! leaves it out at its default (`#[serde(skip_serializing_if = ...)]`, as for the early
//! stop's fields below).

use crate::fields::declare::{closed, positive, scene_fields};
use crate::fields::Finest;

fn is_false(b: &bool) -> bool {
    !*b
}

scene_fields! {
    /// One dynamic uplift test, in the reduced units of the crate (m, d, g; time in t_g).
    ///
    /// Every field has the paper's value as its default, so `{}` is the paper's reference
    /// scene (B = 10 d, H/B = 1, E = 1e4 mg/d^2, e_r = 0.5, mu = 0.5, v_inf = 1, tau = 1).
    pub struct Scene;

    packing plate_width: real = 10.0 => {
        label: "Plate width B",
        symbol: "B",
        unit: "d",
        doc: "plate width B",
        range: closed(2.0, 1000.0),
    },
    packing depth_ratio: real = 1.0 => {
        label: "Embedment H/B",
        symbol: "H/B",
        unit: "-",
        doc: "H/B: the plate's centre line sits H below the free surface; H = depth_ratio x plate_width >= 2 d",
        range: positive(100.0),
    },
    packing width_ratio: real = 8.0 => {
        label: "Domain width L/B",
        symbol: "L/B",
        unit: "-",
        doc: "L/B: the domain is periodic in x with width L = width_ratio x plate_width >= 12 d",
        range: closed(1.5, 100.0),
        knob: Some(Finest::Largest),
    },
    packing clearance_ratio: real = 1.0 => {
        label: "Floor clearance / B",
        symbol: "c/B",
        unit: "-",
        doc: "clearance between the fixed floor and the plate, in units of B",
        range: closed(0.1, 100.0),
        knob: Some(Finest::Largest),
    },
    packing youngs_modulus: real = 1e4 => {
        label: "Young's modulus E",
        symbol: "E",
        unit: "mg/d^2",
        doc: "E; the normal stiffness is k_n = E d (a knob: the paper's grains stand for rigid ones)",
        range: closed(1e2, 1e8),
        knob: Some(Finest::Largest),
    },
    packing restitution: real = 0.5 => {
        label: "Restitution e_r",
        symbol: "e_r",
        unit: "-",
        doc: "coefficient of restitution e_r of a binary collision",
        range: closed(crate::contact::MIN_RESTITUTION, 1.0),
        why: Some("lower values need an overdamped contact"),
    },
    packing friction: real = 0.5 => {
        label: "Friction μ",
        symbol: "μ",
        unit: "-",
        doc: "Coulomb friction coefficient mu",
        range: closed(0.0, 10.0),
    },
    packing polydispersity: real = 0.3 => {
        label: "Polydispersity p",
        symbol: "p",
        unit: "-",
        doc: "diameters uniform by number in [(1-p) d, (1+p) d]",
        range: closed(0.0, crate::scene::MAX_POLYDISPERSITY),
        why: Some("smaller grains would collide faster than the time step resolves"),
    },
    scene v_inf: real = 1.0 => {
        label: "Final velocity v∞",
        symbol: "v∞",
        unit: "sqrt(g d)",
        doc: "final uplift velocity of v(t) = v_inf (1 - exp(-t/tau)); 0 holds the plate still (then stop_time is required)",
        range: closed(0.0, 100.0),
        fit_group: false,
    },
    scene tau: real = 1.0 => {
        label: "Acceleration time τ",
        symbol: "τ",
        unit: "t_g",
        doc: "acceleration time tau of the prescribed velocity",
        range: positive(1e4),
    },
    scene dt_fraction: real = 0.05 => {
        label: "Time step fraction",
        symbol: "dt/t_min",
        unit: "-",
        doc: "dt = dt_fraction x min(t_c, tau, t_p), also capped so the fastest grain crosses at most half the skin per step; above 0.8 x the measured stability limit of the contact law only with allow_unsafe",
        range: positive(crate::scene::MAX_DT_FRACTION),
        why: Some("beyond it the explicit integrator blows up within a few steps"),
        knob: Some(Finest::Smallest),
    },
    packing seed: integer = 1 => {
        label: "Seed (first realisation)",
        symbol: "seed",
        unit: "-",
        doc: "seed of the packing realisation; a sweep's realisation r runs seed + r",
        fit_group: false,
        grid: false,
    },
    scene stop_displacement: real = 8.0 => {
        label: "Stop displacement",
        symbol: "δy_stop",
        unit: "d",
        doc: "plate displacement delta_y at which the test ends (F_post needs 8 d)",
        range: positive(1e4),
        knob: Some(Finest::Largest),
    },
    scene stop_time: optional = None => {
        label: "Stop time",
        symbol: "t_stop",
        unit: "t_g",
        doc: "optional time at which the test ends even if stop_displacement is not reached",
        range: positive(1e6),
    },
    scene sample_interval: optional = None => {
        label: "Sample interval",
        symbol: "Δt_sample",
        unit: "t_g",
        doc: "time between two samples of the F(t) series; unset: about 1,000 samples over the test; 0: no series",
        range: closed(0.0, 1e6),
    },
    #[serde(skip_serializing_if = "Option::is_none")]
    scene stop_after_peak: optional = None => {
        label: "Stop after the peak",
        symbol: "δy_after_peak",
        unit: "d",
        doc: "early stop: the test ends once the plate has risen this far past the largest drag so far (no F_post unless 8 d came first); unset: off",
        range: positive(1e4),
        knob: Some(Finest::OffElseLargest),
    },
    #[serde(skip_serializing_if = "Option::is_none")]
    scene stop_after_peak_not_before: optional = None => {
        label: "Early stop not before",
        symbol: "t_guard",
        unit: "t_g",
        doc: "guard of the early stop: stop_after_peak does not fire before this time, so that an early transient maximum is not taken for the peak (the service derives max(2 (t_w + tau), the time to rise 2.5 d), which depends on v_inf, so the guard varies within a fit group); needs stop_after_peak; unset: no guard",
        range: closed(0.0, 1e6),
        fit_group: false,
    },
    #[serde(skip_serializing_if = "is_false")]
    scene snapshot_at_peak: flag = false => {
        label: "Snapshot at the peak",
        symbol: "snapshot",
        unit: "-",
        doc: "record the grains and the contact force network at t_peak (Figs. 8 and 11)",
    },
    #[serde(skip_serializing_if = "Option::is_none")]
    scene frame_interval: optional = None => {
        label: "Frame interval",
        symbol: "Δt_frame",
        unit: "t_g",
        doc: "time between two recorded frames (every grain's position and velocity, the contacts' forces: the service's frames output, played by the page and served as VTK); frame k is at the step of sample k of a series of this sample_interval, plus the last step; unset: no frames (the service derives one when frames is required: the expected duration / 100, longer if the run's frames would pass the cap)",
        range: positive(1e6),
        fit_group: false,
    },
    #[serde(skip_serializing_if = "is_false")]
    scene allow_unsafe: flag = false => {
        label: "Allow an unsafe time step",
        symbol: "unsafe",
        unit: "-",
        doc: "accept dt_fraction beyond the safe limit (up to 1); the result then carries a warning",
    },
    // A field that exists only in builds with the `extra-test-field` feature: the test that
    // adding a field is one edit (tests/tests/e2e/field_added.rs) builds the service with it
    // and checks that it reaches the runs view, the CSV, the fits and the page.
    #[cfg(feature = "extra-test-field")]
    #[serde(skip_serializing_if = "Option::is_none")]
    scene extra_test_field: optional = None => {
        label: "Extra test field",
        symbol: "x_test",
        unit: "d",
        doc: "a field of test builds only, with no physics: it proves that one declaration reaches every view",
        range: closed(0.0, 10.0),
    },
}
