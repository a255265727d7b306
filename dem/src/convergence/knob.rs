//! [`Knob`]: the numerical knobs of a scene, one per field of the field table marked as a
//! knob, with which of its values is the finest.

use serde::{Deserialize, Serialize};

use crate::fields::{Finest, SceneField, SCENE_FIELDS};
use crate::scene::Scene;

/// A numerical knob of a scene: a field that trades accuracy for speed without changing the
/// physics it stands for, marked as such in [`crate::fields::SCENE_FIELDS`]
/// ([`SceneField::knob`]), which also says which value is the most accurate. Physical
/// parameters (B, H/B, e_r, mu, v_inf, tau) are not knobs: changing them changes the answer,
/// so no value of theirs is "finest". Young's modulus is a knob because the paper's grains
/// stand for rigid ones (t_c << every other time scale).
///
/// A knob is an index into that table; [`Knob::ALL`] holds every knob in table order, and the
/// associated constants name them for code and tests.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Knob(usize);

/// The knobs of the field table, in its order.
const fn knob_table<const N: usize>() -> [Knob; N] {
    let mut out = [Knob(0); N];
    let (mut i, mut n) = (0, 0);
    while i < SCENE_FIELDS.len() {
        if SCENE_FIELDS[i].knob.is_some() {
            out[n] = Knob(i);
            n += 1;
        }
        i += 1;
    }
    out
}

const fn knob_count() -> usize {
    let (mut i, mut n) = (0, 0);
    while i < SCENE_FIELDS.len() {
        if SCENE_FIELDS[i].knob.is_some() {
            n += 1;
        }
        i += 1;
    }
    n
}

const fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

#[allow(non_upper_case_globals)]
impl Knob {
    /// Every knob, in the order of the field table.
    pub const ALL: [Knob; knob_count()] = knob_table();

    /// `dt_fraction` [-]: finest is the smallest.
    pub const DtFraction: Knob = Knob::named("dt_fraction");
    /// `youngs_modulus` [mg/d^2]: finest is the largest (stiffest, closest to rigid grains).
    pub const YoungsModulus: Knob = Knob::named("youngs_modulus");
    /// `width_ratio` L/B [-]: finest is the largest (least interaction across the period).
    pub const WidthRatio: Knob = Knob::named("width_ratio");
    /// `clearance_ratio` [-]: finest is the largest (farthest from the floor).
    pub const ClearanceRatio: Knob = Knob::named("clearance_ratio");
    /// `stop_displacement` [d]: finest is the largest (the whole test).
    pub const StopDisplacement: Knob = Knob::named("stop_displacement");
    /// `stop_after_peak` [d]: finest is off (None) when present, else the largest.
    pub const StopAfterPeak: Knob = Knob::named("stop_after_peak");

    /// The knob of field `name`; fails to compile (in a constant) or panics when the field is
    /// no knob.
    pub const fn named(name: &str) -> Knob {
        let mut i = 0;
        while i < SCENE_FIELDS.len() {
            if same(SCENE_FIELDS[i].name, name) && SCENE_FIELDS[i].knob.is_some() {
                return Knob(i);
            }
            i += 1;
        }
        panic!("not a knob of the field table")
    }

    /// The knob of a scene field name (`"dt_fraction"`), or None for a field that is not one.
    pub fn from_field(name: &str) -> Option<Knob> {
        Knob::ALL.into_iter().find(|k| k.field() == name)
    }

    /// The field's row in the table.
    pub fn scene_field(&self) -> &'static SceneField {
        &SCENE_FIELDS[self.0]
    }

    /// The scene field name of this knob.
    pub fn field(&self) -> &'static str {
        self.scene_field().name
    }

    /// The value of this knob in `scene` (None: `stop_after_peak` off).
    pub fn value_of(&self, scene: &Scene) -> Option<f64> {
        (self.scene_field().value)(scene)
    }

    /// The most accurate of `values`: the reference the others are compared with, by the
    /// field's [`Finest`] rule (the smallest `dt_fraction`; the largest `youngs_modulus`,
    /// `width_ratio`, `clearance_ratio`, `stop_displacement`; for `stop_after_peak`, None
    /// (off) when one of the values is None, else the largest). None values of the other
    /// knobs are ignored; None when there is no value at all.
    pub fn finest(&self, values: &[Option<f64>]) -> Option<f64> {
        let set = values.iter().flatten().copied().filter(|v| !v.is_nan());
        match self.scene_field().knob {
            Some(Finest::Smallest) => set.min_by(f64::total_cmp),
            Some(Finest::OffElseLargest) if values.iter().any(Option::is_none) => None,
            _ => set.max_by(f64::total_cmp),
        }
    }
}

impl std::fmt::Debug for Knob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Knob({})", self.field())
    }
}

impl Serialize for Knob {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.field())
    }
}

impl<'de> Deserialize<'de> for Knob {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Knob, D::Error> {
        let name = String::deserialize(d)?;
        Knob::from_field(&name)
            .ok_or_else(|| serde::de::Error::custom(format!("`{name}` is not a knob")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knobs_name_their_fields_and_pick_the_finest_value() {
        for k in Knob::ALL {
            assert_eq!(Knob::from_field(k.field()), Some(k));
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.field()));
        }
        assert_eq!(Knob::from_field("v_inf"), None);
        assert_eq!(Knob::from_field("plate_width"), None);
        let vs = [Some(0.1), Some(0.05), Some(0.2)];
        assert_eq!(Knob::DtFraction.finest(&vs), Some(0.05));
        assert_eq!(Knob::YoungsModulus.finest(&vs), Some(0.2));
        assert_eq!(Knob::WidthRatio.finest(&vs), Some(0.2));
        assert_eq!(Knob::ClearanceRatio.finest(&vs), Some(0.2));
        assert_eq!(Knob::StopDisplacement.finest(&vs), Some(0.2));
        assert_eq!(Knob::StopAfterPeak.finest(&vs), Some(0.2));
        assert_eq!(
            Knob::StopAfterPeak.finest(&[Some(1.0), None, Some(0.5)]),
            None
        );
        assert_eq!(Knob::DtFraction.finest(&[]), None);
        let scene = Scene {
            stop_after_peak: Some(1.5),
            ..Scene::default()
        };
        assert_eq!(Knob::StopAfterPeak.value_of(&scene), Some(1.5));
        assert_eq!(Knob::DtFraction.value_of(&scene), Some(0.05));
    }
}
