//! Every scene field and every stored result column, described once.
//!
//! [`SCENE_FIELDS`] lists the fields of [`Scene`] in its serde order with their unit,
//! default, allowed range, documentation, and two roles: whether the packing depends on the
//! field ([`SceneField::packing`]) and whether it is a fidelity knob ([`SceneField::knob`]).
//! [`RESULT_COLUMNS`] lists the measurements of an [`UpliftResult`] that the service stores
//! as columns of their own. Tests in this module check both tables against the types (the
//! names, the order, the defaults, the ranges that [`Scene::validate`] enforces, the packing
//! parameters, the JSON paths into a result), so a field added to `Scene` without its row
//! fails `cargo test -p dem`.
//!
//! One idea, hence the length: two tables (one row per field, about 640 lines) and the tests
//! that hold them to the types.
//!
//! Everything else derives from these tables: the service's result inserts, the columns of
//! its runs API, CSV and fit groups, the convergence knobs
//! ([`crate::convergence::Knob`]), and the page's form, table and axis labels (served as
//! `GET /api/fields`).

use serde::Serialize;
use serde_json::{Map, Value};

use crate::scene::Scene;

/// How a value is written in JSON and stored in SQL.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ValueType {
    /// A float (JSON number, SQL `REAL`).
    Real,
    /// An integer (JSON number, SQL `INTEGER`).
    Integer,
    /// A flag (JSON `true`/`false`, SQL `INTEGER` 0 or 1).
    Bool,
    /// Text (JSON string, SQL `TEXT`).
    Text,
    /// A list of strings (a JSON array; in SQL its JSON text, `NULL` when empty).
    TextList,
}

impl ValueType {
    /// The SQL type of a column of this type.
    pub fn sql(self) -> &'static str {
        match self {
            ValueType::Real => "REAL",
            ValueType::Integer | ValueType::Bool => "INTEGER",
            ValueType::Text | ValueType::TextList => "TEXT",
        }
    }
}

/// The allowed values of a numeric field, as [`Scene::validate`] checks them on their own
/// (cross-field rules such as H = depth_ratio B >= 2 d are in [`SceneField::doc`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Range {
    /// Smallest value (allowed unless `min_open`).
    pub min: f64,
    /// Whether `min` itself is refused.
    pub min_open: bool,
    /// Largest value allowed.
    pub max: f64,
}

/// Which value of a fidelity knob is the most accurate: the reference of a convergence study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Finest {
    /// The smallest value (a time step).
    Smallest,
    /// The largest value (stiffer grains, a wider domain, a longer test).
    Largest,
    /// Unset (off) when one of the values is unset, else the largest (an early stop).
    OffElseLargest,
}

/// One field of [`Scene`].
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SceneField {
    /// The JSON and SQL name.
    pub name: &'static str,
    /// A label for people, with the symbol of the paper ("Plate width B").
    pub label: &'static str,
    /// The paper's symbol, for table heads and axis titles ("B", "v∞").
    pub symbol: &'static str,
    /// Unit in the reduced units of the crate ("d", "mg/d^2", "sqrt(g d)", "t_g"; "-": none).
    pub unit: &'static str,
    /// Type of the value.
    #[serde(rename = "type")]
    pub value_type: ValueType,
    /// Whether the field may be unset (`Option` in [`Scene`], JSON `null`, SQL `NULL`).
    pub optional: bool,
    /// The default value (flags as 0 and 1); `None` for an optional field unset by default.
    pub default: Option<f64>,
    /// Allowed values of a number; `None` for a flag or the seed.
    pub range: Option<Range>,
    /// What the field means, with the rules that involve other fields.
    pub doc: &'static str,
    /// Whether the settled packing depends on it (it is a field of `PackingParams`).
    pub packing: bool,
    /// `Some` for a fidelity knob: a field that trades accuracy for speed without changing
    /// the physics it stands for, with which of its values is the most accurate.
    pub knob: Option<Finest>,
    /// Whether runs of one fit group share it. False for `v_inf` (the fit's abscissa) and
    /// `seed` (the realisations): the fit group is the scene less these.
    pub fit_group: bool,
    /// Whether a sweep may vary it on its grid (the seed is set by the realisations).
    pub grid: bool,
    /// The field's value in a scene as a number (flags 0 and 1, unset `None`).
    #[serde(skip)]
    pub value: fn(&Scene) -> Option<f64>,
}

