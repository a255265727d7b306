//! The `frames` output (issue 23) through the real server and worker on loopback and a
//! real SQLite file: the estimate sizes the frames and states the caps, the worker records
//! and uploads them, the coordinator stores them compressed out of the `runs` view, serves
//! them as JSON, as `.vtp` files that VTK reads back and as a `.pvd` collection, deletes
//! them with their sweep when asked, and answers bad requests with a 4xx naming the field.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::{tiny_scene, Server, TempDir, Worker};

use crate::vtk::{numbers, pvd_entries, read_with_vtk, vtk_array};

/// The interval of both the frames and the series [t_g]: frame k is series sample k.
const INTERVAL: f64 = 0.05;

/// The per-run cap the estimate states (`protocol::MAX_RUN_FRAMES_BYTES`) [bytes].
const RUN_CAP: f64 = (64u64 << 20) as f64;

/// The per-sweep cap [bytes].
const SWEEP_CAP: f64 = (2u64 << 30) as f64;

/// About 120 grains lifted by 1 d: a run of a fraction of a second.
fn scene() -> Value {
    let mut s = tiny_scene();
    s["stop_displacement"] = json!(1.0);
    s["sample_interval"] = json!(INTERVAL);
    s["frame_interval"] = json!(INTERVAL);
    s
}

fn definition(scene: Value) -> Value {
    json!({"name": "frames", "scene": scene, "grid": {"v_inf": [1.0]},
           "requires": ["f0", "series", "frames"]})
}

/// Time [t_g] at which the plate pulled with v(t) = v_inf (1 - exp(-t/tau)) has risen `d`
/// [d], by bisection.
fn time_to_rise(v_inf: f64, tau: f64, d: f64) -> f64 {
    let y = |t: f64| v_inf * (t - tau * (1.0 - (-t / tau).exp()));
    let (mut lo, mut hi) = (0.0, d / v_inf + tau);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if y(mid) < d {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// `a` and `b` equal to `rel` relative (f32 storage of the series: 1e-6 is ample).
fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-3)
}

/// `DELETE path` (the test server has no token).
fn delete(server: &Server, path: &str) -> Result<(u16, Value)> {
    let resp = server
        .client()
        .delete(format!("{}{path}", server.url))
        .send()?;
    let status = resp.status().as_u16();
    Ok((status, resp.json().unwrap_or(Value::Null)))
}

/// `GET path` as text, with its status.
fn get_text(server: &Server, path: &str) -> Result<(u16, String)> {
    let resp = server
        .client()
        .get(format!("{}{path}", server.url))
        .send()?;
    Ok((resp.status().as_u16(), resp.text()?))
}

/// Checks the estimate's frames: one run of `expected_frames` (±1: the last step), the
/// bytes stated at the top and in detail, and both caps.
fn check_estimate(est: &Value, expected_frames: f64) -> Result<()> {
    let fr = &est["frames"];
    ensure!(fr.is_object(), "the estimate states the frames: {est}");
    let bytes = fr["bytes"].as_f64().context("frames.bytes")?;
    ensure!(
        fr["runs"] == json!(1)
            && est["frames_bytes"].as_f64() == Some(bytes)
            && bytes > 0.0
            && fr["largest_run_bytes"].as_f64() == Some(bytes),
        "{fr}"
    );
    let frames = fr["frames"].as_f64().context("frames.frames")?;
    ensure!(
        (frames - expected_frames).abs() <= 1.0,
        "the estimate counts {frames} frames, the run records {expected_frames}"
    );
    ensure!(
        fr["run_cap_bytes"].as_f64() == Some(RUN_CAP)
            && fr["sweep_cap_bytes"].as_f64() == Some(SWEEP_CAP),
        "the caps: {fr}"
    );
    Ok(())
}

