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
    /// Packing realisations per grid point (seeds scene.seed, scene.seed + 1, ...), 1 to
    /// 1000. Default:
    /// the preset's (paper 5, draft 3), else 1.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "some_realizations"
    )]
    #[schema(minimum = 1, maximum = 1000)]
    pub realizations: Option<u32>,
    /// The outputs needed (`f0`, `t_peak`, `f_post`, `series`, `snapshot`); the service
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
    /// Realisations per grid point: `realizations`, else the preset's, else 1.
    pub fn realization_count(&self) -> u32 {
        self.realizations
            .or(self.preset.map(Preset::realisations))
            .unwrap_or(1)
    }

    /// Uplift tests the definition expands to: the product of its grid's list lengths times
    /// its realisations (saturating), counted from the lengths alone, before any value is
    /// looked at.
    pub fn uplift_test_count(&self) -> u64 {
        self.grid
            .values()
            .fold(u64::from(self.realization_count()), |n, v| {
                n.saturating_mul(v.len() as u64)
            })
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

/// [`realizations`] for an optional field: present means given.
fn some_realizations<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    realizations(d).map(Some)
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
}

impl Output {
    /// Every output, in order.
    pub const ALL: [Output; 5] = [
        Output::F0,
        Output::TPeak,
        Output::FPost,
        Output::Series,
        Output::Snapshot,
    ];

    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Output::F0 => "f0",
            Output::TPeak => "t_peak",
            Output::FPost => "f_post",
            Output::Series => "series",
            Output::Snapshot => "snapshot",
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
