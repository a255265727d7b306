//! The machinery that turns the one declaration of the scene fields (`crate::scene::declaration`)
//! into [`crate::Scene`], its `Default`, [`super::SCENE_FIELDS`], the single-field range
//! checks, [`crate::PackingParams`] and `Scene::packing_params`.
//!
//! Each field is declared once as
//!
//! ```text
//! #[serde(...)]                      // optional: serde attributes of the field
//! packing plate_width: real = 10.0 { // role (packing or scene), name, kind, default
//!     label: "Plate width B", symbol: "B", unit: "d", doc: "plate width B",
//!     range: closed(2.0, 1000.0),    // optional: any further SceneField member
//! },
//! ```
//!
//! The kind says the Rust type and how the value is stored: `real` (f64, SQL REAL),
//! `optional` (Option<f64>, NULL when unset), `integer` (u64, at most [`crate::scene::MAX_SEED`])
//! and `flag` (bool, 0 or 1). The role `packing` makes the field one of `PackingParams`.
//! The Rust doc comment of each generated field is written from its label, unit, doc and
//! default, so the doc exists once.

use super::{Range, SceneField, ValueType};
use crate::error::SceneError;
use crate::scene::MAX_SEED;

/// A closed range [min, max].
pub(crate) const fn closed(min: f64, max: f64) -> Option<Range> {
    Some(Range {
        min,
        min_open: false,
        max,
    })
}

/// A range open at zero: (0, max].
pub(crate) const fn positive(max: f64) -> Option<Range> {
    Some(Range {
        min: 0.0,
        min_open: true,
        max,
    })
}

/// A flag as the table's number: 0 or 1.
pub(crate) const fn flag(s: bool) -> Option<f64> {
    Some(if s { 1.0 } else { 0.0 })
}

/// The members of a [`SceneField`] that a declaration may leave out: no range, no knob, in
/// the fit group, on the grid, no reason beside the range.
pub(crate) const BASE: SceneField = SceneField {
    name: "",
    label: "",
    symbol: "",
    unit: "-",
    value_type: ValueType::Real,
    optional: false,
    default: None,
    range: None,
    why: None,
    doc: "",
    packing: false,
    knob: None,
    fit_group: true,
    grid: true,
    value: |_| None,
};

