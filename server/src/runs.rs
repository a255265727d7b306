//! The runs of a sweep as the API (`GET /api/sweeps/{id}/runs`) and the CSV download give
//! them: one row per finished uplift test, read from the `runs` view.

use serde::Serialize;
use utoipa::ToSchema;

use crate::error::ApiResult;
use crate::store::Db;

/// One finished uplift test (the columns of the `runs` view less the internals).
#[derive(Debug, Serialize, ToSchema, sqlx::FromRow)]
pub struct Run {
    pub run_id: i64,
    pub point: Option<i64>,
    pub realization: i64,
    pub reused: bool,
    pub plate_width: f64,
    pub depth_ratio: f64,
    pub width_ratio: f64,
    pub youngs_modulus: f64,
    pub restitution: f64,
    pub friction: f64,
    pub polydispersity: f64,
    pub v_inf: f64,
    pub tau: f64,
    pub dt_fraction: f64,
    pub seed: i64,
    pub stop_displacement: f64,
    pub f0: f64,
    pub t_peak: f64,
    pub delta_y_peak: f64,
    pub f_post: Option<f64>,
    pub f_s: f64,
    pub m_h: f64,
    pub n_gamma: f64,
    pub t_w: f64,
    pub rho: f64,
    pub steps: i64,
    pub dt: f64,
    pub grains: i64,
    pub max_overlap: f64,
    pub wall_s: f64,
    pub series_len: i64,
    pub worker: Option<String>,
    pub finished_ms: i64,
    /// Early stop after the peak [d]; null: off.
    pub stop_after_peak: Option<f64>,
    /// Why the test ended: displacement, time or after_peak (null for results stored
    /// before it was recorded).
    pub stop_reason: Option<String>,
    /// The result's warnings (a dt_fraction beyond the safe limit run with allow_unsafe, a
    /// poor energy ledger closure); empty when none. In SQL: a JSON array, NULL when none.
    #[serde(serialize_with = "warnings_list")]
    #[schema(value_type = Vec<String>)]
    pub warnings: Option<String>,
    /// steps x grains [grain-steps].
    pub grain_steps: i64,
    /// Whether `GET /api/runs/{run_id}/snapshot` has the run's snapshot at t_peak.
    pub has_snapshot: bool,
}

/// The `warnings` column (a JSON array or NULL) as a list.
fn warnings_list<S: serde::Serializer>(text: &Option<String>, s: S) -> Result<S::Ok, S::Error> {
    let list: Vec<String> = text
        .as_deref()
        .and_then(|t| serde_json::from_str(t).ok())
        .unwrap_or_default();
    serde::Serialize::serialize(&list, s)
}

/// The runs of sweep `id`, by grid point then realisation.
pub async fn run_rows(db: &Db, id: &str) -> ApiResult<Vec<Run>> {
    Ok(sqlx::query_as::<_, Run>(
        "SELECT run_id, point, realization, reused, plate_width, depth_ratio, width_ratio,
                youngs_modulus, restitution, friction, polydispersity, v_inf, tau, dt_fraction,
                seed, stop_displacement, f0, t_peak, delta_y_peak, f_post, f_s, m_h, n_gamma,
                t_w, rho, steps, dt, grains, max_overlap, wall_s, series_len, worker,
                finished_ms, stop_after_peak, stop_reason, warnings, grain_steps, has_snapshot
         FROM runs WHERE sweep_id = ? ORDER BY point, realization",
    )
    .bind(id)
    .fetch_all(&db.reader)
    .await?)
}

/// The columns of `runs.csv`, in order (the fields of [`Run`]).
pub const CSV_COLUMNS: &[&str] = &[
    "run_id",
    "point",
    "realization",
    "reused",
    "plate_width",
    "depth_ratio",
    "width_ratio",
    "youngs_modulus",
    "restitution",
    "friction",
    "polydispersity",
    "v_inf",
    "tau",
    "dt_fraction",
    "seed",
    "stop_displacement",
    "f0",
    "t_peak",
    "delta_y_peak",
    "f_post",
    "f_s",
    "m_h",
    "n_gamma",
    "t_w",
    "rho",
    "steps",
    "dt",
    "grains",
    "max_overlap",
    "wall_s",
    "series_len",
    "worker",
    "finished_ms",
    "stop_after_peak",
    "stop_reason",
    "warnings",
    "grain_steps",
    "has_snapshot",
];

/// One CSV field: numbers as JSON writes them (shortest round trip), null as empty, text
/// quoted when it holds a comma, quote or line break.
fn csv_field(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => String::new(),
        serde_json::Value::String(t) if t.contains([',', '"', '\n', '\r']) => {
            format!("\"{}\"", t.replace('"', "\"\""))
        }
        serde_json::Value::String(t) => t.clone(),
        // The warnings: empty when none, else the JSON array (quoted: it holds quotes).
        serde_json::Value::Array(items) if items.is_empty() => String::new(),
        serde_json::Value::Array(_) => csv_field(&serde_json::Value::String(v.to_string())),
        other => other.to_string(),
    }
}

/// The runs of a sweep as CSV text (header line, then one line per run).
pub fn runs_to_csv(rows: &[Run]) -> String {
    let mut out = CSV_COLUMNS.join(",");
    out.push('\n');
    for row in rows {
        let value = serde_json::to_value(row).unwrap_or_default();
        let fields: Vec<String> = CSV_COLUMNS.iter().map(|c| csv_field(&value[c])).collect();
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}
