//! Drift: every scene field of `dem::fields::SCENE_FIELDS` and every stored measurement of
//! `RESULT_COLUMNS` reaches every view of a finished run (the `runs` view, the runs API, the
//! CSV, the fits API and table, `GET /api/fields`) with the value that was run. A field
//! added to `dem::Scene` without its migration, or dropped from one of the views, fails here.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use dem::fields::{ValueType, RESULT_COLUMNS, SCENE_FIELDS};
use serde_json::{json, Map, Value};
use tests::{Server, TempDir, Worker};

/// A value as the runs API writes it, from the SQL value of the `runs` view (flags are 0 or 1
/// there, booleans in the API).
fn as_api(v: &Value, t: ValueType) -> Value {
    match (t, v) {
        (ValueType::Bool, Value::Number(n)) => Value::Bool(n.as_i64() == Some(1)),
        _ => v.clone(),
    }
}

/// A JSON value as the CSV writes it.
fn as_csv(v: &Value) -> String {
    match v {
        Value::Null => String::new(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A value of field `f` other than its default, that leaves a tiny test tiny: a flag true,
/// an unset field its range's largest value (a stop rule or guard that never fires first),
/// a number 1 % above its default (or below, at the top of its range), an integer one more.
fn off_default(f: &dem::fields::SceneField) -> Value {
    match (f.value_type, f.default, f.range) {
        (ValueType::Bool, _, _) => json!(true),
        (_, None, Some(r)) => json!(r.max),
        (_, None, None) => json!(1.0),
        (ValueType::Integer, Some(d), _) => json!(d as i64 + 1),
        (_, Some(d), r) => {
            let up = d + 0.01 * d.abs().max(1e-3);
            match r {
                Some(r) if up > r.max => json!(d - 0.01 * d.abs().max(1e-3)),
                _ => json!(up),
            }
        }
    }
}

#[test]
fn every_scene_field_reaches_the_runs_view_api_csv_and_fits() -> Result<()> {
    let dir = TempDir::new("fields");
    let server = Server::start(&dir, &[])?;

    // The field table as the server serves it is dem's.
    let fields = server.get("/api/fields")?;
    ensure!(fields.status == 200, "{}", fields.body);
    let names = |list: &Value| -> Vec<String> {
        list.as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|f| f["name"].as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    };
    let scene_names: Vec<&str> = SCENE_FIELDS.iter().map(|f| f.name).collect();
    assert_eq!(names(&fields.body["scene"]), scene_names);
    let result_names: Vec<&str> = RESULT_COLUMNS.iter().map(|c| c.name).collect();
    assert_eq!(names(&fields.body["results"]), result_names);

    // A tiny scene with every field off the paper's default where the table allows it, and
    // a grid over clearance_ratio (the field that had drifted out of the CSV and the fits).
    let scene = json!({
        "plate_width": 4, "depth_ratio": 1, "width_ratio": 3, "youngs_modulus": 1000,
        "restitution": 0.6, "friction": 0.4, "polydispersity": 0.25, "tau": 0.8,
        "dt_fraction": 0.04, "seed": 3, "stop_displacement": 0.5, "stop_time": 100,
        "sample_interval": 0.01, "stop_after_peak": 5, "snapshot_at_peak": true,
        "allow_unsafe": true
    });
    // Every field off its default: those the literal leaves out (a field added since) get a
    // value of their own from the table, so the test covers a new field with no edit.
    let mut scene = scene;
    for f in SCENE_FIELDS {
        if scene.get(f.name).is_none() {
            scene[f.name] = off_default(f);
        }
        ensure!(
            scene[f.name] != f.default_json(),
            "{} is at its default in the drift test",
            f.name
        );
    }
    let def = json!({"name": "fields", "scene": scene,
                     "grid": {"clearance_ratio": [0.5, 0.75], "v_inf": [0.5, 1.0]}});
    let id = server.submit(&def)?["id"]
        .as_str()
        .context("id")?
        .to_string();
    let _worker = Worker::start(&dir, &server, "w", 2)?;
    let detail = server.wait_sweep(&id, Duration::from_secs(120))?;
    ensure!(detail["progress"]["state"] == "done", "{detail}");

    // What each run ran: the job's scene, with every field (unset ones null).
    let rows = server.sql(&format!(
        "SELECT r.run_id, j.payload FROM runs r JOIN jobs j ON j.id = r.run_id
         WHERE r.sweep_id = '{id}' ORDER BY r.run_id"
    ))?;
    ensure!(rows.len() == 4, "{rows:?}");
    let mut ran: BTreeMap<i64, (dem::Scene, Map<String, Value>)> = BTreeMap::new();
    for row in &rows {
        let scene: dem::Scene = serde_json::from_str(row[1].as_str().context("payload")?)?;
        let values = dem::fields::scene_values(&scene);
        ran.insert(row[0].as_i64().context("run_id")?, (scene, values));
    }

    // The runs view: a column for every scene field and measurement, holding what ran.
    let columns: Vec<&str> = scene_names.iter().chain(&result_names).copied().collect();
    let view = server.sql(&format!(
        "SELECT run_id, group_key, {} FROM runs WHERE sweep_id = '{id}' ORDER BY run_id",
        columns.join(", ")
    ))?;
    let api = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let api: BTreeMap<i64, &Value> = api
        .as_array()
        .context("runs")?
        .iter()
        .map(|r| (r["run_id"].as_i64().unwrap_or(-1), r))
        .collect();
    let csv = server.runs_csv(&id)?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().context("CSV header")?.split(',').collect();
    let cells: BTreeMap<i64, Vec<&str>> = lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            (cells[0].parse().unwrap_or(-1), cells)
        })
        .collect();
    for row in &view {
        let run_id = row[0].as_i64().context("run_id")?;
        let (scene, values) = &ran[&run_id];
        assert_eq!(
            row[1],
            json!(dem::fields::group_key(scene, None)),
            "group_key"
        );
        let result = server.get(&format!("/api/runs/{run_id}"))?.body;
        let run = api.get(&run_id).context("the run in the API")?;
        let line = cells.get(&run_id).context("the run in the CSV")?;
        for (k, name) in columns.iter().enumerate() {
            let (sql, t) = match SCENE_FIELDS.iter().find(|f| f.name == *name) {
                Some(f) => {
                    let expect = as_api(&row[k + 2], f.value_type);
                    assert_eq!(expect, values[*name], "runs view: {name} of run {run_id}");
                    (&row[k + 2], f.value_type)
                }
                None => {
                    let c = RESULT_COLUMNS
                        .iter()
                        .find(|c| c.name == *name)
                        .context("column")?;
                    let stored = dem::fields::result_value(&result, c);
                    match c.value_type {
                        ValueType::TextList => {
                            let list = row[k + 2].as_str().map_or(json!([]), |t| {
                                serde_json::from_str(t).unwrap_or(Value::Null)
                            });
                            assert_eq!(list, stored, "runs view: {name} of run {run_id}");
                        }
                        _ => assert_eq!(row[k + 2], stored, "runs view: {name} of run {run_id}"),
                    }
                    (&row[k + 2], c.value_type)
                }
            };
            let in_api = &run[*name];
            if t == ValueType::TextList {
                ensure!(in_api.is_array(), "runs API: {name} is a list: {in_api}");
                continue;
            }
            assert_eq!(*in_api, as_api(sql, t), "runs API: {name} of run {run_id}");
            let col = header
                .iter()
                .position(|h| h == name)
                .with_context(|| format!("CSV has no column {name}"))?;
            assert_eq!(line[col], as_csv(in_api), "CSV: {name} of run {run_id}");
        }
    }

    // The fits: one per clearance_ratio, each with every field of its group.
    let fits = server.get(&format!("/api/sweeps/{id}/fits"))?.body;
    let fits = fits.as_array().context("fits")?;
    ensure!(fits.len() == 2, "two fit groups: {fits:?}");
    let group: Vec<&str> = SCENE_FIELDS
        .iter()
        .filter(|f| f.fit_group)
        .map(|f| f.name)
        .collect();
    assert_eq!(
        group.len(),
        SCENE_FIELDS.len() - 4,
        "all but v_inf, seed, the early stop's guard (derived per v_inf) and frame_interval \
         (a recording, which changes no result)"
    );
    let table = server.sql(&format!(
        "SELECT group_key, {} FROM fits WHERE sweep_id = '{id}' ORDER BY clearance_ratio",
        group.join(", ")
    ))?;
    let mut clearances = Vec::new();
    for (fit, row) in fits.iter().zip(&table) {
        let (scene, values) = ran
            .values()
            .find(|(s, _)| dem::fields::group_key(s, None) == fit["group_key"])
            .context("the fit's group is one that ran")?;
        assert_eq!(
            row[0], fit["group_key"],
            "fits table and API in the same order"
        );
        for (k, name) in group.iter().enumerate() {
            let t =
                SCENE_FIELDS[scene_names.iter().position(|n| n == name).unwrap_or(0)].value_type;
            assert_eq!(fit[*name], values[*name], "fits API: {name}");
            assert_eq!(as_api(&row[k + 1], t), values[*name], "fits table: {name}");
        }
        assert_eq!(fit["runs"], 2, "two velocities per group");
        clearances.push(scene.clearance_ratio);
    }
    assert_eq!(clearances, vec![0.5, 0.75]);
    Ok(())
}
