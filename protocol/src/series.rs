//! [`PackedSeries`]: an uplift result's F(t) series in the form the coordinator stores it,
//! sent beside the result instead of its JSON arrays when the coordinator asks for it
//! ([`crate::ClaimedJob::packed_series`]).
//!
//! Why: the JSON of a 759-1,000-sample series is ~50 kB of decimal floats that the worker
//! formats and the coordinator parses on every completion, only for the coordinator to store
//! it as f32 (`results.series`, 12 bytes a sample). Packed on the worker, the same bytes
//! travel as base64 (~12 kB) and are stored as they come: the stored series is bit for bit
//! the one the JSON path stores, and the coordinator's round trip costs far less.

use base64::engine::general_purpose::STANDARD;
use base64::Engine;
use dem::uplift::Series;
use serde::de::{Deserializer, Error, Visitor};
use serde::{Deserialize, Serialize, Serializer};

/// Bytes of one packed sample: t, delta_y and F as little-endian f32.
pub const SAMPLE_BYTES: usize = 12;

/// A series as little-endian f32 triples (t [t_g], delta_y [d], F [mg]) per sample,
/// [`SAMPLE_BYTES`] a sample (the coordinator's `results.series` column); on the wire a
/// base64 string (standard alphabet, padded). Every value is finite.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PackedSeries(Vec<u8>);

/// Why bytes are not a packed series.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PackedSeriesError {
    /// The length is not a whole number of samples.
    #[error("{0} bytes are not a whole number of {SAMPLE_BYTES}-byte samples")]
    Length(usize),
    /// A value is NaN or infinite (JSON carries neither).
    #[error("sample {0} holds a value that is not finite")]
    NotFinite(usize),
}

impl PackedSeries {
    /// Packs `s`, each value rounded to the nearest f32; arrays of unequal length are cut to
    /// the shortest (the coordinator refuses such a result before it packs it).
    pub fn pack(s: &Series) -> Self {
        let mut out = Vec::with_capacity(s.len() * SAMPLE_BYTES);
        for ((t, dy), f) in s.t.iter().zip(&s.delta_y).zip(&s.f) {
            for v in [*t, *dy, *f] {
                out.extend_from_slice(&(v as f32).to_le_bytes());
            }
        }
        PackedSeries(out)
    }

    /// Packed bytes as stored, checked: whole samples, finite values.
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Self, PackedSeriesError> {
        if !bytes.len().is_multiple_of(SAMPLE_BYTES) {
            return Err(PackedSeriesError::Length(bytes.len()));
        }
        for (k, sample) in bytes.chunks_exact(SAMPLE_BYTES).enumerate() {
            let finite = sample
                .chunks_exact(4)
                .all(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite());
            if !finite {
                return Err(PackedSeriesError::NotFinite(k));
            }
        }
        Ok(PackedSeries(bytes))
    }

    /// The packed bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.0
    }

    /// The packed bytes, taken.
    pub fn into_bytes(self) -> Vec<u8> {
        self.0
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.0.len() / SAMPLE_BYTES
    }

    /// Whether there is no sample.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The series back, each value the f32 it was packed as.
    pub fn unpack(&self) -> Series {
        unpack(&self.0)
    }
}

/// The series of packed `bytes` (a trailing partial sample is ignored); each value is the
/// f32 it was packed as.
pub fn unpack(bytes: &[u8]) -> Series {
    let mut s = Series::default();
    for c in bytes.chunks_exact(SAMPLE_BYTES) {
        let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]) as f64;
        s.t.push(f(0));
        s.delta_y.push(f(4));
        s.f.push(f(8));
    }
    s
}

impl Serialize for PackedSeries {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&STANDARD.encode(&self.0))
    }
}

struct Base64;

impl Visitor<'_> for Base64 {
    type Value = PackedSeries;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a base64 string of little-endian f32 triples")
    }
    fn visit_str<E: Error>(self, v: &str) -> Result<PackedSeries, E> {
        let bytes = STANDARD
            .decode(v)
            .map_err(|e| E::custom(format!("base64: {e}")))?;
        PackedSeries::from_bytes(bytes).map_err(E::custom)
    }
}

impl<'de> Deserialize<'de> for PackedSeries {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_str(Base64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series() -> Series {
        Series {
            t: vec![0.0, 0.5, 1.0 / 3.0],
            delta_y: vec![0.0, 0.25, 1e-7],
            f: vec![-3.0, 40.125, 1e30],
        }
    }

    #[test]
    fn a_series_packs_to_f32_triples_and_back() {
        let s = series();
        let packed = PackedSeries::pack(&s);
        assert_eq!(packed.bytes().len(), 3 * SAMPLE_BYTES);
        assert_eq!(packed.len(), 3);
        let back = packed.unpack();
        for (a, b) in [
            (&s.t, &back.t),
            (&s.delta_y, &back.delta_y),
            (&s.f, &back.f),
        ] {
            let want: Vec<f64> = a.iter().map(|v| *v as f32 as f64).collect();
            assert_eq!(*b, want);
        }
    }

    #[test]
    fn a_packed_series_travels_as_base64_and_is_checked() {
        let packed = PackedSeries::pack(&series());
        let json = serde_json::to_string(&packed).unwrap();
        assert!(json.starts_with('"') && json.len() == 2 + 48, "{json}");
        let back: PackedSeries = serde_json::from_str(&json).unwrap();
        assert_eq!(back, packed);
        // Not whole samples, not base64, not finite, not a string.
        let short = format!("\"{}\"", STANDARD.encode([0u8; 13]));
        let e = serde_json::from_str::<PackedSeries>(&short).unwrap_err();
        assert!(e.to_string().contains("13 bytes"), "{e}");
        assert!(serde_json::from_str::<PackedSeries>("\"@@@@\"").is_err());
        let nan = format!(
            "\"{}\"",
            STANDARD.encode([f32::NAN.to_le_bytes(); 3].concat())
        );
        let e = serde_json::from_str::<PackedSeries>(&nan).unwrap_err();
        assert!(e.to_string().contains("sample 0"), "{e}");
        assert!(serde_json::from_str::<PackedSeries>("[1, 2]").is_err());
    }
}
