//! A worker with a deadline (as inside a Slurm allocation, here given with `--deadline`)
//! claims only jobs whose estimate fits before it, and `--exit-when-idle` ends it with status
//! 0 when nothing left fits: the long job stays queued, unclaimed and uncharged.

use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{ensure, Result};
use serde_json::{json, Value};
use tests::{bin, wait_for, Server, TempDir};

#[test]
fn a_worker_claims_only_what_fits_before_its_deadline_and_exits_when_idle() -> Result<()> {
    let dir = TempDir::new("deadline");
    let server = Server::start(&dir, &[])?;
    // A held test of 6,000 t_g: about 1.5e9 grain-steps, ~100 s at the one-core rate.
    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "youngs_modulus": 10000, "v_inf": 0, "stop_time": 6000, "sample_interval": 1});
    let created = server.submit(&json!({"scene": scene, "grid": {"tau": [1.0]}}))?;
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let detail = server.get(&format!("/api/sweeps/{id}"))?.body;
    let largest = detail["remaining"]["largest_job_core_seconds"]
        .as_f64()
        .unwrap_or(0.0);
    ensure!(
        largest > 40.0,
        "the long job should be estimated far above the deadline: {detail}"
    );
    // Bad deadline fields are refused naming the field.
    for (body, field) in [
        (
            json!({"worker": "w", "wait_s": 0, "seconds_left": -1}),
            "seconds_left",
        ),
        (
            json!({"worker": "w", "wait_s": 0, "seconds_left": 5, "grain_steps_per_s": 0}),
            "grain_steps_per_s",
        ),
    ] {
        let a = server.post("/api/jobs/claim", &body)?;
        ensure!(
            a.status == 422 && a.field() == field,
            "{body}: {} {}",
            a.status,
            a.body
        );
    }
    let log = dir.join("worker.log");
    let mut worker = Command::new(bin("worker"))
        .args([
            "--server",
            &server.url,
            "--threads",
            "1",
            "--deadline",
            "+25",
        ])
        .args(["--drain-before", "5", "--exit-when-idle", "2"])
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log)?)
        .spawn()?;
    let exit = wait_for("the worker to exit idle", Duration::from_secs(20), || {
        worker.try_wait().ok().flatten()
    });
    if exit.is_err() {
        let _ = worker.kill();
    }
    let status = exit?;
    ensure!(status.success(), "{}", std::fs::read_to_string(&log)?);
    let mut out = String::new();
    if let Some(mut s) = worker.stdout.take() {
        std::io::Read::read_to_string(&mut s, &mut out)?;
    }
    let stats: Value = serde_json::from_str(out.trim())?;
    // The packing (well under 20 s) ran; the uplift test did not fit and was never claimed.
    ensure!(stats["jobs"] == 1 && stats["stopped"] == "idle", "{stats}");
    let rows = server.sql("SELECT kind, state, attempts FROM jobs ORDER BY id")?;
    ensure!(
        rows == vec![
            vec![json!("packing"), json!("done"), json!(1)],
            vec![json!("uplift"), json!("queued"), json!(0)]
        ],
        "{rows:?}"
    );
    Ok(())
}

#[test]
fn at_its_deadline_less_the_drain_margin_a_worker_hands_back_what_cannot_finish() -> Result<()> {
    let dir = TempDir::new("deadline-drain");
    let server = Server::start(&dir, &[])?;
    // A held test of 2,000 t_g (tens of seconds), claimed because the worker is told it is
    // fast (--rate), then caught by the drain 4 s after the start.
    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "youngs_modulus": 10000, "v_inf": 0, "stop_time": 2000, "sample_interval": 1});
    let created = server.submit(&json!({"scene": scene, "grid": {"tau": [1.0]}}))?;
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let log = dir.join("worker.log");
    let mut worker = Command::new(bin("worker"))
        .args([
            "--server",
            &server.url,
            "--threads",
            "1",
            "--deadline",
            "+12",
        ])
        .args(["--drain-before", "8", "--grace-s", "2", "--rate", "1e12"])
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log)?)
        .spawn()?;
    let exit = wait_for(
        "the worker to drain and exit",
        Duration::from_secs(30),
        || worker.try_wait().ok().flatten(),
    );
    if exit.is_err() {
        let _ = worker.kill();
    }
    ensure!(exit?.success(), "{}", std::fs::read_to_string(&log)?);
    let mut out = String::new();
    if let Some(mut s) = worker.stdout.take() {
        std::io::Read::read_to_string(&mut s, &mut out)?;
    }
    let stats: Value = serde_json::from_str(out.trim())?;
    ensure!(
        stats["stopped"] == "deadline" && stats["released"] == 1,
        "{stats}\n{}",
        std::fs::read_to_string(&log)?
    );
    // The drain started 4 s in (12 - 8) and took under the grace.
    let wall = stats["wall_s"].as_f64().unwrap_or(0.0);
    ensure!((4.0..8.0).contains(&wall), "exited after {wall} s");
    let rows = server.sql(
        "SELECT j.state, j.attempts, j.expirations,
                (SELECT COUNT(*) FROM job_events e WHERE e.job_id = j.id AND e.event = 'released')
         FROM jobs j WHERE kind = 'uplift'",
    )?;
    ensure!(
        rows == vec![vec![json!("queued"), json!(0), json!(0), json!(1)]],
        "{rows:?}"
    );
    let detail = server.get(&format!("/api/sweeps/{id}"))?.body;
    ensure!(detail["remaining"]["jobs"] == 1, "{detail}");
    Ok(())
}
