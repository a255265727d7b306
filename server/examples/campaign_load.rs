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

/// The `server` or `worker` binary: `CAMPAIGN_SERVER` / `CAMPAIGN_WORKER` when set (to run a
/// part against another build, side by side), else the one next to this example.
fn bin(name: &str) -> Result<PathBuf> {
    if let Some(p) = std::env::var_os(format!("CAMPAIGN_{}", name.to_uppercase())) {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe()?;
    // target/release/examples/campaign_load
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .context("target folder")?;
    let path = dir.join(name);
    ensure!(
        path.exists(),
        "{} is missing: cargo build --release -p server -p worker",
        path.display()
    );
    Ok(path)
}

/// A `server` process on a temp file.
struct Coordinator {
    child: Child,
    url: String,
    dir: PathBuf,
    args: Vec<String>,
}

impl Coordinator {
    fn start(dir: &Path, listen: &str, args: &[&str]) -> Result<Coordinator> {
        std::fs::create_dir_all(dir)?;
        let db = dir.join("db.sqlite");
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join("server.log"))?;
        let mut child = Command::new(bin("server")?)
            .arg("--db")
            .arg(&db)
            .args(["--listen", listen, "--token", TOKEN])
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()?;
        let stdout = child.stdout.take().context("stdout")?;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            let mut sent = false;
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if !sent {
                    if let Some(url) = line.strip_prefix("listening on ") {
                        let _ = tx.send(url.trim().to_string());
                        sent = true;
                    }
                }
            }
        });
        let url = rx
            .recv_timeout(Duration::from_secs(60))
            .context("the server printed no address")?;
        Ok(Coordinator {
            child,
            url,
            dir: dir.to_path_buf(),
            args: args.iter().map(|a| a.to_string()).collect(),
        })
    }
    fn port(&self) -> String {
        self.url.rsplit(':').next().unwrap_or("0").to_string()
    }
    fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    /// kill -9, then (after `down`) a new process on the same port and file.
    fn restart(&mut self, down: Duration) -> Result<()> {
        self.kill9();
        std::thread::sleep(down);
        let args: Vec<&str> = self.args.iter().map(String::as_str).collect();
        let listen = format!("127.0.0.1:{}", self.port());
        *self = Coordinator::start(&self.dir, &listen, &args)?;
        Ok(())
    }
    /// CPU time the coordinator process has used so far, user and system [s].
    fn cpu_s(&self) -> f64 {
        cpu_seconds(&format!("/proc/{}/stat", self.child.id()))
    }
    /// Peak resident memory [MB].
    fn peak_rss_mb(&self) -> f64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .unwrap_or_default();
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    }
}

impl Drop for Coordinator {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// CPU time (utime + stime) of the process whose `/proc/PID/stat` is `stat` [s]; NaN when
/// it cannot be read.
fn cpu_seconds(stat: &str) -> f64 {
    // Clock ticks per second: 100 on every Linux this runs on (USER_HZ).
    const TICKS_PER_S: f64 = 100.0;
    let text = std::fs::read_to_string(stat).unwrap_or_default();
    // The fields after the command name, which is in parentheses and may hold spaces.
    let fields: Vec<&str> = text
        .rsplit_once(')')
        .map_or(vec![], |(_, rest)| rest.split_whitespace().collect());
    // utime and stime are fields 14 and 15 of stat(5): 12 and 13 after the name.
    match (fields.get(11), fields.get(12)) {
        (Some(u), Some(s)) => match (u.parse::<f64>(), s.parse::<f64>()) {
            (Ok(u), Ok(s)) => (u + s) / TICKS_PER_S,
            _ => f64::NAN,
        },
        _ => f64::NAN,
    }
}

fn client() -> Result<reqwest::Client> {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(
        reqwest::header::AUTHORIZATION,
        format!("Bearer {TOKEN}").parse()?,
    );
    Ok(reqwest::Client::builder()
        .default_headers(headers)
        .tcp_nodelay(true)
        .timeout(Duration::from_secs(600))
        .build()?)
}

/// p50, p99, max of latencies [ms].
fn summary(mut xs: Vec<f64>) -> Value {
    if xs.is_empty() {
        return json!(null);
    }
    xs.sort_by(f64::total_cmp);
    let at = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize];
    json!({"n": xs.len(), "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": xs[xs.len() - 1]})
}

