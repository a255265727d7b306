//! Trading speed for accuracy: the convergence study of a dt_fraction sweep, the stability
//! limit and `allow_unsafe`, the early stop after the peak given as a grid of optional
//! values, and the snapshot at t_peak, on the real server and worker.

use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{tiny_scene, Server, TempDir, Worker};

/// The study of `knob` in a convergence answer.
fn knob<'a>(answer: &'a Value, name: &str) -> Result<&'a Value> {
    answer["knobs"]
        .as_array()
        .context("knobs")?
        .iter()
        .find(|k| k["knob"] == name)
        .with_context(|| format!("no {name} study in {answer}"))
}

fn number(v: &Value, what: &str) -> Result<f64> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .with_context(|| format!("{what} is not a finite number: {v}"))
}

#[test]
fn a_dt_fraction_sweep_reports_deviation_noise_and_cost_against_the_finest_step() -> Result<()> {
    let dir = TempDir::new("convergence");
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 2)?;
    let def = json!({"name": "dt", "scene": tiny_scene(),
        "grid": {"dt_fraction": [0.05, 0.1], "v_inf": [0.5, 1.0]}, "realizations": 2});
    let id = server.submit(&def)?["id"]
        .as_str()
        .context("id")?
        .to_string();
    server.wait_sweep(&id, Duration::from_secs(60))?;
    let answer = server.get(&format!("/api/sweeps/{id}/convergence"))?;
    ensure!(answer.status == 200, "{} {}", answer.status, answer.body);
    let answer = answer.body;
    println!("{answer:#}");
    assert_eq!(answer["sweep_id"], id.as_str());
    let names: Vec<&str> = answer["knobs"]
        .as_array()
        .context("knobs")?
        .iter()
        .filter_map(|k| k["knob"].as_str())
        .collect();
    assert_eq!(names, ["dt_fraction", "realizations"], "v_inf is no knob");

    let dt = knob(&answer, "dt_fraction")?;
    assert_eq!(dt["finest"], 0.05);
    let points = dt["points"].as_array().context("points")?;
    assert_eq!(points.len(), 2, "{dt}");
    let (fine, coarse) = (&points[0], &points[1]);
    assert_eq!(
        (fine["value"].clone(), fine["is_finest"].clone()),
        (json!(0.05), json!(true))
    );
    assert_eq!(fine["runs"], 4);
    assert_eq!(fine["f0"]["deviation"], 0.0, "{fine}");
    assert_eq!(fine["f0"]["points"], 2, "one point per v_inf");
    assert_eq!(fine["cost"]["relative"], 1.0);
    assert_eq!(
        (coarse["value"].clone(), coarse["is_finest"].clone()),
        (json!(0.1), json!(false))
    );
    // Twice the step, half the steps (the same packings, so the same grains).
    let relative = number(&coarse["cost"]["relative"], "relative cost")?;
    assert!(
        (relative - 0.5).abs() <= 0.025,
        "dt 0.1 costs {relative} of dt 0.05"
    );
    for metric in ["f0", "alpha"] {
        let m = &coarse[metric];
        let deviation = number(&m["deviation"], "deviation")?;
        let noise = number(&m["noise"], "noise")?;
        assert!(deviation >= 0.0 && noise > 0.0, "{metric}: {m}");
        assert_eq!(
            m["within_noise"].as_bool(),
            Some(deviation <= noise),
            "{metric}: {m}"
        );
        // Two seeds on the same packings: the bias's paired standard error, and the verdict
        // |paired bias| > t(1) x that error, t(1) = 12.706.
        assert_eq!(m["seeds"], 2, "{metric}: {m}");
        let paired = number(&m["paired_noise"], "paired_noise")?;
        let paired_bias = number(&m["paired_bias"], "paired_bias")?;
        assert_eq!(
            m["detectable"].as_bool(),
            Some(paired_bias.abs() > 12.706 * paired),
            "{metric}: {m}"
        );
    }
    assert!(coarse["f_post"].is_null(), "no test reached 8 d: {coarse}");
    // The cost figures are those of the runs view.
    let mean_grain_steps = server.sql(&format!(
        "SELECT AVG(grain_steps), AVG(steps * grains) FROM runs WHERE sweep_id = '{id}' AND dt_fraction = 0.1"
    ))?;
    assert_eq!(
        number(&coarse["cost"]["grain_steps"], "grain-steps")?,
        number(&mean_grain_steps[0][0], "AVG(grain_steps)")?
    );
    assert_eq!(mean_grain_steps[0][0], mean_grain_steps[0][1]);

    // Realisations: the first seed against both, per (dt_fraction, v_inf) point.
    let r = knob(&answer, "realizations")?;
    assert_eq!(r["finest"], 2.0);
    let counts: Vec<Value> = r["points"]
        .as_array()
        .context("points")?
        .iter()
        .map(|p| p["value"].clone())
        .collect();
    assert_eq!(counts, [json!(1.0), json!(2.0)]);
    assert_eq!(r["points"][0]["f0"]["points"], 4);
    assert_eq!(r["points"][0]["cost"]["relative"], 0.5);
    assert_eq!(r["points"][1]["f0"]["deviation"], 0.0);

    // The stable names: the new columns of `runs`, filled in for every run.
    let rows = server.sql(&format!(
        "SELECT stop_reason, stop_after_peak, warnings, has_snapshot, grain_steps = steps * grains
         FROM runs WHERE sweep_id = '{id}' GROUP BY 1, 2, 3, 4, 5"
    ))?;
    assert_eq!(
        rows,
        vec![vec![
            json!("displacement"),
            Value::Null,
            Value::Null,
            json!(0),
            json!(1)
        ]]
    );
    let run_id = server.sql_i64(&format!(
        "SELECT MIN(run_id) FROM runs WHERE sweep_id = '{id}'"
    ))?;
    let none = server.get(&format!("/api/runs/{run_id}/snapshot"))?;
    assert_eq!((none.status, none.field()), (404, "id"), "{}", none.body);

    // Unknown and malformed sweeps.
    let unknown = server.get("/api/sweeps/00000000-0000-4000-8000-000000000000/convergence")?;
    assert_eq!((unknown.status, unknown.field()), (404, "id"));
    let bad = server.get("/api/sweeps/nope/convergence")?;
    assert_eq!((bad.status, bad.field()), (400, "id"));
    let doc = server.get("/api/openapi.json")?.body;
    for path in ["/api/sweeps/{id}/convergence", "/api/runs/{id}/snapshot"] {
        assert!(doc["paths"].get(path).is_some(), "openapi lacks {path}");
    }
    drop(worker);
    Ok(())
}

