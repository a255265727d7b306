//! Protocol versions: a worker of the previous version (recorded request bodies, no version
//! header) keeps working with this coordinator; a worker older than the coordinator accepts
//! is refused with 426; a worker facing a coordinator it cannot talk to stops with one line
//! and a non-zero exit, and one facing an older compatible coordinator keeps working.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{bin, tiny_scene, wait_for, Server, TempDir};

/// A recorded request body of protocol version 1 (tests/fixtures/protocol-v1/).
fn recorded(name: &str) -> Result<Value> {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/protocol-v1/{name}"));
    let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
    Ok(serde_json::from_str(&text)?)
}

/// POSTs `body` to `path` as a version-1 worker does (no version header, or `version`);
/// answers the status, the coordinator's version headers and the JSON body.
fn post_v(
    server: &Server,
    path: &str,
    body: &Value,
    version: Option<&str>,
) -> Result<(u16, (String, String), Value)> {
    let mut req = server
        .client()
        .post(format!("{}{path}", server.url))
        .json(body);
    if let Some(v) = version {
        req = req.header("x-sweep-protocol", v);
    }
    let r = req.send()?;
    let header = |name: &str| {
        r.headers()
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string()
    };
    let versions = (
        header("x-sweep-protocol"),
        header("x-sweep-protocol-oldest"),
    );
    let status = r.status().as_u16();
    let text = r.text()?;
    Ok((
        status,
        versions,
        serde_json::from_str(&text).unwrap_or(Value::Null),
    ))
}

/// POSTs the recorded body `fixture` to `/api/jobs/{id}/{action}` for the claimed `job`, as
/// a version-1 worker does: the claim's token filled in, and `field` set when given.
fn recorded_on(
    server: &Server,
    job: &Value,
    action: &str,
    fixture: &str,
    field: Option<(&str, Value)>,
) -> Result<(u16, Value)> {
    let mut body = recorded(fixture)?;
    body["token"] = job["token"].clone();
    if let Some((name, value)) = field {
        body[name] = value;
    }
    let path = format!("/api/jobs/{}/{action}", job["id"]);
    let (status, _, answer) = post_v(server, &path, &body, None)?;
    Ok((status, answer))
}

#[test]
fn a_worker_of_the_previous_version_runs_jobs_with_its_recorded_bodies() -> Result<()> {
    let dir = TempDir::new("protocol-v1");
    let server = Server::start(&dir, &[])?;
    let created = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0, 2.0]}}))?;
    let id = created["id"].as_str().context("id")?.to_string();

    // The packing job: claim, heartbeat, upload, complete.
    let (status, versions, job) =
        post_v(&server, "/api/jobs/claim", &recorded("claim.json")?, None)?;
    assert_eq!(status, 200, "{job}");
    assert_eq!(
        versions,
        ("2".to_string(), "1".to_string()),
        "the coordinator's versions"
    );
    assert_eq!(job["kind"], "packing");
    let (status, body) = recorded_on(&server, &job, "heartbeat", "heartbeat.json", None)?;
    assert_eq!(status, 200, "{body}");
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing = dem::packing::prepare(&params, &dem::Control::none())?;
    let hash = job["packing_hash"].as_str().context("hash")?;
    let put = server.put_bytes(&format!("/api/packings/{hash}"), packing.to_bytes())?;
    assert_eq!(put.status, 204, "{:?}", put.body);
    let (status, body) = recorded_on(&server, &job, "complete", "complete-packing.json", None)?;
    assert_eq!(
        (status, body["status"].as_str()),
        (200, Some("accepted")),
        "{body}"
    );

    // One uplift test run and completed with the recorded body; the other handed back.
    let (status, _, first) = post_v(&server, "/api/jobs/claim", &recorded("claim.json")?, None)?;
    assert_eq!(
        (status, first["kind"].as_str()),
        (200, Some("uplift")),
        "{first}"
    );
    let scene: dem::Scene = serde_json::from_value(first["payload"].clone())?;
    let result = dem::uplift::run(&scene, &packing, &dem::Control::none())?;
    let sent = ("result", serde_json::to_value(&result)?);
    let (status, body) = recorded_on(
        &server,
        &first,
        "complete",
        "complete-uplift.json",
        Some(sent),
    )?;
    assert_eq!(
        (status, body["status"].as_str()),
        (200, Some("accepted")),
        "{body}"
    );
    let mut claim = recorded("claim.json")?;
    claim["request_id"] = json!("v1-worker-2");
    let (status, _, second) = post_v(&server, "/api/jobs/claim", &claim, None)?;
    assert_eq!(status, 200, "{second}");
    let (status, body) = recorded_on(&server, &second, "fail", "fail.json", None)?;
    assert_eq!(status, 200, "{body}");
    let stored = server.sql(&format!(
        "SELECT f0 FROM runs WHERE sweep_id = '{id}' AND v_inf = {}",
        scene.v_inf
    ))?;
    assert_eq!(stored.len(), 1);
    assert_eq!(
        stored[0][0].as_f64(),
        Some(result.f0),
        "the stored F0 is the one sent"
    );
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM jobs WHERE kind = 'uplift' AND state = 'queued'")?,
        1,
        "the handed-back test is queued again"
    );

    // A worker that says it is older than the coordinator accepts is refused, naming the
    // header; an unreadable version is a 400.
    let (status, versions, body) = post_v(
        &server,
        "/api/jobs/claim",
        &recorded("claim.json")?,
        Some("0"),
    )?;
    assert_eq!(status, 426, "{body}");
    assert_eq!(body["field"], "x-sweep-protocol", "{body}");
    assert_eq!(versions.0, "2");
    let (status, _, body) = post_v(
        &server,
        "/api/jobs/claim",
        &recorded("claim.json")?,
        Some("two"),
    )?;
    assert_eq!(
        (status, body["field"].as_str()),
        (400, Some("x-sweep-protocol")),
        "{body}"
    );
    Ok(())
}