/// Prepares the packing of the queued packing job (claimed here), uploads it and completes
/// it; returns the packing.
async fn prepare_packing(http: &reqwest::Client, url: &str) -> Result<dem::Packing> {
    let job: Value = http
        .post(format!("{url}/api/jobs/claim"))
        .json(&json!({"worker": "bench", "wait_s": 5}))
        .send()
        .await?
        .json()
        .await?;
    ensure!(job["kind"] == "packing", "expected the packing job: {job}");
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing =
        tokio::task::spawn_blocking(move || dem::packing::prepare(&params, &dem::Control::none()))
            .await??;
    let hash = job["packing_hash"].as_str().unwrap_or_default();
    http.put(format!("{url}/api/packings/{hash}"))
        .body(packing.to_bytes())
        .send()
        .await?
        .error_for_status()?;
    http.post(format!("{url}/api/jobs/{}/complete", job["id"]))
        .json(&json!({"token": job["token"]}))
        .send()
        .await?
        .error_for_status()?;
    Ok(packing)
}

/// A completion body borrowing the result.
#[derive(serde::Serialize)]
struct Body<'a> {
    token: &'a Value,
    result: &'a dem::UpliftResult,
    #[serde(skip_serializing_if = "Option::is_none")]
    next: Option<Next<'a>>,
    /// The series packed, as the real worker sends it when the claim answer asks for it.
    #[serde(skip_serializing_if = "Option::is_none")]
    series_f32: Option<protocol::PackedSeries>,
}

#[derive(serde::Serialize)]
struct Next<'a> {
    worker: &'a str,
}

/// `base` as the result of the claimed job's scene, as far as the coordinator checks it
/// (time step and steps).
fn retimed(job: &Value, base: &dem::UpliftResult) -> Result<dem::UpliftResult> {
    let scene: dem::Scene = serde_json::from_value(job["payload"].clone())?;
    let mut r = base.clone();
    r.dt = scene.time_step();
    r.steps = (scene.duration() / r.dt).ceil() as u64;
    Ok(r)
}

/// The real result `base` as the result of the claimed job ([`retimed`]); with its series
/// packed apart when the claim answer asks for it, as the worker does (worker/src/job.rs),
/// for every completion.
fn result_for(
    job: &Value,
    base: &dem::UpliftResult,
) -> Result<(dem::UpliftResult, Option<protocol::PackedSeries>)> {
    let mut r = retimed(job, base)?;
    let packed = (job["packed_series"] == true).then(|| {
        let packed = protocol::PackedSeries::pack(&r.series);
        r.series = dem::uplift::Series::default();
        packed
    });
    Ok((r, packed))
}

/// What every completion of a `roundtrips` client carries that does not depend on its job,
/// made once per client: the real result without its series, and the series packed and
/// encoded as the JSON string a real worker sends (every job carries the same measured
/// series). The fake workers are the load, not what is measured: this keeps their CPU,
/// which shares the machine's cores with the coordinator, off the figure. The coordinator
/// still parses, checks and stores every byte.
struct Prebuilt {
    /// `base` without its series.
    lite: dem::UpliftResult,
    /// `base`'s series packed, as a JSON string.
    series_json: String,
}

impl Prebuilt {
    fn new(base: &dem::UpliftResult) -> Result<Self> {
        let mut lite = base.clone();
        let packed = protocol::PackedSeries::pack(&lite.series);
        lite.series = dem::uplift::Series::default();
        Ok(Prebuilt {
            lite,
            series_json: serde_json::to_string(&packed)?,
        })
    }

