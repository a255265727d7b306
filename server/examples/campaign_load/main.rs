//! The coordinator at campaign scale (issue 12): a benchmark, not a test.
//!
//! `cargo build --release -p server -p worker && cargo run --release -p server --example campaign_load -- [submit] [streams] [roundtrips] [chaos]`
//!
//! (no argument: all four). Every part starts the real `server` binary (next to this
//! example in `target/release`) with a token on a temp SQLite file, and talks to it over
//! loopback; each prints one JSON line.
//!
//! - `submit`: 8 fake workers claim, heartbeat and complete (a real `UpliftResult`) the jobs
//!   of a first sweep while a 100,000-job sweep is submitted; the latency of every claim and
//!   heartbeat sent during the submission (p50, p99, max) and the count of 5xx answers.
//! - `streams`: with the 100,000-job sweep stored, `GET /api/sweeps` and
//!   `GET /api/sweeps/{id}` latency with 0, 50 and 500 event streams open (half the list
//!   stream, half the sweep's), 40 requests each.
//! - `roundtrips`: durable claim + complete round trips per second with a real-size result
//!   (about a thousand series samples), `CLIENTS` concurrent fake workers (default 32),
//!   plain (claim, then complete) and combined (complete with `next`); with the CPU time
//!   the coordinator and the fake clients spent per round trip (user + system, from
//!   `/proc`), which drifts less than the rate on a shared machine. The clients build each
//!   completion from a body made once (the packed series is the same for every job), so
//!   that less of the two shared cores goes to the load itself.
//! - `chaos`: a 500-test sweep of small scenes, 4 real `worker` processes; every 2 s one is
//!   killed (-9) and started again, and the coordinator is killed twice, at about 6 s and
//!   10 s (down 0.5 s, then 3 s: longer than the 2 s lease). Checks that every test ends as exactly one row and that no attempt was
//!   charged (every job ends with attempts = 1, no `retry` or `failed` event).
//!
//! Also reported: the coordinator's peak RSS (VmHWM) per part. `CAMPAIGN_SERVER=path` (and
//! `CAMPAIGN_WORKER`) run a part against another build of the binaries, for a side-by-side
//! comparison.
//!
//! One benchmark, hence the length: its four parts share the fake workers, the server set-up
//! and the latency statistics.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Value};

mod bodies;
mod chaos;
mod coordinator;

use bodies::*;
use chaos::{chaos, sql};
use coordinator::*;

const TOKEN: &str = "campaign-load-token";

/// The small scene of the fake workers (about 120 grains).
fn tiny_scene() -> Value {
    json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
           "stop_displacement": 0.5, "youngs_modulus": 1000})
}

/// `a` x `b` uplift tests of the tiny scene (one packing), in a small body.
fn big_sweep(a: usize, b: usize) -> Value {
    let v_inf: Vec<f64> = (0..a).map(|i| 0.5 + i as f64 * 1e-3).collect();
    let tau: Vec<f64> = (0..b).map(|j| 0.1 + j as f64 * 1e-2).collect();
    json!({"name": "campaign", "scene": tiny_scene(), "grid": {"v_inf": v_inf, "tau": tau}})
}

/// Latencies of one kind of call, with the time each was sent (since `t0`) [s, ms].
#[derive(Default)]
struct Timed {
    calls: Mutex<Vec<(f64, f64)>>,
    server_errors: AtomicU64,
}

