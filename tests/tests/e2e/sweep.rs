//! A sweep of tiny scenes run to completion by two worker processes; then extended.

use std::io::Read;
use std::time::Duration;

use anyhow::Result;
use serde_json::json;
use tests::{tiny_scene, Server, TempDir, Worker};

#[test]
fn sweep_runs_to_completion_with_two_workers_and_extends_with_reuse() -> Result<()> {
    let dir = TempDir::new("sweep");
    let server = Server::start(&dir, &[])?;
    let def = json!({"name": "tiny", "scene": tiny_scene(),
                     "grid": {"v_inf": [0.5, 1.0, 2.0], "tau": [0.1, 1.0]}, "realizations": 2});
    let created = server.submit(&def)?;
    assert_eq!(created["jobs"], 12, "{created}");
    assert_eq!(created["packing_jobs"], 2);
    assert_eq!(created["estimate"]["uplift_tests"], 12);
    assert!(created["estimate"]["grain_steps"].as_f64().unwrap() > 0.0);
    assert!(created["estimate"]["core_seconds"].as_f64().unwrap() > 0.0);
    let id = created["id"].as_str().unwrap().to_string();

    let w1 = Worker::start(&dir, &server, "w1", 1)?;
    let w2 = Worker::start(&dir, &server, "w2", 1)?;
    let detail = server.wait_sweep(&id, Duration::from_secs(60))?;
    assert_eq!(detail["progress"]["state"], "done");
    assert_eq!(detail["progress"]["uplift"]["done"], 12, "{detail}");
    assert_eq!(detail["progress"]["packing"]["done"], 2);
    assert_eq!(detail["definition"]["grid"]["tau"], json!([0.1, 1.0]));

    // Every run is a row, over the API and over SQL, with distinct scenes.
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    assert_eq!(runs.as_array().unwrap().len(), 12);
    let n = server.sql_i64(&format!(
        "SELECT COUNT(DISTINCT run_id) FROM runs WHERE sweep_id = '{id}' AND f0 > 0"
    ))?;
    assert_eq!(n, 12);
    let seeds = server.sql(&format!(
        "SELECT DISTINCT seed FROM runs WHERE sweep_id = '{id}' ORDER BY seed"
    ))?;
    assert_eq!(seeds, vec![vec![json!(1)], vec![json!(2)]]);
    let workers = server.sql_i64("SELECT COUNT(DISTINCT worker) FROM results")?;
    assert!(workers >= 1);

    // The series is stored and served.
    let run_id = runs[0]["run_id"].as_i64().unwrap();
    let series = server.get(&format!("/api/runs/{run_id}/series"))?.body;
    let len = series["f"].as_array().unwrap().len();
    assert!(
        len > 10 && len == series["delta_y"].as_array().unwrap().len(),
        "{len}"
    );
    assert_eq!(server.get(&format!("/api/runs/{run_id}"))?.status, 200);

    // Fits: one per tau, with alpha both ways, the model and beta.
    let fits = server.get(&format!("/api/sweeps/{id}/fits"))?.body;
    let fits = fits.as_array().unwrap();
    assert_eq!(fits.len(), 2, "{fits:?}");
    for f in fits {
        assert_eq!(f["runs"], 6);
        assert_eq!(f["realizations"], 2);
        assert!(f["alpha"].is_number() && f["alpha_free"].is_number(), "{f}");
        assert!(
            f["alpha_spread"].is_number() && f["model_alpha"].is_number(),
            "{f}"
        );
        assert!(f["beta"].is_number(), "{f}");
    }
    assert_eq!(
        server.sql_i64(&format!(
            "SELECT COUNT(*) FROM fits WHERE sweep_id = '{id}'"
        ))?,
        2
    );

    // SSE: a finished sweep answers with its `end` event.
    let mut resp = server
        .client()
        .get(format!("{}/api/sweeps/{id}/events", server.url))
        .send()?;
    assert_eq!(resp.status().as_u16(), 200);
    let mut text = String::new();
    resp.read_to_string(&mut text)?;
    assert!(text.contains("event: end"), "{text}");

    // Extending the sweep runs only the new grid points and says which were reused.
    let mut bigger = def.clone();
    bigger["grid"]["v_inf"] = json!([0.5, 1.0, 2.0, 3.0]);
    let extended = server.submit(&bigger)?;
    assert_eq!(extended["jobs"], 16);
    assert_eq!(extended["estimate"]["reused_uplift_tests"], 12);
    assert_eq!(extended["estimate"]["new_uplift_tests"], 4);
    assert_eq!(extended["estimate"]["new_packings"], 0);
    assert_eq!(extended["reused"].as_array().unwrap().len(), 12);
    let id2 = extended["id"].as_str().unwrap();
    server.wait_sweep(id2, Duration::from_secs(60))?;
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM results")?,
        16,
        "each test ran once"
    );
    assert_eq!(
        server.sql_i64(&format!(
            "SELECT COUNT(*) FROM runs WHERE sweep_id = '{id2}' AND reused"
        ))?,
        12
    );
    server.assert_counts_kept()?;

    // The lists, the page, the API description.
    assert_eq!(server.get("/api/sweeps")?.body.as_array().unwrap().len(), 2);
    assert_eq!(server.get("/healthz")?.body["status"], "ok");
    let page = server
        .client()
        .get(format!("{}/", server.url))
        .send()?
        .text()?;
    assert!(page.contains("<html"));
    let api = server.get("/api/openapi.json")?.body;
    for path in [
        "/api/sweeps",
        "/api/sweeps/{id}/fits",
        "/api/jobs/claim",
        "/api/sql",
    ] {
        assert!(api["paths"][path].is_object(), "openapi lacks {path}");
    }

    // SIGTERM: both workers stop cleanly and account for their time.
    let (s1, s2) = (w1.terminate()?, w2.terminate()?);
    let jobs = s1["jobs"].as_u64().unwrap() + s2["jobs"].as_u64().unwrap();
    assert_eq!(jobs, 18, "12 + 4 uplift tests and 2 packings: {s1} {s2}");
    Ok(())
}