const fn closed(min: f64, max: f64) -> Option<Range> {
    Some(Range {
        min,
        min_open: false,
        max,
    })
}

const fn positive(max: f64) -> Option<Range> {
    Some(Range {
        min: 0.0,
        min_open: true,
        max,
    })
}

const fn flag(s: bool) -> Option<f64> {
    Some(if s { 1.0 } else { 0.0 })
}

/// A plain required float of the physics (neither a packing parameter nor a knob).
const REAL: SceneField = SceneField {
    name: "",
    label: "",
    symbol: "",
    unit: "-",
    value_type: ValueType::Real,
    optional: false,
    default: None,
    range: None,
    doc: "",
    packing: false,
    knob: None,
    fit_group: true,
    grid: true,
    value: |_| None,
};

/// Every field of [`Scene`], in its serde (declaration) order.
pub const SCENE_FIELDS: &[SceneField] = &[
    SceneField {
        name: "plate_width",
        label: "Plate width B",
        symbol: "B",
        unit: "d",
        default: Some(10.0),
        range: closed(2.0, 1000.0),
        doc: "plate width B",
        packing: true,
        value: |s| Some(s.plate_width),
        ..REAL
    },
    SceneField {
        name: "depth_ratio",
        label: "Embedment H/B",
        symbol: "H/B",
        default: Some(1.0),
        range: positive(100.0),
        doc: "H/B: the plate's centre line sits H below the free surface; H = depth_ratio x plate_width >= 2 d",
        packing: true,
        value: |s| Some(s.depth_ratio),
        ..REAL
    },
    SceneField {
        name: "width_ratio",
        label: "Domain width L/B",
        symbol: "L/B",
        default: Some(8.0),
        range: closed(1.5, 100.0),
        doc: "L/B: the domain is periodic in x with width L = width_ratio x plate_width >= 12 d",
        packing: true,
        knob: Some(Finest::Largest),
        value: |s| Some(s.width_ratio),
        ..REAL
    },
    SceneField {
        name: "clearance_ratio",
        label: "Floor clearance / B",
        symbol: "c/B",
        default: Some(1.0),
        range: closed(0.1, 100.0),
        doc: "clearance between the fixed floor and the plate, in units of B",
        packing: true,
        knob: Some(Finest::Largest),
        value: |s| Some(s.clearance_ratio),
        ..REAL
    },
    SceneField {
        name: "youngs_modulus",
        label: "Young's modulus E",
        symbol: "E",
        unit: "mg/d^2",
        default: Some(1e4),
        range: closed(1e2, 1e8),
        doc: "E; the normal stiffness is k_n = E d (a knob: the paper's grains stand for rigid ones)",
        packing: true,
        knob: Some(Finest::Largest),
        value: |s| Some(s.youngs_modulus),
        ..REAL
    },
    SceneField {
        name: "restitution",
        label: "Restitution e_r",
        symbol: "e_r",
        default: Some(0.5),
        range: closed(crate::contact::MIN_RESTITUTION, 1.0),
        doc: "coefficient of restitution e_r of a binary collision",
        packing: true,
        value: |s| Some(s.restitution),
        ..REAL
    },
    SceneField {
        name: "friction",
        label: "Friction μ",
        symbol: "μ",
        default: Some(0.5),
        range: closed(0.0, 10.0),
        doc: "Coulomb friction coefficient mu",
        packing: true,
        value: |s| Some(s.friction),
        ..REAL
    },
    SceneField {
        name: "polydispersity",
        label: "Polydispersity p",
        symbol: "p",
        default: Some(0.3),
        range: closed(0.0, crate::scene::MAX_POLYDISPERSITY),
        doc: "diameters uniform by number in [(1-p) d, (1+p) d]",
        packing: true,
        value: |s| Some(s.polydispersity),
        ..REAL
    },
    SceneField {
        name: "v_inf",
        label: "Final velocity v∞",
        symbol: "v∞",
        unit: "sqrt(g d)",
        default: Some(1.0),
        range: closed(0.0, 100.0),
        doc: "final uplift velocity of v(t) = v_inf (1 - exp(-t/tau)); 0 holds the plate still (then stop_time is required)",
        fit_group: false,
        value: |s| Some(s.v_inf),
        ..REAL
    },
    SceneField {
        name: "tau",
        label: "Acceleration time τ",
        symbol: "τ",
        unit: "t_g",
        default: Some(1.0),
        range: positive(1e4),
        doc: "acceleration time tau of the prescribed velocity",
        value: |s| Some(s.tau),
        ..REAL
    },
    SceneField {
        name: "dt_fraction",
        label: "Time step fraction",
        symbol: "dt/t_min",
        default: Some(0.05),
        range: positive(crate::scene::MAX_DT_FRACTION),
        doc: "dt = dt_fraction x min(t_c, tau, t_p), also capped so the fastest grain crosses at most half the skin per step; above 0.8 x the measured stability limit of the contact law only with allow_unsafe",
        knob: Some(Finest::Smallest),
        value: |s| Some(s.dt_fraction),
        ..REAL
    },
    SceneField {
        name: "seed",
        label: "Seed (first realisation)",
        symbol: "seed",
        value_type: ValueType::Integer,
        default: Some(1.0),
        doc: "seed of the packing realisation; a sweep's realisation r runs seed + r",
        packing: true,
        fit_group: false,
        grid: false,
        value: |s| Some(s.seed as f64),
        ..REAL
    },
    SceneField {
        name: "stop_displacement",
        label: "Stop displacement",
        symbol: "δy_stop",
        unit: "d",
        default: Some(8.0),
        range: positive(1e4),
        doc: "plate displacement delta_y at which the test ends (F_post needs 8 d)",
        knob: Some(Finest::Largest),
        value: |s| Some(s.stop_displacement),
        ..REAL
    },
    SceneField {
        name: "stop_time",
        label: "Stop time",
        symbol: "t_stop",
        unit: "t_g",
        optional: true,
        range: positive(1e6),
        doc: "optional time at which the test ends even if stop_displacement is not reached",
        value: |s| s.stop_time,
        ..REAL
    },
    SceneField {
        name: "sample_interval",
        label: "Sample interval",
        symbol: "Δt_sample",
        unit: "t_g",
        optional: true,
        range: closed(0.0, 1e6),
        doc: "time between two samples of the F(t) series; unset: about 1,000 samples over the test; 0: no series",
        value: |s| s.sample_interval,
        ..REAL
    },
    SceneField {
        name: "stop_after_peak",
        label: "Stop after the peak",
        symbol: "δy_after_peak",
        unit: "d",
        optional: true,
        range: positive(1e4),
        doc: "early stop: the test ends once the plate has risen this far past the largest drag so far (no F_post unless 8 d came first); unset: off",
        knob: Some(Finest::OffElseLargest),
        value: |s| s.stop_after_peak,
        ..REAL
    },
    SceneField {
        name: "stop_after_peak_not_before",
        label: "Early stop not before",
        symbol: "t_guard",
        unit: "t_g",
        optional: true,
        range: closed(0.0, 1e6),
        doc: "guard of the early stop: stop_after_peak does not fire before this time, so that an early transient maximum is not taken for the peak (the service derives max(2 (t_w + tau), the time to rise 2.5 d)); needs stop_after_peak; unset: no guard",
        value: |s| s.stop_after_peak_not_before,
        ..REAL
    },
    SceneField {
        name: "snapshot_at_peak",
        label: "Snapshot at the peak",
        symbol: "snapshot",
        value_type: ValueType::Bool,
        default: flag(false),
        doc: "record the grains and the contact force network at t_peak (Figs. 8 and 11)",
        value: |s| flag(s.snapshot_at_peak),
        ..REAL
    },
    SceneField {
        name: "allow_unsafe",
        label: "Allow an unsafe time step",
        symbol: "unsafe",
        value_type: ValueType::Bool,
        default: flag(false),
        doc: "accept dt_fraction beyond the safe limit (up to 1); the result then carries a warning",
        value: |s| flag(s.allow_unsafe),
        ..REAL
    },
];

