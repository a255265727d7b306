//! The SQL console cannot hurt the coordinator: the hostile statements, four at once,
//! each answer a 422 naming `sql` within the time limit + 0.5 s while the coordinator's peak
//! resident memory stays under 300 MB; the concurrency cap answers 429 with Retry-After; the
//! answer's bytes are capped; the console needs the token when the server has one.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::{json, Value};
use tests::{Server, TempDir};

/// One statement posted with the server's token: status, body, answer time, Retry-After.
fn post_sql(server: &Server, sql: &str) -> Result<(u16, Value, Duration, Option<String>)> {
    let start = Instant::now();
    let resp = server
        .client()
        .post(format!("{}/api/sql", server.url))
        .bearer_auth(server.token.as_deref().unwrap_or(""))
        .json(&json!({ "sql": sql }))
        .send()?;
    let status = resp.status().as_u16();
    let retry = resp
        .headers()
        .get("retry-after")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let body: Value = serde_json::from_str(&resp.text()?).unwrap_or(Value::Null);
    Ok((status, body, start.elapsed(), retry))
}

/// What a hostile statement must answer.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// 422 naming `sql` (too big, out of memory, past the time limit).
    Refused,
    /// 200 with one NULL: SQLite's printf answers NULL past SQLITE_LIMIT_LENGTH.
    Null,
}

/// The table, and a statement that spends its time inside one function call (a
/// naive substring search: 16 M positions x 100 kB compared).
const HOSTILE: &[(&str, &str, Expect)] = &[
    (
        "printf of 999 MB",
        "SELECT length(printf('%.*c', 999000000, 'x'))",
        Expect::Null,
    ),
    (
        "randomblob of 1 GB",
        "SELECT randomblob(1e9)",
        Expect::Refused,
    ),
    (
        "a recursive CTE doubling a 1 MB zeroblob",
        "WITH RECURSIVE d(b, n) AS (SELECT zeroblob(1000000), 0 UNION ALL \
         SELECT b || b, n + 1 FROM d WHERE n < 40) SELECT n, length(b) FROM d",
        Expect::Refused,
    ),
    (
        "a 300 MB answer",
        "SELECT printf('%.*c', 300000000, 'x')",
        Expect::Null,
    ),
    (
        "one long instr call",
        "SELECT instr(printf('%.*c', 16000000, 'a'), printf('%.*c', 100000, 'a') || 'b')",
        Expect::Refused,
    ),
    (
        "a runaway recursive count",
        "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) SELECT COUNT(*) FROM c",
        Expect::Refused,
    ),
];

#[test]
fn hostile_statements_four_at_once_answer_in_time_and_leave_the_coordinator_small() -> Result<()> {
    let dir = TempDir::new("sql-hostile");
    let limit = Duration::from_secs(1);
    let server = Server::start(&dir, &["--token", "t0k", "--sql-time-limit-s", "1"])?;
    let mut failures = Vec::new();
    for &(name, sql, expect) in HOSTILE {
        let answers: Vec<_> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4).map(|_| s.spawn(|| post_sql(&server, sql))).collect();
            handles.into_iter().map(|h| h.join()).collect()
        });
        for a in answers {
            let (status, body, took, _) = a.map_err(|_| anyhow::anyhow!("thread panicked"))??;
            eprintln!("{name}: {status} in {took:?}: {body}");
            let as_expected = match expect {
                Expect::Refused => status == 422 && body["field"] == "sql",
                Expect::Null => status == 200 && body["rows"] == json!([[null]]),
            };
            if !as_expected || took > limit + Duration::from_millis(500) {
                failures.push(format!("{name}: {status} in {took:?}: {body}"));
            }
        }
    }
    let peak = server.proc_status_bytes("VmHWM")?;
    eprintln!("coordinator peak RSS: {:.1} MB", peak as f64 / 1e6);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(peak < 300_000_000, "peak RSS {peak} bytes");
    // The server still answers, and an ordinary query works.
    assert_eq!(server.sql_i64("SELECT 6 * 7")?, 42);
    Ok(())
}

