//! Leases seen from a hand-driven worker: a result posted twice, one with a stale fencing
//! token, and a job that fails until its attempts run out. The results are real: this test
//! runs `dem` itself.

use std::time::Duration;

use anyhow::{Context, Result};
use serde_json::{json, Value};
use tests::{tiny_scene, wait_for, Server, TempDir};

fn claim(server: &Server) -> Result<Value> {
    let a = server.post("/api/jobs/claim", &json!({"worker": "hand", "wait_s": 5}))?;
    anyhow::ensure!(a.status == 200, "claim: {} {}", a.status, a.body);
    Ok(a.body)
}

/// Claims the packing job, prepares it with dem, uploads it and completes it.
fn prepare_packing(server: &Server) -> Result<()> {
    let job = claim(server)?;
    assert_eq!(job["kind"], "packing");
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing = dem::packing::prepare(&params, &dem::Control::none())?;
    let hash = job["packing_hash"].as_str().context("hash")?;
    let put = server.put_bytes(&format!("/api/packings/{hash}"), packing.to_bytes())?;
    assert_eq!(put.status, 204, "{:?}", put.body);
    let done = server.post(
        &format!("/api/jobs/{}/complete", job["id"]),
        &json!({"token": job["token"]}),
    )?;
    assert_eq!(done.status, 200, "{:?}", done.body);
    Ok(())
}

#[test]
fn duplicate_and_stale_completions_are_never_counted_twice() -> Result<()> {
    let dir = TempDir::new("leases");
    let server = Server::start(&dir, &["--lease-s", "0.5", "--max-attempts", "5"])?;
    let created = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    prepare_packing(&server)?;

    // First lease: compute a real result, but let the lease expire before reporting.
    let first = claim(&server)?;
    assert_eq!(first["kind"], "uplift");
    let id = first["id"].as_i64().unwrap();
    let scene: dem::Scene = serde_json::from_value(first["payload"].clone())?;
    let hash = first["packing_hash"].as_str().unwrap();
    let bytes = server
        .client()
        .get(format!("{}/api/packings/{hash}", server.url))
        .send()?
        .bytes()?;
    let packing = dem::Packing::from_bytes(&bytes)?;
    let result = dem::uplift::run(&scene, &packing, &dem::Control::none())?;
    wait_for("the lease to expire", Duration::from_secs(10), || {
        let st = server
            .sql(&format!("SELECT state FROM jobs WHERE id = {id}"))
            .ok()?;
        (st[0][0] == "queued").then_some(())
    })?;
    let second = claim(&server)?;
    assert_eq!(second["id"], id);
    let (t1, t2) = (
        first["token"].as_i64().unwrap(),
        second["token"].as_i64().unwrap(),
    );
    assert!(t2 > t1, "fencing token grows: {t1} -> {t2}");

    let complete = |token: i64| {
        server.post(
            &format!("/api/jobs/{id}/complete"),
            &json!({"token": token, "result": result}),
        )
    };
    let hb = server.post(
        &format!("/api/jobs/{id}/heartbeat"),
        &json!({"token": t1, "progress": 0.5}),
    )?;
    assert_eq!((hb.status, hb.field()), (409, "token"), "{:?}", hb.body);
    let stale = complete(t1)?;
    assert_eq!(
        (stale.status, stale.field()),
        (409, "token"),
        "{:?}",
        stale.body
    );
    let ok = complete(t2)?;
    assert_eq!(
        (ok.status, ok.body["status"].as_str()),
        (200, Some("accepted")),
        "{:?}",
        ok.body
    );
    let again = complete(t2)?;
    assert_eq!(
        (again.status, again.body["status"].as_str()),
        (200, Some("duplicate"))
    );
    let stale_after = complete(t1)?;
    assert_eq!(stale_after.status, 409);

    assert_eq!(server.sql_i64("SELECT COUNT(*) FROM results")?, 1);
    assert_eq!(
        server.sql_i64(&format!("SELECT token FROM results WHERE job_id = {id}"))?,
        t2
    );
    let events = server.sql(&format!(
        "SELECT event FROM job_events WHERE job_id = {id} ORDER BY id"
    ))?;
    let events: Vec<&str> = events.iter().filter_map(|r| r[0].as_str()).collect();
    assert_eq!(
        events,
        [
            "claimed",
            "expired",
            "claimed",
            "stale",
            "done",
            "duplicate",
            "stale"
        ]
    );
    let sweep = created["id"].as_str().unwrap();
    let detail = server.wait_sweep(sweep, Duration::from_secs(10))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 1);
    Ok(())
}