/// The field called `name`.
pub fn scene_field(name: &str) -> Option<&'static SceneField> {
    SCENE_FIELDS.iter().find(|f| f.name == name)
}

impl SceneField {
    /// The default as JSON: a number, a flag, or `null` (unset).
    pub fn default_json(&self) -> Value {
        match (self.value_type, self.default) {
            (_, None) => Value::Null,
            (ValueType::Bool, Some(x)) => Value::Bool(x != 0.0),
            (ValueType::Integer, Some(x)) => Value::from(x as i64),
            (_, Some(x)) => Value::from(x),
        }
    }
}

/// The field values of `scene` as a JSON object with every field of [`SCENE_FIELDS`]
/// (unset optional fields as `null`, flags as booleans).
pub fn scene_values(scene: &Scene) -> Map<String, Value> {
    let mut map = match serde_json::to_value(scene) {
        Ok(Value::Object(m)) => m,
        _ => Map::new(),
    };
    for f in SCENE_FIELDS {
        if !map.contains_key(f.name) {
            map.insert(f.name.to_string(), f.default_json());
        }
    }
    map
}

/// The canonical JSON of `scene` (serde's field order, the shortest round-trip form of each
/// number, unset optional fields and false flags left out) less the fields named in
/// `leave_out`.
fn json_less(scene: &Scene, leave_out: &[&str]) -> String {
    let map = match serde_json::to_value(scene) {
        Ok(Value::Object(m)) => m,
        _ => Map::new(),
    };
    let mut out = String::from("{");
    for f in SCENE_FIELDS {
        if leave_out.contains(&f.name) {
            continue;
        }
        let Some(v) = map.get(f.name) else { continue };
        if out.len() > 1 {
            out.push(',');
        }
        out.push_str(&Value::from(f.name).to_string());
        out.push(':');
        out.push_str(&v.to_string());
    }
    out.push('}');
    out
}

