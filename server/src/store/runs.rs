//! The runs of a sweep as the API (`GET /api/sweeps/{id}/runs`) and the CSV download give
//! them: one row per finished uplift test, read from the `runs` view.

use serde::Serialize;
use serde_json::{Map, Value};
use utoipa::openapi::schema::Schema;
use utoipa::openapi::RefOr;

use crate::error::ApiResult;
use crate::store::columns::{self, run_columns};
use crate::store::Db;

/// One finished uplift test: every column of [`run_columns`] (the service's ids, every scene
/// field, every stored measurement, the worker, times and flags), by name. `warnings` is a
/// list (empty when none; in SQL a JSON array, NULL when none), `reused`, `has_snapshot` and
/// the scene's flags are booleans.
#[derive(Clone, Debug, Serialize)]
#[serde(transparent)]
pub struct Run(pub Map<String, Value>);

impl utoipa::PartialSchema for Run {
    fn schema() -> RefOr<Schema> {
        columns::object_schema(
            "One finished uplift test: the columns of the `runs` view less the internals",
            run_columns(),
        )
    }
}

impl utoipa::ToSchema for Run {}

/// The `SELECT` of [`run_rows`], its columns those of [`run_columns`].
fn select() -> &'static str {
    static SQL: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    SQL.get_or_init(|| {
        let names: Vec<&str> = run_columns().iter().map(|c| c.name).collect();
        format!(
            "SELECT {} FROM runs WHERE sweep_id = ? ORDER BY point, realization",
            names.join(", ")
        )
    })
}

/// The runs of sweep `id`, by grid point then realisation.
pub async fn run_rows(db: &Db, id: &str) -> ApiResult<Vec<Run>> {
    let rows = sqlx::query(select()).bind(id).fetch_all(&db.reader).await?;
    let mut out = Vec::with_capacity(rows.len());
    for row in &rows {
        let mut map = Map::new();
        for (i, c) in run_columns().iter().enumerate() {
            map.insert(c.name.to_string(), columns::read(row, i, c)?);
        }
        out.push(Run(map));
    }
    Ok(out)
}

/// The columns of `runs.csv`, in order (those of [`Run`]).
pub fn csv_columns() -> impl Iterator<Item = &'static str> {
    run_columns().iter().map(|c| c.name)
}

/// One CSV field: numbers as JSON writes them (shortest round trip), null as empty, text
/// quoted when it holds a comma, quote or line break.
fn csv_field(v: &serde_json::Value) -> String {
    match v {
        Value::Null => String::new(),
        Value::String(t) if t.contains([',', '"', '\n', '\r']) => {
            format!("\"{}\"", t.replace('"', "\"\""))
        }
        Value::String(t) => t.clone(),
        // The warnings: empty when none, else the JSON array (quoted: it holds quotes).
        Value::Array(items) if items.is_empty() => String::new(),
        Value::Array(_) => csv_field(&Value::String(v.to_string())),
        other => other.to_string(),
    }
}

/// The runs of a sweep as CSV text (header line, then one line per run).
pub fn runs_to_csv(rows: &[Run]) -> String {
    let mut out = csv_columns().collect::<Vec<_>>().join(",");
    out.push('\n');
    for Run(row) in rows {
        let fields: Vec<String> = csv_columns()
            .map(|c| csv_field(row.get(c).unwrap_or(&Value::Null)))
            .collect();
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// A text column of one run in `results`.
#[derive(Clone, Copy, Debug)]
pub enum RunColumn {
    /// The whole `dem::UpliftResult` as JSON, series left out.
    Result,
    /// The snapshot at t_peak as JSON (NULL: none recorded).
    Snapshot,
}

/// Column `c` of run `id`: `None` when there is no such finished run, `Some(None)` when the
/// column is NULL.
pub async fn column_of(
    db: &Db,
    id: i64,
    c: RunColumn,
) -> Result<Option<Option<String>>, sqlx::Error> {
    let sql = match c {
        RunColumn::Result => "SELECT result FROM results WHERE job_id = ?",
        RunColumn::Snapshot => "SELECT snapshot FROM results WHERE job_id = ?",
    };
    let row: Option<(Option<String>,)> = sqlx::query_as(sql)
        .bind(id)
        .fetch_optional(&db.reader)
        .await?;
    Ok(row.map(|(t,)| t))
}

/// The packed series of run `id` (`protocol::series`); `None` when there is no such run.
pub async fn series_of(db: &Db, id: i64) -> Result<Option<Vec<u8>>, sqlx::Error> {
    let row: Option<(Vec<u8>,)> = sqlx::query_as("SELECT series FROM results WHERE job_id = ?")
        .bind(id)
        .fetch_optional(&db.reader)
        .await?;
    Ok(row.map(|(b,)| b))
}