/// A bound as people write it: 1e4 and above, and below 1e-3, in exponent form.
pub(crate) fn bound(x: f64) -> String {
    if x != 0.0 && (x.abs() >= 1e4 || x.abs() < 1e-3) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

impl Range {
    /// The range in words, with the unit: "[2, 1000] d", "(0, 1e4] t_g".
    pub fn describe(&self, unit: &str) -> String {
        let open = if self.min_open { '(' } else { '[' };
        let unit = if unit == "-" {
            String::new()
        } else {
            format!(" {unit}")
        };
        format!("{open}{}, {}]{unit}", bound(self.min), bound(self.max))
    }
}

/// A float field `f` at value `v` against its range: finite, and within the range when it
/// has one.
pub(crate) fn check_real(f: &SceneField, v: f64) -> Result<(), SceneError> {
    let name = f.name;
    if !v.is_finite() {
        return Err(SceneError::NotFinite {
            field: name,
            value: v,
        });
    }
    let Some(r) = f.range else { return Ok(()) };
    let below = if r.min_open { v <= r.min } else { v < r.min };
    if below || v > r.max {
        let mut allowed = r.describe(f.unit);
        if let Some(why) = f.why {
            allowed = format!("{allowed}: {why}");
        }
        return Err(SceneError::OutOfRange {
            field: name,
            value: v,
            allowed,
        });
    }
    Ok(())
}

/// An optional float field: unset is allowed, a value is checked as a float.
pub(crate) fn check_optional(f: &SceneField, v: Option<f64>) -> Result<(), SceneError> {
    v.map_or(Ok(()), |v| check_real(f, v))
}

/// An integer field: at most SQLite's largest integer, [`MAX_SEED`], so that it is stored
/// and printed back as given.
pub(crate) fn check_integer(f: &SceneField, v: u64) -> Result<(), SceneError> {
    if v > MAX_SEED {
        return Err(SceneError::OutOfRange {
            field: f.name,
            value: v as f64,
            allowed: format!("[0, {MAX_SEED}] (a signed 64-bit integer)"),
        });
    }
    Ok(())
}

/// Generates the scene's types and table from the one declaration of its fields (see the
/// module doc for the syntax).
macro_rules! scene_fields {
    (@type real) => { f64 };
    (@type optional) => { Option<f64> };
    (@type integer) => { u64 };
    (@type flag) => { bool };

    (@value_type real) => { $crate::fields::ValueType::Real };
    (@value_type optional) => { $crate::fields::ValueType::Real };
    (@value_type integer) => { $crate::fields::ValueType::Integer };
    (@value_type flag) => { $crate::fields::ValueType::Bool };

    (@optional optional) => { true };
    (@optional $kind:ident) => { false };

    (@number real, $v:expr) => { Some($v) };
    (@number optional, $v:expr) => { $v };
    (@number integer, $v:expr) => { Some($v as f64) };
    (@number flag, $v:expr) => { $crate::fields::declare::flag($v) };

    (@check real, $f:expr, $v:expr) => { $crate::fields::declare::check_real($f, $v) };
    (@check optional, $f:expr, $v:expr) => { $crate::fields::declare::check_optional($f, $v) };
    (@check integer, $f:expr, $v:expr) => { $crate::fields::declare::check_integer($f, $v) };
    (@check flag, $f:expr, $v:expr) => {{ let _ = ($f, $v); Ok::<(), $crate::error::SceneError>(()) }};

    (@is_packing packing) => { true };
    (@is_packing scene) => { false };

    // PackingParams and Scene::packing_params from the fields of role `packing`, in order.
    (@packing [$($fields:tt)*] [$($inits:tt)*]) => {
        /// The parameters a settled packing depends on: geometry, material and seed, not the
        /// motion (the scene fields declared `packing`).
        ///
        /// One packing serves every uplift test that shares these (v_inf, tau, dt_fraction
        /// and the stop rules do not enter).
        #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct PackingParams {
            $($fields)*
        }

        impl Scene {
            /// The packing parameters of this scene.
            pub fn packing_params(&self) -> PackingParams {
                let Scene { $($inits)* .. } = *self;
                PackingParams { $($inits)* }
            }
        }
    };
    (@packing [$($fields:tt)*] [$($inits:tt)*]
        packing $name:ident $kind:ident [$($cfg:tt)*] [$($serde:tt)*] [$($doc:tt)*]
        $($rest:tt)*) => {
        $crate::fields::declare::scene_fields!(@packing
            [$($fields)* $($cfg)* $($doc)* $($serde)*
                pub $name: $crate::fields::declare::scene_fields!(@type $kind),]
            [$($inits)* $($cfg)* $name,]
            $($rest)*);
    };
    (@packing [$($fields:tt)*] [$($inits:tt)*]
        scene $name:ident $kind:ident [$($cfg:tt)*] [$($serde:tt)*] [$($doc:tt)*]
        $($rest:tt)*) => {
        $crate::fields::declare::scene_fields!(@packing [$($fields)*] [$($inits)*] $($rest)*);
    };

    (
        $(#[$struct_attr:meta])*
        pub struct Scene;
        $(
            $(#[cfg($cfg:meta)])?
            $(#[serde($($serde:tt)*)])*
            $role:ident $name:ident : $kind:ident = $default:expr => {
                label: $label:literal,
                symbol: $symbol:literal,
                unit: $unit:literal,
                doc: $doc:literal
                $(, $key:ident : $val:expr)* $(,)?
            }
        ),* $(,)?
    ) => {
        $(#[$struct_attr])*
        #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct Scene {
            $(
                $(#[cfg($cfg)])?
                #[doc = concat!($label, " [", $unit, "]: ", $doc, ". Default: `", stringify!($default), "`.")]
                $(#[serde($($serde)*)])*
                pub $name: $crate::fields::declare::scene_fields!(@type $kind),
            )*
        }

        impl Default for Scene {
            fn default() -> Self {
                Scene {
                    $( $(#[cfg($cfg)])? $name: $default, )*
                }
            }
        }

        impl Scene {
            /// Checks every field on its own: floats finite and within their declared range,
            /// integers within SQLite's. The first violation names the field.
            pub(crate) fn check_field_ranges(&self) -> Result<(), $crate::error::SceneError> {
                // The table's rows come in the fields' order, with the same cfg: each field
                // takes the next row, with no search by name.
                let mut rows = SCENE_FIELDS.iter();
                $(
                    $(#[cfg($cfg)])?
                    {
                        let row = rows.next().unwrap_or(&$crate::fields::declare::BASE);
                        $crate::fields::declare::scene_fields!(@check $kind, row, self.$name)?;
                    }
                )*
                Ok(())
            }
        }

        /// Every field of [`Scene`], in its serde (declaration) order.
        pub const SCENE_FIELDS: &[$crate::fields::SceneField] = &[
            $(
                $(#[cfg($cfg)])?
                $crate::fields::SceneField {
                    name: stringify!($name),
                    label: $label,
                    symbol: $symbol,
                    unit: $unit,
                    doc: $doc,
                    value_type: $crate::fields::declare::scene_fields!(@value_type $kind),
                    optional: $crate::fields::declare::scene_fields!(@optional $kind),
                    default: $crate::fields::declare::scene_fields!(@number $kind, $default),
                    packing: $crate::fields::declare::scene_fields!(@is_packing $role),
                    value: |s: &Scene| $crate::fields::declare::scene_fields!(@number $kind, s.$name),
                    $($key: $val,)*
                    ..$crate::fields::declare::BASE
                },
            )*
        ];

        $crate::fields::declare::scene_fields!(@packing [] []
            $(
                $role $name $kind [$(#[cfg($cfg)])?] [$(#[serde($($serde)*)])*]
                [#[doc = concat!($label, " [", $unit, "].")]]
            )*
        );
    };
}

pub(crate) use scene_fields;