/// The group of a scene: its canonical JSON less the fields that vary within a fit group
/// (`v_inf` and `seed`, [`SceneField::fit_group`]) and less `also` (the knob of a
/// convergence study, which varies within its groups too). With `also` None this is the fit
/// group of `F0 = F_s + alpha v_inf`, stored by the service as `group_key`.
pub fn group_key(scene: &Scene, also: Option<&str>) -> String {
    let mut leave_out: Vec<&str> = SCENE_FIELDS
        .iter()
        .filter(|f| !f.fit_group)
        .map(|f| f.name)
        .collect();
    leave_out.extend(also);
    json_less(scene, &leave_out)
}

/// One measurement of an [`UpliftResult`] stored as a column of its own (a column of the
/// service's `results` table and `runs` view, a field of its runs API and CSV).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ResultColumn {
    /// The SQL column and JSON name.
    pub name: &'static str,
    /// A label for people ("Peak drag F₀").
    pub label: &'static str,
    /// The paper's symbol, for table heads and axis titles ("F₀").
    pub symbol: &'static str,
    /// Unit in the reduced units ("-": none).
    pub unit: &'static str,
    /// Type of the value.
    #[serde(rename = "type")]
    pub value_type: ValueType,
    /// Whether it may be null (`f_post` of a test stopped before 8 d).
    pub nullable: bool,
    /// Where it is in the result's JSON (a JSON pointer: `/plate/grains`).
    pub pointer: &'static str,
    /// What it is.
    pub doc: &'static str,
}

const MEASURED: ResultColumn = ResultColumn {
    name: "",
    label: "",
    symbol: "",
    unit: "-",
    value_type: ValueType::Real,
    nullable: false,
    pointer: "",
    doc: "",
};

