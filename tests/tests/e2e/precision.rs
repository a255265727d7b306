//! Sweeps that ask for a precision instead of a number of realisations, on the real server
//! and worker: seeds are added until each unit's relative standard error meets the target
//! or `max` is reached; the same sweep gets the same seeds whatever order its tests finish
//! in, and through a coordinator killed while it decides; a cancelled sweep stops sampling;
//! a bad precision request gets a 4xx naming its field.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{tiny_scene, wait_for, Server, TempDir, Worker};

/// A precision sweep on F0 per grid point: 3 velocities, 3 to `max` seeds.
fn f0_sweep(target: f64, max: u32) -> Value {
    json!({"name": "precision", "scene": tiny_scene(),
           "grid": {"v_inf": [0.5, 1.0, 2.0]},
           "precision": {"f0": target}, "realizations": {"min": 3, "max": max}})
}

fn submit(server: &Server, def: &Value) -> Result<String> {
    Ok(server.submit(def)?["id"]
        .as_str()
        .context("id")?
        .to_string())
}

/// The precision answer of a sweep.
fn precision(server: &Server, id: &str) -> Result<Value> {
    let a = server.get(&format!("/api/sweeps/{id}/precision"))?;
    ensure!(a.status == 200, "{} {}", a.status, a.body);
    Ok(a.body)
}

/// Seeds per unit (unit -> seeds) and the recorded decisions (rows of
/// `precision_decisions`), in order.
type Seeds = (BTreeMap<String, i64>, Vec<Vec<Value>>);

/// [`Seeds`] of a sweep.
fn seeds_and_decisions(server: &Server, id: &str) -> Result<Seeds> {
    let p = precision(server, id)?;
    let seeds = p["units"]
        .as_array()
        .context("units")?
        .iter()
        .map(|u| {
            Ok((
                u["unit"].as_str().context("unit")?.to_string(),
                u["seeds"].as_i64().context("seeds")?,
            ))
        })
        .collect::<Result<_>>()?;
    let decisions = server.sql(&format!(
        "SELECT unit, batch, seeds_before, seeds_after, achieved, decision FROM precision_decisions
         WHERE sweep_id = '{id}' ORDER BY unit, batch"
    ))?;
    Ok((seeds, decisions))
}

/// F0 of each grid point's seeds, from the runs view.
fn f0_by_point(server: &Server, id: &str) -> Result<BTreeMap<i64, Vec<(i64, f64)>>> {
    let mut out: BTreeMap<i64, Vec<(i64, f64)>> = BTreeMap::new();
    for r in server.sql(&format!(
        "SELECT point, seed, f0 FROM runs WHERE sweep_id = '{id}' ORDER BY point, seed"
    ))? {
        out.entry(r[0].as_i64().context("point")?)
            .or_default()
            .push((r[1].as_i64().context("seed")?, r[2].as_f64().context("f0")?));
    }
    Ok(out)
}

/// s / sqrt(n) / |mean|.
fn relative_se(xs: &[f64]) -> f64 {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (var / n).sqrt() / m.abs()
}

