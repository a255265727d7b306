//! The SQL console behind `POST /api/sql`: one read-only statement, run in a child process
//! of its own so that no statement can hurt the coordinator.
//!
//! **Isolation.** The coordinator re-executes its own binary as `server __sql-console`
//! ([`CHILD_ARG`]; [`child_main`]) with the request on stdin, and reads the answer (JSON) on
//! stdout. The child holds one read-only connection and nothing else, so:
//! - the **time limit is hard**: the coordinator SIGKILLs the child at the limit plus
//!   [`KILL_GRACE`] from the request's start (the child's start-up included), even inside a
//!   single long function call (a `LIKE` over a long string,
//!   anything that never returns to SQLite's virtual machine); inside the child a progress
//!   handler stops ordinary statements at the limit with a clear message first;
//! - the **memory ceiling is its connection's**: `sqlite3_hard_heap_limit64`, process-wide in
//!   SQLite, is per connection here (the child has one): past it SQLite answers "out of
//!   memory" ([`Limits::heap_bytes`], 64 MiB by default). The page cache is 8 MiB, temporary
//!   tables and sorts spill to (deleted-on-open) temporary files, every string or blob is at
//!   most [`Limits::max_value_bytes`] (`SQLITE_LIMIT_LENGTH`, 16 MiB: `randomblob(1e9)` or
//!   `printf('%.*c', 999000000, 'x')` fail at once, before any allocation), and the answer at
//!   most [`Limits::max_bytes`] of JSON and [`Limits::max_rows`] rows (`truncated` and
//!   `truncated_by` say when a cap cut it short). The coordinator's own memory holds only the
//!   answer's bytes, read with the same cap.
//! - **concurrency is capped** by [`Console`]: past `--sql-concurrency` statements at once
//!   the answer is 429 with `Retry-After`.
//!
//! **Read-only, defence in depth**, each layer enough on its own for writes:
//! 1. the connection is opened `SQLITE_OPEN_READ_ONLY` (no write reaches the file);
//! 2. an authorizer allows only reads, SELECT, functions (not `load_extension`), recursive
//!    CTEs and pragmas that read (a known list, never with a value): ATTACH, DETACH, every
//!    write, transaction control and schema change are denied while the statement is
//!    prepared (and `SQLITE_LIMIT_ATTACHED` is 0);
//! 3. `sqlite3_stmt_readonly` must say the statement is read-only;
//! 4. exactly one statement: a second one in the text is refused.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{ExitCode, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rusqlite::hooks::{AuthAction, AuthContext, Authorization};
use rusqlite::limits::Limit;
use rusqlite::types::ValueRef;
use rusqlite::{Batch, Connection, OpenFlags};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use utoipa::ToSchema;

use crate::error::ApiError;

/// The first argument that makes the `server` binary run one console statement and exit.
pub const CHILD_ARG: &str = "__sql-console";

/// How long past the time limit the coordinator waits for the child's own answer before it
/// kills it.
pub const KILL_GRACE: Duration = Duration::from_millis(250);

/// Exit status of a child that refused the statement (its stdout is an error body).
const EXIT_REFUSED: u8 = 3;
/// Exit status of a child that could not run at all (its stderr says why).
const EXIT_BROKEN: u8 = 4;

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

/// The limits of one statement.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct Limits {
    /// Most rows answered.
    pub max_rows: usize,
    /// Most bytes of JSON answered (the rows; column names and flags come on top).
    pub max_bytes: usize,
    /// Wall time of the statement [ms].
    pub time_limit_ms: u64,
    /// Longest string or blob (`SQLITE_LIMIT_LENGTH`) [bytes].
    pub max_value_bytes: i32,
    /// SQLite's heap ceiling in the child (`sqlite3_hard_heap_limit64`) [bytes].
    pub heap_bytes: i64,
}

/// Longest string or blob a statement may make or read (`SQLITE_LIMIT_LENGTH`) [bytes]: well
/// above any stored series or snapshot, far below what would strain the child.
pub const MAX_VALUE_BYTES: i32 = 16 << 20;

