//! No panic is reachable from a number: every endpoint that reads one, and every flag of the
//! two binaries, is given extreme values (1e20, -1e20, 1e308, 2^63, 0, negative) and answers a
//! 4xx naming the field (or does what the document says, e.g. a claim's wait is capped),
//! never a closed connection or a 5xx; each binary refuses a bad flag with one line and exit
//! status 2, never a backtrace. The server process stays up throughout and logs no panic.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::{json, Value};
use tests::{bin, tiny_scene, Server, TempDir};

/// One request with a number in it and what it must answer.
struct Case {
    what: String,
    method: &'static str,
    path: String,
    body: String,
    /// Acceptable statuses.
    statuses: &'static [u16],
    /// The field an error must name ("" for a success).
    field: &'static str,
}

fn case(
    what: impl Into<String>,
    method: &'static str,
    path: impl Into<String>,
    body: impl Into<String>,
    statuses: &'static [u16],
    field: &'static str,
) -> Case {
    Case {
        what: what.into(),
        method,
        path: path.into(),
        body: body.into(),
        statuses,
        field,
    }
}

#[test]
fn every_number_of_every_endpoint_is_validated_without_a_panic() -> Result<()> {
    let dir = TempDir::new("numbers");
    let server = Server::start(
        &dir,
        &[
            "--token",
            "n",
            "--max-claim-wait-s",
            "0.3",
            "--max-jobs",
            "1000",
        ],
    )?;
    let sweep = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    let sweep_id = sweep["id"].as_str().unwrap_or_default().to_string();
    let def = |patch: Value| {
        let mut d = json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}});
        for (k, v) in patch.as_object().into_iter().flatten() {
            d[k] = v.clone();
        }
        d.to_string()
    };
    let scene = |field: &str, v: &str| {
        let mut s = tiny_scene().to_string();
        s.pop();
        format!(r#"{{"scene": {s}, "{field}": {v}}}, "grid": {{"v_inf": [1]}}}}"#)
    };
    let mut cases = Vec::new();
    for path in ["/api/sweeps", "/api/sweeps/estimate"] {
        // Out of range on its own: the value is named. Zero and a denormal are refused for
        // what they do to the scene (no stop, too many steps): the scene field is named.
        for (v, field) in [
            ("1e20", "grid.v_inf[0]"),
            ("-1e20", "grid.v_inf[0]"),
            ("1e308", "grid.v_inf[0]"),
            ("0", "scene.stop_time"),
            ("-0.0", "scene.stop_time"),
            ("1e-320", "scene.stop_displacement"),
        ] {
            cases.push(case(
                format!("{path} grid v_inf {v}"),
                "POST",
                path,
                format!(
                    r#"{{"scene": {}, "grid": {{"v_inf": [{v}]}}}}"#,
                    tiny_scene()
                ),
                &[422],
                field,
            ));
        }
        for field in [
            "plate_width",
            "depth_ratio",
            "width_ratio",
            "youngs_modulus",
            "tau",
        ] {
            for v in ["1e20", "1e308", "-1e20"] {
                cases.push(case(
                    format!("{path} scene.{field} {v}"),
                    "POST",
                    path,
                    scene(field, v),
                    &[422],
                    "",
                ));
            }
        }
        for v in ["1e20", "4294967296", "-1", "1.5"] {
            cases.push(case(
                format!("{path} realizations {v}"),
                "POST",
                path,
                def(json!({})).replacen('{', &format!("{{\"realizations\": {v}, "), 1),
                &[400],
                "realizations",
            ));
        }
        cases.push(case(
            format!("{path} seed at u64::MAX with 2 realizations"),
            "POST",
            path,
            def(
                json!({"scene": {"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                "stop_displacement": 0.5, "youngs_modulus": 1000,
                "seed": u64::MAX}, "realizations": 2}),
            ),
            &[422],
            "scene.seed",
        ));
        cases.push(case(
            format!("{path} seed 1e20"),
            "POST",
            path,
            scene("seed", "1e20"),
            &[400],
            "scene.seed",
        ));
    }
    // The SQL console's row cap.
    for (v, status, field) in [
        ("0", 422, "max_rows"),
        ("-1", 422, "max_rows"),
        ("1e20", 400, "max_rows"),
        ("9223372036854775807", 200, ""),
    ] {
        let statuses: &'static [u16] = if status == 200 {
            &[200]
        } else if status == 400 {
            &[400]
        } else {
            &[422]
        };
        cases.push(case(
            format!("sql max_rows {v}"),
            "POST",
            "/api/sql",
            format!(r#"{{"sql": "SELECT 1", "max_rows": {v}}}"#),
            statuses,
            field,
        ));
    }
    // Claims: the wait is capped at --max-claim-wait-s (the document says so); the deadline
    // numbers are checked.
    for v in ["1e20", "1e308", "0"] {
        cases.push(case(
            format!("claim wait_s {v}"),
            "POST",
            "/api/jobs/claim",
            format!(r#"{{"worker": "w", "wait_s": {v}, "seconds_left": 0}}"#),
            &[204],
            "",
        ));
    }
    for (body, field) in [
        (r#"{"worker": "w", "wait_s": -1}"#, "wait_s"),
        (r#"{"worker": "w", "wait_s": -1e20}"#, "wait_s"),
        (r#"{"worker": "w", "seconds_left": -1}"#, "seconds_left"),
        (
            r#"{"worker": "w", "seconds_left": 1, "grain_steps_per_s": 0}"#,
            "grain_steps_per_s",
        ),
        (
            r#"{"worker": "w", "seconds_left": 1, "grain_steps_per_s": -1e308}"#,
            "grain_steps_per_s",
        ),
    ] {
        cases.push(case(
            format!("claim {body}"),
            "POST",
            "/api/jobs/claim",
            body,
            &[422],
            field,
        ));
    }
    cases.push(case(
        "claim seconds_left 1e308 at 1e308 grain-steps/s",
        "POST",
        "/api/jobs/claim",
        r#"{"worker": "w", "wait_s": 0, "seconds_left": 1e308, "grain_steps_per_s": 1e308}"#,
        &[200, 204],
        "",
    ));
    // Heartbeat, complete, fail: tokens, progress, ids.
    for (path, body, statuses, field) in [
        (
            "/api/jobs/1/heartbeat",
            r#"{"token": 1e20, "progress": 0.5}"#,
            &[400][..],
            "token",
        ),
        (
            "/api/jobs/1/heartbeat",
            r#"{"token": 1, "progress": 1e20}"#,
            &[422],
            "progress",
        ),
        (
            "/api/jobs/1/heartbeat",
            r#"{"token": 1, "progress": -1}"#,
            &[422],
            "progress",
        ),
        (
            "/api/jobs/1/heartbeat",
            r#"{"token": -9223372036854775808, "progress": 0.5}"#,
            &[409],
            "token",
        ),
        (
            "/api/jobs/99999999999999999999/heartbeat",
            r#"{"token": 1, "progress": 0.5}"#,
            &[400],
            "id",
        ),
        (
            "/api/jobs/0/heartbeat",
            r#"{"token": 1, "progress": 0.5}"#,
            &[400],
            "id",
        ),
        (
            "/api/jobs/-5/heartbeat",
            r#"{"token": 1, "progress": 0.5}"#,
            &[400],
            "id",
        ),
        (
            "/api/jobs/1/complete",
            r#"{"token": 1e30}"#,
            &[400],
            "token",
        ),
        (
            "/api/jobs/1/complete",
            r#"{"token": 9223372036854775808}"#,
            &[400],
            "token",
        ),
        (
            "/api/jobs/9223372036854775807/complete",
            r#"{"token": 1}"#,
            &[404],
            "id",
        ),
        (
            "/api/jobs/1/fail",
            r#"{"token": -1e20, "error": "x"}"#,
            &[400],
            "token",
        ),
        (
            "/api/jobs/1/fail",
            r#"{"token": 1.5, "error": "x"}"#,
            &[400],
            "token",
        ),
    ] {
        cases.push(case(
            format!("{path} {body}"),
            "POST",
            path,
            body,
            statuses,
            field,
        ));
    }
    for path in [
        "/api/runs/0",
        "/api/runs/-1",
        "/api/runs/9223372036854775808",
        "/api/runs/1e20/series",
        "/api/runs/NaN/snapshot",
    ] {
        cases.push(case(path, "GET", path, "", &[400], "id"));
    }
    cases.push(case(
        "largest run id",
        "GET",
        "/api/runs/9223372036854775807",
        "",
        &[404],
        "id",
    ));
    for path in [
        format!("/api/sweeps/{sweep_id}x"),
        "/api/sweeps/1e20".to_string(),
        "/api/sweeps/1e20/fits".to_string(),
    ] {
        cases.push(case(path.clone(), "GET", path, "", &[400], "id"));
    }

    let mut failures = Vec::new();
    for c in &cases {
        let url = format!("{}{}", server.url, c.path);
        let req = match c.method {
            "GET" => server.client().get(&url),
            _ => server
                .client()
                .post(&url)
                .header("content-type", "application/json")
                .body(c.body.clone()),
        };
        let start = Instant::now();
        let resp = match req.bearer_auth("n").send() {
            Ok(r) => r,
            Err(e) => {
                failures.push(format!("{}: no answer ({e})", c.what));
                continue;
            }
        };
        let took = start.elapsed();
        let status = resp.status().as_u16();
        let body: Value =
            serde_json::from_str(&resp.text().unwrap_or_default()).unwrap_or(Value::Null);
        let field = body["field"].as_str().unwrap_or("");
        let field_ok = if c.field.is_empty() {
            status < 300 || !field.is_empty()
        } else {
            field == c.field
        };
        if !c.statuses.contains(&status) || !field_ok || took > Duration::from_secs(5) {
            failures.push(format!(
                "{}: expected {:?} {:?}, got {status} {body} in {took:?}",
                c.what, c.statuses, c.field
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases wrong:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    assert!(cases.len() >= 80, "{} cases", cases.len());
    let log = std::fs::read_to_string(&server.log)?;
    assert!(!log.contains("panicked"), "{log}");
    assert_eq!(server.get("/healthz")?.status, 200);
    Ok(())
}

/// Runs `binary ARGS` (killed after 10 s if it starts instead of refusing) and returns its
/// exit code and stderr.
fn refused(binary: &str, args: &[&str]) -> Result<(Option<i32>, String)> {
    let mut child = Command::new(bin(binary))
        .args(args)
        .env_remove("SWEEP_TOKEN")
        .env("RUST_BACKTRACE", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break Some(s);
        }
        if start.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        std::io::Read::read_to_string(&mut e, &mut err)?;
    }
    Ok((status.and_then(|s| s.code()), err))
}

#[test]
fn every_numeric_flag_is_a_one_line_error_not_a_panic() -> Result<()> {
    let dir = TempDir::new("numbers-cli");
    let db = dir.join("db.sqlite");
    let db = db.to_string_lossy();
    let mut failures = Vec::new();
    // Each flag with values it must refuse (a rate of 1e20 grain-steps/s is absurd but a
    // number; a duration of 1e20 s is refused, beyond a year).
    let counts: &[&str] = &["-1", "0", "nan", "1e20", "99999999999999999999999"];
    let durations: &[&str] = &["-1", "0", "nan", "1e20", "1e400", "inf"];
    let rates: &[&str] = &["-1", "0", "nan", "1e400", "inf", "-1e308"];
    let server_flags: &[(&str, &[&str])] = &[
        ("--lease-s", durations),
        ("--max-claim-wait-s", durations),
        ("--sql-time-limit-s", durations),
        ("--max-attempts", counts),
        ("--max-jobs", counts),
        ("--grain-steps-per-core-second", rates),
        ("--sql-max-rows", counts),
        ("--sql-max-mib", counts),
        ("--sql-memory-mib", counts),
        ("--sql-concurrency", counts),
        (
            "--local-workers",
            &["-1", "nan", "1e20", "99999999999999999999999"],
        ),
    ];
    for (flag, values) in server_flags {
        for v in *values {
            let (code, err) =
                refused("server", &["--db", &db, "--listen", "127.0.0.1:0", flag, v])?;
            let lines = err.trim().lines().count();
            if code != Some(2) || lines > 3 || err.contains("panicked") {
                failures.push(format!("server {flag} {v}: exit {code:?}: {err}"));
            }
        }
    }
    let worker_flags: &[(&str, &[&str])] = &[
        ("--slots", &["-1", "nan", "1e20", "99999999999999999999999"]),
        (
            "--threads",
            &["-1", "nan", "1e20", "99999999999999999999999"],
        ),
        ("--grace-s", &["-1", "nan", "1e20", "1e400", "inf"]),
        ("--exit-when-idle", &["-1", "nan", "1e20", "1e400", "inf"]),
        ("--drain-before", &["-1", "nan", "1e20", "1e400", "inf"]),
        ("--rate", rates),
        (
            "--deadline",
            &["-1", "nan", "1e20", "+1e20", "+-1", "1e400", "+inf"],
        ),
    ];
    for (flag, values) in worker_flags {
        for v in *values {
            let (code, err) = refused("worker", &["--server", "http://127.0.0.1:9", flag, v])?;
            let lines = err.trim().lines().count();
            if code != Some(2) || lines > 3 || err.contains("panicked") {
                failures.push(format!("worker {flag} {v}: exit {code:?}: {err}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    Ok(())
}