#[test]
fn seeds_are_added_until_each_point_meets_its_target_or_max() -> Result<()> {
    let dir = TempDir::new("precision");
    let server = Server::start(&dir, &[])?;
    let _worker = Worker::start(&dir, &server, "w1", 2)?;
    let (target, max) = (0.05, 20);
    let id = submit(&server, &f0_sweep(target, max))?;
    let done = server.wait_sweep(&id, Duration::from_secs(120))?;
    assert_eq!(done["progress"]["state"], "done", "{done}");
    let p = precision(&server, &id)?;
    println!("{p:#}");
    let runs = f0_by_point(&server, &id)?;
    let units = p["units"].as_array().context("units")?;
    assert_eq!(units.len(), 3, "one unit per grid point");
    let mut grew = 0;
    for u in units {
        let point: i64 = u["unit"].as_str().context("unit")?.parse()?;
        let seeds = u["seeds"].as_i64().context("seeds")?;
        let got = &runs[&point];
        // Seeds scene.seed + r, r = 0..seeds, each once: no duplicate, none missing.
        let ids: Vec<i64> = got.iter().map(|r| r.0).collect();
        assert_eq!(ids, (1..=seeds).collect::<Vec<_>>(), "point {point}");
        let e = relative_se(&got.iter().map(|r| r.1).collect::<Vec<_>>());
        let achieved = u["achieved"].as_f64().context("achieved")?;
        ensure!(
            (achieved - e).abs() <= 1e-12,
            "stored {achieved}, runs give {e}"
        );
        match u["state"].as_str() {
            Some("met") => ensure!(e <= target, "met at {e} > {target}"),
            Some("max_reached") => {
                ensure!(seeds == max as i64 && e > target, "{u}");
            }
            other => anyhow::bail!("unit ended {other:?}: {u}"),
        }
        ensure!((3..=max as i64).contains(&seeds), "{u}");
        if seeds > 3 {
            grew += 1;
        }
    }
    ensure!(
        grew > 0,
        "no point needed more than 3 seeds at {target}: the test tests nothing"
    );
    // Every decision is the policy's on the results it saw: batches 1, 2, ... with each
    // growth at most doubling and the last decision the unit's end.
    let (_, decisions) = seeds_and_decisions(&server, &id)?;
    let mut last: BTreeMap<String, i64> = BTreeMap::new();
    for d in &decisions {
        let unit = d[0].as_str().context("unit")?.to_string();
        let (batch, before, after) = (
            d[1].as_i64().context("batch")?,
            d[2].as_i64().context("before")?,
            d[3].as_i64().context("after")?,
        );
        let prev = last.insert(unit.clone(), batch).unwrap_or(0);
        assert_eq!(batch, prev + 1, "{d:?}");
        if d[5] == "grow" {
            ensure!(
                after > before && after <= 2 * before && after <= max as i64,
                "{d:?}"
            );
        } else {
            assert_eq!(after, before, "{d:?}");
        }
    }
    // What the estimate expected, and what it took, side by side.
    let expected = &p["expected"];
    assert_eq!(
        expected["noise_source"], "prior",
        "a fresh server has no earlier runs"
    );
    ensure!(expected["expected_seeds"].as_i64().is_some(), "{expected}");
    let outcome: Value = serde_json::from_str(
        server.sql(&format!(
            "SELECT precision_outcome FROM sweeps WHERE id = '{id}'"
        ))?[0][0]
            .as_str()
            .context("precision_outcome")?,
    )?;
    assert_eq!(
        outcome["uplift_tests"].as_i64(),
        Some(runs.values().map(Vec::len).sum::<usize>() as i64)
    );
    assert_eq!(outcome["expected"], *expected);
    // A second sweep like it is now priced from these runs.
    let estimate = server.post("/api/sweeps/estimate", &f0_sweep(target, max))?;
    assert_eq!(
        estimate.body["precision"]["noise_source"], "earlier runs",
        "{}",
        estimate.body
    );
    server.assert_counts_kept()?;
    Ok(())
}

#[test]
fn the_same_sweep_gets_the_same_seeds_whatever_order_and_through_a_killed_coordinator() -> Result<()>
{
    // Reference: one worker slot, tests finish in claim order.
    let dir = TempDir::new("precision-determinism");
    let a = Server::start(&dir, &[])?;
    let _wa = Worker::start(&dir, &a, "a", 1)?;
    let def = f0_sweep(0.05, 20);
    let ia = submit(&a, &def)?;
    a.wait_sweep(&ia, Duration::from_secs(120))?;
    let reference = seeds_and_decisions(&a, &ia)?;
    // Two slots on another server, its coordinator killed with -9 each time a decision
    // lands, and started again on the same file.
    let dir_b = TempDir::new("precision-determinism-b");
    let db = dir_b.join("db.sqlite");
    let mut b = Server::start_with_db(&dir_b, &db, "127.0.0.1:0", &[])?;
    let ib = submit(&b, &def)?;
    let mut kills = 0;
    let mut worker = Worker::start(&dir_b, &b, "b", 2)?;
    for _ in 0..3 {
        let seen = b.sql_i64(&format!(
            "SELECT COUNT(*) FROM precision_decisions WHERE sweep_id = '{ib}'"
        ))?;
        let grew = wait_for("a decision", Duration::from_secs(60), || {
            b.sql_i64(&format!(
                "SELECT COUNT(*) FROM precision_decisions WHERE sweep_id = '{ib}'"
            ))
            .ok()
            .filter(|&n| n > seen)
        });
        if grew.is_err() {
            break;
        }
        b.kill9();
        worker.kill9();
        kills += 1;
        b = Server::start_with_db(&dir_b, &db, "127.0.0.1:0", &[])?;
        worker = Worker::start(&dir_b, &b, &format!("b{kills}"), 2)?;
    }
    b.wait_sweep(&ib, Duration::from_secs(120))?;
    ensure!(kills > 0, "no decision to kill the coordinator at");
    let other = seeds_and_decisions(&b, &ib)?;
    assert_eq!(reference.0, other.0, "seeds per unit");
    assert_eq!(reference.1, other.1, "decisions");
    // No seed twice: one membership per (point, realisation).
    assert_eq!(
        b.sql_i64(&format!(
            "SELECT COUNT(*) FROM (SELECT point, realization FROM sweep_jobs
             WHERE sweep_id = '{ib}' AND point IS NOT NULL
             GROUP BY point, realization HAVING COUNT(*) > 1)"
        ))?,
        0
    );
    b.assert_counts_kept()?;
    Ok(())
}