/// A stand-in coordinator on loopback that answers every request `204 No Content` with
/// `headers` (none: a coordinator of version 1). Returns its URL and the request count.
fn stub_coordinator(
    headers: &'static str,
) -> Result<(String, std::sync::Arc<std::sync::atomic::AtomicUsize>)> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let url = format!("http://{}", listener.local_addr()?);
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let counter = seen.clone();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let counter = counter.clone();
            std::thread::spawn(move || {
                let Ok(read) = stream.try_clone() else { return };
                let mut reader = BufReader::new(read);
                loop {
                    // Read one request's head and body (its content-length).
                    let mut length = 0usize;
                    let mut line = String::new();
                    loop {
                        line.clear();
                        if reader.read_line(&mut line).unwrap_or(0) == 0 {
                            return;
                        }
                        let l = line.trim_end();
                        if l.is_empty() {
                            break;
                        }
                        if let Some(v) = l.to_ascii_lowercase().strip_prefix("content-length:") {
                            length = v.trim().parse().unwrap_or(0);
                        }
                    }
                    let mut body = vec![0u8; length];
                    if std::io::Read::read_exact(&mut reader, &mut body).is_err() {
                        return;
                    }
                    counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    std::thread::sleep(Duration::from_millis(50));
                    let answer =
                        format!("HTTP/1.1 204 No Content\r\n{headers}content-length: 0\r\n\r\n");
                    if stream.write_all(answer.as_bytes()).is_err() {
                        return;
                    }
                }
            });
        }
    });
    Ok((url, seen))
}

fn worker_against(url: &str, dir: &TempDir, name: &str) -> Result<std::process::Child> {
    Ok(Command::new(bin("worker"))
        .args([
            "--server",
            url,
            "--slots",
            "1",
            "--threads",
            "1",
            "--name",
            name,
        ])
        .env_remove("SWEEP_TOKEN")
        .env("RUST_LOG", "error")
        .current_dir(&dir.0)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?)
}

#[test]
fn a_worker_stops_with_one_line_on_an_incompatible_coordinator_and_keeps_working_with_an_old_one(
) -> Result<()> {
    let dir = TempDir::new("protocol-stub");
    // A coordinator of a future version that accepts only workers of version 9 or newer.
    let (url, _) = stub_coordinator("x-sweep-protocol: 9\r\nx-sweep-protocol-oldest: 9\r\n")?;
    let started = Instant::now();
    let mut child = worker_against(&url, &dir, "new")?;
    let exit = wait_for("the worker to stop", Duration::from_secs(20), || {
        child.try_wait().ok().flatten()
    })?;
    let took = started.elapsed();
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        std::io::Read::read_to_string(&mut e, &mut err)?;
    }
    assert!(!exit.success(), "exit {exit}");
    let lines: Vec<&str> = err.trim().lines().collect();
    assert_eq!(lines.len(), 1, "one line, not {err:?}");
    for words in ["protocol v9", "v9 or newer", "v2", &url] {
        assert!(lines[0].contains(words), "{:?} lacks {words:?}", lines[0]);
    }
    ensure!(took < Duration::from_secs(10), "stopped after {took:?}");

    // A coordinator of version 1 (no headers): the worker keeps claiming.
    let (url, seen) = stub_coordinator("")?;
    let mut child = worker_against(&url, &dir, "old-peer")?;
    wait_for("three claims", Duration::from_secs(20), || {
        (seen.load(std::sync::atomic::Ordering::Relaxed) >= 3).then_some(())
    })?;
    assert!(
        child.try_wait()?.is_none(),
        "the worker stopped on a compatible coordinator"
    );
    let _ = child.kill();
    let _ = child.wait();
    eprintln!("protocol: refused in {took:?} with {:?}", lines[0]);
    Ok(())
}