impl Timed {
    fn record(&self, t0: Instant, sent: Instant, status: u16) {
        if status >= 500 {
            self.server_errors.fetch_add(1, Ordering::Relaxed);
        }
        let at = sent.duration_since(t0).as_secs_f64();
        let ms = sent.elapsed().as_secs_f64() * 1e3;
        if let Ok(mut c) = self.calls.lock() {
            c.push((at, ms));
        }
    }
    fn within(&self, from: f64, to: f64) -> Vec<f64> {
        self.calls
            .lock()
            .map(|c| {
                c.iter()
                    .filter(|(at, _)| *at >= from && *at <= to)
                    .map(|(_, ms)| *ms)
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// Part `submit` (and the setup of `streams`): returns the coordinator and the big sweep's id.
async fn submit(dir: &Path, report: bool) -> Result<(Coordinator, String)> {
    let server = Coordinator::start(dir, "127.0.0.1:0", &[])?;
    let url = server.url.clone();
    let http = client()?;
    // A first sweep the fake workers work through during the submission.
    let first: Value = http
        .post(format!("{url}/api/sweeps"))
        .json(&big_sweep(100, 50))
        .send()
        .await?
        .json()
        .await?;
    ensure!(first["jobs"] == 5000, "first sweep: {first}");
    let packing = prepare_packing(&http, &url).await?;
    let scene: dem::Scene = serde_json::from_value(tiny_scene())?;
    let base = Arc::new(dem::uplift::run(&scene, &packing, &dem::Control::none())?);

    let t0 = Instant::now();
    let (claims, beats) = (Arc::new(Timed::default()), Arc::new(Timed::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let mut workers = Vec::new();
    for w in 0..8 {
        let (url, base, claims, beats, stop) = (
            url.clone(),
            base.clone(),
            claims.clone(),
            beats.clone(),
            stop.clone(),
        );
        let http = client()?;
        workers.push(tokio::spawn(async move {
            let name = format!("fake-{w}");
            while !stop.load(Ordering::Relaxed) {
                let sent = Instant::now();
                let r = http
                    .post(format!("{url}/api/jobs/claim"))
                    .json(&json!({"worker": name, "wait_s": 0}))
                    .send()
                    .await?;
                claims.record(t0, sent, r.status().as_u16());
                if r.status() != 200 {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    continue;
                }
                let job: Value = r.json().await?;
                for _ in 0..3 {
                    let sent = Instant::now();
                    let r = http
                        .post(format!("{url}/api/jobs/{}/heartbeat", job["id"]))
                        .json(&json!({"token": job["token"], "progress": 0.5}))
                        .send()
                        .await?;
                    beats.record(t0, sent, r.status().as_u16());
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                let (result, series_f32) = result_for(&job, &base)?;
                http.post(format!("{url}/api/jobs/{}/complete", job["id"]))
                    .json(&Body {
                        token: &job["token"],
                        result: &result,
                        next: None,
                        series_f32,
                    })
                    .send()
                    .await?
                    .error_for_status()?;
            }
            anyhow::Ok(())
        }));
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    let from = t0.elapsed().as_secs_f64();
    let created: Value = http
        .post(format!("{url}/api/sweeps"))
        .json(&big_sweep(1000, 100))
        .send()
        .await?
        .json()
        .await?;
    let to = t0.elapsed().as_secs_f64();
    ensure!(created["jobs"] == 100_000, "big sweep: {created}");
    stop.store(true, Ordering::Relaxed);
    for w in workers {
        w.await??;
    }
    if report {
        println!(
            "{}",
            json!({"part": "submit", "jobs": 100_000, "submit_s": to - from,
                   "claims": summary(claims.within(from, to)),
                   "heartbeats": summary(beats.within(from, to)),
                   "server_errors": claims.server_errors.load(Ordering::Relaxed)
                                    + beats.server_errors.load(Ordering::Relaxed),
                   "coordinator_peak_rss_mb": server.peak_rss_mb()})
        );
    }
    let id = created["id"].as_str().context("id")?.to_string();
    Ok((server, id))
}

/// Part `streams`.
async fn streams(server: &Coordinator, id: &str) -> Result<()> {
    let url = server.url.clone();
    let http = client()?;
    let mut open: Vec<tokio::task::JoinHandle<()>> = Vec::new();
    for target in [0usize, 50, 500] {
        while open.len() < target {
            let i = open.len();
            let path = if i.is_multiple_of(2) {
                format!("{url}/api/events")
            } else {
                format!("{url}/api/sweeps/{id}/events")
            };
            let (tx, rx) = tokio::sync::oneshot::channel::<bool>();
            let c = reqwest::Client::builder().build()?;
            open.push(tokio::spawn(async move {
                let Ok(mut r) = c.get(path).send().await else {
                    let _ = tx.send(false);
                    return;
                };
                let mut tx = Some(tx);
                if r.status() != 200 {
                    let _ = tx.take().map(|t| t.send(false));
                    return;
                }
                while let Ok(Some(_)) = r.chunk().await {
                    if let Some(t) = tx.take() {
                        let _ = t.send(true);
                    }
                }
            }));
            ensure!(
                tokio::time::timeout(Duration::from_secs(30), rx).await??,
                "stream {i} gave no first event within 30 s"
            );
        }
        let (mut list, mut detail, mut errors) = (Vec::new(), Vec::new(), 0);
        for _ in 0..40 {
            let t = Instant::now();
            let r = http.get(format!("{url}/api/sweeps")).send().await?;
            errors += usize::from(r.status() != 200);
            r.bytes().await?;
            list.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            let r = http.get(format!("{url}/api/sweeps/{id}")).send().await?;
            errors += usize::from(r.status() != 200);
            r.bytes().await?;
            detail.push(t.elapsed().as_secs_f64() * 1e3);
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        println!(
            "{}",
            json!({"part": "streams", "streams": target, "list": summary(list),
                   "detail": summary(detail), "errors": errors,
                   "coordinator_peak_rss_mb": server.peak_rss_mb()})
        );
    }
    for t in open {
        t.abort();
    }
    Ok(())
}

/// Part `roundtrips`.
async fn roundtrips(dir: &Path, combined: bool) -> Result<()> {
    let clients: usize = std::env::var("CLIENTS")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(32);
    let server = Coordinator::start(dir, "127.0.0.1:0", &[])?;
    let url = server.url.clone();
    let http = client()?;
    let created: Value = http
        .post(format!("{url}/api/sweeps"))
        .json(&big_sweep(200, 100))
        .send()
        .await?
        .json()
        .await?;
    ensure!(created["jobs"] == 20_000, "{created}");
    let packing = prepare_packing(&http, &url).await?;
    let scene: dem::Scene = serde_json::from_value(tiny_scene())?;
    let base = Arc::new(dem::uplift::run(&scene, &packing, &dem::Control::none())?);
    let done = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let (server_cpu0, client_cpu0) = (server.cpu_s(), cpu_seconds("/proc/self/stat"));
    let mut tasks = Vec::new();
    for c in 0..clients {
        let (url, base, done) = (url.clone(), base.clone(), done.clone());
        let prebuilt = Prebuilt::new(&base)?;
        let http = client()?;
        tasks.push(tokio::spawn(async move {
            let worker = format!("fake-{c}");
            let mut next: Option<Value> = None;
            loop {
                let job = match next.take() {
                    Some(job) => job,
                    None => {
                        let r = http
                            .post(format!("{url}/api/jobs/claim"))
                            .json(&json!({"worker": worker, "wait_s": 0}))
                            .send()
                            .await?;
                        if r.status() == reqwest::StatusCode::NO_CONTENT {
                            return anyhow::Ok(());
                        }
                        r.error_for_status_ref()?;
                        r.json().await?
                    }
                };
                let request = http.post(format!("{url}/api/jobs/{}/complete", job["id"]));
                let request = match prebuilt.body(&job, combined.then_some(worker.as_str()))? {
                    Some(body) => request
                        .header(reqwest::header::CONTENT_TYPE, "application/json")
                        .body(body),
                    None => {
                        let (result, series_f32) = result_for(&job, &base)?;
                        request.json(&Body {
                            token: &job["token"],
                            result: &result,
                            next: combined.then_some(Next { worker: &worker }),
                            series_f32,
                        })
                    }
                };
                let answer: Value = request.send().await?.error_for_status()?.json().await?;
                ensure!(answer["status"] == "accepted", "completion: {answer}");
                next = answer.get("next").filter(|n| n.is_object()).cloned();
                done.fetch_add(1, Ordering::Relaxed);
            }
        }));
    }
    for t in tasks {
        t.await??;
    }
    let wall = start.elapsed().as_secs_f64();
    let n = done.load(Ordering::Relaxed);
    // CPU per round trip [us]: on a machine shared with other work the rate drifts with the
    // load; what each side spends on a round trip does much less.
    let per_rt_us = |cpu: f64| cpu * 1e6 / n.max(1) as f64;
    let server_cpu_us = per_rt_us(server.cpu_s() - server_cpu0);
    let client_cpu_us = per_rt_us(cpu_seconds("/proc/self/stat") - client_cpu0);
    let stored = sql(&http, &url, "SELECT COUNT(*) FROM results").await?[0][0]
        .as_i64()
        .unwrap_or(-1);
    println!(
        "{}",
        json!({"part": "roundtrips", "combined": combined, "clients": clients, "round_trips": n,
               "wall_s": wall, "round_trips_per_s": n as f64 / wall, "results_stored": stored,
               "series_samples": base.series.len(),
               "server_cpu_us_per_round_trip": server_cpu_us,
               "client_cpu_us_per_round_trip": client_cpu_us,
               "coordinator_peak_rss_mb": server.peak_rss_mb()})
    );
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let all = args.is_empty();
    let want = |p: &str| all || args.iter().any(|a| a == p);
    let root = std::env::temp_dir().join(format!("campaign-load-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    if want("submit") || want("streams") {
        let (server, id) = submit(&root.join("submit"), want("submit")).await?;
        if want("streams") {
            streams(&server, &id).await?;
        }
    }
    if want("roundtrips") {
        roundtrips(&root.join("roundtrips"), false).await?;
        roundtrips(&root.join("roundtrips-combined"), true).await?;
    }
    if want("chaos") {
        chaos(&root.join("chaos")).await?;
    }
    let _ = std::fs::remove_dir_all(&root);
    Ok(())
}
