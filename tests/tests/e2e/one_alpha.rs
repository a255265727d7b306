//! One alpha: the service's fits, its convergence study and the validation report give the
//! same alpha and the same standard error for the same runs of a sweep that is still running
//! on an unbalanced grid (its worker killed part-way, so the seeds have different
//! velocities), and it is the paper's fit computed here by hand from the `runs` view:
//! alpha = sum v (F0 - F_s) / sum v^2, with the delete-one-seed jackknife as its error.

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{bin, slow_scene, wait_for, Server, TempDir, Worker};

/// alpha = sum v (F0 - F_s) / sum v^2 over (seed, v, F0, F_s) rows.
fn alpha_of(rows: &[(i64, f64, f64, f64)]) -> f64 {
    let sxy: f64 = rows.iter().map(|r| r.1 * (r.2 - r.3)).sum();
    let sxx: f64 = rows.iter().map(|r| r.1 * r.1).sum();
    sxy / sxx
}

fn close(a: f64, b: f64, what: &str) -> Result<()> {
    ensure!(
        (a - b).abs() <= 1e-9 * b.abs().max(1.0),
        "{what}: {a} against {b}"
    );
    Ok(())
}

#[test]
fn fits_convergence_and_report_give_one_alpha_for_a_running_unbalanced_sweep() -> Result<()> {
    let dir = TempDir::new("one-alpha");
    let server = Server::start(&dir, &[])?;
    let def = json!({"name": "validation: one alpha", "scene": slow_scene(),
        "grid": {"v_inf": [0.5, 1.0, 2.0]}, "realizations": 3});
    let id = server.submit(&def)?["id"]
        .as_str()
        .context("id")?
        .to_string();
    // One slot: jobs finish in claim order. Stop the worker after 4 or 5 of the 9 tests,
    // which no balanced grid of 3 velocities has.
    let mut worker = Worker::start(&dir, &server, "w1", 1)?;
    let done_sql = format!("SELECT COUNT(*) FROM runs WHERE sweep_id = '{id}'");
    wait_for("four finished tests", Duration::from_secs(120), || {
        server.sql_i64(&done_sql).ok().filter(|&n| n >= 4)
    })?;
    worker.kill9();
    let n = server.sql_i64(&done_sql)?;
    ensure!(
        n < 9,
        "the sweep finished before the worker was stopped ({n} runs)"
    );
    let state = server.get(&format!("/api/sweeps/{id}"))?.body;
    assert_eq!(state["progress"]["state"], "active", "{state}");

    let rows: Vec<(i64, f64, f64, f64)> = server
        .sql(&format!(
            "SELECT seed, v_inf, f0, f_s FROM runs WHERE sweep_id = '{id}' ORDER BY run_id"
        ))?
        .iter()
        .map(|r| {
            Ok((
                r[0].as_i64().context("seed")?,
                r[1].as_f64().context("v_inf")?,
                r[2].as_f64().context("f0")?,
                r[3].as_f64().context("f_s")?,
            ))
        })
        .collect::<Result<_>>()?;
    let mut by_seed: BTreeMap<i64, Vec<(i64, f64, f64, f64)>> = BTreeMap::new();
    for r in &rows {
        by_seed.entry(r.0).or_default().push(*r);
    }
    let counts: Vec<usize> = by_seed.values().map(Vec::len).collect();
    ensure!(
        by_seed.len() >= 2 && counts.iter().any(|&c| c != counts[0]),
        "the grid is not unbalanced: runs per seed {counts:?}"
    );
    // By hand: alpha over every run, and the jackknife over seeds.
    let alpha = alpha_of(&rows);
    let loo: Vec<f64> = by_seed
        .keys()
        .map(|s| {
            alpha_of(
                &rows
                    .iter()
                    .copied()
                    .filter(|r| r.0 != *s)
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    let k = loo.len() as f64;
    let mean = loo.iter().sum::<f64>() / k;
    let se = ((k - 1.0) / k * loo.iter().map(|a| (a - mean).powi(2)).sum::<f64>()).sqrt();
    // The seeds' mean alpha is not alpha on an unbalanced grid: the pooled fit is what
    // is compared, not a coincidence of a balanced one.
    let seed_mean = by_seed.values().map(|r| alpha_of(r)).sum::<f64>() / by_seed.len() as f64;
    println!("runs per seed {counts:?}: alpha {alpha:.3} ± {se:.3}, seeds' mean {seed_mean:.3}");

    // 1. The service's fits, once the watcher has refreshed them with every run.
    let fit = wait_for("fits over every run", Duration::from_secs(30), || {
        let fits = server.get(&format!("/api/sweeps/{id}/fits")).ok()?.body;
        let f = fits.as_array()?.first()?.clone();
        (f["runs"].as_i64() == Some(n)).then_some(f)
    })?;
    close(fit["alpha"].as_f64().context("alpha")?, alpha, "fits alpha")?;
    close(
        fit["alpha_error"].as_f64().context("alpha_error")?,
        se,
        "fits alpha_error",
    )?;
    assert_eq!(fit["realizations"], by_seed.len() as i64);

    // 2. The convergence study: alpha's noise at the finest count is se / alpha, and the
    // first seed alone deviates by alpha_1 / alpha - 1.
    let conv = server.get(&format!("/api/sweeps/{id}/convergence"))?;
    ensure!(conv.status == 200, "{} {}", conv.status, conv.body);
    let study = conv.body["knobs"]
        .as_array()
        .context("knobs")?
        .iter()
        .find(|k| k["knob"] == "realizations")
        .context("realizations study")?
        .clone();
    let points = study["points"].as_array().context("points")?;
    let finest = points
        .iter()
        .find(|p| p["is_finest"] == true)
        .context("finest")?;
    close(
        finest["alpha"]["noise"].as_f64().context("noise")?,
        se / alpha.abs(),
        "convergence noise",
    )?;
    let first = points.iter().find(|p| p["value"] == 1.0).context("k = 1")?;
    let alpha_1 = alpha_of(by_seed.values().next().context("a seed")?);
    close(
        first["alpha"]["bias"].as_f64().context("bias")?,
        alpha_1 / alpha - 1.0,
        "convergence k = 1 bias",
    )?;

    // 3. The validation report on the same database, read-only while the server runs.
    let out = dir.join("validation.md");
    let fits_json = dir.join("fits.json");
    let status = Command::new(bin("validation-report"))
        .arg("--db")
        .arg(&server.db)
        .arg("--out")
        .arg(&out)
        .arg("--fits-json")
        .arg(&fits_json)
        .status()
        .context("running validation-report")?;
    ensure!(status.success(), "validation-report failed: {status}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&fits_json)?)?;
    let group = report
        .as_array()
        .context("report fits")?
        .iter()
        .find(|g| g["sweep"] == "validation: one alpha")
        .context("the sweep's group in the report")?
        .clone();
    assert_eq!(group["group_key"], fit["group_key"]);
    close(
        group["alpha"].as_f64().context("alpha")?,
        alpha,
        "report alpha",
    )?;
    close(
        group["alpha_error"].as_f64().context("alpha_error")?,
        se,
        "report alpha_error",
    )?;
    Ok(())
}