#[test]
fn frames_are_estimated_stored_compressed_served_as_vtk_and_deleted_with_their_sweep() -> Result<()>
{
    let dir = TempDir::new("frames");
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 1)?;
    let def = definition(scene());
    let duration = time_to_rise(1.0, 1.0, 1.0);
    let expected_frames = (duration / INTERVAL).floor() + 2.0;

    let est = server.post("/api/sweeps/estimate", &def)?;
    ensure!(est.status == 200, "{} {}", est.status, est.body);
    check_estimate(&est.body, expected_frames)?;
    let created = server.submit(&def)?;
    check_estimate(&created["estimate"], expected_frames)?;
    let estimated_bytes = created["estimate"]["frames_bytes"].as_f64().unwrap_or(0.0);
    let id = created["id"].as_str().context("id")?.to_string();
    server.wait_sweep(&id, Duration::from_secs(60))?;
    drop(worker);
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let run = runs[0]["run_id"].as_i64().context("run_id")?;
    let grains = runs[0]["grains"].as_i64().context("grains")?;
    let f0 = runs[0]["f0"].as_f64().context("f0")?;
    let series = server.get(&format!("/api/runs/{run}/series"))?.body;
    let (st, sy, sf) = (
        numbers(&series["t"]),
        numbers(&series["delta_y"]),
        numbers(&series["f"]),
    );

    // Stored: one row a frame, compressed.
    let row = server.sql(&format!(
        "SELECT COUNT(*), SUM(bytes), SUM(raw_bytes), MIN(k), MAX(k), SUM(length(data) = bytes)
         FROM run_frames WHERE job_id = {run}"
    ))?;
    let r = numbers(&Value::Array(row[0].clone()));
    let (count, stored, raw) = (r[0], r[1], r[2]);
    ensure!(
        count == st.len() as f64 && count > 10.0,
        "{count} frames stored, {} series samples",
        st.len()
    );
    ensure!(
        (count - expected_frames).abs() <= 1.0,
        "{count} frames, expected about {expected_frames}"
    );
    ensure!(
        r[3] == 0.0 && r[4] == count - 1.0 && r[5] == count,
        "frames 0..{count} each with its bytes: {r:?}"
    );
    let ratio = stored / raw;
    ensure!(
        ratio < 0.9,
        "compressed: {stored} bytes stored of {raw} raw ({ratio:.3})"
    );
    // The estimate's size model against what was stored (its compression and contacts
    // per grain are averages): within a factor of two.
    let model = estimated_bytes / (stored + 4.0 * count);
    ensure!(
        (0.5..=2.0).contains(&model),
        "estimated {estimated_bytes} bytes, stored {stored} (x{model:.2})"
    );
    println!(
        "frames: {count} frames of {grains} grains, {stored} bytes stored of {raw} raw \
         (ratio {ratio:.3}), estimate {estimated_bytes:.0} bytes (x{model:.2})"
    );

    // The frames as the page plays them: t from 0 increasing, each at its series sample.
    let body = server.get(&format!("/api/runs/{run}/frames"))?;
    ensure!(body.status == 200, "{} {}", body.status, body.body);
    let frames = body.body["frames"].as_array().context("frames")?.clone();
    ensure!(
        frames.len() as f64 == count,
        "{} frames served",
        frames.len()
    );
    ensure!(
        body.body["radius"].as_array().map(Vec::len) == Some(grains as usize)
            && body.body["kind"].as_array().map(Vec::len) == Some(grains as usize),
        "radius and kind of every grain once"
    );
    let mut last_t = -1.0;
    for (k, fr) in frames.iter().enumerate() {
        let t = fr["t"].as_f64().context("t")?;
        let dy = fr["delta_y"].as_f64().context("delta_y")?;
        let f = fr["f"].as_f64().context("f")?;
        ensure!(k > 0 || t == 0.0, "frame 0 at t = {t}");
        ensure!(t > last_t, "frame {k} at t = {t} after {last_t}");
        last_t = t;
        ensure!(
            close(t, st[k], 1e-6) && close(dy, sy[k], 1e-6) && close(f, sf[k], 1e-6),
            "frame {k}: t {t}, delta_y {dy}, F {f}; series sample {k}: {}, {}, {}",
            st[k],
            sy[k],
            sf[k]
        );
        ensure!(
            fr["x"].as_array().map(Vec::len) == Some(grains as usize),
            "frame {k} has every grain"
        );
    }
    ensure!(
        close(frames[0]["f"].as_f64().unwrap_or(0.0), sf[0], 1e-6),
        "frame 0 is the drag at rest"
    );
    // Paged: one request answers a bounded page; this run's all fit in one, so no `next`.
    ensure!(
        body.body["total"].as_f64() == Some(count) && body.body.get("next").is_none(),
        "one page holds the whole small run: {}",
        body.body["total"]
    );
    let page = server.get(&format!("/api/runs/{run}/frames?from=5&count=3"))?;
    ensure!(page.status == 200, "{} {}", page.status, page.body);
    let ks: Vec<i64> = page.body["frames"]
        .as_array()
        .context("frames")?
        .iter()
        .filter_map(|f| f["k"].as_i64())
        .collect();
    ensure!(
        ks == [5, 6, 7] && page.body["next"] == json!(8),
        "frames 5..8 and next 8: {ks:?}, next {}",
        page.body["next"]
    );
    ensure!(
        page.body["frames"][0]["t"] == frames[5]["t"],
        "the page's first frame is frame 5"
    );
    for (query, status, field) in [
        (format!("from={}", count as i64), 404, "from"),
        ("count=0".to_string(), 400, "count"),
        ("from=-1".to_string(), 400, "from"),
        ("count=x".to_string(), 400, "count"),
        ("frm=1".to_string(), 400, "frm"),
    ] {
        let r = server.get(&format!("/api/runs/{run}/frames?{query}"))?;
        ensure!(
            r.status == status && r.body["field"] == json!(field),
            "?{query}: {} {}",
            r.status,
            r.body
        );
    }

    // VTK: the collection lists every frame at its time, each file parses with its grains.
    let (status, pvd) = get_text(&server, &format!("/api/runs/{run}/frames.pvd"))?;
    ensure!(status == 200, "frames.pvd: {status} {pvd}");
    let entries = pvd_entries(&pvd)?;
    ensure!(
        entries.len() == frames.len(),
        "{} frames listed",
        entries.len()
    );
    let mut files: Vec<PathBuf> = Vec::new();
    let vtk_dir = dir.join("frames");
    std::fs::create_dir_all(&vtk_dir)?;
    for (k, (t, file)) in entries.iter().enumerate() {
        ensure!(file == &format!("frames/{k}.vtp"), "entry {k}: {file}");
        let at = frames[k]["t"].as_f64().unwrap_or(f64::NAN);
        ensure!(close(*t, at, 1e-12), "entry {k} at {t}, frame at {at}");
        let resp = server
            .client()
            .get(format!("{}/api/runs/{run}/{file}", server.url))
            .send()?;
        ensure!(resp.status() == 200, "{file}: {}", resp.status());
        let path = vtk_dir.join(format!("{k}.vtp"));
        std::fs::write(&path, resp.bytes()?)?;
        files.push(path);
    }
    let paths: Vec<&Path> = files.iter().map(PathBuf::as_path).collect();
    let read = read_with_vtk(&paths)?;
    for (k, vtp) in read.iter().enumerate() {
        let contacts = frames[k]["i"].as_array().map(Vec::len).unwrap_or(0);
        ensure!(
            vtp["points"] == json!(grains) && vtp["lines"] == json!(contacts),
            "frame {k}: VTK read {} points and {} lines, the frame has {grains} and {contacts}",
            vtp["points"],
            vtp["lines"]
        );
        let (_, time, _) = vtk_array(vtp, "field_data", "time")?;
        let at = frames[k]["t"].as_f64().unwrap_or(f64::NAN);
        ensure!(
            time.first().is_some_and(|&t| close(t, at, 1e-12)),
            "frame {k}: time {time:?}, the frame's {at}"
        );
    }
    println!("frames: {} .vtp files read back by VTK", read.len());

    // Out of the `runs` view: one row for the run, no column of frames' data.
    let view = server.post(
        "/api/sql",
        &json!({"sql": format!("SELECT * FROM runs WHERE run_id = {run}")}),
    )?;
    ensure!(view.status == 200, "{}", view.body);
    let columns: Vec<String> = view.body["columns"]
        .as_array()
        .context("columns")?
        .iter()
        .filter_map(|c| c.as_str().map(str::to_string))
        .collect();
    let framey: Vec<&String> = columns
        .iter()
        .filter(|c| c.contains("frame") && *c != "frame_interval" && *c != "has_frames")
        .collect();
    ensure!(framey.is_empty(), "frames columns in `runs`: {framey:?}");
    ensure!(
        view.body["rows"].as_array().map(Vec::len) == Some(1),
        "one row for the run"
    );

    // Bad requests: 4xx naming the field.
    check_bad_requests(&server, run, count as i64)?;

    // A second sweep of the same test shares the run (jobs are content-addressed): its
    // delete keeps the frames the first sweep still has, the first's then removes them.
    let again = server.submit(&def)?;
    let again_id = again["id"].as_str().context("id")?.to_string();
    server.wait_sweep(&again_id, Duration::from_secs(60))?;
    let shared = server.get(&format!("/api/sweeps/{again_id}/runs"))?.body;
    ensure!(
        shared[0]["run_id"] == json!(run) && shared[0]["reused"] == json!(true),
        "the second sweep reuses run {run}: {shared}"
    );
    let (status, kept) = delete(&server, &format!("/api/sweeps/{again_id}/frames"))?;
    ensure!(
        status == 200 && kept["runs"] == json!(0) && kept["kept_runs"] == json!(1),
        "{status} {kept}"
    );
    let still = server.sql_i64(&format!(
        "SELECT COUNT(*) FROM run_frames WHERE job_id = {run}"
    ))?;
    ensure!(
        still as f64 == count,
        "{still} frames kept for the first sweep"
    );

    // Deleted with the sweep's frames, the run's results kept.
    let (status, deleted) = delete(&server, &format!("/api/sweeps/{id}/frames"))?;
    ensure!(status == 200, "{status} {deleted}");
    ensure!(
        deleted["runs"] == json!(1)
            && deleted["frames"].as_f64() == Some(count)
            && deleted["bytes"].as_f64() == Some(stored)
            && deleted["kept_runs"] == json!(0),
        "{deleted}"
    );
    let left = server.sql_i64(&format!(
        "SELECT COUNT(*) FROM run_frames WHERE job_id = {run}"
    ))?;
    ensure!(left == 0, "{left} frames left");
    let gone = server.get(&format!("/api/runs/{run}/frames"))?;
    ensure!(
        gone.status == 404 && gone.field() == "id",
        "{} {}",
        gone.status,
        gone.body
    );
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    ensure!(
        runs.as_array().map(Vec::len) == Some(1) && runs[0]["f0"].as_f64() == Some(f0),
        "the run stays: {runs}"
    );
    let series_after = server.get(&format!("/api/runs/{run}/series"))?.body;
    ensure!(series_after == series, "the series stays");
    let (status, again) = delete(&server, &format!("/api/sweeps/{id}/frames"))?;
    ensure!(
        status == 200 && again["frames"] == json!(0),
        "a second delete removes nothing: {status} {again}"
    );
    let (status, none) = delete(
        &server,
        "/api/sweeps/00000000-0000-4000-8000-000000000000/frames",
    )?;
    ensure!(status == 404 && none["field"] == "id", "{status} {none}");
    Ok(())
}