/// A worker's completion claims its next job in the same request (`next`: one request a job
/// instead of two): with one worker of one slot, only its first job (a packing) is claimed
/// on its own; each later one is leased by the completion before it, under the request id
/// `next:<job>:<token>`, and still runs exactly once.
#[test]
fn a_worker_claims_each_next_job_with_its_completion() -> Result<()> {
    let dir = TempDir::new("next");
    let server = Server::start(&dir, &[])?;
    let def = json!({"name": "next", "scene": tiny_scene(),
                     "grid": {"v_inf": [0.5, 1.0, 1.5, 2.0]}, "realizations": 2});
    let created = server.submit(&def)?;
    assert_eq!(created["jobs"], 8, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    let worker = Worker::start(&dir, &server, "w", 1)?;
    let detail = server.wait_sweep(&id, Duration::from_secs(60))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 8, "{detail}");
    let jobs = server.sql_i64("SELECT COUNT(*) FROM jobs")?;
    assert_eq!(
        jobs, 10,
        "8 uplift tests and the packings of their 2 realizations"
    );
    let by_completion =
        server.sql_i64("SELECT COUNT(*) FROM jobs WHERE claim_request LIKE 'next:%'")?;
    assert_eq!(
        by_completion,
        jobs - 1,
        "every job but the first claimed by a completion"
    );
    let first = server.sql("SELECT kind FROM jobs WHERE claim_request NOT LIKE 'next:%'")?;
    assert_eq!(first, vec![vec![json!("packing")]]);
    // Each ran once: one lease and one result each.
    let leases = server.sql_i64("SELECT COUNT(*) FROM job_events WHERE event = 'claimed'")?;
    assert_eq!(leases, jobs);
    assert_eq!(server.sql_i64("SELECT MAX(attempts) FROM jobs")?, 1);
    assert_eq!(server.sql_i64("SELECT COUNT(*) FROM results")?, 8);
    server.assert_counts_kept()?;
    let stats = worker.terminate()?;
    assert_eq!(stats["jobs"], 10, "{stats}");
    Ok(())
}