/// The measurements of an [`UpliftResult`] that the service stores as columns, in the order
/// of the `runs` view. The series, the snapshot and the rest of the result (the ledger, the
/// plate's achieved width and depth, the list builds) are stored whole, not as columns.
pub const RESULT_COLUMNS: &[ResultColumn] = &[
    ResultColumn {
        name: "f0",
        label: "Peak drag F₀",
        symbol: "F₀",
        unit: "mg",
        pointer: "/f0",
        doc: "maximum drag over the test",
        ..MEASURED
    },
    ResultColumn {
        name: "t_peak",
        label: "Time of the peak",
        symbol: "t_peak",
        unit: "t_g",
        pointer: "/t_peak",
        doc: "time of the maximum drag",
        ..MEASURED
    },
    ResultColumn {
        name: "delta_y_peak",
        label: "Displacement at the peak",
        symbol: "δy_peak",
        unit: "d",
        pointer: "/delta_y_peak",
        doc: "plate displacement at the maximum drag",
        ..MEASURED
    },
    ResultColumn {
        name: "f_post",
        label: "Post-peak drag F_post",
        symbol: "F_post",
        unit: "mg",
        nullable: true,
        pointer: "/f_post",
        doc: "mean drag over delta_y in [4 d, 8 d]; null when the test stopped before 8 d",
        ..MEASURED
    },
    ResultColumn {
        name: "f_s",
        label: "Quasi-static capacity F_s",
        symbol: "F_s",
        unit: "mg",
        pointer: "/f_s",
        doc: "N_gamma M_h g",
        ..MEASURED
    },
    ResultColumn {
        name: "m_h",
        label: "Hydrostatic mass M_h",
        symbol: "M_h",
        unit: "m",
        pointer: "/m_h",
        doc: "rho B H d with the measured density and the achieved B and H",
        ..MEASURED
    },
    ResultColumn {
        name: "n_gamma",
        label: "N_γ",
        symbol: "N_γ",
        pointer: "/n_gamma",
        doc: "1 + (H/B) tan 15 deg",
        ..MEASURED
    },
    ResultColumn {
        name: "t_w",
        label: "Wave time t_w",
        symbol: "t_w",
        unit: "t_g",
        pointer: "/t_w",
        doc: "elastic wave time (H/d) t_c with the achieved H",
        ..MEASURED
    },
    ResultColumn {
        name: "rho",
        label: "Bulk density ρ",
        symbol: "ρ",
        unit: "m/d^3",
        pointer: "/rho",
        doc: "bulk density of the packing",
        ..MEASURED
    },
    ResultColumn {
        name: "plate_grains",
        label: "Plate grains",
        symbol: "plate grains",
        value_type: ValueType::Integer,
        pointer: "/plate/grains",
        doc: "grains tagged as the plate",
        ..MEASURED
    },
    ResultColumn {
        name: "plate_mass",
        label: "Plate mass",
        symbol: "M_plate",
        unit: "m",
        pointer: "/plate/mass",
        doc: "mass of the plate",
        ..MEASURED
    },
    ResultColumn {
        name: "f_initial",
        label: "Initial drag",
        symbol: "F(0)",
        unit: "mg",
        pointer: "/f_initial",
        doc: "drag at t = 0, about minus the plate weight",
        ..MEASURED
    },
    ResultColumn {
        name: "steps",
        label: "Steps",
        symbol: "steps",
        value_type: ValueType::Integer,
        pointer: "/steps",
        doc: "time steps taken",
        ..MEASURED
    },
    ResultColumn {
        name: "dt",
        label: "Time step",
        symbol: "dt",
        unit: "t_g",
        pointer: "/dt",
        doc: "time step dt",
        ..MEASURED
    },
    ResultColumn {
        name: "grains",
        label: "Grains",
        symbol: "grains",
        value_type: ValueType::Integer,
        pointer: "/grains",
        doc: "grains in the system, free and prescribed",
        ..MEASURED
    },
    ResultColumn {
        name: "max_overlap",
        label: "Largest overlap",
        symbol: "max overlap",
        pointer: "/max_overlap",
        doc: "largest overlap over the test, as a fraction of the smaller diameter",
        ..MEASURED
    },
    ResultColumn {
        name: "wall_s",
        label: "Wall time",
        symbol: "wall",
        unit: "s",
        pointer: "/wall_s",
        doc: "wall time of the uplift test, packing excluded",
        ..MEASURED
    },
    ResultColumn {
        name: "stop_reason",
        label: "Stop",
        symbol: "stop",
        value_type: ValueType::Text,
        pointer: "/stop_reason",
        doc: "why the test ended: displacement, time or after_peak",
        ..MEASURED
    },
    ResultColumn {
        name: "warnings",
        label: "Warnings",
        symbol: "⚠",
        value_type: ValueType::TextList,
        pointer: "/warnings",
        doc: "warnings about the result (an unsafe dt_fraction run with allow_unsafe, a poor energy ledger closure); in SQL a JSON array, NULL when none",
        ..MEASURED
    },
];

