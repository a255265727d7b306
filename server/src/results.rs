//! How a finished uplift test is stored: the F series as a compact blob, the snapshot and the
//! rest of the result as JSON (its measurements, columns of their own, are read from it by
//! `dem::fields::RESULT_COLUMNS` in `completion.rs`), prepared off the job writer thread so that the writer only
//! runs the insert.

use dem::uplift::Series;
use dem::UpliftResult;

/// Series as little-endian f32 triples (t, delta_y, F), 12 bytes a sample.
pub fn encode_series(s: &Series) -> Vec<u8> {
    let mut out = Vec::with_capacity(s.len() * 12);
    for i in 0..s.len() {
        for v in [s.t[i], s.delta_y[i], s.f[i]] {
            out.extend_from_slice(&(v as f32).to_le_bytes());
        }
    }
    out
}

/// Inverse of [`encode_series`].
pub fn decode_series(bytes: &[u8]) -> Series {
    let mut s = Series::default();
    for c in bytes.chunks_exact(12) {
        let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]) as f64;
        s.t.push(f(0));
        s.delta_y.push(f(4));
        s.f.push(f(8));
    }
    s
}

/// An uplift result ready to store: what can be computed off the writer thread is.
pub struct PreparedResult {
    /// The result, its series and snapshot taken out.
    pub result: UpliftResult,
    /// The result as JSON, series and snapshot left out (`results.result`).
    pub summary: String,
    /// The series, encoded (`results.series`).
    pub series: Vec<u8>,
    /// Samples in the series (`results.series_len`).
    pub series_len: i64,
    /// The snapshot at t_peak as JSON, when the scene asked for one.
    pub snapshot: Option<String>,
}

impl PreparedResult {
    /// Encodes `result` for storage.
    pub fn new(mut result: UpliftResult) -> Self {
        let series = encode_series(&result.series);
        let series_len = result.series.len() as i64;
        result.series = Series::default();
        // The snapshot (hundreds of KB) has a column of its own, like the series.
        let snapshot = result
            .snapshot
            .take()
            .map(|s| serde_json::to_string(&s).unwrap_or_default());
        let summary = serde_json::to_string(&result).unwrap_or_default();
        PreparedResult {
            result,
            summary,
            series,
            series_len,
            snapshot,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_round_trips_as_f32() {
        let s = Series {
            t: vec![0.0, 0.5],
            delta_y: vec![0.0, 0.25],
            f: vec![-3.0, 40.125],
        };
        let bytes = encode_series(&s);
        assert_eq!(bytes.len(), 24);
        assert_eq!(decode_series(&bytes), s);
    }
}