/// Longest statement text (`SQLITE_LIMIT_SQL_LENGTH`) [bytes].
const MAX_SQL_BYTES: i32 = 100_000;
/// Page cache of the child's connection (`PRAGMA cache_size`, negative: KiB).
const CACHE_KIB: i64 = 8 * 1024;

/// The answer of the console.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SqlAnswer {
    /// Column names.
    pub columns: Vec<String>,
    /// Rows, each a list of JSON values (numbers, strings, null; blobs as `{"blob_bytes": n}`).
    #[schema(value_type = Vec<Vec<Object>>)]
    pub rows: Vec<Vec<serde_json::Value>>,
    /// True when a cap cut the answer short.
    pub truncated: bool,
    /// Which cap: `rows` (the row cap) or `bytes` (the answer's byte cap); null when whole.
    pub truncated_by: Option<String>,
    /// Time spent running the statement [ms].
    pub elapsed_ms: f64,
}

/// What the coordinator sends its child on stdin.
#[derive(Debug, Serialize, Deserialize)]
struct ChildRequest {
    db: PathBuf,
    sql: String,
    limits: Limits,
}

/// Why a statement gave no answer.
#[derive(Debug)]
pub enum Refusal {
    /// The statement is refused or failed (422 naming `sql`).
    Sql(String),
    /// The database cannot be opened (500).
    Broken(String),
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

fn time_limit_message(limit_ms: u64) -> String {
    format!("stopped: the statement ran past the time limit of {limit_ms} ms")
}

/// Opens the child's connection with its limits. Sets the **process-wide** SQLite heap
/// ceiling: call it only in the child.
fn open(path: &Path, limits: &Limits) -> Result<Connection, Refusal> {
    let broken = |e: rusqlite::Error| Refusal::Broken(format!("sql console: open: {e}"));
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(broken)?;
    conn.set_limit(Limit::SQLITE_LIMIT_LENGTH, limits.max_value_bytes);
    conn.set_limit(Limit::SQLITE_LIMIT_SQL_LENGTH, MAX_SQL_BYTES);
    conn.set_limit(Limit::SQLITE_LIMIT_ATTACHED, 0);
    conn.set_limit(Limit::SQLITE_LIMIT_WORKER_THREADS, 0);
    conn.set_limit(Limit::SQLITE_LIMIT_LIKE_PATTERN_LENGTH, 1000);
    conn.set_limit(Limit::SQLITE_LIMIT_VDBE_OP, 1_000_000);
    for pragma in [
        format!("PRAGMA hard_heap_limit = {}", limits.heap_bytes),
        format!("PRAGMA cache_size = -{CACHE_KIB}"),
        "PRAGMA temp_store = FILE".to_string(),
        "PRAGMA query_only = 1".to_string(),
        "PRAGMA trusted_schema = 0".to_string(),
    ] {
        // Some pragmas answer a row (the new value): read and drop it.
        let mut stmt = conn.prepare(&pragma).map_err(broken)?;
        let mut rows = stmt.query([]).map_err(broken)?;
        while rows.next().map_err(broken)?.is_some() {}
    }
    conn.authorizer(Some(authorize));
    Ok(conn)
}

/// The JSON of one value, the way the answer shows it.
fn json_value(v: ValueRef<'_>) -> serde_json::Value {
    match v {
        ValueRef::Null => serde_json::Value::Null,
        ValueRef::Integer(x) => x.into(),
        ValueRef::Real(x) => serde_json::Number::from_f64(x)
            .map(serde_json::Value::Number)
            .unwrap_or(serde_json::Value::Null),
        ValueRef::Text(t) => String::from_utf8_lossy(t).into_owned().into(),
        ValueRef::Blob(b) => serde_json::json!({ "blob_bytes": b.len() }),
    }
}

/// Runs one read-only statement on the database at `path` and writes the answer's JSON.
/// Sets SQLite's process-wide heap ceiling: this is the child's work ([`child_main`]); the
/// coordinator calls [`Console::query`].
pub fn run(path: &Path, sql: &str, limits: &Limits) -> Result<Vec<u8>, Refusal> {
    let start = Instant::now();
    let conn = open(path, limits)?;
    let deadline = start + Duration::from_millis(limits.time_limit_ms);
    conn.progress_handler(1000, Some(move || Instant::now() > deadline));
    let map_err = |e: rusqlite::Error| -> Refusal {
        match e {
            rusqlite::Error::SqliteFailure(f, _)
                if f.code == rusqlite::ErrorCode::OperationInterrupted =>
            {
                Refusal::Sql(time_limit_message(limits.time_limit_ms))
            }
            rusqlite::Error::SqliteFailure(f, Some(m))
                if f.code == rusqlite::ErrorCode::AuthorizationForStatementDenied =>
            {
                Refusal::Sql(format!("refused: only reads are allowed ({m})"))
            }
            rusqlite::Error::SqliteFailure(f, _) if f.code == rusqlite::ErrorCode::TooBig => {
                Refusal::Sql(format!(
                    "string or blob too big: at most {} bytes per value",
                    limits.max_value_bytes
                ))
            }
            rusqlite::Error::SqliteFailure(f, _) if f.code == rusqlite::ErrorCode::OutOfMemory => {
                Refusal::Sql(format!(
                    "out of memory: the console's ceiling is {} MiB",
                    limits.heap_bytes >> 20
                ))
            }
            other => Refusal::Sql(other.to_string()),
        }
    };
    let mut batch = Batch::new(&conn, sql);
    let mut stmt = batch
        .next()
        .map_err(map_err)?
        .ok_or_else(|| Refusal::Sql("no statement".into()))?;
    if batch.next().map_err(map_err)?.is_some() {
        return Err(Refusal::Sql("exactly one statement is allowed".into()));
    }
    if !stmt.readonly() {
        return Err(Refusal::Sql(
            "refused: only read-only statements are allowed".into(),
        ));
    }
    let columns: Vec<String> = stmt.column_names().iter().map(|c| c.to_string()).collect();
    let n = columns.len();
    let mut rows = stmt.raw_query();
    // The rows' JSON, written as they come, within the byte cap.
    let mut body: Vec<u8> = Vec::new();
    let mut count = 0usize;
    let mut truncated_by = None;
    let mut row_json = Vec::new();
    'rows: while let Some(row) = rows.next().map_err(map_err)? {
        if count == limits.max_rows {
            truncated_by = Some("rows");
            break;
        }
        row_json.clear();
        row_json.push(b'[');
        for i in 0..n {
            let v = row.get_ref(i).map_err(map_err)?;
            // A value longer than what is left cannot fit even before escaping.
            if let ValueRef::Text(t) = v {
                if body.len() + row_json.len() + t.len() > limits.max_bytes {
                    truncated_by = Some("bytes");
                    break 'rows;
                }
            }
            if i > 0 {
                row_json.push(b',');
            }
            serde_json::to_writer(&mut row_json, &json_value(v))
                .map_err(|e| Refusal::Broken(e.to_string()))?;
        }
        row_json.push(b']');
        if body.len() + row_json.len() + 1 > limits.max_bytes {
            truncated_by = Some("bytes");
            break;
        }
        if count > 0 {
            body.push(b',');
        }
        body.extend_from_slice(&row_json);
        count += 1;
    }
    let elapsed_ms = start.elapsed().as_secs_f64() * 1e3;
    let mut out = Vec::with_capacity(body.len() + 256);
    out.extend_from_slice(b"{\"columns\":");
    put(&mut out, &columns);
    out.extend_from_slice(b",\"rows\":[");
    out.extend_from_slice(&body);
    out.extend_from_slice(b"],\"truncated\":");
    put(&mut out, &truncated_by.is_some());
    out.extend_from_slice(b",\"truncated_by\":");
    put(&mut out, &truncated_by);
    out.extend_from_slice(b",\"elapsed_ms\":");
    put(&mut out, &elapsed_ms);
    out.push(b'}');
    Ok(out)
}

