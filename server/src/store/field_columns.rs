//! The part of the schema that comes from `dem::fields`, made at start-up after the
//! migrations: a column of `results` for every scene field and measurement, a column of
//! `fits` for every fit-group field, and the `runs` view over both with every column of the
//! runs API ([`crate::store::columns::run_columns`]) plus `sweep_id` and `group_key`.
//!
//! A field added to `dem` thus needs no migration: the first start of a build that has it
//! adds its columns (rows stored before get the field's default, the value they ran with;
//! a new measurement is NULL in them) and re-creates the view. The hand-written migrations
//! stay for everything else.

use dem::fields::{SceneField, ValueType, RESULT_COLUMNS, SCENE_FIELDS};
use sqlx::sqlite::SqliteConnection;
use sqlx::Connection;

use crate::store::columns::{group_fields, run_columns};

/// A column that `dem::fields` asks of a table.
struct Wanted {
    name: &'static str,
    /// `name TYPE [NOT NULL DEFAULT x]`, as `ALTER TABLE ... ADD COLUMN` takes it.
    definition: String,
}

/// The SQL literal of a scene field's default: what rows stored before the field existed
/// ran with.
fn default_literal(f: &SceneField) -> Option<String> {
    let x = f.default?;
    Some(match f.value_type {
        ValueType::Integer | ValueType::Bool => format!("{}", x as i64),
        _ => format!("{x:?}"),
    })
}

fn scene_column(f: &SceneField) -> Wanted {
    let definition = match (f.optional, default_literal(f)) {
        (false, Some(d)) => format!("{} {} NOT NULL DEFAULT {d}", f.name, f.value_type.sql()),
        _ => format!("{} {}", f.name, f.value_type.sql()),
    };
    Wanted {
        name: f.name,
        definition,
    }
}

/// The columns `results` must have: every scene field, then every measurement (a new
/// measurement is NULL in older rows: they did not measure it).
fn results_columns() -> Vec<Wanted> {
    SCENE_FIELDS
        .iter()
        .map(scene_column)
        .chain(RESULT_COLUMNS.iter().map(|c| Wanted {
            name: c.name,
            definition: format!("{} {}", c.name, c.value_type.sql()),
        }))
        .collect()
}

/// The columns `fits` must have: every field of a fit group.
fn fits_columns() -> Vec<Wanted> {
    group_fields().map(scene_column).collect()
}

/// The `runs` view: `sweep_id`, the runs API's columns in their order, `group_key`.
pub(crate) fn runs_view_sql() -> String {
    let mut select = vec!["sj.sweep_id".to_string()];
    for c in run_columns() {
        select.push(match c.view {
            Some(expr) => format!("{expr} AS {}", c.name),
            None => format!("r.{}", c.name),
        });
    }
    select.push("r.group_key".to_string());
    format!(
        "CREATE VIEW runs AS SELECT {} FROM results r JOIN sweep_jobs sj ON sj.job_id = r.job_id",
        select.join(", ")
    )
}

async fn column_names(
    conn: &mut SqliteConnection,
    relation: &str,
) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT name FROM pragma_table_info(?)")
        .bind(relation)
        .fetch_all(&mut *conn)
        .await
}

