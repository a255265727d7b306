//! The stored columns of a finished uplift test, derived from `dem::fields`: the scene
//! fields ([`SCENE_FIELDS`]) and measurements ([`RESULT_COLUMNS`]) between a few columns the
//! service adds (ids, the worker, times). The result insert, the runs API and CSV, the fits
//! and their OpenAPI schemas are built from these lists, so a field added to `dem` reaches
//! all of them; `store::field_columns` makes the columns of `results`, `fits` and the `runs`
//! view from them at start-up.

use std::sync::OnceLock;

use dem::fields::{ResultColumn, SceneField, ValueType, RESULT_COLUMNS, SCENE_FIELDS};
use serde_json::{Map, Value};
use sqlx::sqlite::SqliteRow;
use sqlx::Row;
use utoipa::openapi::schema::{ObjectBuilder, Schema, SchemaType, Type};
use utoipa::openapi::RefOr;

/// One column of the runs API and CSV (and of the `runs` view, under the same name).
#[derive(Clone, Copy, Debug)]
pub struct Column {
    /// Its name in SQL, JSON and the CSV header.
    pub name: &'static str,
    /// Its type.
    pub value_type: ValueType,
    /// Whether it may be null.
    pub nullable: bool,
    /// What it holds, with its unit.
    pub doc: &'static str,
    /// Its SQL in the `runs` view, over `results r` joined to `sweep_jobs sj`; `None`:
    /// the column of `results` of the same name.
    pub view: Option<&'static str>,
}

const fn service(
    name: &'static str,
    value_type: ValueType,
    nullable: bool,
    doc: &'static str,
    view: &'static str,
) -> Column {
    Column {
        name,
        value_type,
        nullable,
        doc,
        view: Some(view),
    }
}

/// The service's columns before the scene fields.
const HEAD: &[Column] = &[
    service(
        "run_id",
        ValueType::Integer,
        false,
        "the uplift job's id",
        "r.job_id",
    ),
    service(
        "point",
        ValueType::Integer,
        true,
        "index of the grid point",
        "sj.point",
    ),
    service(
        "realization",
        ValueType::Integer,
        false,
        "realisation index r (seed = scene.seed + r)",
        "sj.realization",
    ),
    service(
        "reused",
        ValueType::Bool,
        false,
        "whether an earlier sweep had already run it",
        "sj.reused",
    ),
];

/// The service's columns after the measurements.
const TAIL: &[Column] = &[
    service(
        "series_len",
        ValueType::Integer,
        false,
        "samples in the F(t) series",
        "r.series_len",
    ),
    service(
        "worker",
        ValueType::Text,
        true,
        "the worker that delivered it",
        "r.worker",
    ),
    service(
        "finished_ms",
        ValueType::Integer,
        false,
        "when it was accepted [Unix ms]",
        "r.finished_ms",
    ),
    service(
        "grain_steps",
        ValueType::Integer,
        false,
        "steps x grains [grain-steps]",
        "r.steps * r.grains",
    ),
    service(
        "has_snapshot",
        ValueType::Bool,
        false,
        "whether GET /api/runs/{run_id}/snapshot has one",
        "r.snapshot IS NOT NULL",
    ),
    service(
        "has_frames",
        ValueType::Bool,
        false,
        "whether GET /api/runs/{run_id}/frames has some (the frames themselves stay in run_frames)",
        "EXISTS (SELECT 1 FROM run_frames f WHERE f.job_id = r.job_id)",
    ),
];

fn scene_column(f: &SceneField) -> Column {
    Column {
        name: f.name,
        value_type: f.value_type,
        nullable: f.optional,
        doc: f.doc,
        view: None,
    }
}

fn result_column(c: &ResultColumn) -> Column {
    Column {
        name: c.name,
        value_type: c.value_type,
        nullable: c.nullable,
        doc: c.doc,
        view: None,
    }
}

/// The columns of the runs API and of `runs.csv`, in order: the service's ids, every scene
/// field, every stored measurement, then the service's worker, times and flags.
pub fn run_columns() -> &'static [Column] {
    static COLUMNS: OnceLock<Vec<Column>> = OnceLock::new();
    COLUMNS.get_or_init(|| {
        HEAD.iter()
            .copied()
            .chain(SCENE_FIELDS.iter().map(scene_column))
            .chain(RESULT_COLUMNS.iter().map(result_column))
            .chain(TAIL.iter().copied())
            .collect()
    })
}

/// The scene fields that make a fit group (all but v_inf and seed).
pub fn group_fields() -> impl Iterator<Item = &'static SceneField> {
    SCENE_FIELDS.iter().filter(|f| f.fit_group)
}

