//! Every scene field and every stored result column, described once.
//!
//! [`SCENE_FIELDS`] lists the fields of [`Scene`] in its serde order with their unit,
//! default, allowed range, documentation, and two roles: whether the packing depends on the
//! field ([`SceneField::packing`]) and whether it is a fidelity knob ([`SceneField::knob`]).
//! [`RESULT_COLUMNS`] lists the measurements of an [`UpliftResult`] that the service stores
//! as columns of their own. [`SCENE_FIELDS`] and [`Scene`] are generated together from the
//! one declaration in `scene/declaration.rs` (by `fields/declare.rs`); tests in this module
//! still check the table against the types (the names, the order, the defaults, the ranges
//! that [`Scene::validate`] enforces, the packing parameters, the JSON paths into a result).
//!
//! The result columns are `fields/results.rs`'s; a scene's values and fit group, derived
//! from the scene table, are `fields/group.rs`'s; the Markdown of the documents is
//! `fields/markdown.rs`'s.
//!
//! Everything else derives from these tables: the service's result inserts, the columns of
//! its runs API, CSV and fit groups, the convergence knobs
//! ([`crate::convergence::Knob`]), and the page's form, table and axis labels (served as
//! `GET /api/fields`).

use serde::Serialize;
use serde_json::Value;

use crate::scene::Scene;

pub(crate) mod declare;
mod group;
pub mod markdown;
mod results;

pub use crate::scene::declaration::SCENE_FIELDS;

pub use group::{group_key, scene_values};
pub use results::{result_value, ResultColumn, RESULT_COLUMNS};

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
    /// Why values beyond the range are refused, where the range alone does not say it
    /// (appended to the refusal).
    #[serde(skip)]
    pub why: Option<&'static str>,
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

#[cfg(test)]
mod tests {
    use super::group::json_less;
    use super::*;
    use crate::scene::Limits;
    use serde_json::Map;

    /// A scene with every optional field set (to a value within its range) and every flag
    /// true, so serde writes them all; built from the table, so a new field is in it.
    pub(super) fn full_scene() -> Scene {
        let map: Map<String, Value> = SCENE_FIELDS
            .iter()
            .map(|f| {
                let v = match (f.value_type, f.default) {
                    (ValueType::Bool, _) => Value::Bool(true),
                    (_, None) => Value::from(f.range.map_or(1.0, |r| r.max.min(2.0))),
                    _ => f.default_json(),
                };
                (f.name.to_string(), v)
            })
            .collect();
        serde_json::from_value(Value::Object(map)).unwrap()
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
}