/// Appends the JSON of `v` (writes into a `Vec` cannot fail, and these values serialise).
fn put<T: Serialize + ?Sized>(out: &mut Vec<u8>, v: &T) {
    let _ = serde_json::to_writer(out, v);
}

/// The executable to run as the console's child: this process's own when it is the `server`
/// binary; otherwise (tests, examples that embed the server) a `server` binary beside it or
/// one folder up (`target/release/deps/..`, `target/release/examples/..`); failing both,
/// this process's own, which must then call [`serve_child_if_asked`] first thing.
pub fn default_exe() -> PathBuf {
    let Ok(exe) = std::env::current_exe() else {
        return PathBuf::from("server");
    };
    if exe.file_stem().is_some_and(|s| s == "server") {
        return exe;
    }
    let mut dir = exe.parent();
    for _ in 0..2 {
        let Some(d) = dir else { break };
        let candidate = d.join("server");
        if candidate.is_file() {
            return candidate;
        }
        dir = d.parent();
    }
    exe
}

/// For programs that embed the server and are their own console child: when the first
/// argument is [`CHILD_ARG`], runs the child and exits the process.
pub fn serve_child_if_asked() {
    if std::env::args_os().nth(1).as_deref() == Some(std::ffi::OsStr::new(CHILD_ARG)) {
        std::process::exit(i32::from(child_code()));
    }
}

