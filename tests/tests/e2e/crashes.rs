//! kill -9 of a worker mid-job, and of the coordinator mid-sweep.

use std::time::Duration;

use anyhow::Result;
use serde_json::{json, Value};
use tests::{slow_scene, wait_for, Server, TempDir, Worker};

/// The id of the sweep's uplift test once a worker holds its lease (waits up to 30 s).
fn leased_uplift(server: &Server) -> Result<i64> {
    wait_for(
        "the uplift test to be leased",
        Duration::from_secs(30),
        || {
            let rows = server
                .sql("SELECT id FROM jobs WHERE kind = 'uplift' AND state = 'leased'")
                .ok()?;
            rows.first().and_then(|r| r[0].as_i64())
        },
    )
}

#[test]
fn a_worker_killed_mid_job_has_its_job_released_after_the_lease() -> Result<()> {
    let dir = TempDir::new("kill-worker");
    let server = Server::start(&dir, &["--lease-s", "1"])?;
    let mut scene = slow_scene();
    scene["stop_displacement"] = json!(6);
    let created = server.submit(&json!({"scene": scene, "grid": {"v_inf": [0.05]}}))?;
    let id = created["id"].as_str().unwrap();

    let mut a = Worker::start(&dir, &server, "a", 1)?;
    let job = leased_uplift(&server)?;
    a.kill9();
    let b = Worker::start(&dir, &server, "b", 1)?;
    let detail = server.wait_sweep(id, Duration::from_secs(60))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 1, "{detail}");

    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM results")?,
        1,
        "no duplicate rows"
    );
    let row = server.sql(&format!(
        "SELECT attempts, expirations, token, (SELECT worker FROM results WHERE job_id = {job})
         FROM jobs WHERE id = {job}"
    ))?;
    // The lost worker's lease is not charged (before issue 12: attempts 2): one attempt,
    // one expiry, two claims.
    assert_eq!(row[0], vec![json!(1), json!(1), json!(2), json!("b")]);
    let events = server.sql(&format!(
        "SELECT event, worker FROM job_events WHERE job_id = {job} ORDER BY id"
    ))?;
    let expected: Vec<Vec<Value>> = vec![
        vec![json!("claimed"), json!("a")],
        vec![json!("expired"), json!("a")],
        vec![json!("claimed"), json!("b")],
        vec![json!("done"), json!("b")],
    ];
    assert_eq!(events, expected);
    b.terminate()?;
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn the_coordinator_killed_mid_sweep_restarts_on_the_same_file_and_finishes() -> Result<()> {
    let dir = TempDir::new("kill-server");
    let mut server = Server::start(&dir, &["--lease-s", "2"])?;
    let mut scene = slow_scene();
    scene["stop_displacement"] = json!(1);
    let created = server.submit(&json!({"scene": scene,
        "grid": {"v_inf": [0.1, 0.12, 0.14, 0.16]}, "realizations": 2}))?;
    let id = created["id"].as_str().unwrap().to_string();
    let worker = Worker::start(&dir, &server, "w", 1)?;

    wait_for("two finished runs", Duration::from_secs(60), || {
        let n = server.sql_i64("SELECT COUNT(*) FROM results").ok()?;
        (n >= 2).then_some(())
    })?;
    server.kill9();
    let before = {
        let conn = rusqlite::Connection::open(&server.db)?;
        let mut stmt = conn.prepare("SELECT job_id, f0, token FROM results ORDER BY job_id")?;
        let rows = stmt.query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, f64>(1)?,
                r.get::<_, i64>(2)?,
            ))
        })?;
        rows.collect::<Result<Vec<_>, _>>()?
    };
    assert!(
        before.len() >= 2 && before.len() < 8,
        "{} finished before the kill",
        before.len()
    );

    // Meanwhile the worker keeps retrying; the new coordinator on the same port takes over.
    std::thread::sleep(Duration::from_millis(300));
    let server = Server::start_on(
        &dir,
        &format!("127.0.0.1:{}", server.port()),
        &["--lease-s", "2"],
    )?;
    let detail = server.wait_sweep(&id, Duration::from_secs(90))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 8, "{detail}");
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM results")?,
        8,
        "no duplicate rows"
    );
    for (job, f0, token) in before {
        let row = server.sql(&format!(
            "SELECT f0, token FROM results WHERE job_id = {job}"
        ))?;
        assert_eq!(
            row[0],
            vec![json!(f0), json!(token)],
            "result of job {job} intact"
        );
    }
    let fits = server.get(&format!("/api/sweeps/{id}/fits"))?.body;
    assert_eq!(fits.as_array().map(Vec::len), Some(1));
    worker.terminate()?;
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn a_coordinator_down_longer_than_the_lease_keeps_the_running_job() -> Result<()> {
    let dir = TempDir::new("down-past-lease");
    let mut server = Server::start(&dir, &["--lease-s", "2"])?;
    let mut scene = slow_scene();
    scene["stop_displacement"] = json!(6);
    let created = server.submit(&json!({"scene": scene, "grid": {"v_inf": [0.02]}}))?;
    let id = created["id"].as_str().unwrap().to_string();
    let worker = Worker::start(&dir, &server, "w", 1)?;
    let job = leased_uplift(&server)?;
    std::thread::sleep(Duration::from_millis(500));
    server.kill9();
    // Down for 1.5 leases while the worker keeps computing.
    std::thread::sleep(Duration::from_secs(3));
    let server = Server::start_on(
        &dir,
        &format!("127.0.0.1:{}", server.port()),
        &["--lease-s", "2"],
    )?;
    let detail = server.wait_sweep(&id, Duration::from_secs(120))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 1, "{detail}");
    let row = server.sql(&format!(
        "SELECT attempts, expirations, token, (SELECT token FROM results WHERE job_id = {job})
         FROM jobs WHERE id = {job}"
    ))?;
    // Before issue 12: expired at start-up, the worker's heartbeat refused (409), the test
    // thrown away and run again as attempt 2.
    assert_eq!(
        row[0],
        vec![json!(1), json!(0), json!(1), json!(1)],
        "the running test finished under its first lease"
    );
    let events = server.sql(&format!(
        "SELECT event FROM job_events WHERE job_id = {job} ORDER BY id"
    ))?;
    let events: Vec<&str> = events.iter().filter_map(|r| r[0].as_str()).collect();
    assert_eq!(events, ["claimed", "done"]);
    worker.terminate()?;
    server.assert_counts_kept()?;
    Ok(())
}
