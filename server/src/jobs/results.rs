//! How a finished uplift test is stored: the F series as a compact blob
//! ([`protocol::PackedSeries`]: packed by the worker when it sends it so, else here), the
//! snapshot and the
//! rest of the result as JSON (its measurements, columns of their own, are read from it by
//! `dem::fields::RESULT_COLUMNS` in `completion.rs`), prepared off the job writer thread so that the writer only
//! runs the insert.

use dem::uplift::Series;
use dem::UpliftResult;
use protocol::PackedSeries;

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
    /// Encodes `result` for storage, its series from `packed` when the worker packed it
    /// (the result's own series is then empty), else from the result.
    pub fn new(mut result: UpliftResult, packed: Option<PackedSeries>) -> Self {
        let packed = packed.unwrap_or_else(|| PackedSeries::pack(&result.series));
        let series_len = packed.len() as i64;
        let series = packed.into_bytes();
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

/// The JSON of a small `dem::UpliftResult` with an empty series, as a worker sends it (for
/// the tests of this module and of `completion`).
#[cfg(test)]
pub(crate) fn sample_result_json() -> serde_json::Value {
    serde_json::json!({
        "f0": 1.5, "t_peak": 0.25, "delta_y_peak": 0.1, "f_post": null, "f_s": 1.0,
        "m_h": 2.0, "n_gamma": 1.2, "t_w": 0.3, "rho": 0.8,
        "plate": {"grains": 4, "width": 4.0, "depth": 4.0, "height": 5.0, "mass": 3.0},
        "f_initial": -3.0, "steps": 10, "dt": 0.01, "grains": 120, "list_builds": 2,
        "max_overlap": 0.01,
        "ledger": {"work_plate": 1.0, "energy_change": 0.5, "dissipated": 0.5,
                   "closure": 1e-4},
        "wall_s": 0.5,
        "series": {"t": [], "delta_y": [], "f": []}})
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result() -> UpliftResult {
        let mut r: UpliftResult = serde_json::from_value(sample_result_json()).unwrap();
        r.series = Series {
            t: vec![0.0, 0.1, 1.0 / 3.0],
            delta_y: vec![0.0, 1e-3, 0.2],
            f: vec![-3.0, 40.125, 2.0 / 3.0],
        };
        r
    }

    #[test]
    fn a_series_packed_by_the_worker_is_stored_as_the_one_packed_here() {
        let from_json = PreparedResult::new(result(), None);
        let mut sent = result();
        let packed = PackedSeries::pack(&sent.series);
        sent.series = Series::default();
        let from_packed = PreparedResult::new(sent, Some(packed));
        assert_eq!(from_json.series, from_packed.series);
        assert_eq!(from_json.series_len, 3);
        assert_eq!(from_json.series_len, from_packed.series_len);
        assert_eq!(from_json.summary, from_packed.summary);
        assert_eq!(from_json.series.len(), 36);
    }
}