/// The submission checks and the frames' doors refuse bad requests, naming the field.
fn check_bad_requests(server: &Server, run: i64, count: i64) -> Result<()> {
    let bad = |value: Value, status: u16, says: &str| -> Result<()> {
        let mut s = scene();
        if says == "MiB" {
            // About 12,000 grains: a few hundred frames pass the bytes' cap.
            s["plate_width"] = json!(40);
            s["width_ratio"] = json!(8);
        }
        s["frame_interval"] = value.clone();
        let def = definition(s);
        for path in ["/api/sweeps/estimate", "/api/sweeps"] {
            let a = server.post(path, &def)?;
            let message = a.body["error"].as_str().unwrap_or("");
            ensure!(
                a.status == status && a.field() == "scene.frame_interval" && message.contains(says),
                "{path} with frame_interval = {value}: {} {}",
                a.status,
                a.body
            );
        }
        Ok(())
    };
    bad(json!(-0.1), 422, "")?;
    bad(json!(0), 422, "")?;
    bad(json!("NaN"), 400, "")?;
    // Past the per-run cap of frames: about 180,000 of 120 grains.
    bad(json!(1e-5), 422, "cap of 10000 frames")?;
    // Past the bytes' cap: about 900 frames of 12,000 grains.
    bad(json!(0.002), 422, "MiB")?;
    let sweeps = server.sql_i64("SELECT COUNT(*) FROM sweeps")?;
    ensure!(
        sweeps == 1,
        "{sweeps} sweeps stored: a refused one was kept"
    );

    let missing = server.get(&format!("/api/runs/{run}/frames/{count}.vtp"))?;
    ensure!(
        missing.status == 404 && missing.field() == "k",
        "frame {count} of {count}: {} {}",
        missing.status,
        missing.body
    );
    let junk = server.get(&format!("/api/runs/{run}/frames/first.vtp"))?;
    ensure!(
        junk.status == 400 && junk.field() == "k",
        "{} {}",
        junk.status,
        junk.body
    );
    let no_run = server.get("/api/runs/999999/frames.pvd")?;
    ensure!(
        no_run.status == 404 && no_run.field() == "id",
        "{} {}",
        no_run.status,
        no_run.body
    );
    let upload = server.put_bytes(
        &format!("/api/jobs/{run}/frames?token=1"),
        b"not frames".to_vec(),
    )?;
    ensure!(
        upload.status == 400 && upload.field() == "body",
        "{} {}",
        upload.status,
        upload.body
    );
    let no_token = server.put_bytes(&format!("/api/jobs/{run}/frames"), b"DEMFRM1\n".to_vec())?;
    ensure!(
        no_token.status == 400 && no_token.field() == "token",
        "an upload without its lease: {} {}",
        no_token.status,
        no_token.body
    );
    let late = server.put_bytes(
        &format!("/api/jobs/{run}/frames?token=1"),
        b"DEMFRM1\n".to_vec(),
    )?;
    ensure!(
        late.status == 409 && late.field() == "token",
        "an upload after the job is done: {} {}",
        late.status,
        late.body
    );
    Ok(())
}

