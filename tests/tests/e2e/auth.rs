//! With a token, every write and worker call (and the SQL console) needs it; reads stay open.

use std::time::Duration;

use anyhow::Result;
use serde_json::json;
use tests::{tiny_scene, Server, TempDir, Worker};

#[test]
fn writes_and_worker_calls_need_the_token() -> Result<()> {
    let dir = TempDir::new("auth");
    let server = Server::start(&dir, &["--token", "s3cret"])?;
    let created = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?;
    let id = created["id"].as_str().unwrap();
    let hash = "a".repeat(64);
    let protected = [
        ("POST", "/api/sweeps".to_string()),
        ("POST", format!("/api/sweeps/{id}/cancel")),
        ("POST", "/api/sql".to_string()),
        ("POST", "/api/jobs/claim".to_string()),
        ("POST", "/api/jobs/1/heartbeat".to_string()),
        ("POST", "/api/jobs/1/complete".to_string()),
        ("POST", "/api/jobs/1/fail".to_string()),
        ("GET", format!("/api/packings/{hash}")),
        ("PUT", format!("/api/packings/{hash}")),
    ];
    for token in [None, Some("wrong")] {
        for (method, path) in &protected {
            let url = format!("{}{path}", server.url);
            let req = match *method {
                "GET" => server.client().get(&url),
                "PUT" => server.client().put(&url).body("x"),
                _ => server
                    .client()
                    .post(&url)
                    .header("content-type", "application/json")
                    .body("{}"),
            };
            let req = match token {
                Some(t) => req.bearer_auth(t),
                None => req,
            };
            let resp = req.send()?;
            assert_eq!(
                resp.status().as_u16(),
                401,
                "{method} {path} with {token:?}"
            );
            let body: serde_json::Value = resp.json()?;
            assert_eq!(body["field"], "authorization");
        }
    }
    // Reads stay open.
    for path in ["/api/sweeps", "/healthz", "/api/openapi.json"] {
        let status = server
            .client()
            .get(format!("{}{path}", server.url))
            .send()?
            .status();
        assert_eq!(status.as_u16(), 200, "{path}");
    }
    // A worker with the token does the work.
    let worker = Worker::start(&dir, &server, "w", 1)?;
    let detail = server.wait_sweep(id, Duration::from_secs(30))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 1);
    worker.terminate()?;
    Ok(())
}