#[test]
fn the_console_caps_concurrency_bytes_and_needs_the_token() -> Result<()> {
    let dir = TempDir::new("sql-caps");
    let server = Server::start(
        &dir,
        &[
            "--token",
            "t0k",
            "--sql-time-limit-s",
            "1.5",
            "--sql-concurrency",
            "2",
            "--sql-max-mib",
            "1",
        ],
    )?;
    let runaway = HOSTILE[5].1;
    std::thread::scope(|s| -> Result<()> {
        let slow: Vec<_> = (0..2)
            .map(|_| s.spawn(|| post_sql(&server, runaway)))
            .collect();
        std::thread::sleep(Duration::from_millis(500));
        let (status, body, took, retry) = post_sql(&server, "SELECT 1")?;
        assert_eq!(status, 429, "{body}");
        assert_eq!(retry.as_deref(), Some("1"));
        assert!(took < Duration::from_millis(300), "429 after {took:?}");
        for h in slow {
            let (status, body, ..) = h.join().map_err(|_| anyhow::anyhow!("panicked"))??;
            assert_eq!(status, 422, "{body}");
            assert!(body["error"].as_str().unwrap_or("").contains("time limit"));
        }
        Ok(())
    })?;
    // Free again.
    assert_eq!(server.sql_i64("SELECT 1")?, 1);

    // 5,000 rows of about 1 kB: cut at the 1 MiB byte cap.
    let (status, body, ..) = post_sql(
        &server,
        "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c LIMIT 5000) \
         SELECT x, printf('%.*c', 1000, 'y') FROM c",
    )?;
    assert_eq!(status, 200, "{body}");
    let rows = body["rows"].as_array().map_or(0, Vec::len);
    let bytes = body["rows"].to_string().len();
    assert_eq!(body["truncated_by"], "bytes");
    assert_eq!(body["truncated"], true);
    assert!(
        (900..1100).contains(&rows) && bytes <= 1 << 20,
        "{rows} rows, {bytes} bytes"
    );

    // The token: none or a wrong one is 401; the scheme's case does not matter.
    let url = format!("{}/api/sql", server.url);
    let q = json!({"sql": "SELECT 1"});
    let none = server.client().post(&url).json(&q).send()?;
    assert_eq!(none.status().as_u16(), 401);
    for (header, status) in [
        ("Bearer wrong", 401),
        ("Bearer t0k0", 401),
        ("bearer t0k", 200),
        ("BEARER t0k", 200),
        ("Bearer t0k", 200),
    ] {
        let a = server
            .client()
            .post(&url)
            .header("authorization", header)
            .json(&q)
            .send()?;
        assert_eq!(a.status().as_u16(), status, "{header}");
    }
    Ok(())
}

#[test]
fn the_documented_body_limit_is_the_one_enforced() -> Result<()> {
    let dir = TempDir::new("body-limit");
    let server = Server::start(&dir, &[])?;
    // 1 MiB + 64 KiB: over the 1 MiB of JSON requests, under axum's own default of 2 MB
    // (which applied before). The excess is small enough to sit in the socket buffers, so the
    // client finishes its upload and reads the 413 (a client that keeps writing far past the
    // limit may see the connection closed instead).
    let sql = format!("SELECT '{}'", "x".repeat((1 << 20) + (64 << 10)));
    let big = serde_json::to_vec(&json!({ "sql": sql }))?;
    for path in [
        "/api/sql",
        "/api/sweeps",
        "/api/sweeps/estimate",
        "/api/jobs/claim",
    ] {
        let a = server.post_raw(path, "application/json", big.clone())?;
        assert_eq!(a.status, 413, "{path}: {}", a.body);
        assert_eq!(a.field(), "body");
        assert!(
            a.body["error"].as_str().unwrap_or("").contains("1 MiB"),
            "{}",
            a.body
        );
    }
    // Just under 1 MiB is read (and refused for what it says, not for its size).
    let sql = format!("SELECT '{}'", "x".repeat(1_000_000));
    let a = server.post("/api/sql", &json!({ "sql": sql }))?;
    assert_eq!((a.status, a.field()), (422, "sql"), "{}", a.body);
    // Completions carry results: this is within their 64 MiB (refused for the job, not the size).
    let a = server.post_raw("/api/jobs/1/complete", "application/json", big)?;
    assert_ne!(a.status, 413, "{}", a.body);
    Ok(())
}
