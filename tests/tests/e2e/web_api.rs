//! The endpoints behind the page: the dry-run estimate, the CSV of runs, failed jobs with
//! their error text, the list's event stream, the embedded static files and the validation
//! report.

use std::io::Read;
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{tiny_scene, Server, TempDir, Worker};

fn stored(server: &Server) -> Result<Vec<Vec<Value>>> {
    server.sql("SELECT (SELECT COUNT(*) FROM sweeps), (SELECT COUNT(*) FROM jobs)")
}

#[test]
fn estimate_is_a_dry_run_with_the_same_field_errors_as_a_submission() -> Result<()> {
    let dir = TempDir::new("estimate");
    let server = Server::start(&dir, &[])?;
    let def = json!({"name": "e", "scene": tiny_scene(), "grid": {"v_inf": [0.5, 1.0]},
                     "realizations": 2});
    let a = server.post("/api/sweeps/estimate", &def)?;
    ensure!(a.status == 200, "{} {}", a.status, a.body);
    assert_eq!(a.body["uplift_tests"], 4);
    assert_eq!(a.body["new_uplift_tests"], 4);
    assert_eq!(a.body["packings"], 2);
    assert!(a.body["core_seconds"].as_f64().unwrap() > 0.0);
    assert_eq!(
        stored(&server)?,
        vec![vec![json!(0), json!(0)]],
        "nothing stored"
    );

    for (bad, field) in [
        (json!({"grid": {"v_inf": [1, -1]}}), "grid.v_inf[1]"),
        (
            json!({"scene": {"tau": 0}, "grid": {"v_inf": [1]}}),
            "scene.tau",
        ),
        (
            json!({"grid": {"v_inf": [1]}, "realizations": 0}),
            "realizations",
        ),
        (json!({"grid": {"bogus": [1]}}), "grid.bogus"),
    ] {
        let e = server.post("/api/sweeps/estimate", &bad)?;
        let s = server.post("/api/sweeps", &bad)?;
        assert!(
            (400..500).contains(&e.status),
            "{bad}: {} {}",
            e.status,
            e.body
        );
        assert_eq!((e.status, e.field()), (s.status, s.field()), "{bad}");
        assert_eq!(e.field(), field, "{bad}: {}", e.body);
    }
    assert_eq!(stored(&server)?, vec![vec![json!(0), json!(0)]]);

    // After the sweep ran, the same definition is all reuse.
    let id = server.submit(&def)?["id"].as_str().unwrap().to_string();
    let worker = Worker::start(&dir, &server, "w", 2)?;
    server.wait_sweep(&id, Duration::from_secs(60))?;
    let again = server.post("/api/sweeps/estimate", &def)?.body;
    assert_eq!(again["reused_uplift_tests"], 4, "{again}");
    assert_eq!(again["new_uplift_tests"], 0);
    assert_eq!(again["new_packings"], 0);
    assert_eq!(again["grain_steps"], 0.0);

    // The runs as CSV: the JSON's rows and columns.
    let resp = server
        .client()
        .get(format!("{}/api/sweeps/{id}/runs.csv", server.url))
        .send()?;
    assert_eq!(resp.status(), 200);
    let header = |name: &str| {
        resp.headers()
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string()
    };
    assert!(header("content-type").starts_with("text/csv"));
    assert!(header("content-disposition").contains(&format!("sweep-{id}-runs.csv")));
    let csv = resp.text()?;
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 5, "{csv}");
    let columns: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(columns[0], "run_id");
    assert!(columns.contains(&"f0") && columns.contains(&"f_post") && columns.contains(&"tau"));
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let f0 = columns.iter().position(|c| *c == "f0").unwrap();
    for (line, run) in lines[1..].iter().zip(runs.as_array().unwrap()) {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), columns.len(), "{line}");
        assert_eq!(cells[0], run["run_id"].to_string());
        let x: f64 = cells[f0].parse()?;
        assert_eq!(x, run["f0"].as_f64().unwrap(), "f0 round-trips exactly");
    }
    let missing = server.get("/api/sweeps/00000000-0000-0000-0000-000000000000/runs.csv")?;
    assert_eq!((missing.status, missing.field()), (404, "id"));
    drop(worker);
    Ok(())
}