#[test]
fn an_unreachable_target_keeps_its_results_and_a_cancelled_sweep_stops_sampling() -> Result<()> {
    let dir = TempDir::new("precision-edges");
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 2)?;
    // 1e-5 within 4 seeds: out of reach.
    let id = submit(&server, &f0_sweep(1e-5, 4))?;
    server.wait_sweep(&id, Duration::from_secs(60))?;
    let p = precision(&server, &id)?;
    assert_eq!(p["max_reached"], 3, "{p}");
    assert_eq!(p["seeds"], 12);
    assert_eq!(
        server.sql_i64(&format!(
            "SELECT COUNT(*) FROM runs WHERE sweep_id = '{id}'"
        ))?,
        12,
        "the results are kept"
    );
    // Cancelled after its first decision: no more seeds, its units shown stopped.
    drop(worker);
    let id = submit(&server, &f0_sweep(1e-5, 50))?;
    let _w = Worker::start(&dir, &server, "w2", 1)?;
    wait_for("a first decision", Duration::from_secs(60), || {
        server
            .sql_i64(&format!(
                "SELECT COUNT(*) FROM precision_decisions WHERE sweep_id = '{id}'"
            ))
            .ok()
            .filter(|&n| n > 0)
    })?;
    let c = server.post(&format!("/api/sweeps/{id}/cancel"), &json!({}))?;
    ensure!(c.status < 300, "{} {}", c.status, c.body);
    server.wait_sweep(&id, Duration::from_secs(60))?;
    let seeds = precision(&server, &id)?["seeds"].clone();
    std::thread::sleep(Duration::from_secs(2));
    let p = precision(&server, &id)?;
    assert_eq!(p["seeds"], seeds, "no seed added after the cancel");
    ensure!(
        p["units"]
            .as_array()
            .context("units")?
            .iter()
            .all(|u| u["state"] != "sampling"),
        "{p}"
    );
    Ok(())
}

#[test]
fn bad_precision_requests_name_their_field() -> Result<()> {
    let dir = TempDir::new("precision-bad");
    let server = Server::start(&dir, &[])?;
    let base = |extra: Value| {
        let mut d = json!({"scene": tiny_scene(), "grid": {"v_inf": [1.0]}});
        for (k, v) in extra.as_object().into_iter().flatten() {
            d[k] = v.clone();
        }
        d
    };
    let cases = [
        (
            json!({"precision": {"f_post": 0.02}, "requires": ["f0"],
                "realizations": {"min": 3, "max": 9}}),
            "precision.f_post",
        ),
        (
            json!({"precision": {"f0": 0.02}, "realizations": 5}),
            "realizations",
        ),
        (
            json!({"realizations": {"min": 3, "max": 9}}),
            "realizations",
        ),
        (
            json!({"precision": {"f0": 0.02}, "realizations": {"min": 1, "max": 9}}),
            "realizations.min",
        ),
        (
            json!({"precision": {"f0": 0.02}, "realizations": {"min": 5, "max": 4}}),
            "realizations.max",
        ),
        (
            json!({"precision": {"f0": 0.0}, "realizations": {"min": 3, "max": 9}}),
            "precision.f0",
        ),
        (
            json!({"precision": {"f0": 0.02, "alpha": 0.03}, "realizations": {"min": 3, "max": 9}}),
            "precision",
        ),
        (
            json!({"precision": {"beta": 0.02}, "realizations": {"min": 3, "max": 9}}),
            "precision",
        ),
    ];
    for (extra, field) in cases {
        let def = base(extra.clone());
        for path in ["/api/sweeps", "/api/sweeps/estimate"] {
            let a = server.post(path, &def)?;
            ensure!(
                (400..500).contains(&a.status) && a.field().starts_with(field),
                "{path} {extra}: {} {} (expected the field {field})",
                a.status,
                a.body
            );
        }
    }
    Ok(())
}