/// Adds the columns `dem::fields` asks for that `results` and `fits` lack, and re-creates
/// the `runs` view when its SQL is not this build's, in one transaction. Returns the
/// columns it added, as `table.column`.
pub(crate) async fn sync(conn: &mut SqliteConnection) -> Result<Vec<String>, sqlx::Error> {
    let mut tx = conn.begin().await?;
    let mut added = Vec::new();
    for (table, wanted) in [("results", results_columns()), ("fits", fits_columns())] {
        let have = column_names(&mut tx, table).await?;
        for w in wanted.iter().filter(|w| !have.iter().any(|h| h == w.name)) {
            sqlx::query(&format!("ALTER TABLE {table} ADD COLUMN {}", w.definition))
                .execute(&mut *tx)
                .await?;
            added.push(format!("{table}.{}", w.name));
        }
    }
    let view = runs_view_sql();
    let stored: Option<String> =
        sqlx::query_scalar("SELECT sql FROM sqlite_master WHERE type = 'view' AND name = 'runs'")
            .fetch_optional(&mut *tx)
            .await?;
    if stored.as_deref() != Some(view.as_str()) {
        sqlx::query("DROP VIEW IF EXISTS runs")
            .execute(&mut *tx)
            .await?;
        sqlx::query(&view).execute(&mut *tx).await?;
    }
    tx.commit().await?;
    Ok(added)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sqlx::sqlite::SqliteConnectOptions;
    use sqlx::ConnectOptions;

    async fn migrated() -> SqliteConnection {
        let mut conn = SqliteConnectOptions::new()
            .in_memory(true)
            .connect()
            .await
            .unwrap();
        crate::store::MIGRATOR.run(&mut conn).await.unwrap();
        conn
    }

    #[tokio::test]
    async fn the_generated_view_keeps_every_column_of_the_migrations_view() {
        let mut conn = migrated().await;
        let before = column_names(&mut conn, "runs").await.unwrap();
        let added = sync(&mut conn).await.unwrap();
        // The migrations made every column this build's fields ask for.
        assert_eq!(added, Vec::<String>::new());
        let after = column_names(&mut conn, "runs").await.unwrap();
        for c in &before {
            assert!(after.contains(c), "the view lost `{c}`");
        }
        assert_eq!(after.len(), run_columns().len() + 2);
        // A second start changes nothing.
        const VIEW: &str = "SELECT sql FROM sqlite_master WHERE name = 'runs'";
        let first: String = sqlx::query_scalar(VIEW).fetch_one(&mut conn).await.unwrap();
        assert_eq!(first, runs_view_sql());
        assert_eq!(sync(&mut conn).await.unwrap(), Vec::<String>::new());
        let second: String = sqlx::query_scalar(VIEW).fetch_one(&mut conn).await.unwrap();
        assert_eq!(second, first);
    }

    #[tokio::test]
    async fn a_dropped_field_column_comes_back_with_its_default_in_older_rows() {
        let mut conn = migrated().await;
        sqlx::query("PRAGMA foreign_keys = OFF")
            .execute(&mut conn)
            .await
            .unwrap();
        // A database of a build without `friction` in `results` (the view goes first).
        sqlx::query("DROP VIEW runs")
            .execute(&mut conn)
            .await
            .unwrap();
        sqlx::query("ALTER TABLE results DROP COLUMN friction")
            .execute(&mut conn)
            .await
            .unwrap();
        // One older row, every required column set.
        let required: Vec<(String, String)> = sqlx::query_as(
            "SELECT name, type FROM pragma_table_info('results')
             WHERE \"notnull\" = 1 AND dflt_value IS NULL",
        )
        .fetch_all(&mut conn)
        .await
        .unwrap();
        let values: Vec<&str> = required
            .iter()
            .map(|(_, t)| match t.as_str() {
                "TEXT" => "'{}'",
                "BLOB" => "x''",
                _ => "1",
            })
            .collect();
        let names: Vec<&str> = required.iter().map(|(n, _)| n.as_str()).collect();
        sqlx::query(&format!(
            "INSERT INTO results ({}) VALUES ({})",
            names.join(", "),
            values.join(", ")
        ))
        .execute(&mut conn)
        .await
        .unwrap();
        let added = sync(&mut conn).await.unwrap();
        assert_eq!(added, vec!["results.friction".to_string()]);
        let rows: Vec<f64> = sqlx::query_scalar("SELECT friction FROM results")
            .fetch_all(&mut conn)
            .await
            .unwrap();
        // The older row ran with the default, 0.5.
        assert_eq!(rows, vec![0.5]);
        assert!(column_names(&mut conn, "runs")
            .await
            .unwrap()
            .contains(&"friction".to_string()));
    }
}
