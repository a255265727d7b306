//! Adding a scene field is one edit: a build of the server and worker with dem's
//! `extra-test-field` feature has one more entry in dem's field declaration (and no other
//! change anywhere). Started on a database made by this test's build, it adds the field's
//! columns to `results` and `fits` and re-creates the `runs` view; a sweep over the field
//! then shows it in the runs view, the runs API, the CSV, the fits, `GET /api/fields`, and
//! the page's form and runs table.
//!
//! The feature build is a debug build in `target/extra-test-field` (cargo builds it here if
//! `.ci/run` has not already; when fresh this takes a second).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Value};
use tests::browser::Browser;
use tests::{Server, TempDir, Worker};

/// `xs` in ascending order.
fn sorted(mut xs: Vec<f64>) -> Vec<f64> {
    xs.sort_by(f64::total_cmp);
    xs
}

/// The field that only the feature build has.
const FIELD: &str = "extra_test_field";

/// Builds (if stale) the server and worker with the extra field; returns their folder.
fn feature_build() -> Result<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = root.join("target").join("extra-test-field");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let started = Instant::now();
    let out = Command::new(cargo)
        .current_dir(&root)
        .args(["build", "-p", "server", "-p", "worker"])
        .args(["--features", "dem/extra-test-field", "--target-dir"])
        .arg(&target)
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .context("running cargo build")?;
    if !out.status.success() {
        bail!(
            "cargo build of the feature build failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    println!(
        "feature build ready in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    Ok(target.join("debug"))
}

#[test]
fn a_field_declared_once_reaches_the_view_csv_fits_and_page() -> Result<()> {
    let bin = feature_build()?;
    let dir = TempDir::new("field-added");
    let db = dir.join("db.sqlite");

    // A database made by this test's build, which has no such field.
    {
        let old = Server::start(&dir, &[])?;
        let fields = old.get("/api/fields")?.body;
        ensure!(
            !fields["scene"].to_string().contains(FIELD),
            "this test's own build must lack the field"
        );
        let cols = old.sql("SELECT name FROM pragma_table_info('results')")?;
        ensure!(!cols.iter().any(|c| c[0] == FIELD), "{cols:?}");
    }

    // The feature build on it: the columns are added at start-up, nothing else to do.
    let server = Server::start_exe(&bin.join("server"), &dir, &db, "127.0.0.1:0", &[])?;
    let log = std::fs::read_to_string(&server.log)?;
    ensure!(
        log.contains("results.extra_test_field") && log.contains("fits.extra_test_field"),
        "the start-up names the columns it added:\n{log}"
    );
    let fields = server.get("/api/fields")?.body;
    let row = fields["scene"]
        .as_array()
        .context("scene fields")?
        .iter()
        .find(|f| f["name"] == FIELD)
        .context("GET /api/fields lists the new field")?
        .clone();
    assert_eq!(row["unit"], "d");
    assert_eq!(row["range"]["max"], 10.0);

    // Out of its declared range: a 4xx naming it.
    let bad = server.post(
        "/api/sweeps",
        &json!({"name": "bad", "scene": {FIELD: 11.0}, "grid": {"v_inf": [1.0]}}),
    )?;
    ensure!(
        bad.status == 422 || bad.status == 400,
        "{} {}",
        bad.status,
        bad.body
    );
    assert_eq!(bad.body["field"], format!("scene.{FIELD}"), "{}", bad.body);

    // A sweep over it: two fit groups, two velocities each.
    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "youngs_modulus": 1000, "stop_displacement": 0.5});
    let def = json!({"name": "one edit", "scene": scene,
                     "grid": {FIELD: [0.5, 2.0], "v_inf": [0.5, 1.0]}});
    let id = server.submit(&def)?["id"]
        .as_str()
        .context("id")?
        .to_string();
    let _worker = Worker::start_exe(
        &bin.join("worker"),
        &dir,
        &server,
        "w",
        &["--slots", "2", "--threads", "1"],
    )?;
    let detail = server.wait_sweep(&id, Duration::from_secs(600))?;
    ensure!(detail["progress"]["state"] == "done", "{detail}");

    // The runs view: the value each run's scene had.
    let rows = server.sql(&format!(
        "SELECT r.{FIELD}, j.payload FROM runs r JOIN jobs j ON j.id = r.run_id
         WHERE r.sweep_id = '{id}' ORDER BY r.run_id"
    ))?;
    ensure!(rows.len() == 4, "{rows:?}");
    for r in &rows {
        let payload: Value = serde_json::from_str(r[1].as_str().context("payload")?)?;
        assert_eq!(r[0], payload[FIELD], "runs view against the job's scene");
    }
    let seen = sorted(rows.iter().filter_map(|r| r[0].as_f64()).collect());
    assert_eq!(seen, vec![0.5, 0.5, 2.0, 2.0]);

    // The runs API and the CSV.
    let api = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let from_api = sorted(
        api.as_array()
            .context("runs")?
            .iter()
            .filter_map(|r| r[FIELD].as_f64())
            .collect(),
    );
    assert_eq!(from_api, seen);
    let csv = server.runs_csv(&id)?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().context("CSV header")?.split(',').collect();
    let k = header
        .iter()
        .position(|h| *h == FIELD)
        .context("the CSV has the column")?;
    let from_csv = sorted(
        lines
            .filter_map(|l| l.split(',').nth(k).and_then(|c| c.parse().ok()))
            .collect(),
    );
    assert_eq!(from_csv, seen);

    // The fits: one group per value, in the API and in the table.
    let fits = server.get(&format!("/api/sweeps/{id}/fits"))?.body;
    let groups = sorted(
        fits.as_array()
            .context("fits")?
            .iter()
            .filter_map(|f| f[FIELD].as_f64())
            .collect(),
    );
    assert_eq!(groups, vec![0.5, 2.0], "{fits}");
    let table = server.sql(&format!(
        "SELECT {FIELD}, runs FROM fits WHERE sweep_id = '{id}' ORDER BY {FIELD}"
    ))?;
    assert_eq!(
        table,
        vec![vec![json!(0.5), json!(2)], vec![json!(2.0), json!(2)]]
    );

    // The page: an input in the submit form, a column in the sweep's runs table (headed by
    // the field's symbol and unit).
    let browser = Browser::start(1280, 900)?;
    browser.goto(&format!("{}/#/submit", server.url))?;
    browser.wait_until(
        "the form's input for the new field",
        &format!("!!document.getElementById('f-grid-{FIELD}')"),
        Duration::from_secs(20),
    )?;
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    let head = browser.wait_until(
        "the runs table's column for the new field",
        &format!(
            "(document.querySelector('#runs-table th[data-key={FIELD}]') || {{}}).textContent"
        ),
        Duration::from_secs(20),
    )?;
    ensure!(
        head.as_str().is_some_and(|t| t.contains("x_test")),
        "{head}"
    );
    Ok(())
}
