//! A run's frames played by the page in a real browser (headless chromium), on the real
//! server and worker: the player loads only when asked for, plays the run to its end, its
//! slider shows the frame asked for with the marker on the F(δ_y) trace at that frame's
//! δ_y and F (data and drawn pixel), and it plays 15,000 grains at 30 frames a second or
//! more, measured here.

use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::browser::Browser;
use tests::{bin_dir, tiny_scene, Server, TempDir, Worker};

/// The numbers of a JSON array (NaN for what is not one).
fn numbers_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_default()
}

/// `a` and `b` equal but for the last bits (serde_json's default parse of a decimal float
/// may be one unit in the last place off the browser's, which is exact).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

/// The marker on `#plot-trace`: its data (x, y) and the data coordinates of the pixel its
/// point is drawn at, with the size of a pixel in data units: `[x, y, px_x, px_y, dx, dy]`.
fn marker(browser: &Browser) -> Result<Vec<f64>> {
    let v = browser.execute(
        "const div = document.getElementById('plot-trace');
         const at = div.data.findIndex((t) => t.meta === 'frame-marker');
         if (at < 0) return null;
         const xa = div._fullLayout.xaxis, ya = div._fullLayout.yaxis;
         let drawn = null;
         for (const g of div.querySelectorAll('.scatterlayer .trace')) {
           const cd = g.__data__;
           if (cd && cd[0] && cd[0].trace && cd[0].trace.meta === 'frame-marker') {
             const p = g.querySelector('path.point');
             const m = p && /translate\\(([-0-9.e]+),\\s*([-0-9.e]+)\\)/.exec(p.getAttribute('transform'));
             if (m) drawn = [xa.p2l(Number(m[1])), ya.p2l(Number(m[2]))];
           }
         }
         if (!drawn) return null;
         const px = (a) => Math.abs(a.p2l(1) - a.p2l(0));
         return [div.data[at].x[0], div.data[at].y[0], drawn[0], drawn[1], px(xa), px(ya)];",
        json!([]),
    )?;
    Ok(numbers_of(&v))
}

