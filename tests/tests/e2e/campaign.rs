//! The coordinator at campaign scale: a 100,000-job sweep stored while a worker heartbeats,
//! the lists and details read with event streams open, the cap on streams and their end
//! at shutdown, fits that GET only reads, and a submission cut short by a crash.

use std::io::Read;
use std::time::{Duration, Instant};

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{big_sweep, tiny_scene, wait_for, Server, TempDir, Worker};

fn claim(server: &Server) -> Result<Value> {
    let a = server.post("/api/jobs/claim", &json!({"worker": "hand", "wait_s": 5}))?;
    ensure!(a.status == 200, "claim: {} {}", a.status, a.body);
    Ok(a.body)
}

/// An open event stream: reads until it holds one whole event.
struct Stream(reqwest::blocking::Response, String);

impl Stream {
    fn open(server: &Server, path: &str) -> Result<(u16, Option<String>, Stream)> {
        let r = reqwest::blocking::Client::builder()
            .timeout(None)
            .build()?
            .get(format!("{}{path}", server.url))
            .send()?;
        let retry = r
            .headers()
            .get("retry-after")
            .and_then(|v| v.to_str().ok())
            .map(str::to_string);
        Ok((r.status().as_u16(), retry, Stream(r, String::new())))
    }
    /// The next event's name, or None at the end of the stream.
    fn next_event(&mut self) -> Result<Option<String>> {
        let mut buf = [0u8; 8192];
        loop {
            if let Some(end) = self.1.find("\n\n") {
                let event: String = self.1.drain(..end + 2).collect();
                if let Some(name) = event.lines().find_map(|l| l.strip_prefix("event: ")) {
                    return Ok(Some(name.to_string()));
                }
                continue;
            }
            let n = self.0.read(&mut buf)?;
            if n == 0 {
                return Ok(None);
            }
            self.1.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[test]
fn a_100k_job_sweep_is_stored_while_heartbeats_answer_and_reads_stay_fast() -> Result<()> {
    let dir = TempDir::new("campaign");
    let server = Server::start(&dir, &["--token", "campaign-token"])?;
    // A job leased by a hand-driven worker, heartbeating through the submission.
    server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    let job = claim(&server)?;
    let hb_path = format!("/api/jobs/{}/heartbeat", job["id"]);
    let hb_body = json!({"token": job["token"], "progress": 0.5});

    let big = big_sweep(1000, 100);
    let submitter = {
        let (url, token) = (server.url.clone(), server.token.clone().unwrap_or_default());
        std::thread::spawn(move || -> Result<(Value, f64)> {
            let t = Instant::now();
            let r = reqwest::blocking::Client::builder()
                .timeout(Duration::from_secs(600))
                .build()?
                .post(format!("{url}/api/sweeps"))
                .bearer_auth(token)
                .json(&big)
                .send()?;
            ensure!(r.status() == 201, "submission: {}", r.status());
            Ok((r.json()?, t.elapsed().as_secs_f64()))
        })
    };
    let (mut beats, mut statuses, mut lists) = (Vec::new(), Vec::new(), 0);
    while !submitter.is_finished() {
        let t = Instant::now();
        let a = server.post(&hb_path, &hb_body)?;
        beats.push(ms(t));
        statuses.push(a.status);
        if beats.len().is_multiple_of(10) {
            // The list never shows the sweep half stored.
            for s in server.get("/api/sweeps")?.body.as_array().context("list")? {
                if s["uplift_tests"] == 100_000 {
                    let u = &s["progress"]["uplift"];
                    let total: i64 = ["waiting", "queued", "leased", "done", "failed", "cancelled"]
                        .iter()
                        .map(|k| u[k].as_i64().unwrap_or(0))
                        .sum();
                    assert_eq!(total, 100_000, "a sweep seen half stored: {s}");
                    lists += 1;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (created, submit_s) = submitter.join().expect("submitter thread")?;
    assert_eq!(created["jobs"], 100_000, "{created}");
    beats.sort_by(f64::total_cmp);
    println!(
        "100k submission {submit_s:.1} s; {} heartbeats meanwhile: p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms; {lists} lists saw it",
        beats.len(),
        percentile(&beats, 0.5),
        percentile(&beats, 0.99),
        beats[beats.len() - 1]
    );
    assert!(beats.len() >= 20, "only {} heartbeats", beats.len());
    assert!(statuses.iter().all(|&s| s == 200), "{statuses:?}");
    // Before: the writer was held ~17 s and heartbeats answered 500 after 10 s.
    let max = beats[beats.len() - 1];
    assert!(max < 1000.0, "slowest heartbeat {max:.0} ms");
    assert!(percentile(&beats, 0.5) < 100.0, "{beats:?}");

    // Reads with 100 event streams open come from the kept counts.
    let id = created["id"].as_str().context("id")?.to_string();
    let mut streams = Vec::new();
    for i in 0..100usize {
        let path = if i.is_multiple_of(2) {
            "/api/events".to_string()
        } else {
            format!("/api/sweeps/{id}/events")
        };
        let (status, _, mut s) = Stream::open(&server, &path)?;
        assert_eq!(status, 200);
        ensure!(s.next_event()?.is_some(), "stream {i} gave no first event");
        streams.push(s);
    }
    let (mut list, mut detail) = (Vec::new(), Vec::new());
    for _ in 0..15 {
        let t = Instant::now();
        assert_eq!(server.get("/api/sweeps")?.status, 200);
        list.push(ms(t));
        let t = Instant::now();
        let d = server.get(&format!("/api/sweeps/{id}"))?;
        detail.push(ms(t));
        assert_eq!(d.status, 200);
        assert_eq!(
            d.body["remaining"]["jobs"], 100_001,
            "{}",
            d.body["remaining"]
        );
        assert_eq!(d.body["progress"]["uplift"]["waiting"], 100_000);
    }
    list.sort_by(f64::total_cmp);
    detail.sort_by(f64::total_cmp);
    println!(
        "with 100 streams: GET /api/sweeps p50 {:.1} ms max {:.1} ms; GET /api/sweeps/{{id}} p50 {:.1} ms max {:.1} ms",
        percentile(&list, 0.5),
        list[list.len() - 1],
        percentile(&detail, 0.5),
        detail[detail.len() - 1]
    );
    // Before: 0.35 s with no stream and 3.5 s with 20 over 100k jobs.
    assert!(percentile(&list, 0.5) < 100.0, "list {list:?}");
    assert!(percentile(&detail, 0.5) < 100.0, "detail {detail:?}");
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn event_streams_are_capped_and_all_end_on_shutdown() -> Result<()> {
    let dir = TempDir::new("streams");
    let mut server = Server::start(&dir, &["--max-streams", "3"])?;
    let id = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?["id"]
        .as_str()
        .context("id")?
        .to_string();
    let mut open = Vec::new();
    for path in [
        "/api/events".to_string(),
        format!("/api/sweeps/{id}/events"),
        format!("/api/sweeps/{id}/events"),
    ] {
        let (status, _, mut s) = Stream::open(&server, &path)?;
        assert_eq!(status, 200, "{path}");
        let first = s.next_event()?;
        let want = if path == "/api/events" {
            "sweeps"
        } else {
            "progress"
        };
        assert_eq!(first.as_deref(), Some(want), "{path}");
        open.push(s);
    }
    for path in [
        "/api/events".to_string(),
        format!("/api/sweeps/{id}/events"),
    ] {
        let (status, retry, _) = Stream::open(&server, &path)?;
        assert_eq!(status, 429, "{path}: the fourth stream");
        let retry: u64 = retry.context("Retry-After")?.parse()?;
        assert!((1..=60).contains(&retry), "Retry-After {retry}");
    }
    // Other reads are not capped.
    assert_eq!(server.get(&format!("/api/sweeps/{id}"))?.status, 200);

    // SIGTERM ends every stream (the per-sweep ones too) and the process.
    let readers: Vec<_> = open
        .into_iter()
        .map(|mut s| {
            std::thread::spawn(move || -> Result<f64> {
                let t = Instant::now();
                while s.next_event()?.is_some() {}
                Ok(t.elapsed().as_secs_f64())
            })
        })
        .collect();
    let took = server.terminate(Duration::from_secs(10))?;
    println!(
        "exit {:.2} s after SIGTERM with 3 streams open",
        took.as_secs_f64()
    );
    assert!(took < Duration::from_secs(5), "{took:?}");
    for r in readers {
        let ended = r.join().expect("reader").unwrap_or(0.0);
        assert!(ended < 6.0, "a stream ended {ended:.1} s after SIGTERM");
    }
    Ok(())
}

#[test]
fn fits_are_computed_when_results_land_and_get_only_reads_them() -> Result<()> {
    let dir = TempDir::new("fits-read");
    let server = Server::start(&dir, &[])?;
    let created = server.submit(&json!({"scene": tiny_scene(),
        "grid": {"v_inf": [0.5, 1.0, 2.0], "tau": [0.1, 1.0]}}))?;
    let id = created["id"].as_str().context("id")?.to_string();
    let worker = Worker::start(&dir, &server, "w", 1)?;
    server.wait_sweep(&id, Duration::from_secs(60))?;
    let stored = || {
        server.sql(&format!(
            "SELECT group_key, updated_ms, runs FROM fits WHERE sweep_id = '{id}' ORDER BY group_key"
        ))
    };
    let before = stored()?;
    assert_eq!(before.len(), 2, "one fit per tau: {before:?}");
    let runs: i64 = before.iter().filter_map(|r| r[2].as_i64()).sum();
    assert_eq!(runs, 6, "the fits hold every run");
    std::thread::sleep(Duration::from_millis(20));
    for _ in 0..3 {
        let fits = server.get(&format!("/api/sweeps/{id}/fits"))?;
        assert_eq!(fits.status, 200);
        assert_eq!(fits.body.as_array().map(Vec::len), Some(2));
    }
    assert_eq!(stored()?, before, "GET /fits rewrote the table");
    worker.terminate()?;
    Ok(())
}

#[test]
fn a_submission_cut_short_by_a_crash_leaves_nothing_claimable() -> Result<()> {
    let dir = TempDir::new("submit-crash");
    let mut server = Server::start(&dir, &[])?;
    let submitter = {
        let url = server.url.clone();
        std::thread::spawn(move || {
            let _ = reqwest::blocking::Client::new()
                .post(format!("{url}/api/sweeps"))
                .json(&big_sweep(500, 100))
                .send();
        })
    };
    // Kill it once part of the sweep is stored.
    let db = server.db.clone();
    wait_for("jobs being stored", Duration::from_secs(120), || {
        let conn = rusqlite::Connection::open(&db).ok()?;
        let n: i64 = conn
            .query_row("SELECT COUNT(*) FROM jobs", [], |r| r.get(0))
            .ok()?;
        (n > 5_000).then_some(())
    })?;
    server.kill9();
    let _ = submitter.join();
    let server = Server::start_on(&dir, &format!("127.0.0.1:{}", server.port()), &[])?;
    let list = server.get("/api/sweeps")?.body;
    assert_eq!(list, json!([]), "a half-stored sweep is listed");
    assert_eq!(server.sql_i64("SELECT COUNT(*) FROM sweeps")?, 0);
    assert_eq!(server.sql_i64("SELECT COUNT(*) FROM sweep_jobs")?, 0);
    assert_eq!(
        server
            .sql_i64("SELECT COUNT(*) FROM jobs WHERE state IN ('waiting', 'queued', 'leased')")?,
        0
    );
    let a = server.post("/api/jobs/claim", &json!({"worker": "hand", "wait_s": 0}))?;
    assert_eq!(a.status, 204, "{:?}", a.body);
    // The same sweep submitted again is stored whole.
    let created = server.submit(&big_sweep(50, 10))?;
    assert_eq!(created["jobs"], 500);
    let d = server.get(&format!(
        "/api/sweeps/{}",
        created["id"].as_str().unwrap_or("")
    ))?;
    assert_eq!(d.body["progress"]["uplift"]["waiting"], 500, "{}", d.body);
    assert_eq!(d.body["progress"]["packing"]["queued"], 1, "{}", d.body);
    server.assert_counts_kept()?;
    Ok(())
}
