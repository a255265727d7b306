//! What a user submits: the sweep definition (`POST /api/sweeps`), the outputs it may
//! require, and the content hashes that name its jobs. Its validation and expansion into jobs
//! is `jobs::expansion`'s.

use std::collections::BTreeMap;

use dem::Preset;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use sha2::{Digest, Sha256};
use utoipa::ToSchema;

/// What a user submits with `POST /api/sweeps`.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepDefinition {
    /// A name for people (at most 200 characters). Default empty.
    #[serde(default)]
    pub name: String,
    /// The base scene: any fields of `dem::Scene`; missing ones take the paper's defaults.
    #[serde(default)]
    #[schema(value_type = Object)]
    pub scene: Map<String, Value>,
    /// Scene fields to vary, each with the list of its values: `{"v_inf": [0.5, 1, 2]}`.
    /// `null` leaves an optional field unset (`{"stop_after_peak": [null, 1, 0.5]}`: off,
    /// then 1 d and 0.5 d after the peak); for a required field it is refused.
    #[schema(value_type = Object)]
    pub grid: BTreeMap<String, Vec<Option<f64>>>,
    /// Packing realisations per grid point (seeds scene.seed, scene.seed + 1, ...): a count,
    /// 1 to 1000 (default: the preset's, paper 5 and draft 3, else 1), or with a `precision`
    /// the range `{"min": 3, "max": 20}` (2 <= min <= max <= 1000) within which seeds are
    /// added until the target is met.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub realizations: Option<Realizations>,
    /// A relative standard error to reach instead of a fixed count of realisations, for one
    /// output: `{"alpha": 0.03}` (alpha per fit group), `{"f0": 0.02}` or `{"f_post": 0.02}`
    /// (the mean per grid point). Needs `realizations` as `{min, max}` and the output among
    /// those required. See `dem::precision`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub precision: Option<Precision>,
    /// The outputs needed (`f0`, `t_peak`, `f_post`, `series`, `snapshot`, `frames`); the service
    /// derives the cheapest settings that deliver them ([`crate::analysis::requires`]). Default: the
    /// preset's, else `f0`, `t_peak`, `f_post`, `series` (nothing derived).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub requires: Option<Vec<Output>>,
    /// Named settings of the fidelity knobs (`paper`, `draft`: `dem::Preset`, measured in
    /// docs/accuracy.md), applied to the fields not set explicitly.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<String>)]
    pub preset: Option<Preset>,
}

impl SweepDefinition {
    /// Realisations per grid point to start with: the count, or the range's `min`; without
    /// `realizations`, the preset's, else 1.
    pub fn realization_count(&self) -> u32 {
        match self.realizations {
            Some(Realizations::Count(n)) => n,
            Some(Realizations::Range { min, .. }) => min,
            None => self.preset.map(Preset::realisations).unwrap_or(1),
        }
    }

    /// The most realisations a grid point can get: the count, or the range's `max`.
    pub fn realization_max(&self) -> u32 {
        match self.realizations {
            Some(Realizations::Range { max, .. }) => max,
            _ => self.realization_count(),
        }
    }

    /// Uplift tests the definition can expand to: the product of its grid's list lengths
    /// times its most realisations (saturating), counted from the lengths alone, before any
    /// value is looked at.
    pub fn uplift_test_count(&self) -> u64 {
        self.grid
            .values()
            .fold(u64::from(self.realization_max()), |n, v| {
                n.saturating_mul(v.len() as u64)
            })
    }
}

/// `realizations`: a count, or a range for a precision target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(untagged)]
pub enum Realizations {
    /// This many seeds per grid point.
    Count(u32),
    /// From `min` seeds, up to `max`, as the precision target needs.
    Range {
        /// Seeds every unit runs first [-].
        min: u32,
        /// Seeds no unit goes beyond [-].
        max: u32,
    },
}

impl<'de> Deserialize<'de> for Realizations {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Range {
            #[serde(deserialize_with = "realizations")]
            min: u32,
            #[serde(deserialize_with = "realizations")]
            max: u32,
        }
        let v = Value::deserialize(d)?;
        if v.is_object() {
            let r: Range = serde_json::from_value(v).map_err(serde::de::Error::custom)?;
            Ok(Realizations::Range {
                min: r.min,
                max: r.max,
            })
        } else {
            realizations(v)
                .map(Realizations::Count)
                .map_err(serde::de::Error::custom)
        }
    }
}