#[test]
fn a_completion_can_claim_the_next_job_in_the_same_call() -> Result<()> {
    let dir = TempDir::new("next");
    let server = Server::start(&dir, &[])?;
    server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0, 2.0]}}))?;
    let next = json!({"worker": "hand"});

    // The packing's completion queues both uplift tests and claims the first of them.
    let job = claim(&server)?;
    assert_eq!(job["kind"], "packing");
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing = dem::packing::prepare(&params, &dem::Control::none())?;
    let hash = job["packing_hash"].as_str().context("hash")?;
    let put = server.put_bytes(&format!("/api/packings/{hash}"), packing.to_bytes())?;
    assert_eq!(put.status, 204, "{:?}", put.body);
    let done = server.post(
        &format!("/api/jobs/{}/complete", job["id"]),
        &json!({"token": job["token"], "next": next}),
    )?;
    assert_eq!(done.status, 200, "{:?}", done.body);
    assert_eq!(done.body["status"], "accepted");
    let a = done.body["next"].clone();
    assert_eq!(a["kind"], "uplift", "{:?}", done.body);
    let scene: dem::Scene = serde_json::from_value(a["payload"].clone())?;
    let result = dem::uplift::run(&scene, &packing, &dem::Control::none())?;
    let complete = |job: &Value, token: &Value| {
        server.post(
            &format!("/api/jobs/{}/complete", job["id"]),
            &json!({"token": token, "result": result, "next": next}),
        )
    };

    let ok = complete(&a, &a["token"])?;
    assert_eq!(ok.body["status"], "accepted", "{:?}", ok.body);
    let b = ok.body["next"].clone();
    assert_eq!(b["kind"], "uplift", "{:?}", ok.body);
    assert_ne!(a["id"], b["id"]);
    // A duplicate is answered as such; the queue is empty, so no next job.
    let again = complete(&a, &a["token"])?;
    assert_eq!(again.body["status"], "duplicate", "{:?}", again.body);
    assert!(again.body.get("next").is_none(), "{:?}", again.body);
    // A stale token is refused and claims nothing: b keeps its lease.
    let stale = complete(&b, &json!(b["token"].as_i64().unwrap() - 1))?;
    assert_eq!(
        (stale.status, stale.field()),
        (409, "token"),
        "{:?}",
        stale.body
    );
    let last = complete(&b, &b["token"])?;
    assert_eq!(last.body["status"], "accepted", "{:?}", last.body);
    assert!(last.body.get("next").is_none(), "{:?}", last.body);

    assert_eq!(server.sql_i64("SELECT COUNT(*) FROM results")?, 2);
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM job_events WHERE event = 'claimed'")?,
        3
    );
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM job_events WHERE event = 'done'")?,
        3
    );
    // The plain claim still works, and answers 204 on an empty queue.
    let none = server.post("/api/jobs/claim", &json!({"worker": "hand", "wait_s": 0}))?;
    assert_eq!(none.status, 204);
    Ok(())
}

#[test]
fn a_job_fails_for_good_after_its_attempts_with_its_error_kept() -> Result<()> {
    let dir = TempDir::new("attempts");
    let server = Server::start(&dir, &["--max-attempts", "3"])?;
    let created = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    prepare_packing(&server)?;
    for attempt in 1..=3 {
        let job = claim(&server)?;
        assert_eq!(job["attempt"], attempt);
        let a = server.post(
            &format!("/api/jobs/{}/fail", job["id"]),
            &json!({"token": job["token"], "error": format!("boom {attempt}")}),
        )?;
        let expected = if attempt < 3 { "queued" } else { "failed" };
        assert_eq!(a.body["state"], expected, "{:?}", a.body);
    }
    let row = server.sql("SELECT state, attempts, error FROM jobs WHERE kind = 'uplift'")?;
    assert_eq!(row[0], vec![json!("failed"), json!(3), json!("boom 3")]);
    let detail = server.wait_sweep(created["id"].as_str().unwrap(), Duration::from_secs(10))?;
    assert_eq!(detail["progress"]["uplift"]["failed"], 1);
    // Nothing is left to claim.
    let a = server.post("/api/jobs/claim", &json!({"worker": "hand", "wait_s": 0}))?;
    assert_eq!(a.status, 204);
    Ok(())
}
