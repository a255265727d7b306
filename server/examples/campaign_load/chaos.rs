//! `chaos`: real `worker` processes killed and restarted every 2 s and the coordinator
//! killed twice, then every test checked to end as exactly one row with no attempt charged.

use super::*;

/// A `worker` process.
pub(crate) fn start_worker(url: &str, name: &str, dir: &Path) -> Result<Child> {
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

pub(crate) async fn sql(http: &reqwest::Client, url: &str, q: &str) -> Result<Vec<Vec<Value>>> {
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
pub(crate) async fn chaos(dir: &Path) -> Result<()> {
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
