//! The validation report on a small campaign of tiny validation sweeps, through the real
//! service: the verdicts that test the paper's statements are written, each says "agrees"
//! or "differs", the drag traces are drawn from the stored series, Fig. 6's three
//! normalisations are tested for collapse, and Figs. 8 and 11 are drawn from the stored
//! snapshots.

use std::process::Command;
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::json;
use tests::{bin, Server, TempDir, Worker};

#[test]
fn the_report_judges_a_small_campaign_and_draws_its_traces() -> Result<()> {
    let dir = TempDir::new("report");
    let server = Server::start(&dir, &[])?;
    let _worker = Worker::start(&dir, &server, "w1", 2)?;
    let scene = json!({"plate_width": 4, "width_ratio": 3, "youngs_modulus": 1000,
                       "stop_displacement": 0.5});
    let sweeps = [
        json!({"name": "validation: Figs. 2-3, tiny", "scene": scene,
               "grid": {"depth_ratio": [1, 2, 3], "v_inf": [0.1, 0.2, 0.5, 1.0, 2.0]},
               "realizations": 2, "requires": ["f0", "t_peak", "series"]}),
        json!({"name": "validation: Figs. 4 and 12, tiny", "scene": scene,
               "grid": {"tau": [0.03, 0.1, 0.3, 1.0, 3.0], "v_inf": [0.5, 1.0, 2.0]},
               "realizations": 2, "requires": ["f0", "t_peak", "series"]}),
        json!({"name": "validation: Figs. 8 and 11, tiny", "scene": scene,
               "grid": {"tau": [0.001, 2.0]}, "realizations": 1,
               "requires": ["f0", "t_peak", "series", "snapshot"]}),
    ];
    for def in &sweeps {
        let id = server.submit(def)?["id"]
            .as_str()
            .context("id")?
            .to_string();
        server.wait_sweep(&id, Duration::from_secs(180))?;
    }
    let out = dir.join("validation.md");
    let status = Command::new(bin("validation-report"))
        .arg("--db")
        .arg(&server.db)
        .arg("--out")
        .arg(&out)
        .status()
        .context("running validation-report")?;
    ensure!(status.success(), "validation-report: {status}");
    let md = std::fs::read_to_string(&out)?;
    let summary: Vec<&str> = md
        .split("## Summary")
        .nth(1)
        .context("a summary")?
        .lines()
        .skip(3)
        .take_while(|l| l.starts_with('|'))
        .collect();
    println!("{}", summary.join("\n"));
    for figure in [
        "N_gamma = 1 + (H/B) tan phi",
        "N_gamma, free line",
        "exponent of alpha(tau), tau >= 0.1",
        "exponent of alpha(tau) against the model",
        "Fig. 12: t_peak against",
        "Fig. 3: the system of alpha = 330",
        "Fig. 3: the system of alpha = 540",
        "Fig. 6a: alpha against tau",
        "Fig. 6b: alpha sqrt(gd) / F_s",
        "Fig. 6c: alpha t_w / M_h",
        "Fig. 8: column mobilised at the peak, tau = 0.001",
        "Fig. 8: column mobilised at the peak, tau = 2",
    ] {
        let row = summary
            .iter()
            .find(|l| l.contains(figure))
            .with_context(|| format!("no summary row for {figure}:\n{}", summary.join("\n")))?;
        let verdict = row.rsplit('|').nth(1).unwrap_or("").trim();
        ensure!(
            verdict.starts_with("agrees") || verdict.starts_with("differs"),
            "{figure}: {verdict}"
        );
    }
    // The traces: one polyline per v_inf, split at the quasi-static 0.2 (2 and 3), the
    // slowest beside F_s (2), and per tau (5), with the computed sentence.
    for (file, what, count) in [
        ("fig2a-traces.svg", "v_inf", 2),
        ("fig2c-traces.svg", "v_inf", 3),
        ("fig1c-trace.svg", "v_inf", 2),
        ("fig9-traces.svg", "tau", 5),
    ] {
        let svg = std::fs::read_to_string(dir.join("validation").join(file))?;
        let lines = svg.matches("<polyline").count();
        ensure!(
            lines >= count,
            "{file}: {lines} polylines, {count} expected"
        );
        ensure!(
            md.contains(&format!("F0 rises from one {what} to the next in")),
            "no sentence for {file}"
        );
    }
    // Figs. 8 and 11: a drawing per tau, with grains (circles) and contacts (lines).
    for tau in ["0.001", "2"] {
        let file = dir
            .join("validation")
            .join(format!("fig8-11-tau-{tau}.svg"));
        let svg = std::fs::read_to_string(&file)
            .with_context(|| format!("reading {}", file.display()))?;
        let (circles, lines) = (svg.matches("<circle").count(), svg.matches("<line").count());
        ensure!(
            circles > 50 && lines > 20,
            "tau = {tau}: {circles} grains, {lines} contacts drawn"
        );
    }
    Ok(())
}
