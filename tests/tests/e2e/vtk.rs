//! VTK export read back by VTK itself: `dem run --vtk DIR` and the coordinator's
//! `GET /api/runs/{id}/snapshot.vtp`, parsed by VTK's `vtkXMLPolyDataReader` (Python `vtk`,
//! installed by `.ci/run`; `tests/vtk/read_vtp.py`), whose counts and values must be the
//! snapshot's: one point per grain, one VTK_LINE per contact, every array value for value.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Value};
use tests::{bin, tiny_scene, Server, TempDir, Worker};

/// VTK's cell type of a line.
const VTK_LINE: i64 = 3;

/// What VTK read from each file (`read_vtp.py`'s JSON).
pub(crate) fn read_with_vtk(files: &[&Path]) -> Result<Vec<Value>> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/vtk/read_vtp.py");
    let out = Command::new("python3")
        .arg(script)
        .args(files)
        .output()
        .context("running python3")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        if err.contains("No module named 'vtkmodules'") {
            bail!("Python's vtk is missing: `pip install vtk` (.ci/run installs it)");
        }
        bail!("read_vtp.py failed: {err}");
    }
    let v: Value = serde_json::from_slice(&out.stdout).context("read_vtp.py's JSON")?;
    Ok(v.as_array().context("a list")?.clone())
}

/// The numbers of a JSON array.
pub(crate) fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_default()
}

/// Checks two columns value for value (relative 1e-12: the file holds the shortest
/// round-trip form of each f64, so the difference is 0 unless the reader rounds).
fn same(what: &str, got: &[f64], want: &[f64]) -> Result<()> {
    ensure!(
        got.len() == want.len(),
        "{what}: {} values, expected {}",
        got.len(),
        want.len()
    );
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        ensure!(
            (g - w).abs() <= 1e-12 * w.abs().max(1.0),
            "{what}[{k}]: VTK read {g}, the snapshot has {w}"
        );
    }
    Ok(())
}

/// A point-data, cell-data or field-data array as VTK read it: its components and values.
pub(crate) fn vtk_array<'a>(
    read: &'a Value,
    group: &str,
    name: &str,
) -> Result<(i64, Vec<f64>, &'a str)> {
    let a = &read[group][name];
    ensure!(
        a.is_object(),
        "{group} has no array {name}: {}",
        read[group]
    );
    Ok((
        a["components"].as_i64().unwrap_or(0),
        numbers(&a["values"]),
        a["type"].as_str().unwrap_or(""),
    ))
}