#[test]
fn unsafe_steps_need_allow_unsafe_and_snapshots_and_early_stops_are_stored() -> Result<()> {
    let dir = TempDir::new("unsafe");
    let server = Server::start(&dir, &[])?;

    // Beyond the stability limit of e_r = 0.5 (0.28): refused with the reason, naming the
    // field, in the scene or in the grid.
    let mut scene = tiny_scene();
    scene["dt_fraction"] = json!(0.5);
    let refused = server.post(
        "/api/sweeps",
        &json!({"scene": scene, "grid": {"v_inf": [1.0]}}),
    )?;
    assert_eq!(
        (refused.status, refused.field()),
        (422, "scene.dt_fraction"),
        "{}",
        refused.body
    );
    let message = refused.body["error"].as_str().unwrap_or("");
    assert!(message.contains("stability limit"), "{message}");
    let refused = server.post(
        "/api/sweeps",
        &json!({"scene": tiny_scene(), "grid": {"dt_fraction": [0.05, 0.5]}}),
    )?;
    assert_eq!(
        (refused.status, refused.field()),
        (422, "grid.dt_fraction[1]"),
        "{}",
        refused.body
    );

    // With allow_unsafe: accepted and run, with a warning; a snapshot at t_peak; the early
    // stop as a grid with `null` (off).
    let mut scene = tiny_scene();
    scene["dt_fraction"] = json!(0.3);
    scene["allow_unsafe"] = json!(true);
    scene["snapshot_at_peak"] = json!(true);
    let created = server.submit(&json!({"name": "unsafe", "scene": scene,
        "grid": {"stop_after_peak": [null, 0.1]}}))?;
    assert_eq!(created["jobs"], 2, "{created}");
    let id = created["id"].as_str().context("id")?.to_string();
    let worker = Worker::start(&dir, &server, "w1", 2)?;
    let detail = server.wait_sweep(&id, Duration::from_secs(60))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 2, "{detail}");
    assert_eq!(
        detail["definition"]["grid"]["stop_after_peak"],
        json!([null, 0.1])
    );

    let rows = server.sql(&format!(
        "SELECT run_id, stop_after_peak, stop_reason, warnings, has_snapshot, grains, steps,
                delta_y_peak, grain_steps
         FROM runs WHERE sweep_id = '{id}' ORDER BY point"
    ))?;
    assert_eq!(rows.len(), 2);
    for row in &rows {
        let warnings: Vec<String> =
            serde_json::from_str(row[3].as_str().context("warnings is not null")?)?;
        assert!(
            warnings.iter().any(|w| w.contains("allow_unsafe")),
            "{warnings:?}"
        );
        assert_eq!(row[4], 1, "has_snapshot");
        assert_eq!(
            row[8].as_i64(),
            Some(row[5].as_i64().unwrap_or(0) * row[6].as_i64().unwrap_or(0))
        );
    }
    // Off, the test runs to stop_displacement; 0.1 d past the peak stops it there when the
    // peak comes before 0.4 d, else at 0.5 d.
    assert_eq!(
        (rows[0][1].clone(), rows[0][2].clone()),
        (Value::Null, json!("displacement"))
    );
    assert_eq!(rows[1][1], 0.1);
    let peak = rows[1][7].as_f64().context("delta_y_peak")?;
    let expected = if peak + 0.1 < 0.5 {
        "after_peak"
    } else {
        "displacement"
    };
    assert_eq!(rows[1][2], expected, "peak at {peak} d");

    // The runs over the API carry the warnings as a list.
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let first = &runs[0];
    assert!(
        first["warnings"].as_array().is_some_and(|w| !w.is_empty()),
        "{first}"
    );
    assert_eq!(first["has_snapshot"], true);

    // The snapshot: one entry per grain in every column, out of the result's JSON.
    for row in &rows {
        let run_id = row[0].as_i64().context("run_id")?;
        let grains = row[5].as_u64().context("grains")? as usize;
        let snap = server.get(&format!("/api/runs/{run_id}/snapshot"))?;
        ensure!(snap.status == 200, "{} {}", snap.status, snap.body);
        for column in ["x", "y", "radius", "vx", "vy", "spin", "kind"] {
            let n = snap.body["grains"][column].as_array().map_or(0, Vec::len);
            assert_eq!(n, grains, "grains.{column}");
        }
        let contacts = snap.body["contacts"]["f_n"].as_array().map_or(0, Vec::len);
        assert!(contacts > 0, "a loaded packing has contacts");
        assert_eq!(
            snap.body["contacts"]["i"].as_array().map_or(0, Vec::len),
            contacts
        );
        let result = server.get(&format!("/api/runs/{run_id}"))?.body;
        assert!(result.get("snapshot").is_none(), "kept out of the result");
        assert_eq!(result["stop_reason"], row[2]);
        let t_peak = result["t_peak"].as_f64().context("t_peak")?;
        let t = snap.body["t"].as_f64().context("t")?;
        assert!(
            (t - t_peak).abs() < 1e-9,
            "snapshot at {t}, peak at {t_peak}"
        );
    }
    let missing = server.get("/api/runs/999999/snapshot")?;
    assert_eq!((missing.status, missing.field()), (404, "id"));

    // The early stop is a knob: off is the finest.
    let answer = server.get(&format!("/api/sweeps/{id}/convergence"))?.body;
    let stop = knob(&answer, "stop_after_peak")?;
    assert!(stop["finest"].is_null(), "{stop}");
    assert_eq!(stop["points"][0]["value"], Value::Null);
    assert_eq!(stop["points"][0]["is_finest"], true);
    assert_eq!(stop["points"][1]["value"], 0.1);
    assert_eq!(
        answer["knobs"].as_array().map(Vec::len),
        Some(1),
        "one realisation: no realisations study"
    );
    drop(worker);
    Ok(())
}
