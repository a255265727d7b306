//! The SQL console refuses writes, ATTACH, pragma writes, extensions and second statements,
//! stops a runaway query within its time limit, and caps rows.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::json;
use tests::{tiny_scene, Server, TempDir};

#[test]
fn the_sql_console_is_read_only_bounded_and_single_statement() -> Result<()> {
    let dir = TempDir::new("sql");
    let server = Server::start(&dir, &["--sql-time-limit-s", "0.5"])?;
    server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    let count = |table: &str| server.sql_i64(&format!("SELECT COUNT(*) FROM {table}"));
    let (sweeps, jobs) = (count("sweeps")?, count("jobs")?);
    let attach_target = dir.join("other.sqlite");
    let refused = [
        "INSERT INTO sweeps (id, name, definition, state, uplift_tests, reused, grain_steps, core_seconds, created_ms) VALUES ('x', 'x', '{}', 'active', 0, 0, 0, 0, 0)".to_string(),
        "UPDATE jobs SET state = 'done'".into(),
        "DELETE FROM jobs".into(),
        "DROP TABLE jobs".into(),
        "CREATE TABLE t (x)".into(),
        format!("ATTACH DATABASE '{}' AS other", attach_target.display()),
        "PRAGMA user_version = 7".into(),
        "PRAGMA journal_mode = DELETE".into(),
        "PRAGMA writable_schema".into(),
        "SELECT load_extension('/tmp/x.so')".into(),
        "SELECT 1; DELETE FROM jobs".into(),
        "SELECT 1; SELECT 2".into(),
        "BEGIN IMMEDIATE".into(),
        "VACUUM".into(),
        "REINDEX".into(),
        "WITH x AS (SELECT 1) DELETE FROM jobs".into(),
    ];
    for sql in &refused {
        let a = server.post("/api/sql", &json!({ "sql": sql }))?;
        assert!(
            (400..500).contains(&a.status),
            "{sql}: {} {}",
            a.status,
            a.body
        );
        assert_eq!(a.field(), "sql", "{sql}: {}", a.body);
    }
    assert!(!attach_target.exists(), "ATTACH created a file");

    // A runaway recursive query is stopped within the time limit.
    let start = Instant::now();
    let a = server.post(
        "/api/sql",
        &json!({"sql":
        "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) SELECT COUNT(*) FROM c"}),
    )?;
    let took = start.elapsed();
    assert_eq!(a.status, 422, "{}", a.body);
    assert!(
        a.body["error"].as_str().unwrap().contains("time limit"),
        "{}",
        a.body
    );
    assert!(took < Duration::from_secs(3), "stopped after {took:?}");

    // Rows are capped; reads and read pragmas work; nothing changed.
    let a = server.post("/api/sql", &json!({"sql":
        "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c LIMIT 20000) SELECT x FROM c"}))?;
    assert_eq!(a.body["rows"].as_array().unwrap().len(), 10_000);
    assert_eq!(a.body["truncated"], true);
    let a = server.post(
        "/api/sql",
        &json!({"sql": "SELECT 1 AS one;  -- trailing comment", "max_rows": 5}),
    )?;
    assert_eq!(
        (a.status, a.body["columns"][0].as_str()),
        (200, Some("one")),
        "{}",
        a.body
    );
    let cols = server.sql("PRAGMA table_info(runs)")?;
    assert!(cols.iter().any(|c| c[1] == "f0"));
    assert_eq!(server.sql_i64("PRAGMA user_version")?, 0);
    assert_eq!((count("sweeps")?, count("jobs")?), (sweeps, jobs));
    Ok(())
}