    /// The completion body for `job` (a claim answer), with `next` when the completion
    /// claims the next job; None when the claim did not ask for a packed series.
    fn body(&self, job: &Value, next: Option<&str>) -> Result<Option<String>> {
        if job["packed_series"] != true {
            return Ok(None);
        }
        let r = retimed(job, &self.lite)?;
        let mut body = format!(
            "{{\"token\":{},\"result\":{}",
            job["token"],
            serde_json::to_string(&r)?
        );
        if let Some(worker) = next {
            body.push_str(&format!(",\"next\":{}", json!({ "worker": worker })));
        }
        body.push_str(",\"series_f32\":");
        body.push_str(&self.series_json);
        body.push('}');
        Ok(Some(body))
    }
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

/// A `worker` process.
fn start_worker(url: &str, name: &str, dir: &Path) -> Result<Child> {
    let log = std::fs::File::create(dir.join(format!("worker-{name}.log")))?;
    Ok(Command::new(bin("worker")?)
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
        .args(["--token", TOKEN])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()?)
}

async fn sql(http: &reqwest::Client, url: &str, q: &str) -> Result<Vec<Vec<Value>>> {
    let r: Value = http
        .post(format!("{url}/api/sql"))
        .json(&json!({ "sql": q }))
        .send()
        .await?
        .json()
        .await?;
    Ok(serde_json::from_value(r["rows"].clone())?)
}

/// Part `chaos`.
async fn chaos(dir: &Path) -> Result<()> {
    let lease = "2";
    let mut server = Coordinator::start(dir, "127.0.0.1:0", &["--lease-s", lease])?;
    let url = server.url.clone();
    let http = client()?;
    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "youngs_modulus": 10000, "stop_displacement": 2});
    let v_inf: Vec<f64> = (0..50).map(|i| 0.5 + i as f64 * 0.01).collect();
    let created: Value = http
        .post(format!("{url}/api/sweeps"))
        .json(&json!({"name": "chaos", "scene": scene,
                      "grid": {"v_inf": v_inf, "tau": [0.5, 1.0]}, "realizations": 5}))
        .send()
        .await?
        .json()
        .await?;
    ensure!(created["jobs"] == 500, "{created}");
    let id = created["id"].as_str().context("id")?.to_string();
    let mut workers: Vec<Child> = (0..4)
        .map(|i| start_worker(&url, &format!("w{i}"), dir))
        .collect::<Result<_>>()?;
    let start = Instant::now();
    let (mut worker_kills, mut coordinator_kills, mut generation) = (0, 0, 0);
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let ended = loop {
        tokio::time::sleep(Duration::from_secs(2)).await;
        let t = start.elapsed().as_secs_f64();
        if coordinator_kills < 2 && t > 5.0 * f64::from(coordinator_kills + 1) {
            // Once briefly, once for longer than the lease.
            let down = if coordinator_kills == 0 { 0.5 } else { 3.0 };
            server.restart(Duration::from_secs_f64(down))?;
            coordinator_kills += 1;
        } else {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let k = (rng % workers.len() as u64) as usize;
            let _ = workers[k].kill();
            let _ = workers[k].wait();
            generation += 1;
            workers[k] = start_worker(&url, &format!("w{k}-{generation}"), dir)?;
            worker_kills += 1;
        }
        let d: Value = match http.get(format!("{url}/api/sweeps/{id}")).send().await {
            Ok(r) => r.json().await.unwrap_or(json!(null)),
            Err(_) => json!(null),
        };
        if d["progress"]["state"] != "active" && !d["progress"]["state"].is_null() {
            break d;
        }
        if t > 600.0 {
            bail!("the chaos sweep did not end in 10 minutes: {d}");
        }
    };
    let wall = start.elapsed().as_secs_f64();
    for w in &mut workers {
        let _ = w.kill();
        let _ = w.wait();
    }
    let one = |rows: Vec<Vec<Value>>| rows[0][0].as_i64().unwrap_or(-1);
    let results = one(sql(&http, &url, "SELECT COUNT(*) FROM results").await?);
    let distinct = one(sql(&http, &url, "SELECT COUNT(DISTINCT job_id) FROM results").await?);
    let runs = one(sql(
        &http,
        &url,
        &format!("SELECT COUNT(*) FROM runs WHERE sweep_id = '{id}'"),
    )
    .await?);
    let charged = one(sql(
        &http,
        &url,
        "SELECT COUNT(*) FROM jobs WHERE kind = 'uplift' AND attempts <> 1",
    )
    .await?);
    let failures = one(sql(
        &http,
        &url,
        "SELECT COUNT(*) FROM job_events WHERE event IN ('retry', 'failed')",
    )
    .await?);
    let expired = one(sql(
        &http,
        &url,
        "SELECT COUNT(*) FROM job_events WHERE event = 'expired'",
    )
    .await?);
    let revived = one(sql(
        &http,
        &url,
        "SELECT COUNT(*) FROM job_events WHERE event = 'revived'",
    )
    .await?);
    let ok = ended["progress"]["uplift"]["done"] == 500
        && results == 500
        && distinct == 500
        && runs == 500
        && charged == 0
        && failures == 0;
    println!(
        "{}",
        json!({"part": "chaos", "ok": ok, "wall_s": wall, "worker_kills": worker_kills,
               "coordinator_kills": coordinator_kills, "lease_s": lease,
               "done": ended["progress"]["uplift"]["done"], "results": results,
               "distinct_results": distinct, "runs": runs,
               "jobs_with_attempts_not_1": charged, "retry_or_failed_events": failures,
               "expired_leases": expired, "revived_leases": revived})
    );
    ensure!(
        ok,
        "chaos: a test did not end as exactly one row, or an attempt was charged"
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