/// The child's `main`: reads a [`ChildRequest`] on stdin, runs it, writes the answer (exit
/// 0) or an error body (exit 3) on stdout; exit 4 when the database cannot be opened.
pub fn child_main() -> ExitCode {
    ExitCode::from(child_code())
}

fn child_code() -> u8 {
    let mut input = Vec::new();
    if let Err(e) = std::io::stdin().read_to_end(&mut input) {
        eprintln!("sql console: reading the request: {e}");
        return EXIT_BROKEN;
    }
    let req: ChildRequest = match serde_json::from_slice(&input) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("sql console: not a request: {e}");
            return EXIT_BROKEN;
        }
    };
    drop(input);
    let mut stdout = std::io::stdout().lock();
    match run(&req.db, &req.sql, &req.limits) {
        Ok(answer) => {
            if stdout
                .write_all(&answer)
                .and_then(|_| stdout.flush())
                .is_err()
            {
                return EXIT_BROKEN;
            }
            0
        }
        Err(Refusal::Sql(message)) => {
            let body = serde_json::json!({ "error": message, "field": "sql" });
            let _ = serde_json::to_writer(&mut stdout, &body);
            let _ = stdout.flush();
            EXIT_REFUSED
        }
        Err(Refusal::Broken(message)) => {
            eprintln!("{message}");
            EXIT_BROKEN
        }
    }
}

/// The coordinator's side: spawns one child per statement, at most `concurrency` at once.
pub struct Console {
    exe: PathBuf,
    db: PathBuf,
    permits: Arc<tokio::sync::Semaphore>,
    concurrency: usize,
    limits: Limits,
}

impl Console {
    /// A console over the database at `db`, running `exe __sql-console` for each statement.
    pub fn new(exe: PathBuf, db: PathBuf, concurrency: usize, limits: Limits) -> Console {
        Console {
            exe,
            db,
            permits: Arc::new(tokio::sync::Semaphore::new(concurrency)),
            concurrency,
            limits,
        }
    }