#[test]
fn failed_jobs_are_listed_with_their_error_and_counted_in_the_list() -> Result<()> {
    let dir = TempDir::new("failed");
    let server = Server::start(&dir, &["--max-attempts", "1"])?;
    let id = server
        .submit(&json!({"name": "f", "scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?["id"]
        .as_str()
        .unwrap()
        .to_string();
    let none = server.get(&format!("/api/sweeps/{id}/failed"))?;
    assert_eq!((none.status, none.body.clone()), (200, json!([])));
    let job = server
        .post("/api/jobs/claim", &json!({"worker": "hand", "wait_s": 5}))?
        .body;
    assert_eq!(job["kind"], "packing", "{job}");
    let a = server.post(
        &format!("/api/jobs/{}/fail", job["id"]),
        &json!({"token": job["token"], "error": "boom: the packing would not settle"}),
    )?;
    assert_eq!(a.body["state"], "failed", "{}", a.body);
    let failed = server.get(&format!("/api/sweeps/{id}/failed"))?.body;
    let failed = failed.as_array().context("failed jobs")?;
    // The packing, and the uplift test that needed it.
    assert_eq!(failed.len(), 2, "{failed:?}");
    assert_eq!(failed[0]["kind"], "packing");
    assert_eq!(failed[0]["error"], "boom: the packing would not settle");
    assert_eq!(failed[0]["attempts"], 1);
    assert_eq!(failed[1]["kind"], "uplift");
    assert_eq!(failed[1]["point"], 0);
    assert!(failed[1]["error"]
        .as_str()
        .is_some_and(|e| e.contains("boom")));
    assert!(failed[1]["payload"]
        .as_str()
        .is_some_and(|p| p.contains("v_inf")));
    let list = server.get("/api/sweeps")?.body;
    let summary = &list[0];
    assert_eq!(summary["id"], id.as_str());
    assert_eq!(summary["progress"]["packing"]["failed"], 1, "{summary}");
    assert_eq!(summary["progress"]["uplift"]["failed"], 1);
    assert_eq!(summary["progress"]["uplift"]["expired"], 0);
    assert_eq!(summary["done"], 0);
    Ok(())
}

#[test]
fn the_page_and_its_files_are_served_from_the_binary_and_the_list_streams() -> Result<()> {
    let dir = TempDir::new("static");
    let server = Server::start(&dir, &[])?;
    let get = |path: &str, gzip: bool| {
        let mut req = server.client().get(format!("{}{path}", server.url));
        if gzip {
            req = req.header("accept-encoding", "gzip");
        }
        req.send()
    };
    let page = get("/", false)?;
    assert_eq!(page.status(), 200);
    let html = page.text()?;
    assert!(html.contains("/static/app.js") && html.contains("/static/plotly-basic-3.7.0.min.js"));
    assert!(
        !html.contains("convergence.js"),
        "the convergence panel's code loads on demand, not with the page"
    );
    assert!(
        !html.contains("grains.js"),
        "the grains' drawing loads on demand, not with the page"
    );
    for (path, kind) in [
        ("/static/app.js", "text/javascript"),
        ("/static/convergence.js", "text/javascript"),
        ("/static/grains.js", "text/javascript"),
        ("/static/style.css", "text/css"),
        ("/static/plotly-basic-3.7.0.min.js", "text/javascript"),
        ("/static/plotly-LICENSE.txt", "text/plain"),
    ] {
        let r = get(path, false)?;
        assert_eq!(r.status(), 200, "{path}");
        let ct = r.headers()["content-type"].to_str()?.to_string();
        assert!(ct.starts_with(kind), "{path}: {ct}");
        assert!(!r.bytes()?.is_empty());
    }
    let zipped = get("/static/plotly-basic-3.7.0.min.js", true)?;
    assert_eq!(zipped.headers()["content-encoding"], "gzip");
    let n = zipped.bytes()?.len();
    assert!(n < 500_000, "gzip sends {n} bytes");
    assert_eq!(get("/static/nope.js", false)?.status(), 404);

    // The page links to the validation report, served as HTML with every figure it shows.
    assert!(
        html.contains("href=\"/validation\""),
        "the page links to the report"
    );
    let report = get("/validation", false)?;
    assert_eq!(report.status(), 200);
    assert!(report.headers()["content-type"]
        .to_str()?
        .starts_with("text/html"));
    let report = report.text()?;
    assert!(
        report.contains("<table>") && report.contains("Validation"),
        "{report:.300}"
    );
    let figures: Vec<&str> = report
        .split("src=\"validation/")
        .skip(1)
        .filter_map(|s| s.split('"').next())
        .collect();
    assert!(figures.len() >= 7, "figures in the report: {figures:?}");
    for f in figures {
        let r = get(&format!("/validation/{f}"), false)?;
        assert_eq!(r.status(), 200, "{f}");
        assert_eq!(r.headers()["content-type"], "image/svg+xml", "{f}");
        assert!(r.text()?.contains("<svg"), "{f}");
    }
    assert_eq!(get("/validation/nope.svg", false)?.status(), 404);

    // The list's stream: the first event is the list (here one sweep), never gzipped.
    let id = server.submit(&json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}}))?["id"]
        .as_str()
        .unwrap()
        .to_string();
    let mut stream = get("/api/events", true)?;
    assert!(stream.headers()["content-type"]
        .to_str()?
        .starts_with("text/event-stream"));
    assert!(stream.headers().get("content-encoding").is_none());
    let mut text = String::new();
    let mut buf = [0u8; 4096];
    while !text.contains("\n\n") {
        let n = stream.read(&mut buf)?;
        ensure!(n > 0, "the stream ended: {text}");
        text.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    assert!(text.starts_with("event: sweeps\n"), "{text}");
    let data = text
        .lines()
        .find_map(|l| l.strip_prefix("data: "))
        .context("data line")?;
    let list: Value = serde_json::from_str(data)?;
    assert_eq!(list[0]["id"], id.as_str());
    assert_eq!(list[0]["progress"]["uplift"]["waiting"], 1, "{list}");

    // The API description names the new endpoints.
    let doc = server.get("/api/openapi.json")?.body;
    for path in [
        "/api/sweeps/estimate",
        "/api/events",
        "/api/sweeps/{id}/runs.csv",
        "/api/sweeps/{id}/failed",
    ] {
        assert!(doc["paths"].get(path).is_some(), "openapi lacks {path}");
    }
    Ok(())
}