#[test]
fn requires_frames_alone_derives_an_interval_of_about_a_hundred_frames() -> Result<()> {
    let dir = TempDir::new("frames-derived");
    let server = Server::start(&dir, &[])?;
    let mut scene = tiny_scene();
    scene["stop_displacement"] = json!(1.0);
    let def = json!({"name": "derived", "scene": scene, "grid": {"v_inf": [1.0, 2.0]},
                     "requires": ["f0", "frames"]});
    let est = server.post("/api/sweeps/estimate", &def)?;
    ensure!(est.status == 200, "{} {}", est.status, est.body);
    let est = est.body;
    let setting = est["settings"]
        .as_array()
        .and_then(|s| s.iter().find(|s| s["field"] == "frame_interval"))
        .context("a derived frame_interval")?;
    ensure!(setting["source"] == "derived", "{setting}");
    let fr = &est["frames"];
    let frames = fr["frames"].as_f64().context("frames")?;
    // Two tests, each the expected duration / 100: 101 or 102 frames each (t = 0, the
    // intervals, the last step).
    ensure!(
        fr["runs"] == json!(2) && (202.0..=204.0).contains(&frames),
        "{fr}"
    );
    let delivers = est["delivers"]
        .as_array()
        .and_then(|d| d.iter().find(|d| d["output"] == "frames"))
        .context("frames delivered")?;
    ensure!(
        delivers["required"] == json!(true) && delivers["tests"] == json!(2),
        "{delivers}"
    );
    Ok(())
}