    /// The server's limits (the row cap before a request lowers it).
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Runs one statement with at most `max_rows` rows; answers the JSON of a [`SqlAnswer`].
    pub async fn query(&self, sql: String, max_rows: usize) -> Result<Vec<u8>, ApiError> {
        // The time limit counts from here: starting the child is part of it.
        let limit = Duration::from_millis(self.limits.time_limit_ms);
        let deadline = tokio::time::Instant::now() + limit + KILL_GRACE;
        let Ok(_permit) = self.permits.clone().try_acquire_owned() else {
            return Err(ApiError::TooBusy {
                message: format!(
                    "the SQL console runs at most {} statements at once; retry shortly",
                    self.concurrency
                ),
                retry_after_s: 1,
            });
        };
        let limits = Limits {
            max_rows: max_rows.min(self.limits.max_rows),
            ..self.limits
        };
        let request = serde_json::to_vec(&ChildRequest {
            db: self.db.clone(),
            sql,
            limits,
        })
        .map_err(|e| ApiError::Internal(e.to_string()))?;
        let mut child = tokio::process::Command::new(&self.exe)
            .arg(CHILD_ARG)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .map_err(|e| {
                ApiError::Internal(format!(
                    "sql console: cannot start {}: {e}",
                    self.exe.display()
                ))
            })?;
        let (Some(mut stdin), Some(stdout), Some(stderr)) =
            (child.stdin.take(), child.stdout.take(), child.stderr.take())
        else {
            return Err(ApiError::Internal("sql console: no pipes".into()));
        };
        // The rows within the cap, plus the column names and flags.
        let cap = (limits.max_bytes + (1 << 20)) as u64;
        let work = async {
            stdin.write_all(&request).await?;
            drop(stdin);
            let mut out = Vec::new();
            let mut err = Vec::new();
            let (mut stdout, mut stderr) = (stdout.take(cap + 1), stderr.take(64 << 10));
            let (a, b) = tokio::join!(stdout.read_to_end(&mut out), stderr.read_to_end(&mut err));
            a?;
            b?;
            let status = child.wait().await?;
            Ok::<_, std::io::Error>((status, out, err))
        };
        let outcome = tokio::time::timeout_at(deadline, work).await;
        let (status, out, err) = match outcome {
            Err(_) => {
                // Dropping the future drops the child: kill_on_drop SIGKILLs it.
                return Err(ApiError::invalid(
                    "sql",
                    time_limit_message(limits.time_limit_ms),
                ));
            }
            Ok(Err(e)) => return Err(ApiError::Internal(format!("sql console: {e}"))),
            Ok(Ok(done)) => done,
        };
        if out.len() as u64 > cap {
            return Err(ApiError::Internal(
                "sql console: the answer exceeded its cap".into(),
            ));
        }
        match status.code() {
            Some(0) => Ok(out),
            Some(c) if c == i32::from(EXIT_REFUSED) => {
                let body: serde_json::Value = serde_json::from_slice(&out)
                    .map_err(|e| ApiError::Internal(format!("sql console: {e}")))?;
                let message = body["error"].as_str().unwrap_or("refused").to_string();
                Err(ApiError::invalid("sql", message))
            }
            _ => {
                let why = String::from_utf8_lossy(&err);
                // A child that ran out of memory outside SQLite aborts (SIGABRT).
                #[cfg(unix)]
                if std::os::unix::process::ExitStatusExt::signal(&status) == Some(6) {
                    return Err(ApiError::invalid(
                        "sql",
                        format!(
                            "the statement ran out of the console's memory ceiling of {} MiB",
                            limits.heap_bytes >> 20
                        ),
                    ));
                }
                Err(ApiError::Internal(format!(
                    "sql console: child {status}: {}",
                    why.trim()
                )))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_answer_is_the_documented_json() {
        let dir = std::env::temp_dir().join(format!("sql-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("t.sqlite");
        {
            let c = Connection::open(&db).unwrap();
            c.execute_batch(
                "CREATE TABLE t (x, y); INSERT INTO t VALUES (1, 'a\"b'), (2.5, NULL), (3, x'0102');",
            )
            .unwrap();
        }
        let limits = Limits {
            max_rows: 2,
            max_bytes: 1 << 20,
            time_limit_ms: 2000,
            max_value_bytes: 1 << 20,
            heap_bytes: 256 << 20,
        };
        let out = run(&db, "SELECT x, y FROM t ORDER BY rowid", &limits)
            .unwrap_or_else(|_| panic!("runs"));
        let a: SqlAnswer = serde_json::from_slice(&out).unwrap();
        assert_eq!(a.columns, ["x", "y"]);
        assert_eq!(
            a.rows,
            vec![
                vec![serde_json::json!(1), serde_json::json!("a\"b")],
                vec![serde_json::json!(2.5), serde_json::Value::Null]
            ]
        );
        assert!(a.truncated);
        assert_eq!(a.truncated_by.as_deref(), Some("rows"));
        // A byte cap of 12 bytes holds the first row ([1,"a\"b"] is 10 bytes) only.
        let out = run(
            &db,
            "SELECT x, y FROM t",
            &Limits {
                max_rows: 10,
                max_bytes: 12,
                ..limits
            },
        )
        .unwrap_or_else(|_| panic!("runs"));
        let a: SqlAnswer = serde_json::from_slice(&out).unwrap();
        assert_eq!(
            (a.rows.len(), a.truncated_by.as_deref()),
            (1, Some("bytes"))
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