#[test]
fn an_alpha_target_samples_per_fit_group_and_the_fits_show_what_it_reached() -> Result<()> {
    let dir = TempDir::new("precision-alpha");
    let server = Server::start(&dir, &[])?;
    let _worker = Worker::start(&dir, &server, "w1", 2)?;
    let (target, max) = (0.05, 12);
    let def = json!({"name": "precision alpha", "scene": tiny_scene(),
        "grid": {"v_inf": [0.5, 1.0, 2.0], "tau": [0.5, 1.0]},
        "precision": {"alpha": target}, "realizations": {"min": 3, "max": max}});
    let id = submit(&server, &def)?;
    server.wait_sweep(&id, Duration::from_secs(120))?;
    let p = precision(&server, &id)?;
    let fits = server.get(&format!("/api/sweeps/{id}/fits"))?.body;
    let fits = fits.as_array().context("fits")?;
    let units = p["units"].as_array().context("units")?;
    assert_eq!(units.len(), 2, "one unit per fit group (tau): {p}");
    for u in units {
        let f = fits
            .iter()
            .find(|f| f["group_key"] == u["unit"])
            .with_context(|| format!("no fit for the unit {}", u["unit"]))?;
        // The seeds used and the standard error reached, as the fits give them.
        assert_eq!(f["realizations"], u["seeds"], "{f} {u}");
        assert_eq!(f["runs"].as_i64(), u["seeds"].as_i64().map(|s| 3 * s));
        let e = f["alpha_error"].as_f64().context("alpha_error")?
            / f["alpha"].as_f64().context("alpha")?.abs();
        let achieved = u["achieved"].as_f64().context("achieved")?;
        ensure!((achieved - e).abs() <= 1e-12, "unit {achieved}, fits {e}");
        match u["state"].as_str() {
            Some("met") => ensure!(e <= target),
            Some("max_reached") => ensure!(e > target && u["seeds"] == max),
            other => anyhow::bail!("{other:?}"),
        }
    }
    Ok(())
}

#[test]
fn the_page_shows_each_units_precision_against_its_target() -> Result<()> {
    let dir = TempDir::new("precision-page");
    let server = Server::start(&dir, &[])?;
    let _worker = Worker::start(&dir, &server, "w1", 2)?;
    let id = submit(&server, &f0_sweep(0.05, 20))?;
    server.wait_sweep(&id, Duration::from_secs(120))?;
    let p = precision(&server, &id)?;
    let browser = tests::browser::Browser::start(1280, 2000)?;
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    let rows = browser.wait_until(
        "the precision table",
        "(t => t && t.rows.length > 1 && [...t.tBodies[0].rows].map(r => [r.dataset.unit, \
         ...[...r.cells].map(c => c.textContent)]))(document.getElementById('precision-table'))",
        Duration::from_secs(20),
    )?;
    let rows = rows.as_array().context("rows")?;
    let units = p["units"].as_array().context("units")?;
    assert_eq!(rows.len(), units.len());
    for (row, u) in rows.iter().zip(units) {
        assert_eq!(row[0], u["unit"]);
        assert_eq!(
            row[2].as_str(),
            Some(u["seeds"].to_string().as_str()),
            "{row}"
        );
        let shown = format!(
            "{:.2} %",
            100.0 * u["achieved"].as_f64().context("achieved")?
        );
        assert_eq!(row[3].as_str(), Some(shown.as_str()), "{row}");
        assert_eq!(row[4], "5.00 %");
        let state = if u["state"] == "met" {
            "target met"
        } else {
            "max reached, target not met"
        };
        assert_eq!(row[5].as_str(), Some(state), "{row}");
    }
    let summary = browser.eval("document.getElementById('precision-summary').textContent")?;
    let want = format!("{} met, {} at max, 0 sampling", p["met"], p["max_reached"]);
    assert_eq!(summary.as_str(), Some(want.as_str()));
    Ok(())
}