/// Checks what VTK read against the snapshot (`dem::snapshot::Snapshot` as JSON).
fn check_against_snapshot(read: &Value, snap: &Value) -> Result<()> {
    let g = &snap["grains"];
    let c = &snap["contacts"];
    let n = g["x"].as_array().context("grains")?.len();
    let lines = c["i"].as_array().context("contacts")?.len();
    ensure!(n > 50, "a real packing: {n} grains");
    ensure!(lines > 50, "a loaded packing: {lines} contacts");
    ensure!(
        read["points"] == json!(n) && read["lines"] == json!(lines),
        "VTK read {} points and {} lines; the snapshot has {n} grains and {lines} contacts",
        read["points"],
        read["lines"]
    );
    ensure!(read["verts"] == json!(0) && read["polys"] == json!(0));
    // The points: (x, y, 0).
    let xyz = read["xyz"].as_array().context("points")?;
    let column = |k: usize| -> Vec<f64> {
        xyz.iter()
            .map(|p| p[k].as_f64().unwrap_or(f64::NAN))
            .collect()
    };
    same("x", &column(0), &numbers(&g["x"]))?;
    same("y", &column(1), &numbers(&g["y"]))?;
    same("z", &column(2), &vec![0.0; n])?;
    // Point data.
    let (comp, radius, _) = vtk_array(read, "point_data", "radius")?;
    ensure!(comp == 1);
    same("radius", &radius, &numbers(&g["radius"]))?;
    let (comp, vel, _) = vtk_array(read, "point_data", "velocity")?;
    ensure!(comp == 3, "velocity has {comp} components");
    let vx: Vec<f64> = vel.iter().step_by(3).copied().collect();
    let vy: Vec<f64> = vel.iter().skip(1).step_by(3).copied().collect();
    let vz: Vec<f64> = vel.iter().skip(2).step_by(3).copied().collect();
    same("vx", &vx, &numbers(&g["vx"]))?;
    same("vy", &vy, &numbers(&g["vy"]))?;
    same("vz", &vz, &vec![0.0; n])?;
    let (_, spin, _) = vtk_array(read, "point_data", "angular_velocity")?;
    same("angular_velocity", &spin, &numbers(&g["spin"]))?;
    let (_, ids, kind) = vtk_array(read, "point_data", "grain_id")?;
    ensure!(
        kind == "long long" || kind == "long",
        "grain_id type {kind}"
    );
    same(
        "grain_id",
        &ids,
        &(0..n).map(|k| k as f64).collect::<Vec<_>>(),
    )?;
    let (_, kinds, _) = vtk_array(read, "point_data", "kind")?;
    same("kind", &kinds, &numbers(&g["kind"]))?;
    for k in [0.0, 1.0, 2.0] {
        ensure!(
            kinds.contains(&k),
            "free, floor and plate grains all flagged (no {k})"
        );
    }
    // The contacts: a VTK_LINE from i to j each, with its forces.
    let cells = read["cells"].as_array().context("cells")?;
    let (ci, cj) = (numbers(&c["i"]), numbers(&c["j"]));
    for (k, cell) in cells.iter().enumerate() {
        let cell = numbers(cell);
        ensure!(
            cell == [VTK_LINE as f64, ci[k], cj[k]],
            "cell {k}: {cell:?}, expected a line {} - {}",
            ci[k],
            cj[k]
        );
    }
    let (_, f_n, _) = vtk_array(read, "cell_data", "normal_force")?;
    same("normal_force", &f_n, &numbers(&c["f_n"]))?;
    let (_, f_t, _) = vtk_array(read, "cell_data", "tangential_force")?;
    same("tangential_force", &f_t, &numbers(&c["f_t"]))?;
    ensure!(
        f_n.iter().all(|&f| f > 0.0),
        "loaded contacts push: min f_n {}",
        f_n.iter().copied().fold(f64::INFINITY, f64::min)
    );
    // Field data: the instant.
    for (name, key) in [
        ("time", "t"),
        ("delta_y", "delta_y"),
        ("drag", "f"),
        ("domain_width", "width"),
    ] {
        let (_, v, _) = vtk_array(read, "field_data", name)?;
        same(name, &v, &[snap[key].as_f64().unwrap_or(f64::NAN)])?;
    }
    Ok(())
}

