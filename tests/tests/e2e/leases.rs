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

/// Runs the claimed uplift job `job` with dem on its packing, fetched from the coordinator.
fn run_uplift(server: &Server, job: &Value) -> Result<dem::UpliftResult> {
    let scene: dem::Scene = serde_json::from_value(job["payload"].clone())?;
    let hash = job["packing_hash"].as_str().context("hash")?;
    let bytes = server
        .client()
        .get(format!("{}/api/packings/{hash}", server.url))
        .send()?
        .bytes()?;
    let packing = dem::Packing::from_bytes(&bytes)?;
    Ok(dem::uplift::run(&scene, &packing, &dem::Control::none())?)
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
    let result = run_uplift(&server, &first)?;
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
    server.assert_counts_kept()?;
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
    // Each job's own result (a completion is checked against its job's scene).
    let result_of = |job: &Value| -> Result<dem::UpliftResult> {
        let scene: dem::Scene = serde_json::from_value(job["payload"].clone())?;
        Ok(dem::uplift::run(&scene, &packing, &dem::Control::none())?)
    };
    let complete = |job: &Value, token: &Value| -> Result<tests::Answer> {
        server.post(
            &format!("/api/jobs/{}/complete", job["id"]),
            &json!({"token": token, "result": result_of(job)?, "next": next}),
        )
    };

    let ok = complete(&a, &a["token"])?;
    assert_eq!(ok.body["status"], "accepted", "{:?}", ok.body);
    let b = ok.body["next"].clone();
    assert_eq!(b["kind"], "uplift", "{:?}", ok.body);
    assert_ne!(a["id"], b["id"]);
    // A repeat (its answer lost, say) is a duplicate and answers the same next job, same
    // lease: it claims nothing more. (Before issue 12 it claimed one more job per repeat;
    // here the queue is empty, which used to hide that.)
    for _ in 0..2 {
        let again = complete(&a, &a["token"])?;
        assert_eq!(again.body["status"], "duplicate", "{:?}", again.body);
        assert_eq!(
            (&again.body["next"]["id"], &again.body["next"]["token"]),
            (&b["id"], &b["token"]),
            "{:?}",
            again.body
        );
    }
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
    server.assert_counts_kept()?;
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
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn a_deterministic_failure_fails_the_job_at_its_first_attempt() -> Result<()> {
    // The engine is deterministic: a numerically unsafe scene fails the same way on every
    // attempt, so the worker says so and the job is not retried (max_attempts 3 unused).
    let dir = TempDir::new("deterministic");
    let server = Server::start(&dir, &["--max-attempts", "3"])?;
    let created = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0, 2.0]}}))?;
    prepare_packing(&server)?;
    let job = claim(&server)?;
    assert_eq!(job["attempt"], 1);
    let a = server.post(
        &format!("/api/jobs/{}/fail", job["id"]),
        &json!({"token": job["token"], "error": "unstable: overlap", "deterministic": true}),
    )?;
    assert_eq!(a.body["state"], "failed", "{:?}", a.body);
    // A plain failure of the other test is still retried.
    let other = claim(&server)?;
    let b = server.post(
        &format!("/api/jobs/{}/fail", other["id"]),
        &json!({"token": other["token"], "error": "lost the packing"}),
    )?;
    assert_eq!(b.body["state"], "queued", "{:?}", b.body);
    let rows = server.sql(&format!(
        "SELECT state, attempts, error FROM jobs WHERE id = {}",
        job["id"]
    ))?;
    assert_eq!(
        rows[0],
        vec![json!("failed"), json!(1), json!("unstable: overlap")]
    );
    let detail = server.get(&format!(
        "/api/sweeps/{}",
        created["id"].as_str().unwrap_or("")
    ))?;
    assert_eq!(
        detail.body["progress"]["uplift"]["failed"], 1,
        "{}",
        detail.body
    );
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn claims_and_completions_with_next_are_idempotent() -> Result<()> {
    let dir = TempDir::new("idempotent");
    let server = Server::start(&dir, &[])?;
    server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0, 2.0, 3.0, 4.0]}}))?;
    let claim_with = |request: &str| {
        server.post(
            "/api/jobs/claim",
            &json!({"worker": "hand", "wait_s": 1, "request_id": request}),
        )
    };
    // A claim whose answer was lost, retried with the same request id: the same lease.
    let first = claim_with("r-1")?;
    assert_eq!(first.status, 200, "{:?}", first.body);
    for _ in 0..2 {
        let again = claim_with("r-1")?;
        assert_eq!(
            (&again.body["id"], &again.body["token"]),
            (&first.body["id"], &first.body["token"])
        );
    }
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM job_events WHERE event = 'claimed'")?,
        1,
        "three claims with one request id are one claim"
    );
    // Another worker cannot take that lease by guessing the id.
    let other = server.post(
        "/api/jobs/claim",
        &json!({"worker": "thief", "wait_s": 0, "request_id": "r-1"}),
    )?;
    assert_eq!(other.status, 204, "{:?}", other.body);
    let bad = server.post(
        "/api/jobs/claim",
        &json!({"worker": "hand", "wait_s": 0, "request_id": ""}),
    )?;
    assert_eq!((bad.status, bad.field()), (422, "request_id"));

    // The packing, then a completion with next sent three times: one next job.
    let job = first.body;
    assert_eq!(job["kind"], "packing");
    let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
    let packing = dem::packing::prepare(&params, &dem::Control::none())?;
    let hash = job["packing_hash"].as_str().context("hash")?;
    assert_eq!(
        server
            .put_bytes(&format!("/api/packings/{hash}"), packing.to_bytes())?
            .status,
        204
    );
    let body = json!({"token": job["token"], "next": {"worker": "hand"}});
    let answers: Vec<Value> = (0..3)
        .map(|_| {
            server
                .post(&format!("/api/jobs/{}/complete", job["id"]), &body)
                .map(|a| a.body)
        })
        .collect::<Result<_>>()?;
    assert_eq!(answers[0]["status"], "accepted");
    for a in &answers[1..] {
        assert_eq!(a["status"], "duplicate");
        assert_eq!(
            (&a["next"]["id"], &a["next"]["token"]),
            (&answers[0]["next"]["id"], &answers[0]["next"]["token"])
        );
    }
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM jobs WHERE state = 'leased'")?,
        1,
        "three completions with next leased one job"
    );
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM jobs WHERE kind = 'uplift' AND state = 'queued'")?,
        3
    );
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn an_expired_lease_is_revived_by_its_heartbeat_and_not_charged() -> Result<()> {
    let dir = TempDir::new("revive");
    let server = Server::start(&dir, &["--lease-s", "0.5", "--max-attempts", "1"])?;
    server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    let job = claim(&server)?;
    let id = job["id"].as_i64().context("id")?;
    let row = || {
        server.sql(&format!(
            "SELECT state, attempts, expirations FROM jobs WHERE id = {id}"
        ))
    };
    // The worker goes silent past its lease: the job is queued again, the attempt refunded
    // (with --max-attempts 1 a charged expiry would have failed it for good).
    wait_for("the lease to expire", Duration::from_secs(10), || {
        let r = row().ok()?;
        (r[0][0] == "queued").then_some(())
    })?;
    assert_eq!(row()?[0], vec![json!("queued"), json!(0), json!(1)]);
    // Its heartbeat comes back before anyone claimed it: the lease lives again.
    let hb = server.post(
        &format!("/api/jobs/{id}/heartbeat"),
        &json!({"token": job["token"], "progress": 0.5}),
    )?;
    assert_eq!(hb.status, 200, "{:?}", hb.body);
    assert_eq!(row()?[0], vec![json!("leased"), json!(1), json!(1)]);
    let events = server.sql(&format!(
        "SELECT event FROM job_events WHERE job_id = {id} ORDER BY id"
    ))?;
    let events: Vec<&str> = events.iter().filter_map(|r| r[0].as_str()).collect();
    assert_eq!(events, ["claimed", "expired", "revived"]);
    // A stale token never revives.
    let stale = server.post(
        &format!("/api/jobs/{id}/heartbeat"),
        &json!({"token": job["token"].as_i64().unwrap_or(0) - 1, "progress": 0.5}),
    )?;
    assert_eq!(stale.status, 409);
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn a_completion_for_another_job_or_scene_is_refused() -> Result<()> {
    let dir = TempDir::new("mismatch");
    let mut server = Server::start(&dir, &[])?;
    server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0, 2.0]}}))?;
    prepare_packing(&server)?;
    let a = claim(&server)?;
    let b = claim(&server)?;
    let result_b = run_uplift(&server, &b)?;
    let refuses = |server: &Server| -> Result<()> {
        // b's result posted as a's: it took the steps of b's scene (v_inf 2 reaches the stop
        // displacement sooner), not a's.
        let wrong = server.post(
            &format!("/api/jobs/{}/complete", a["id"]),
            &json!({"token": a["token"], "result": result_b}),
        )?;
        assert_eq!(
            (wrong.status, wrong.field()),
            (422, "result.steps"),
            "{:?}",
            wrong.body
        );
        // A completion naming another job's hash.
        let wrong = server.post(
            &format!("/api/jobs/{}/complete", b["id"]),
            &json!({"token": b["token"], "result": result_b, "job_hash": a["hash"]}),
        )?;
        assert_eq!(
            (wrong.status, wrong.field()),
            (422, "job_hash"),
            "{:?}",
            wrong.body
        );
        assert_eq!(server.sql_i64("SELECT COUNT(*) FROM results")?, 0);
        Ok(())
    };
    // Checked against the jobs as the coordinator remembers them from their claims, then,
    // restarted, against their rows.
    refuses(&server)?;
    let port = server.port();
    server.kill9();
    let server = Server::start_on(&dir, &format!("127.0.0.1:{port}"), &[])?;
    refuses(&server)?;
    // The right one is taken.
    let ok = server.post(
        &format!("/api/jobs/{}/complete", b["id"]),
        &json!({"token": b["token"], "result": result_b, "job_hash": b["hash"]}),
    )?;
    assert_eq!(ok.body["status"], "accepted", "{:?}", ok.body);
    let stored = format!("SELECT COUNT(*) FROM results WHERE job_id = {}", b["id"]);
    assert_eq!(server.sql_i64(&stored)?, 1);
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn a_series_sent_packed_is_stored_and_served_as_the_same_series_sent_as_json() -> Result<()> {
    let dir = TempDir::new("packed");
    let server = Server::start(&dir, &[])?;
    // Two tests on one packing whose scenes differ only in what the coordinator does not
    // check a result against (the sampling: not dt, steps or the packing).
    let grid = json!({"sample_interval": [0.002, 0.003]});
    server.submit(&json!({"scene": tiny_scene(), "grid": grid}))?;
    prepare_packing(&server)?;
    let a = claim(&server)?;
    let b = claim(&server)?;
    assert_eq!(
        (&a["packed_series"], &b["packed_series"]),
        (&json!(true), &json!(true)),
        "the coordinator asks for packed series: {a}"
    );
    // One real result for both: once as JSON arrays, once packed.
    let result = run_uplift(&server, &a)?;
    assert!(result.series.len() > 100, "{}", result.series.len());
    let packed = protocol::PackedSeries::pack(&result.series);
    let mut bare = result.clone();
    bare.series = dem::uplift::Series::default();
    let complete =
        |job: &Value, body: Value| server.post(&format!("/api/jobs/{}/complete", job["id"]), &body);

    // Refused: a packed series beside the result's own, not whole samples, not base64.
    for refused in [
        json!({"token": b["token"], "result": result, "series_f32": packed}),
        json!({"token": b["token"], "result": bare, "series_f32": "AAAAAA=="}),
        json!({"token": b["token"], "result": bare, "series_f32": "not base64!"}),
    ] {
        let answer = complete(&b, refused)?;
        assert_eq!(
            (answer.status, answer.field()),
            (400, "series_f32"),
            "{:?}",
            answer.body
        );
    }

    let by_json = complete(&a, json!({"token": a["token"], "result": result}))?;
    assert_eq!(by_json.body["status"], "accepted", "{:?}", by_json.body);
    let by_packed = complete(
        &b,
        json!({"token": b["token"], "result": bare, "series_f32": packed}),
    )?;
    assert_eq!(by_packed.body["status"], "accepted", "{:?}", by_packed.body);

    // Stored byte for byte alike: the series, its length, the rest of the result.
    let rows = server.sql(&format!(
        "SELECT hex(series), series_len, result, f0, steps FROM results
         WHERE job_id IN ({}, {}) ORDER BY job_id",
        a["id"], b["id"]
    ))?;
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0], rows[1]);
    assert_eq!(rows[0][1], json!(result.series.len()));
    // Served alike: the f32 values of the series.
    let served = |job: &Value| -> Result<Value> {
        Ok(server.get(&format!("/api/runs/{}/series", job["id"]))?.body)
    };
    let (sa, sb) = (served(&a)?, served(&b)?);
    assert_eq!(sa["f"], sb["f"]);
    assert_eq!(sa["t"], sb["t"]);
    // (As f32: serde_json's default float parser may miss the served f64 by an ulp.)
    let served_f: Vec<f32> = serde_json::from_value(sb["f"].clone())?;
    let f32s: Vec<f32> = result.series.f.iter().map(|v| *v as f32).collect();
    assert_eq!(served_f, f32s);
    server.assert_counts_kept()?;
    Ok(())
}