/// The value of column `c` in `result` as JSON (`null` where the result has none).
pub fn result_value(result_json: &Value, c: &ResultColumn) -> Value {
    result_json
        .pointer(c.pointer)
        .cloned()
        .unwrap_or(Value::Null)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Limits;

    /// A scene with every optional field set and every flag true, so serde writes them all.
    fn full_scene() -> Scene {
        Scene {
            stop_time: Some(20.0),
            sample_interval: Some(0.01),
            stop_after_peak: Some(1.0),
            stop_after_peak_not_before: Some(2.0),
            snapshot_at_peak: true,
            allow_unsafe: true,
            ..Scene::default()
        }
    }

    #[test]
    fn the_table_names_every_scene_field_in_serde_order() {
        // json_less with nothing left out is serde's own text only if the table has every
        // field, in the declaration order.
        for scene in [Scene::default(), full_scene()] {
            let serde_text = serde_json::to_string(&scene).unwrap();
            assert_eq!(json_less(&scene, &[]), serde_text);
        }
        let full = serde_json::to_value(full_scene()).unwrap();
        assert_eq!(full.as_object().unwrap().len(), SCENE_FIELDS.len());
    }

    #[test]
    fn the_table_defaults_make_the_default_scene() {
        let defaults: Map<String, Value> = SCENE_FIELDS
            .iter()
            .map(|f| (f.name.to_string(), f.default_json()))
            .collect();
        let scene: Scene = serde_json::from_value(Value::Object(defaults.clone())).unwrap();
        assert_eq!(scene, Scene::default());
        assert_eq!(scene_values(&Scene::default()), defaults);
        for f in SCENE_FIELDS {
            assert_eq!((f.value)(&Scene::default()), f.default, "{}", f.name);
            assert_eq!(
                f.default.is_none(),
                f.optional,
                "{}: unset by default",
                f.name
            );
        }
    }

    #[test]
    fn value_reads_the_named_field() {
        // Each field set to a distinct value through JSON is what `value` reads back.
        for (k, f) in SCENE_FIELDS.iter().enumerate() {
            let x = match f.value_type {
                ValueType::Bool => Value::Bool(true),
                ValueType::Integer => Value::from(17 + k as i64),
                _ => Value::from(0.25 + k as f64 / 64.0),
            };
            let mut map = scene_values(&Scene::default());
            map.insert(f.name.into(), x.clone());
            let scene: Scene = serde_json::from_value(Value::Object(map)).unwrap();
            let expect = x.as_f64().or(x.as_bool().map(|b| f64::from(u8::from(b))));
            assert_eq!((f.value)(&scene), expect, "{}", f.name);
        }
    }

    #[test]
    fn the_packing_fields_are_those_of_packing_params() {
        let params = serde_json::to_value(Scene::default().packing_params()).unwrap();
        let mut names: Vec<&str> = params
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        names.sort_unstable();
        let mut packing: Vec<&str> = SCENE_FIELDS
            .iter()
            .filter(|f| f.packing)
            .map(|f| f.name)
            .collect();
        packing.sort_unstable();
        assert_eq!(names, packing);
    }

    #[test]
    fn validate_refuses_values_beyond_each_range_naming_the_field() {
        for f in SCENE_FIELDS {
            let Some(r) = f.range else { continue };
            let above = r.max + 0.01 * r.max.abs().max(1.0);
            let below = if r.min_open {
                r.min
            } else {
                r.min - 0.01 * r.min.abs().max(1.0)
            };
            for bad in [above, below] {
                let mut map = scene_values(&Scene::default());
                map.insert(f.name.into(), Value::from(bad));
                if f.name == "dt_fraction" {
                    map.insert("allow_unsafe".into(), Value::Bool(true));
                }
                let scene: Scene = serde_json::from_value(Value::Object(map)).unwrap();
                let err = scene
                    .validate(&Limits::default())
                    .expect_err(&format!("{} = {bad} is refused", f.name));
                assert_eq!(err.field(), f.name, "{} = {bad}: {err}", f.name);
            }
            // The bounds themselves are allowed where closed (alone, other fields default).
            let mut scene = Scene {
                allow_unsafe: true,
                ..Scene::default()
            };
            let mut map = scene_values(&scene);
            let inside = if r.min_open { r.max } else { r.min };
            map.insert(f.name.into(), Value::from(inside));
            scene = serde_json::from_value(Value::Object(map)).unwrap();
            if let Err(e) = scene.validate(&Limits::default()) {
                assert_ne!(e.field(), f.name, "{} = {inside} is allowed: {e}", f.name);
            }
        }
    }

    #[test]
    fn the_fit_group_leaves_out_v_inf_and_seed_only() {
        let a = full_scene();
        let key = group_key(&a, None);
        // The fit group is serde's text less v_inf and seed.
        let text = serde_json::to_string(&a).unwrap();
        let expect = text
            .replace(&format!("\"v_inf\":{:?},", a.v_inf), "")
            .replace(&format!("\"seed\":{},", a.seed), "");
        assert_eq!(key, expect);
        let b = Scene {
            v_inf: 3.0,
            seed: 9,
            ..a.clone()
        };
        assert_eq!(group_key(&b, None), key);
        let c = Scene {
            tau: 0.5,
            ..a.clone()
        };
        assert_ne!(group_key(&c, None), key);
        let d = Scene {
            dt_fraction: 0.1,
            ..a.clone()
        };
        assert_eq!(
            group_key(&d, Some("dt_fraction")),
            group_key(&a, Some("dt_fraction"))
        );
        assert!(!group_key(&d, Some("dt_fraction")).contains("dt_fraction"));
    }

    #[test]
    fn every_result_column_is_in_a_serialised_result() {
        // A real result of a small scene (about 100 grains, 0.3 d of uplift).
        let scene = Scene {
            plate_width: 4.0,
            depth_ratio: 0.5,
            width_ratio: 3.0,
            clearance_ratio: 0.5,
            stop_displacement: 0.3,
            ..Scene::default()
        };
        let (_, result) = crate::run_scene(&scene, &crate::Control::default()).unwrap();
        let value = serde_json::to_value(&result).unwrap();
        for c in RESULT_COLUMNS {
            let v = value.pointer(c.pointer);
            let ok = match (c.value_type, v) {
                (_, None) => false,
                (_, Some(Value::Null)) => c.nullable,
                (ValueType::Real, Some(v)) => v.is_f64() || v.is_i64() || v.is_u64(),
                (ValueType::Integer, Some(v)) => v.is_u64() || v.is_i64(),
                (ValueType::Text, Some(v)) => v.is_string(),
                (ValueType::TextList, Some(v)) => v.is_array(),
                (ValueType::Bool, Some(v)) => v.is_boolean(),
            };
            assert!(ok, "{} at {}: {v:?}", c.name, c.pointer);
        }
        let names: std::collections::HashSet<&str> = RESULT_COLUMNS
            .iter()
            .map(|c| c.name)
            .chain(SCENE_FIELDS.iter().map(|f| f.name))
            .collect();
        assert_eq!(
            names.len(),
            RESULT_COLUMNS.len() + SCENE_FIELDS.len(),
            "names are unique"
        );
    }
}