/// Column `i` of `row` as JSON, read as `c`'s type (a list from its JSON text, `[]` for
/// NULL; a flag from 0 or 1).
pub fn read(row: &SqliteRow, i: usize, c: &Column) -> Result<Value, sqlx::Error> {
    Ok(match c.value_type {
        ValueType::Real => row
            .try_get::<Option<f64>, _>(i)?
            .map_or(Value::Null, Value::from),
        ValueType::Integer => row
            .try_get::<Option<i64>, _>(i)?
            .map_or(Value::Null, Value::from),
        ValueType::Bool => row
            .try_get::<Option<bool>, _>(i)?
            .map_or(Value::Null, Value::Bool),
        ValueType::Text => row
            .try_get::<Option<String>, _>(i)?
            .map_or(Value::Null, Value::String),
        ValueType::TextList => {
            let text: Option<String> = row.try_get(i)?;
            text.as_deref()
                .and_then(|t| serde_json::from_str::<Vec<String>>(t).ok())
                .map_or(Value::Array(Vec::new()), |l| {
                    Value::Array(l.into_iter().map(Value::String).collect())
                })
        }
    })
}

/// A JSON value as the SQL value of a column of type `t` (flags as 0 or 1, an empty list as
/// NULL, a list as its JSON text).
pub fn to_sql(v: &Value, t: ValueType) -> rusqlite::types::Value {
    use rusqlite::types::Value as Sql;
    match (t, v) {
        (_, Value::Null) => Sql::Null,
        (ValueType::Bool, Value::Bool(b)) => Sql::Integer(i64::from(*b)),
        (ValueType::Integer, v) => v
            .as_i64()
            // Above i64::MAX: NULL rather than a wrapped negative (the doors refuse those).
            .or_else(|| v.as_u64().and_then(|u| i64::try_from(u).ok()))
            .map_or(Sql::Null, Sql::Integer),
        (ValueType::Real, v) => v.as_f64().map_or(Sql::Null, Sql::Real),
        (ValueType::TextList, Value::Array(a)) if a.is_empty() => Sql::Null,
        (ValueType::TextList, v) => Sql::Text(v.to_string()),
        (_, Value::String(s)) => Sql::Text(s.clone()),
        (_, v) => Sql::Text(v.to_string()),
    }
}

/// The OpenAPI schema of a JSON value of type `t`.
fn value_schema(t: ValueType, nullable: bool, doc: &str) -> Schema {
    let ty = match t {
        ValueType::Real => Type::Number,
        ValueType::Integer => Type::Integer,
        ValueType::Bool => Type::Boolean,
        ValueType::Text => Type::String,
        ValueType::TextList => Type::Array,
    };
    let schema_type = if nullable {
        SchemaType::from_iter([ty, Type::Null])
    } else {
        SchemaType::from(ty)
    };
    let mut b = ObjectBuilder::new()
        .schema_type(schema_type)
        .description(Some(doc));
    if t == ValueType::TextList {
        // An array of strings: described in words (the builder here makes objects).
        b = b.description(Some(format!("{doc} (a list of strings)")));
    }
    Schema::Object(b.build())
}

/// An object schema with `columns` as required properties and `more` after them.
pub fn object_schema<'a>(
    description: &str,
    columns: impl IntoIterator<Item = &'a Column>,
) -> RefOr<Schema> {
    let mut b = ObjectBuilder::new()
        .schema_type(Type::Object)
        .description(Some(description));
    for c in columns {
        b = b
            .property(c.name, value_schema(c.value_type, c.nullable, c.doc))
            .required(c.name);
    }
    RefOr::T(Schema::Object(b.build()))
}

/// The columns of a fit group (every scene field but v_inf and seed), as [`Column`]s.
pub fn group_columns() -> Vec<Column> {
    group_fields().map(scene_column).collect()
}

/// The group fields of `group` (a scene's JSON less v_inf and seed, `results.group_key`) as
/// an object of every field of the fit group, unset fields null and false flags false.
pub fn group_values(group_key: &str) -> Result<Map<String, Value>, serde_json::Error> {
    let scene: dem::Scene = serde_json::from_str(group_key)?;
    let all = dem::fields::scene_values(&scene);
    Ok(group_fields()
        .map(|f| {
            (
                f.name.to_string(),
                all.get(f.name).cloned().unwrap_or(Value::Null),
            )
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scene_field_and_measurement_is_a_run_column_once() {
        let names: Vec<&str> = run_columns().iter().map(|c| c.name).collect();
        for f in SCENE_FIELDS {
            assert_eq!(
                names.iter().filter(|n| **n == f.name).count(),
                1,
                "{}",
                f.name
            );
        }
        for c in RESULT_COLUMNS {
            assert_eq!(
                names.iter().filter(|n| **n == c.name).count(),
                1,
                "{}",
                c.name
            );
        }
        let distinct: std::collections::HashSet<&str> = names.iter().copied().collect();
        assert_eq!(distinct.len(), names.len());
    }

    #[test]
    fn group_values_fill_every_group_field() {
        let scene = dem::Scene {
            clearance_ratio: 2.5,
            stop_after_peak: Some(1.0),
            ..dem::Scene::default()
        };
        let g = group_values(&dem::fields::group_key(&scene, None)).unwrap();
        assert_eq!(g.len(), group_fields().count());
        assert_eq!(g["clearance_ratio"], 2.5);
        assert_eq!(g["stop_after_peak"], 1.0);
        assert_eq!(g["stop_time"], Value::Null);
        assert_eq!(g["allow_unsafe"], false);
        assert!(!g.contains_key("v_inf") && !g.contains_key("seed"));
    }
}