/// Runs `dem run SCENE --vtk VTK_DIR EXTRA... --quiet --threads 1 --out RESULT` (RESULT
/// beside `scene`, named `result`) and returns its result; fails with dem's stderr.
fn dem_run_vtk(scene: &Path, vtk_dir: &Path, extra: &[&str], result: &str) -> Result<Value> {
    let out = scene.with_file_name(result);
    let run = Command::new(bin("dem"))
        .arg("run")
        .arg(scene)
        .arg("--vtk")
        .arg(vtk_dir)
        .args(extra)
        .args(["--quiet", "--threads", "1", "--out"])
        .arg(&out)
        .output()?;
    ensure!(
        run.status.success(),
        "dem run --vtk {extra:?}: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    Ok(serde_json::from_slice(&std::fs::read(&out)?)?)
}

#[test]
fn dem_run_vtk_writes_the_peak_snapshot_that_vtk_reads_back() -> Result<()> {
    let dir = TempDir::new("vtk-cli");
    let scene = dir.join("scene.json");
    let mut s = tiny_scene();
    s["stop_displacement"] = json!(1.0);
    std::fs::write(&scene, s.to_string())?;
    let out_dir = dir.join("vtk-out");
    let result = dem_run_vtk(&scene, &out_dir, &[], "result.json")?;
    let snap = &result["snapshot"];
    ensure!(snap.is_object(), "--vtk records the snapshot at the peak");
    let t_peak = result["t_peak"].as_f64().context("t_peak")?;
    let t = snap["t"].as_f64().context("t")?;
    ensure!(
        (t - t_peak).abs() <= 1e-9 * t_peak.max(1.0),
        "the snapshot is the peak's: t = {t}, t_peak = {t_peak}"
    );
    let vtp = out_dir.join("peak.vtp");
    let read = read_with_vtk(&[&vtp])?;
    check_against_snapshot(&read[0], snap)?;
    println!(
        "dem run --vtk: {} points, {} lines read back by VTK",
        read[0]["points"], read[0]["lines"]
    );
    Ok(())
}

#[test]
fn the_coordinator_serves_a_runs_snapshot_as_vtp_and_404s_without_one() -> Result<()> {
    let dir = TempDir::new("vtk-api");
    let server = Server::start(&dir, &[])?;
    let _worker = Worker::start(&dir, &server, "w1", 1)?;
    let created = server.submit(&json!({"name": "snapshots", "scene": tiny_scene(),
        "grid": {"v_inf": [1.0]}, "requires": ["f0", "snapshot"]}))?;
    let plain = server.submit(&json!({"name": "no snapshot", "scene": tiny_scene(),
        "grid": {"v_inf": [2.0]}}))?;
    let id = created["id"].as_str().context("id")?;
    let plain_id = plain["id"].as_str().context("id")?;
    server.wait_sweep(id, Duration::from_secs(60))?;
    server.wait_sweep(plain_id, Duration::from_secs(60))?;
    let run_of = |sweep: &str| -> Result<i64> {
        let runs = server.get(&format!("/api/sweeps/{sweep}/runs"))?.body;
        runs[0]["run_id"].as_i64().context("run_id")
    };
    let run = run_of(id)?;
    let snap = server.get(&format!("/api/runs/{run}/snapshot"))?;
    ensure!(snap.status == 200, "{}", snap.body);
    let resp = server
        .client()
        .get(format!("{}/api/runs/{run}/snapshot.vtp", server.url))
        .send()?;
    ensure!(resp.status() == 200, "snapshot.vtp: {}", resp.status());
    let ctype = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    ensure!(ctype == "application/xml", "content type {ctype}");
    let disposition = resp
        .headers()
        .get("content-disposition")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    ensure!(
        disposition == format!("attachment; filename=\"run-{run}-peak.vtp\""),
        "{disposition}"
    );
    let file = dir.join("served.vtp");
    std::fs::write(&file, resp.bytes()?)?;
    let read = read_with_vtk(&[&file])?;
    check_against_snapshot(&read[0], &snap.body)?;

    // A run whose scene did not ask for a snapshot, and no such run: 404 naming `id`.
    let other = run_of(plain_id)?;
    let none = server.get(&format!("/api/runs/{other}/snapshot.vtp"))?;
    ensure!(
        none.status == 404
            && none.body["field"] == "id"
            && none.body["error"]
                .as_str()
                .is_some_and(|e| e.contains("has no snapshot") && e.contains("snapshot_at_peak")),
        "{} {}",
        none.status,
        none.body
    );
    let missing = server.get("/api/runs/999999/snapshot.vtp")?;
    ensure!(
        missing.status == 404 && missing.body["field"] == "id",
        "{} {}",
        missing.status,
        missing.body
    );
    Ok(())
}

/// The `(timestep, file)` of every `DataSet` of a `.pvd`.
pub(crate) fn pvd_entries(text: &str) -> Result<Vec<(f64, String)>> {
    let attr = |line: &str, name: &str| -> Option<String> {
        let start = line.find(&format!("{name}=\""))? + name.len() + 2;
        let end = line[start..].find('"')? + start;
        Some(line[start..end].to_string())
    };
    text.lines()
        .filter(|l| l.trim_start().starts_with("<DataSet"))
        .map(|l| {
            let t = attr(l, "timestep").context("timestep")?.parse()?;
            Ok((t, attr(l, "file").context("file")?))
        })
        .collect()
}

#[test]
fn dem_run_frame_interval_writes_a_pvd_series_whose_frames_are_the_series_samples() -> Result<()> {
    let dir = TempDir::new("vtk-frames");
    let scene = dir.join("scene.json");
    let mut s = tiny_scene();
    s["stop_displacement"] = json!(1.0);
    // The series at the frames' interval: frame k is sample k.
    s["sample_interval"] = json!(0.1);
    std::fs::write(&scene, s.to_string())?;
    let out_dir = dir.join("vtk-out");
    let result = dem_run_vtk(
        &scene,
        &out_dir,
        &["--frame-interval", "0.1"],
        "result.json",
    )?;
    let series = &result["series"];
    let (t, dy, f) = (
        numbers(&series["t"]),
        numbers(&series["delta_y"]),
        numbers(&series["f"]),
    );
    let grains = result["grains"].as_i64().context("grains")?;
    let pvd = pvd_entries(&std::fs::read_to_string(out_dir.join("frames.pvd"))?)?;
    ensure!(
        pvd.len() == t.len() && pvd.len() > 10,
        "{} frames listed, {} series samples",
        pvd.len(),
        t.len()
    );
    let files: Vec<std::path::PathBuf> = pvd.iter().map(|(_, f)| out_dir.join(f)).collect();
    let paths: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let read = read_with_vtk(&paths)?;
    for (k, frame) in read.iter().enumerate() {
        ensure!(
            frame["points"] == json!(grains),
            "frame {k}: {} points",
            frame["points"]
        );
        ensure!(
            frame["lines"].as_i64().is_some_and(|n| n > 50),
            "frame {k}: {} contacts",
            frame["lines"]
        );
        let field = |name: &str| -> Result<f64> {
            let (_, v, _) = vtk_array(frame, "field_data", name)?;
            v.first().copied().context("a value")
        };
        same(&format!("frame {k} time"), &[field("time")?], &[t[k]])?;
        same(&format!("frame {k} pvd timestep"), &[pvd[k].0], &[t[k]])?;
        same(
            &format!("frame {k} delta_y"),
            &[field("delta_y")?],
            &[dy[k]],
        )?;
        same(&format!("frame {k} drag"), &[field("drag")?], &[f[k]])?;
    }
    // The plate rises between the first frame and the last: the frames are the motion.
    let plate_y = |frame: &Value| -> Result<f64> {
        let (_, kinds, _) = vtk_array(frame, "point_data", "kind")?;
        let xyz = frame["xyz"].as_array().context("points")?;
        let ys: Vec<f64> = kinds
            .iter()
            .zip(xyz)
            .filter(|(k, _)| **k == 2.0)
            .map(|(_, p)| p[1].as_f64().unwrap_or(f64::NAN))
            .collect();
        Ok(ys.iter().sum::<f64>() / ys.len() as f64)
    };
    let rise = plate_y(&read[read.len() - 1])? - plate_y(&read[0])?;
    let last = dy[dy.len() - 1];
    ensure!(
        (rise - last).abs() < 1e-9,
        "the plate's grains rose {rise} d over the frames, the series says {last} d"
    );
    ensure!(out_dir.join("peak.vtp").exists(), "the peak's file too");
    // Recording frames changes nothing of the run: the same result without them.
    let plain = dem_run_vtk(&scene, &dir.join("plain"), &[], "plain.json")?;
    for key in ["f0", "t_peak", "steps", "series", "snapshot"] {
        ensure!(
            plain[key] == result[key],
            "{key} differs with frames recorded"
        );
    }
    println!(
        "dem run --frame-interval 0.1: {} frames of {grains} grains read back by VTK",
        read.len()
    );

    // A bad interval is one line naming the flag, before any frame is written.
    for (dt, says) in [("0", "above 0"), ("1e-6", "more than 2000")] {
        let bad_dir = dir.join(&format!("bad-{dt}"));
        let out = Command::new(bin("dem"))
            .arg("run")
            .arg(&scene)
            .arg("--vtk")
            .arg(&bad_dir)
            .args(["--frame-interval", dt, "--quiet"])
            .output()?;
        let err = String::from_utf8_lossy(&out.stderr);
        ensure!(
            !out.status.success()
                && err.lines().count() == 1
                && err.contains("--frame-interval")
                && err.contains(says),
            "--frame-interval {dt}: {err}"
        );
        ensure!(!bad_dir.exists(), "nothing made for --frame-interval {dt}");
    }
    let out = Command::new(bin("dem"))
        .arg("run")
        .arg(&scene)
        .args(["--frame-interval", "0.1"])
        .output()?;
    ensure!(
        !out.status.success(),
        "--frame-interval without --vtk is refused"
    );
    Ok(())
}
