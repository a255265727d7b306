//! The SQL console behind `POST /api/sql`: one read-only statement on its own connection.
//!
//! Defence in depth, each layer enough on its own for writes:
//! 1. the connection is opened `SQLITE_OPEN_READ_ONLY` (no write reaches the file);
//! 2. an authorizer allows only reads, SELECT, functions (not `load_extension`), recursive
//!    CTEs and pragmas that read (a known list, never with a value): ATTACH, DETACH, every
//!    write, transaction control and schema change are denied while the statement is
//!    prepared;
//! 3. `sqlite3_stmt_readonly` must say the statement is read-only;
//! 4. exactly one statement: a second one in the text is refused.
//!
//! A progress handler interrupts the statement past the time limit, and at most `max_rows`
//! rows are returned (`truncated` says when more were there).

use std::path::Path;
use std::time::{Duration, Instant};

use rusqlite::hooks::{AuthAction, AuthContext, Authorization};
use rusqlite::types::ValueRef;
use rusqlite::{Batch, Connection, OpenFlags};
use serde::Serialize;
use utoipa::ToSchema;

use crate::error::ApiError;

/// Pragmas whose argument names what to describe: they only read, argument or not.
const DESCRIBE_PRAGMAS: &[&str] = &[
    "table_info",
    "table_xinfo",
    "table_list",
    "index_list",
    "index_info",
    "index_xinfo",
    "foreign_key_list",
];

/// Pragmas that only read when given without a value (with one, they set it).
const READ_PRAGMAS: &[&str] = &[
    "user_version",
    "schema_version",
    "page_count",
    "page_size",
    "journal_mode",
    "compile_options",
    "function_list",
    "pragma_list",
    "collation_list",
    "database_list",
];

/// The answer of the console.
#[derive(Debug, Serialize, ToSchema)]
pub struct SqlAnswer {
    /// Column names.
    pub columns: Vec<String>,
    /// Rows, each a list of JSON values (numbers, strings, null; blobs as `{"blob_bytes": n}`).
    #[schema(value_type = Vec<Vec<Object>>)]
    pub rows: Vec<Vec<serde_json::Value>>,
    /// True when the row cap cut the answer short.
    pub truncated: bool,
    /// Time spent [ms].
    pub elapsed_ms: f64,
}

fn authorize(ctx: AuthContext<'_>) -> Authorization {
    match ctx.action {
        AuthAction::Read { .. } | AuthAction::Select | AuthAction::Recursive => {
            Authorization::Allow
        }
        AuthAction::Function { function_name } => {
            if function_name.eq_ignore_ascii_case("load_extension") {
                Authorization::Deny
            } else {
                Authorization::Allow
            }
        }
        AuthAction::Pragma { pragma_name, .. }
            if DESCRIBE_PRAGMAS
                .iter()
                .any(|p| p.eq_ignore_ascii_case(pragma_name)) =>
        {
            Authorization::Allow
        }
        AuthAction::Pragma {
            pragma_name,
            pragma_value: None,
        } if READ_PRAGMAS
            .iter()
            .any(|p| p.eq_ignore_ascii_case(pragma_name)) =>
        {
            Authorization::Allow
        }
        _ => Authorization::Deny,
    }
}

fn refused(message: impl Into<String>) -> ApiError {
    ApiError::invalid("sql", message)
}

/// Runs one read-only statement on the database at `path`.
pub fn run(
    path: &Path,
    sql: &str,
    max_rows: usize,
    limit: Duration,
) -> Result<SqlAnswer, ApiError> {
    let start = Instant::now();
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| ApiError::Internal(format!("sql console: open: {e}")))?;
    let deadline = start + limit;
    conn.progress_handler(1000, Some(move || Instant::now() > deadline));
    conn.authorizer(Some(authorize));
    let map_err = |e: rusqlite::Error| -> ApiError {
        match e {
            rusqlite::Error::SqliteFailure(f, _)
                if f.code == rusqlite::ErrorCode::OperationInterrupted =>
            {
                refused(format!(
                    "stopped: the statement ran past the time limit of {} ms",
                    limit.as_millis()
                ))
            }
            rusqlite::Error::SqliteFailure(f, Some(m))
                if f.code == rusqlite::ErrorCode::AuthorizationForStatementDenied =>
            {
                refused(format!("refused: only reads are allowed ({m})"))
            }
            other => refused(other.to_string()),
        }
    };
    let mut batch = Batch::new(&conn, sql);
    let mut stmt = batch
        .next()
        .map_err(map_err)?
        .ok_or_else(|| refused("no statement"))?;
    if batch.next().map_err(map_err)?.is_some() {
        return Err(refused("exactly one statement is allowed"));
    }
    if !stmt.readonly() {
        return Err(refused("refused: only read-only statements are allowed"));
    }
    let columns: Vec<String> = stmt.column_names().iter().map(|c| c.to_string()).collect();
    let n = columns.len();
    let mut rows = stmt.raw_query();
    let mut out = Vec::new();
    let mut truncated = false;
    while let Some(row) = rows.next().map_err(map_err)? {
        if out.len() == max_rows {
            truncated = true;
            break;
        }
        let mut values = Vec::with_capacity(n);
        for i in 0..n {
            let v = match row.get_ref(i).map_err(map_err)? {
                ValueRef::Null => serde_json::Value::Null,
                ValueRef::Integer(x) => x.into(),
                ValueRef::Real(x) => serde_json::Number::from_f64(x)
                    .map(serde_json::Value::Number)
                    .unwrap_or(serde_json::Value::Null),
                ValueRef::Text(t) => String::from_utf8_lossy(t).into_owned().into(),
                ValueRef::Blob(b) => serde_json::json!({ "blob_bytes": b.len() }),
            };
            values.push(v);
        }
        out.push(values);
    }
    Ok(SqlAnswer {
        columns,
        rows: out,
        truncated,
        elapsed_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}
