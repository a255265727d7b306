//! Coordinator round-trips per second: fake workers claim and complete jobs over loopback.
//!
//! `cargo run --release -p server --example roundtrips -- [JOBS] [CLIENTS]`
//!
//! Starts the real server (library `start`, so the same code as the binary) on a temp
//! SQLite file, submits a sweep of JOBS tiny uplift tests (default 5000), prepares its one
//! packing with dem, then CLIENTS concurrent fake workers (default 8) each loop claim ->
//! complete with a real `UpliftResult` (about a thousand series samples) until the queue is
//! empty. Prints one JSON line with the rate. `NO_SERIES=1` posts results without series.
//! `COMBINED=1`: each completion also claims the next job (`"next": {"worker": ...}` in the
//! complete body), so a round trip is one HTTP request once a client has its first job.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let jobs: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(5000);
    let clients: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(8);
    let dir = std::env::temp_dir().join(format!("roundtrips-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = server::Config {
        db: dir.join("db.sqlite"),
        listen: "127.0.0.1:0".parse()?,
        ..server::Config::default()
    };
    let running = server::start(config).await?;
    let url = format!("http://{}", running.addr);
    let http = reqwest::Client::builder().tcp_nodelay(true).build()?;

    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "stop_displacement": 0.5, "youngs_modulus": 1000});
    let v_inf: Vec<f64> = (0..jobs).map(|i| 0.5 + i as f64 * 1e-4).collect();
    let created: Value = http
        .post(format!("{url}/api/sweeps"))
        .json(&json!({"name": "bench", "scene": scene, "grid": {"v_inf": v_inf}}))
        .send()
        .await?
        .json()
        .await?;
    anyhow::ensure!(created["jobs"] == jobs, "submission: {created}");

    // The packing job, for real; then one real result to post for every uplift job.
    let job: Value = http
        .post(format!("{url}/api/jobs/claim"))
        .json(&json!({"worker": "bench", "wait_s": 0}))
        .send()
        .await?
        .json()
        .await?;
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing = dem::packing::prepare(&params, &dem::Control::none())?;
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
    let scene: dem::Scene = serde_json::from_value(scene)?;
    let mut result = dem::uplift::run(&scene, &packing, &dem::Control::none())?;
    if std::env::var_os("NO_SERIES").is_some() {
        result.series = Default::default();
    }
    let result = Arc::new(result);

    let combined = std::env::var_os("COMBINED").is_some();
    let done = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let mut tasks = Vec::new();
    for c in 0..clients {
        let (http, url, result, done) = (http.clone(), url.clone(), result.clone(), done.clone());
        tasks.push(tokio::spawn(async move {
            let worker = format!("fake-{c}");
            let mut next: Option<Value> = None;
            loop {
                let job = match next.take() {
                    Some(job) => job,
                    None => {
                        let resp = http
                            .post(format!("{url}/api/jobs/claim"))
                            .json(&json!({"worker": worker, "wait_s": 0}))
                            .send()
                            .await?;
                        if resp.status() == reqwest::StatusCode::NO_CONTENT {
                            return anyhow::Ok(());
                        }
                        resp.json().await?
                    }
                };
                // The result of the job's own scene as far as the coordinator checks it (its
                // time step and steps), serialised straight from the struct (no JSON value
                // tree), as a real client does.
                let scene: dem::Scene = serde_json::from_value(job["payload"].clone())?;
                let mut own = (*result).clone();
                own.dt = scene.time_step();
                own.steps = (scene.duration() / own.dt).ceil() as u64;
                let body = Body {
                    token: &job["token"],
                    result: &own,
                    next: combined.then_some(Next { worker: &worker }),
                };
                let answer: Value = http
                    .post(format!("{url}/api/jobs/{}/complete", job["id"]))
                    .json(&body)
                    .send()
                    .await?
                    .error_for_status()?
                    .json()
                    .await?;
                anyhow::ensure!(answer["status"] == "accepted", "completion: {answer}");
                next = answer.get("next").filter(|n| n.is_object()).cloned();
                done.fetch_add(1, Ordering::Relaxed);
            }
        }));
    }
    for t in tasks {
        t.await??;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let n = done.load(Ordering::Relaxed);
    tokio::time::sleep(Duration::from_millis(300)).await;
    println!(
        "{}",
        json!({"round_trips": n, "clients": clients, "combined": combined, "wall_s": elapsed,
               "round_trips_per_s": n as f64 / elapsed,
               "series_samples": result.series.len()})
    );
    running.shutdown();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// A completion body borrowing the result.
#[derive(serde::Serialize)]
struct Body<'a> {
    token: &'a Value,
    result: &'a dem::UpliftResult,
    #[serde(skip_serializing_if = "Option::is_none")]
    next: Option<Next<'a>>,
}

/// The optional claim of the next job.
#[derive(serde::Serialize)]
struct Next<'a> {
    worker: &'a str,
}