#[test]
fn page_plays_a_runs_frames_with_a_slider_and_a_marker_on_the_trace_fast() -> Result<()> {
    let dir = TempDir::new("web-frames");
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 1)?;
    let mut scene = tiny_scene();
    scene["stop_displacement"] = json!(1.0);
    scene["sample_interval"] = json!(0.05);
    scene["frame_interval"] = json!(0.05);
    let created = server.submit(&json!({"name": "in motion", "scene": scene,
        "grid": {"v_inf": [1.0]}, "requires": ["f0", "series", "frames"]}))?;
    let id = created["id"].as_str().context("id")?.to_string();
    server.wait_sweep(&id, Duration::from_secs(60))?;
    drop(worker);
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let run = runs[0]["run_id"].as_i64().context("run")?;
    ensure!(runs[0]["has_frames"] == json!(true), "{}", runs[0]);
    let body = server.get(&format!("/api/runs/{run}/frames"))?.body;
    let frames = body["frames"].as_array().context("frames")?.clone();
    let n = frames.len();
    let grains = body["radius"].as_array().context("radius")?.len();
    let series = server.get(&format!("/api/runs/{run}/series"))?.body;
    let series_dy = numbers_of(&series["delta_y"]);
    ensure!(
        n > 10 && series_dy.len() == n,
        "{n} frames, {} samples",
        series_dy.len()
    );

    let browser = Browser::start(1280, 1800)?;
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    browser.wait_until(
        "the play button and the run's trace",
        &format!(
            "(b => b && !b.hidden)(document.getElementById('play-frames'))
             && (d => d && d.dataset.run === '{run}' && d.data && d.data.length === 1)(document.getElementById('plot-trace'))"
        ),
        Duration::from_secs(20),
    )?;
    // Nothing of the player, nor the frames, is loaded until asked for.
    let loaded = browser.eval(
        "performance.getEntriesByType('resource').filter((e) => e.name.endsWith('/static/frames.js')
           || e.name.endsWith('/static/grains.js') || /\\/frames(\\?|$)/.test(e.name)).length",
    )?;
    ensure!(
        loaded == json!(0),
        "{loaded} of frames.js, grains.js or the frames loaded before asked for"
    );
    browser.execute("document.getElementById('play-frames').click();", json!([]))?;
    browser.wait_until(
        "the first frame drawn",
        "(c => c && c.dataset.frame === '0')(document.getElementById('frames-canvas'))",
        Duration::from_secs(20),
    )?;
    // The frames came a page of 16 at a time (the coordinator bounds a page's bytes too).
    let pages = browser.eval(
        "performance.getEntriesByType('resource').filter((e) => /\\/frames\\?/.test(e.name)).length",
    )?;
    ensure!(
        pages.as_u64() == Some(n.div_ceil(16) as u64),
        "{pages} requests for {n} frames, {} pages of 16 expected",
        n.div_ceil(16)
    );
    let drawn = numbers_of(&browser.eval(
        "(c => [Number(c.dataset.grains), Number(c.dataset.lines)])(document.getElementById('frames-canvas'))",
    )?);
    let contacts0 = frames[0]["i"].as_array().map(Vec::len).unwrap_or(0);
    ensure!(
        drawn == [grains as f64, contacts0 as f64],
        "frame 0 drew {drawn:?}; it has {grains} grains and {contacts0} contacts"
    );

    // Play: every frame in turn to the last, then the button says Play again.
    browser.execute("document.getElementById('frames-play').click();", json!([]))?;
    browser.wait_until(
        "the play to reach the last frame",
        &format!(
            "document.getElementById('frames-canvas').dataset.frame === '{}'
             && document.getElementById('frames-play').textContent === 'Play'",
            n - 1
        ),
        Duration::from_secs(30),
    )?;

    // The slider: the frame asked for is drawn and the trace's marker is at its δ_y and F.
    for k in [0, n / 3, 2 * n / 3, n - 1] {
        browser.execute(
            "const s = document.getElementById('frames-slider');
             s.value = String(arguments[0]); s.dispatchEvent(new Event('input'));",
            json!([k]),
        )?;
        let dy = frames[k]["delta_y"].as_f64().context("delta_y")?;
        let f = frames[k]["f"].as_f64().context("f")?;
        let shown = browser.eval("document.getElementById('frames-canvas').dataset.frame")?;
        ensure!(
            shown == json!(k.to_string()),
            "slider at {k}, frame {shown} drawn"
        );
        let m = browser.wait_until(
            "the marker drawn",
            &format!(
                "(d => d && Math.abs(Number(d.dataset.frameDeltaY) - {dy:?}) <= 1e-12 * Math.max(1, {dy:?}))(document.getElementById('plot-trace'))"
            ),
            Duration::from_secs(5),
        );
        m.with_context(|| format!("frame {k}"))?;
        let m = marker(&browser)?;
        ensure!(m.len() == 6, "the marker is drawn: {m:?}");
        ensure!(
            same(m[0], dy) && same(m[1], f),
            "frame {k}: marker at ({}, {}), the frame at ({dy}, {f})",
            m[0],
            m[1]
        );
        ensure!(
            (m[2] - dy).abs() <= m[4] && (m[3] - f).abs() <= m[5],
            "frame {k}: the marker's point drawn at ({}, {}), the frame at ({dy}, {f}) (a pixel: {} d, {} mg)",
            m[2],
            m[3],
            m[4],
            m[5]
        );
        ensure!(
            (dy - series_dy[k]).abs() <= 1e-6 * dy.abs().max(1e-3),
            "frame {k} is the trace's sample {k}: {dy} against {}",
            series_dy[k]
        );
    }
    let pvd = browser.eval("document.getElementById('frames-pvd').getAttribute('href')")?;
    ensure!(pvd == json!(format!("/api/runs/{run}/frames.pvd")), "{pvd}");
    let out = bin_dir()
        .parent()
        .map(|p| p.join("web-artefacts"))
        .unwrap_or_else(bin_dir);
    let _ = std::fs::create_dir_all(&out);
    browser.screenshot(&out.join("frames.png"))?;

    // Playing 15,000 grains: the player drawing one frame every display frame for 3 s.
    browser.execute(
        "window.__ffps = null;
         framesFrameRate(document.getElementById('frames'), 15000, 3).then((r) => { window.__ffps = r; });",
        json!([]),
    )?;
    let fps = browser.wait_until("the frame rate", "window.__ffps", Duration::from_secs(60))?;
    browser.screenshot(&out.join("frames-15000.png"))?;
    let rate = fps["fps"].as_f64().context("fps")?;
    println!(
        "frames at 15,000 grains: {} contacts, {} frames drawn in {:.2} s: {rate:.1} frames/s",
        fps["contacts"],
        fps["frames"],
        fps["seconds"].as_f64().unwrap_or(0.0)
    );
    ensure!(fps["grains"] == json!(15_000), "{fps}");
    ensure!(rate >= 30.0, "{rate:.1} frames/s playing 15,000 grains");

    // Once the sweep's frames are deleted, the run offers no Play (its runs row says so).
    let resp = server
        .client()
        .delete(format!("{}/api/sweeps/{id}/frames", server.url))
        .send()?;
    ensure!(resp.status() == 200, "delete: {}", resp.status());
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    browser.execute("location.reload();", json!([]))?;
    browser.wait_until(
        "the run's trace again",
        &format!(
            "(d => d && d.dataset.run === '{run}' && d.data && d.data.length === 1)(document.getElementById('plot-trace'))"
        ),
        Duration::from_secs(20),
    )?;
    let hidden = browser.eval("document.getElementById('play-frames').hidden")?;
    ensure!(
        hidden == json!(true),
        "Play offered for a run without frames"
    );
    let errors: Vec<Value> = browser
        .console_log()?
        .into_iter()
        .filter(|e| e["level"] == "SEVERE")
        .collect();
    ensure!(errors.is_empty(), "console errors: {errors:?}");
    Ok(())
}