/// A precision target: the relative standard error [-] to reach for one output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Precision {
    /// alpha per fit group: its jackknife standard error over |alpha| [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// F0 per grid point: s / sqrt(n) / |mean F0| [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f0: Option<f64>,
    /// F_post per grid point: s / sqrt(n) / |mean F_post| [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f_post: Option<f64>,
}

/// The output a precision target is stated for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// alpha per fit group.
    Alpha,
    /// F0 per grid point.
    F0,
    /// F_post per grid point.
    FPost,
}

impl Target {
    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Target::Alpha => "alpha",
            Target::F0 => "f0",
            Target::FPost => "f_post",
        }
    }
    /// The output the target needs among those required.
    pub fn output(self) -> Output {
        match self {
            Target::Alpha | Target::F0 => Output::F0,
            Target::FPost => Output::FPost,
        }
    }
}

impl Precision {
    /// The first target named, with its value (a sweep the checks let through names one).
    pub fn target(&self) -> Option<(Target, f64)> {
        self.targets().first().copied()
    }

    /// The targets named, with their values.
    pub fn targets(&self) -> Vec<(Target, f64)> {
        [
            (Target::Alpha, self.alpha),
            (Target::F0, self.f0),
            (Target::FPost, self.f_post),
        ]
        .into_iter()
        .filter_map(|(t, v)| v.map(|v| (t, v)))
        .collect()
    }
}

/// A count of realisations: an integer (`2.0` too, as JSON Schema's `integer` says) in u32.
fn realizations<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    let n = protocol::integral::i64(d)?;
    u32::try_from(n).map_err(|_| {
        serde::de::Error::custom(format!(
            "invalid value: integer `{n}`, expected a count of realisations"
        ))
    })
}

/// Most realisations per grid point.
pub const MAX_REALIZATIONS: u32 = 1000;

/// An output of an uplift test that a sweep can require.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Output {
    /// The peak drag F0 (and the fits of alpha on it).
    F0,
    /// The time of the peak t_peak.
    TPeak,
    /// F_post, the mean drag over delta_y from 4 d to 8 d: the test runs to 8 d.
    FPost,
    /// The F(t), delta_y(t) series.
    Series,
    /// Grains and contact forces at t_peak.
    Snapshot,
    /// Grains and contact forces every `frame_interval` (derived when not set: the
    /// expected duration / 100, longer where the run's cap needs it): the run in motion.
    Frames,
}

impl Output {
    /// Every output, in order.
    pub const ALL: [Output; 6] = [
        Output::F0,
        Output::TPeak,
        Output::FPost,
        Output::Series,
        Output::Snapshot,
        Output::Frames,
    ];

    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Output::F0 => "f0",
            Output::TPeak => "t_peak",
            Output::FPost => "f_post",
            Output::Series => "series",
            Output::Snapshot => "snapshot",
            Output::Frames => "frames",
        }
    }
}

/// What a sweep requires when it names neither `requires` nor a preset: every output but
/// the snapshot (today's behaviour, no setting derived).
pub const DEFAULT_REQUIRES: [Output; 4] =
    [Output::F0, Output::TPeak, Output::FPost, Output::Series];

fn hex_sha256(parts: &[&str]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update(p.as_bytes());
        h.update(b"\n");
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Canonical JSON of a value: serde's field order of the `dem` struct (fixed for a dem
/// version, which is part of every hash) and the shortest round-trip form of each float.
pub fn canonical_json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// Content hash of a packing: sha256 of "packing", the dem version, the settling protocol and
/// the canonical parameters.
pub fn packing_hash(params_json: &str) -> String {
    hex_sha256(&[
        "packing",
        dem::VERSION,
        dem::packing::PREPARATION_PROTOCOL,
        params_json,
    ])
}

/// Content hash of an uplift test: sha256 of "uplift", the dem version and the canonical scene.
pub fn uplift_hash(scene_json: &str) -> String {
    hex_sha256(&["uplift", dem::VERSION, scene_json])
}
