//! The page in a real browser (headless chromium through chromedriver): finished sweeps (one
//! with a convergence study of dt_fraction) and a running one on the real server and worker. Screenshots of each view, the page weight
//! and the time to the first plot land in `target/web-artefacts/`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{ensure, Context, Result};
use serde_json::{json, Value};
use tests::browser::Browser;
use tests::{bin_dir, slow_scene, tiny_scene, Server, TempDir, Worker};

/// `target/web-artefacts/` (beside `target/<profile>/`).
fn artefacts() -> PathBuf {
    let dir = bin_dir()
        .parent()
        .map(|p| p.join("web-artefacts"))
        .unwrap_or_else(|| bin_dir().join("web-artefacts"));
    let _ = std::fs::create_dir_all(&dir);
    dir
}

/// Markers actually drawn (SVG `path.point`) in the traces of a plot whose `meta` is `meta`.
fn drawn_points(browser: &Browser, plot: &str, meta: &str) -> Result<i64> {
    let v = browser.execute(
        "const div = document.getElementById(arguments[0]);
         if (!div) return -1;
         let n = 0;
         for (const g of div.querySelectorAll('.scatterlayer .trace')) {
           const cd = g.__data__;
           if (cd && cd[0] && cd[0].trace && cd[0].trace.meta === arguments[1])
             n += g.querySelectorAll('path.point').length;
         }
         return n;",
        json!([plot, meta]),
    )?;
    v.as_i64().context("a count")
}

/// Console entries of level SEVERE (errors, failed loads, uncaught exceptions), less the one
/// the test provokes: chromium logs every 4xx answer, so the estimate's 422 for the invalid
/// value typed into the form appears as a failed load.
fn console_errors(browser: &Browser) -> Result<Vec<Value>> {
    Ok(browser
        .console_log()?
        .into_iter()
        .filter(|e| e["level"] == "SEVERE")
        .filter(|e| {
            let m = e["message"].as_str().unwrap_or("");
            !(m.contains("/api/sweeps/estimate - Failed to load resource")
                && m.contains("status of 422"))
        })
        .collect())
}

/// The numbers of a JSON array (NaN for what is not one).
fn numbers_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_default()
}

/// The tick labels of every log axis of a plot: `[(axis, [(text, left, right, top, bottom)])]`,
/// in page pixels.
fn log_axis_labels(browser: &Browser, plot: &str) -> Result<Vec<(String, Vec<Value>)>> {
    let v = browser.execute(
        "const div = document.getElementById(arguments[0]);
         const out = [];
         for (const ax of ['x', 'y']) {
           const axis = div && div._fullLayout && div._fullLayout[ax + 'axis'];
           if (!axis || axis.type !== 'log') continue;
           const labels = [...div.querySelectorAll(`.${ax}tick text`)].map((t) => {
             const r = t.getBoundingClientRect();
             return [t.textContent, r.left, r.right, r.top, r.bottom];
           });
           out.push([ax, labels]);
         }
         return out;",
        json!([plot]),
    )?;
    let mut out = Vec::new();
    for axis in v.as_array().context("axes")? {
        let name = axis[0].as_str().context("axis name")?.to_string();
        out.push((name, axis[1].as_array().context("labels")?.clone()));
    }
    Ok(out)
}

/// Checks the log axes of `plot`: at least two labels each, no two overlapping (2 px apart
/// at least), every label a number, and with `one_two_five` every label's mantissa 1, 2 or 5
/// (decades or 1-2-5 steps; not plotly's 2, 3, ... 9 at every minor tick). Returns the
/// labels, for the log.
fn check_log_axes(browser: &Browser, plot: &str, one_two_five: bool) -> Result<Vec<String>> {
    let axes = log_axis_labels(browser, plot)?;
    ensure!(!axes.is_empty(), "{plot}: no log axis");
    let mut shown = Vec::new();
    for (axis, labels) in axes {
        ensure!(labels.len() >= 2, "{plot} {axis}: {} labels", labels.len());
        let mut boxes = Vec::new();
        for l in &labels {
            let text = l[0]
                .as_str()
                .context("label text")?
                .replace('\u{2212}', "-");
            let v: f64 = text
                .parse()
                .with_context(|| format!("{plot} {axis}: label {text:?} is not a number"))?;
            ensure!(v > 0.0, "{plot} {axis}: label {v}");
            if one_two_five {
                let mantissa = v / 10f64.powf(v.log10().floor());
                ensure!(
                    [1.0, 2.0, 5.0, 10.0]
                        .iter()
                        .any(|m| (mantissa - m).abs() < 1e-6),
                    "{plot} {axis}: label {text} is neither a decade nor a 1-2-5 step"
                );
            }
            // Each label's extent along its axis: x labels left to right, y labels top to
            // bottom.
            let f = |i: usize| l[i].as_f64().unwrap_or(f64::NAN);
            boxes.push(if axis == "x" {
                (f(1), f(2))
            } else {
                (f(3), f(4))
            });
            shown.push(format!("{axis}:{text}"));
        }
        boxes.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in boxes.windows(2) {
            ensure!(
                w[1].0 >= w[0].1 + 2.0,
                "{plot} {axis}: labels overlap: {:?} and {:?} ({shown:?})",
                w[0],
                w[1]
            );
        }
    }
    Ok(shown)
}

#[test]
fn page_shows_sweeps_plots_live_progress_and_field_errors() -> Result<()> {
    let dir = TempDir::new("web");
    let out = artefacts();
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 2)?;

    // A finished sweep: 3 velocities x 2 tau x 2 realisations; F_post needs delta_y = 8 d.
    let mut scene = tiny_scene();
    scene["stop_displacement"] = json!(8);
    let finished = server.submit(&json!({"name": "finished tiny sweep", "scene": scene,
        "grid": {"v_inf": [0.5, 1.0, 2.0], "tau": [0.3, 1.0]}, "realizations": 2}))?;
    let finished_id = finished["id"].as_str().context("id")?.to_string();
    // A dt_fraction sweep, its coarse step beyond the safe limit (run with allow_unsafe), on
    // the same packings.
    let mut unsafe_scene = tiny_scene();
    unsafe_scene["allow_unsafe"] = json!(true);
    let convergence = server.submit(&json!({"name": "dt convergence", "scene": unsafe_scene,
        "grid": {"dt_fraction": [0.05, 0.3]}, "realizations": 2}))?;
    let convergence_id = convergence["id"].as_str().context("id")?.to_string();
    server.wait_sweep(&finished_id, Duration::from_secs(120))?;
    server.wait_sweep(&convergence_id, Duration::from_secs(60))?;
    let runs = server.get(&format!("/api/sweeps/{finished_id}/runs"))?.body;
    let runs = runs.as_array().context("runs")?.clone();
    ensure!(runs.len() == 12, "12 runs, got {}", runs.len());
    let with_f_post = runs.iter().filter(|r| r["f_post"].is_number()).count() as i64;
    let fits = server.get(&format!("/api/sweeps/{finished_id}/fits"))?.body;
    let positive_fits = fits
        .as_array()
        .context("fits")?
        .iter()
        .filter(|f| f["alpha"].as_f64().is_some_and(|a| a > 0.0))
        .count() as i64;

    let browser = Browser::start(1280, 900)?;
    let mut metrics = serde_json::Map::new();

    // The list: both sweeps, live, with a progress bar that advances without a reload.
    browser.goto(&format!("{}/", server.url))?;
    browser.wait_until(
        "the finished sweeps listed",
        "document.querySelectorAll('[data-sweep]').length === 2",
        Duration::from_secs(20),
    )?;
    let weight = browser.eval(
        "performance.getEntriesByType('navigation').concat(performance.getEntriesByType('resource'))
           .reduce((n, e) => n + (e.transferSize || 0), 0)",
    )?;
    metrics.insert("first_load_bytes_transferred".into(), weight.clone());
    let resources = browser.eval(
        "performance.getEntriesByType('navigation').concat(performance.getEntriesByType('resource'))
           .map(e => [e.name, e.transferSize, e.decodedBodySize])",
    )?;
    metrics.insert("first_load_resources".into(), resources);
    browser.eval("(window.__notReloaded = true)")?;
    // A running sweep, submitted while the page is open: 40 uplift tests of a few tenths of
    // a second on the worker's two slots. It appears, and its bar advances, without reload.
    let running = server.submit(&json!({"name": "running sweep", "scene": slow_scene(),
        "grid": {"v_inf": [0.1, 0.15, 0.2, 0.25, 0.3], "tau": [0.5, 1.0, 2.0, 4.0]},
        "realizations": 2}))?;
    let running_id = running["id"].as_str().context("id")?.to_string();
    browser.wait_until(
        "the running sweep listed",
        &format!("document.querySelector('[data-sweep=\"{running_id}\"] [role=progressbar]')"),
        Duration::from_secs(20),
    )?;
    let bar = format!(
        "Number(document.querySelector('[data-sweep=\"{running_id}\"] [role=progressbar]').getAttribute('aria-valuenow'))"
    );
    let before = browser.eval(&bar)?.as_f64().context("progress value")?;
    ensure!(
        before < 1.0,
        "the running sweep has not ended yet ({before})"
    );
    browser.screenshot(&out.join("list.png"))?;
    let after = browser.wait_until(
        "the running sweep's bar to advance",
        &format!("window.__notReloaded === true && {bar} > {before} && {bar}"),
        Duration::from_secs(60),
    )?;
    println!("progress bar advanced from {before} to {after} without a reload");
    browser.screenshot(&out.join("list-live.png"))?;
    // The filter by state.
    browser.execute(
        "const s = document.getElementById('state-filter'); s.value = 'done';
         s.dispatchEvent(new Event('change'));",
        json!([]),
    )?;
    let shown = browser.eval("document.querySelectorAll('[data-sweep]').length")?;
    ensure!(
        shown == json!(2),
        "the done filter shows the two finished sweeps, got {shown}"
    );

    // The running sweep's page, then cancel it with its button.
    browser.resize(1280, 1400)?;
    browser.goto(&format!("{}/#/sweep/{running_id}", server.url))?;
    browser.wait_until(
        "the cancel button",
        "document.getElementById('cancel')",
        Duration::from_secs(20),
    )?;
    browser.screenshot(&out.join("sweep-running.png"))?;
    browser.execute(
        "document.getElementById('cancel').click(); document.getElementById('cancel').click();",
        json!([]),
    )?;
    browser.wait_until(
        "the sweep to show cancelled",
        "document.getElementById('sweep-state').textContent === 'cancelled'",
        Duration::from_secs(20),
    )?;

    // The finished sweep's page: every run drawn once per per-run plot, every fit group in
    // the alpha and collapse plots.
    browser.resize(1280, 2600)?;
    browser.goto(&format!("{}/#/sweep/{finished_id}", server.url))?;
    browser.wait_until(
        "the plots",
        "document.getElementById('view').dataset.plottedRuns === '12'",
        Duration::from_secs(20),
    )?;
    for (plot, meta, expected) in [
        ("plot-f0", "runs", 12),
        ("plot-fpost", "runs", with_f_post),
        ("plot-tpeak", "runs", 12),
        ("plot-alpha", "fits", positive_fits),
        ("plot-collapse", "fits", positive_fits),
    ] {
        let n = drawn_points(&browser, plot, meta)?;
        ensure!(
            n == expected,
            "{plot}: {n} {meta} points drawn, expected {expected}"
        );
    }
    // Log axes label decades or 1-2-5 steps, never every minor tick, and no two collide
    // (tau in {0.3, 1}: the alpha plot's model lines span 0.15 to 2).
    for plot in ["plot-alpha", "plot-collapse", "plot-tpeak"] {
        let labels = check_log_axes(&browser, plot, true)?;
        println!("{plot}: log axis labels {labels:?}");
    }
    // Axis titles carry units.
    let titles = browser.eval(
        "[...document.querySelectorAll('#plot-f0 .xtitle, #plot-f0 .ytitle, #plot-alpha .ytitle')].map(t => t.textContent)",
    )?;
    let titles = titles.to_string();
    ensure!(
        titles.contains("√(g d)") && titles.contains("[mg]") && titles.contains("√(g/d)"),
        "axis titles with units: {titles}"
    );
    // A run picked in the table shows its F(delta_y) trace.
    let last_run = runs
        .last()
        .and_then(|r| r["run_id"].as_i64())
        .context("run")?;
    browser.execute(
        "document.querySelector(`tr[data-run=\"${arguments[0]}\"]`).click();",
        json!([last_run]),
    )?;
    browser.wait_until(
        "the picked run's trace",
        &format!(
            "document.getElementById('plot-trace').dataset.run === '{last_run}' && \
             document.querySelectorAll('#plot-trace .scatterlayer path.js-line').length === 1"
        ),
        Duration::from_secs(10),
    )?;
    // Sorting by F0 puts the largest first on the second click.
    browser.execute(
        "const th = document.querySelector('#runs-table th[data-key=f0]'); th.click();
         document.querySelector('#runs-table th[data-key=f0]').click();",
        json!([]),
    )?;
    let first_f0 = browser.eval("document.querySelector('#runs-table tbody tr').dataset.run")?;
    let max_run = runs
        .iter()
        .max_by(|a, b| {
            a["f0"]
                .as_f64()
                .unwrap_or(0.0)
                .total_cmp(&b["f0"].as_f64().unwrap_or(0.0))
        })
        .and_then(|r| r["run_id"].as_i64())
        .context("max run")?;
    ensure!(
        first_f0 == json!(max_run.to_string()),
        "sorted by F0 descending, first {first_f0}, expected {max_run}"
    );
    browser.screenshot(&out.join("sweep.png"))?;
    // The CSV link serves the runs.
    let href = browser.eval("document.getElementById('csv-link').getAttribute('href')")?;
    let csv = server
        .client()
        .get(format!("{}{}", server.url, href.as_str().context("href")?))
        .send()?
        .text()?;
    ensure!(csv.lines().count() == 13, "CSV: header + 12 lines:\n{csv}");

    // The dt_fraction sweep: the convergence panel, a plot and a table per study, every
    // point the endpoint has drawn once per metric; the runs with warnings marked.
    let studies = server
        .get(&format!("/api/sweeps/{convergence_id}/convergence"))?
        .body;
    let studies = studies["knobs"].as_array().context("knobs")?.clone();
    ensure!(
        studies.len() == 2 && studies[0]["knob"] == "dt_fraction",
        "dt_fraction and realizations studies: {studies:?}"
    );
    browser.resize(1280, 3200)?;
    browser.goto(&format!("{}/#/sweep/{convergence_id}", server.url))?;
    browser.wait_until(
        "the convergence panel",
        "document.getElementById('convergence').dataset.knobs === '2'",
        Duration::from_secs(20),
    )?;
    for study in &studies {
        let knob = study["knob"].as_str().context("knob")?;
        let points = study["points"].as_array().context("points")?;
        let expected: usize = points
            .iter()
            .map(|p| {
                ["f0", "f_post", "alpha"]
                    .iter()
                    .filter(|m| !p[**m].is_null())
                    .count()
            })
            .sum();
        let drawn = drawn_points(&browser, &format!("plot-conv-{knob}"), "convergence")?;
        ensure!(
            drawn == expected as i64,
            "{knob}: {drawn} points drawn, expected {expected}"
        );
        let rows = browser.execute(
            "return document.querySelectorAll(`table[data-study=\"${arguments[0]}\"] tbody tr`).length;",
            json!([knob]),
        )?;
        ensure!(
            rows == json!(points.len()),
            "{knob}: {rows} table rows, expected {}",
            points.len()
        );
    }
    let dt_points = studies[0]["points"].as_array().context("points")?.len();
    ensure!(dt_points == 2, "two dt_fraction values, got {dt_points}");
    let runs = server
        .get(&format!("/api/sweeps/{convergence_id}/runs"))?
        .body;
    let warned = runs
        .as_array()
        .context("runs")?
        .iter()
        .filter(|r| r["warnings"].as_array().is_some_and(|w| !w.is_empty()))
        .count() as i64;
    ensure!(warned >= 2, "the two dt 0.3 runs carry warnings: {runs}");
    let marked = browser.eval("document.querySelectorAll('#runs-table tr[data-warned]').length")?;
    ensure!(
        marked == json!(warned),
        "{marked} runs marked, {warned} with warnings"
    );
    let tooltip =
        browser.eval("document.querySelector('#runs-table tr[data-warned] td.warn').title")?;
    ensure!(
        tooltip.as_str().is_some_and(|t| t.contains("allow_unsafe")),
        "the marker's tooltip holds the warning: {tooltip}"
    );
    browser.screenshot(&out.join("sweep-convergence.png"))?;

    // The convergence plots' log axes: labelled without collisions.
    for study in &studies {
        let knob = study["knob"].as_str().context("knob")?;
        check_log_axes(&browser, &format!("plot-conv-{knob}"), false)?;
    }

    // The form: the server's estimate, then its field error for an invalid grid value.
    browser.resize(1280, 1500)?;
    browser.goto(&format!("{}/#/submit", server.url))?;
    browser.wait_until(
        "the estimate",
        "document.querySelector('[data-core-seconds]')",
        Duration::from_secs(20),
    )?;
    // The estimate line ends with its rate, not with a "null" where no setting is derived.
    let line = browser.eval("document.getElementById('estimate').textContent")?;
    let line = line.as_str().context("estimate text")?.to_string();
    ensure!(
        line.ends_with("rate).") && !line.contains("null"),
        "estimate line: {line:?}"
    );
    // Each "Outputs required" box sits just left of its name, on its line, and the name
    // ticks it.
    let boxes = browser.eval(
        "[...document.querySelectorAll('#f-requires input[type=checkbox]')].map((b) => {
           const label = b.closest('label');
           const text = label && [...label.childNodes].find((n) => n.nodeType === 3);
           if (!text) return [b.dataset.output, null];
           const range = document.createRange(); range.selectNodeContents(text);
           const t = range.getBoundingClientRect(), r = b.getBoundingClientRect();
           return [b.dataset.output, text.textContent, r.left, r.right, (r.top + r.bottom) / 2,
                   t.left, t.right, (t.top + t.bottom) / 2];
         })",
    )?;
    let boxes = boxes.as_array().context("boxes")?.clone();
    ensure!(boxes.len() == 6, "six output boxes: {boxes:?}");
    let mut previous_right = f64::NEG_INFINITY;
    let mut previous_mid = f64::NAN;
    for b in &boxes {
        let f = |i: usize| b[i].as_f64().unwrap_or(f64::NAN);
        ensure!(b[1] == b[0], "the box of {} is labelled {}", b[0], b[1]);
        let gap = f(5) - f(3);
        ensure!(
            (0.0..=12.0).contains(&gap),
            "{}: {gap} px between the box and its name",
            b[0]
        );
        ensure!(
            (f(4) - f(7)).abs() <= 4.0,
            "{}: box centre {} px, name centre {} px",
            b[0],
            f(4),
            f(7)
        );
        // The next box follows the previous name on the same line, or starts a new one.
        ensure!(
            f(2) > previous_right || (f(4) - previous_mid).abs() > 8.0,
            "{}: the box overlaps the name before it",
            b[0]
        );
        previous_right = f(6);
        previous_mid = f(4);
    }
    // The form's first card keeps its three columns: every label of it starts at one x.
    let lefts = browser.eval(
        "['f-name', 'f-realizations', 'f-requires-f0', 'f-token'].map((id) =>
           document.querySelector(`#submit-form .card label[for=\"${id}\"]`).getBoundingClientRect().left)",
    )?;
    let lefts = numbers_of(&lefts);
    ensure!(
        lefts.len() == 4 && lefts.iter().all(|l| (l - lefts[0]).abs() < 1.0),
        "the form's labels in one column: {lefts:?}"
    );
    let toggled = browser.eval(
        "(() => { const b = document.getElementById('f-requires-snapshot'); const before = b.checked;
                  b.closest('label').click(); const after = b.checked; b.closest('label').click();
                  return [before, after, b.checked]; })()",
    )?;
    ensure!(
        toggled == json!([false, true, false]),
        "a click on the name ticks its box: {toggled}"
    );
    // A stop at 2 d with the default requires: the estimate says f_post will not come.
    browser.execute(
        "const i = document.getElementById('f-scene-stop_displacement'); i.value = '2';
         i.dispatchEvent(new Event('input', {bubbles: true}));",
        json!([]),
    )?;
    let missing = browser.wait_until(
        "the estimate's missing f_post",
        "(li => li && li.textContent)(document.querySelector('#estimate-missing li[data-output=f_post]'))",
        Duration::from_secs(20),
    )?;
    ensure!(
        missing
            .as_str()
            .is_some_and(|t| t.contains("stop_displacement = 2 d")),
        "{missing}"
    );
    browser.execute(
        "const i = document.getElementById('f-scene-stop_displacement'); i.value = '';
         i.dispatchEvent(new Event('input', {bubbles: true}));",
        json!([]),
    )?;
    browser.execute(
        "const i = document.getElementById('f-grid-v_inf'); i.value = '1, -1';
         i.dispatchEvent(new Event('input', {bubbles: true}));",
        json!([]),
    )?;
    let message = browser.wait_until(
        "the server's field error",
        "(() => { const p = document.querySelector('.field-error[data-field=\"grid.v_inf[1]\"]');
                  return p && !p.hidden && p.textContent; })()",
        Duration::from_secs(20),
    )?;
    println!("field error shown: {message}");
    browser.screenshot(&out.join("submit.png"))?;

    // A phone-sized window.
    browser.resize(390, 1600)?;
    browser.goto(&format!("{}/#/sweep/{finished_id}", server.url))?;
    browser.wait_until(
        "the plots on a phone",
        "document.getElementById('view').dataset.plottedRuns === '12'",
        Duration::from_secs(20),
    )?;
    browser.screenshot(&out.join("sweep-phone.png"))?;
    browser.goto(&format!("{}/", server.url))?;
    browser.wait_until(
        "the list on a phone",
        "document.querySelectorAll('[data-sweep]').length >= 1",
        Duration::from_secs(20),
    )?;
    browser.screenshot(&out.join("list-phone.png"))?;

    let errors = console_errors(&browser)?;
    ensure!(errors.is_empty(), "console errors: {errors:#?}");
    std::fs::write(
        out.join("metrics.json"),
        serde_json::to_string_pretty(&Value::Object(metrics.clone()))?,
    )?;
    println!(
        "page weight on first load: {weight} bytes; screenshots in {}",
        out.display()
    );
    drop(worker);
    Ok(())
}

/// Claims and completes every job of the server by hand: packings are prepared with `dem`,
/// the first uplift test is run with `dem` and its result is the template of the others,
/// whose F0, t_peak and F_post are set from the model (alpha with beta = 2, the t_peak
/// guide) with a little scatter per seed, and dt and steps of the job's own scene (which the
/// coordinator checks). The results go through the server's own
/// `/api/jobs/{id}/complete`, so they land in `results`, `runs` and `fits` as real ones do.
fn complete_synthetically(server: &Server, jobs: usize) -> Result<()> {
    let mut template: Option<Value> = None;
    let mut completed = 0;
    while completed < jobs {
        let a = server.post(
            "/api/jobs/claim",
            &json!({"worker": "synthetic", "wait_s": 5}),
        )?;
        ensure!(a.status == 200, "claim: {} {}", a.status, a.body);
        let job = a.body;
        let result = if job["kind"] == "packing" {
            let params: dem::PackingParams = serde_json::from_value(job["payload"].clone())?;
            let packing = dem::packing::prepare(&params, &dem::Control::none())?;
            let hash = job["packing_hash"].as_str().context("hash")?;
            let put = server.put_bytes(&format!("/api/packings/{hash}"), packing.to_bytes())?;
            ensure!(put.status == 204, "packing upload: {:?}", put.body);
            None
        } else {
            let scene: dem::Scene = serde_json::from_value(job["payload"].clone())?;
            if template.is_none() {
                let hash = job["packing_hash"].as_str().context("hash")?;
                let bytes = server
                    .client()
                    .get(format!("{}/api/packings/{hash}", server.url))
                    .send()?
                    .bytes()?;
                let packing = dem::packing::Packing::from_bytes(&bytes)?;
                let r = dem::uplift::run(&scene, &packing, &dem::Control::none())?;
                template = Some(serde_json::to_value(&r)?);
            }
            let mut r = template.clone().context("template")?;
            let (m_h, t_w, f_s) = (
                r["m_h"].as_f64().unwrap_or(1.0),
                r["t_w"].as_f64().unwrap_or(1.0),
                r["f_s"].as_f64().unwrap_or(0.0),
            );
            let scatter = 1.0 + 0.03 * ((scene.seed % 7) as f64 - 3.0);
            let alpha = (m_h / t_w) / (scene.tau / (2.0 * t_w) + 1.0);
            r["f0"] = json!(f_s + alpha * scene.v_inf * scatter);
            r["t_peak"] = json!(scene.tau / (1.0 + scene.tau) * scatter);
            r["f_post"] = json!(f_s * 0.5 + 0.2 * alpha * scene.v_inf * scatter);
            // The coordinator checks a result's time step and steps against its job's scene.
            let dt = scene.time_step();
            r["dt"] = json!(dt);
            r["steps"] = json!((scene.duration() / dt).ceil() as u64);
            completed += 1;
            Some(r)
        };
        let mut body = json!({"token": job["token"]});
        if let Some(r) = result {
            body["result"] = r;
        }
        let done = server.post(&format!("/api/jobs/{}/complete", job["id"]), &body)?;
        ensure!(
            done.status == 200,
            "complete: {} {:?}",
            done.status,
            done.body
        );
    }
    Ok(())
}

#[test]
fn a_sweep_of_1000_runs_is_plotted_quickly() -> Result<()> {
    let dir = TempDir::new("web-1000");
    let out = artefacts();
    let server = Server::start(&dir, &[])?;
    let velocities: Vec<f64> = (1..=10).map(|i| 0.25 * f64::from(i)).collect();
    let taus: Vec<f64> = (0..10).map(|i| 0.02 * 1.8f64.powi(i)).collect();
    let created = server.submit(&json!({"name": "1000 runs (synthetic results)",
        "scene": tiny_scene(), "grid": {"v_inf": velocities, "tau": taus}, "realizations": 10}))?;
    let id = created["id"].as_str().context("id")?.to_string();
    ensure!(created["jobs"] == 1000, "{created}");
    complete_synthetically(&server, 1000)?;
    server.wait_sweep(&id, Duration::from_secs(60))?;

    let browser = Browser::start(1280, 2600)?;
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    browser.wait_until(
        "1000 runs plotted",
        "document.getElementById('view').dataset.plottedRuns === '1000'",
        Duration::from_secs(60),
    )?;
    let first_plot_ms = browser
        .eval("performance.getEntriesByName('first-plot')[0].startTime")?
        .as_f64()
        .context("first-plot mark")?;
    let all_plots_ms = browser
        .eval("performance.getEntriesByName('plots-drawn')[0].startTime")?
        .as_f64()
        .context("plots-drawn mark")?;
    for plot in ["plot-f0", "plot-fpost", "plot-tpeak"] {
        let n = drawn_points(&browser, plot, "runs")?;
        ensure!(n == 1000, "{plot}: {n} points drawn, expected 1000");
    }
    let fits = drawn_points(&browser, "plot-alpha", "fits")?;
    ensure!(
        fits == 10,
        "alpha plot: {fits} points, expected one per tau"
    );
    browser.screenshot(&out.join("sweep-1000.png"))?;
    let errors = console_errors(&browser)?;
    ensure!(errors.is_empty(), "console errors: {errors:#?}");
    let metrics = json!({"runs": 1000, "first_plot_ms": first_plot_ms,
                         "all_plots_ms": all_plots_ms});
    std::fs::write(
        out.join("metrics-1000.json"),
        serde_json::to_string_pretty(&metrics)?,
    )?;
    println!("1000 runs: first plot {first_plot_ms:.0} ms, all plots {all_plots_ms:.0} ms after navigation");
    // Generous bound for a loaded 2-core machine; the figure itself is in the artefact.
    ensure!(
        all_plots_ms < 15_000.0,
        "plots took {all_plots_ms} ms for 1000 runs"
    );
    Ok(())
}

#[test]
fn page_shows_what_a_sweep_requires_and_says_why_a_plot_is_empty() -> Result<()> {
    let dir = TempDir::new("web-requires");
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 2)?;
    let scene = json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                       "youngs_modulus": 1000});
    let created = server.submit(&json!({"name": "f0 only", "scene": scene,
        "grid": {"v_inf": [1.0, 2.0]}, "realizations": 2, "requires": ["f0"]}))?;
    let id = created["id"].as_str().context("id")?.to_string();
    server.wait_sweep(&id, Duration::from_secs(120))?;
    let detail = server.get(&format!("/api/sweeps/{id}"))?.body;

    let browser = Browser::start(1280, 2600)?;
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    browser.wait_until(
        "the plots",
        "document.getElementById('view').dataset.plottedRuns === '4'",
        Duration::from_secs(20),
    )?;
    // The outputs required and each derived setting, with why and what it saves.
    let requires = browser.eval("document.getElementById('requires').textContent")?;
    ensure!(requires == json!("f0"), "requires shown: {requires}");
    let items = browser.eval(
        "[...document.querySelectorAll('#settings ul.settings li')].map(li => [li.dataset.field, li.textContent])",
    )?;
    let summaries: Vec<Value> = detail["settings"]
        .as_array()
        .context("settings")?
        .iter()
        .map(|s| json!([s["field"], s["summary"]]))
        .collect();
    ensure!(
        items == json!(summaries),
        "settings on the page {items} against the API's {summaries:?}"
    );
    let stop = items[0][1].as_str().unwrap_or("");
    ensure!(
        stop.starts_with("stop_after_peak = 1 d: f_post not required")
            && stop.contains("% grain-steps"),
        "{stop}"
    );
    // Predicted against actual core time, as the API measured it.
    let cost = browser.eval(
        "(e => e && [Number(e.dataset.predicted), Number(e.dataset.actual)])(document.getElementById('cost'))",
    )?;
    let (p, a) = (
        detail["actual"]["predicted_core_seconds"]
            .as_f64()
            .context("predicted")?,
        detail["actual"]["core_seconds"]
            .as_f64()
            .context("actual")?,
    );
    ensure!(
        cost[0].as_f64().is_some_and(|x| (x - p).abs() <= 1e-9 * p)
            && cost[1]
                .as_f64()
                .is_some_and(|x| (x - a).abs() <= 1e-9 * a.max(1e-9))
            && a > 0.0,
        "cost line {cost} against predicted {p}, actual {a}"
    );
    // No F_post: the plot says why instead of drawing empty axes.
    let fpost = browser.wait_until(
        "the F_post plot's message",
        "(t => t && t.textContent)(document.querySelector('#plot-fpost .annotation-text'))",
        Duration::from_secs(10),
    )?;
    ensure!(
        fpost
            .as_str()
            .is_some_and(|t| t.starts_with("No F_post: this sweep does not require f_post")),
        "{fpost}"
    );
    ensure!(drawn_points(&browser, "plot-fpost", "runs")? == 0);
    let axes = browser.eval("document.querySelectorAll('#plot-fpost .xtick').length")?;
    ensure!(axes == json!(0), "no axes drawn: {axes} ticks");
    // The picked run has no series, and its plot says so.
    let trace = browser.wait_until(
        "the trace plot's message",
        "(t => t && t.textContent)(document.querySelector('#plot-trace .annotation-text'))",
        Duration::from_secs(10),
    )?;
    ensure!(
        trace
            .as_str()
            .is_some_and(|t| t.contains("does not require series")),
        "{trace}"
    );
    // What the plan delivers, as the API says it: f0 and t_peak from every test, F_post not.
    let delivers = browser.eval(
        "[...document.querySelectorAll('#delivers li')].map(li => [li.dataset.output, li.dataset.delivered, li.textContent])",
    )?;
    let expected: Vec<Value> = detail["delivers"]
        .as_array()
        .context("delivers")?
        .iter()
        .map(|d| {
            let shown = if d["tests"] == d["of"] {
                "all"
            } else if d["tests"] == 0 {
                "none"
            } else {
                "some"
            };
            json!([d["output"], shown, d["summary"]])
        })
        .collect();
    ensure!(
        delivers == json!(expected),
        "deliveries on the page {delivers} against the API's {expected:?}"
    );
    browser.screenshot(&artefacts().join("sweep-requires.png"))?;

    // The example sweep of the README (examples/small-sweep.json): it names no `requires`,
    // so it requires the default f_post, but its scene stops at 2 d. Its page says that no
    // test will deliver F_post and why, from the server's plan, and draws no empty F_post
    // plot. No worker runs it: the plan is known at submission.
    drop(worker);
    let example = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/small-sweep.json"
    ))?;
    let example: Value = serde_json::from_str(&example)?;
    let created = server.submit(&example)?;
    let example_id = created["id"].as_str().context("id")?.to_string();
    let plan = server.get(&format!("/api/sweeps/{example_id}"))?.body;
    let post = plan["delivers"]
        .as_array()
        .context("delivers")?
        .iter()
        .find(|d| d["output"] == "f_post")
        .context("f_post's delivery")?
        .clone();
    ensure!(
        post["required"] == json!(true)
            && post["tests"] == json!(0)
            && post["of"] == json!(16)
            && post["field"] == json!("scene.stop_displacement"),
        "{post}"
    );
    browser.goto(&format!("{}/#/sweep/{example_id}", server.url))?;
    browser.wait_until(
        "the example's plots",
        "document.getElementById('view').dataset.plottedRuns === '0'",
        Duration::from_secs(20),
    )?;
    let requires = browser.eval("document.getElementById('settings').firstChild.textContent")?;
    ensure!(
        requires
            == json!("requires: f0, t_peak, f_post, series (the default: the sweep names none)"),
        "{requires}"
    );
    let line = browser.eval(
        "(li => li && [li.dataset.delivered, li.className, li.textContent])(document.querySelector('#delivers li[data-output=f_post]'))",
    )?;
    ensure!(
        line[0] == "none" && line[1] == "missing" && line[2] == post["summary"],
        "the example's f_post line: {line}"
    );
    let message = browser.wait_until(
        "the example's F_post message",
        // Its lines (plotly's tspans) joined by spaces; no line wider than the plot.
        "(t => t && [[...t.querySelectorAll('tspan.line')].map((l) => l.textContent).join(' '),
                     [...t.querySelectorAll('tspan.line')].every((l) => l.getBoundingClientRect().width
                        <= document.getElementById('plot-fpost').getBoundingClientRect().width)])
           (document.querySelector('#plot-fpost .annotation-text'))",
        Duration::from_secs(10),
    )?;
    ensure!(
        message[1] == json!(true),
        "a line of the message is wider than its plot: {message}"
    );
    let message = &message[0];
    ensure!(
        message.as_str().is_some_and(|t| t
            .starts_with("No F_post from any of the 16 tests, although the sweep requires it")
            && t.contains("stop_displacement = 2 d ends the test before delta_y = 8 d")),
        "{message}"
    );
    let ticks = browser.eval("document.querySelectorAll('#plot-fpost .xtick').length")?;
    ensure!(ticks == json!(0), "no empty F_post axes: {ticks} ticks");
    for output in ["f0", "t_peak", "series"] {
        let d = browser.execute(
            "return document.querySelector(`#delivers li[data-output=\"${arguments[0]}\"]`).dataset.delivered;",
            json!([output]),
        )?;
        ensure!(d == json!("all"), "{output}: {d}");
    }
    browser.screenshot(&artefacts().join("sweep-example-plan.png"))?;
    let errors = console_errors(&browser)?;
    ensure!(errors.is_empty(), "console errors: {errors:?}");
    Ok(())
}

#[test]
fn page_draws_a_runs_grains_at_the_peak_to_scale_and_fast() -> Result<()> {
    let dir = TempDir::new("web-grains");
    let out = artefacts();
    let server = Server::start(&dir, &[])?;
    let worker = Worker::start(&dir, &server, "w1", 1)?;
    let mut scene = tiny_scene();
    scene["stop_displacement"] = json!(1.0);
    let created = server.submit(&json!({"name": "grains", "scene": scene,
        "grid": {"v_inf": [1.0]}, "requires": ["f0", "series", "snapshot"]}))?;
    let id = created["id"].as_str().context("id")?.to_string();
    server.wait_sweep(&id, Duration::from_secs(60))?;
    drop(worker);
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let run = runs[0]["run_id"].as_i64().context("run")?;
    let snap = server.get(&format!("/api/runs/{run}/snapshot"))?.body;
    let g = &snap["grains"];
    let n = g["x"].as_array().context("grains")?.len();
    let contacts = snap["contacts"]["i"].as_array().context("contacts")?.len();

    let browser = Browser::start(1280, 1800)?;
    browser.goto(&format!("{}/#/sweep/{id}", server.url))?;
    browser.wait_until(
        "the picked run's grains button",
        "(b => b && !b.hidden)(document.getElementById('show-grains'))",
        Duration::from_secs(20),
    )?;
    // Nothing of the drawing is loaded until asked for.
    let loaded = browser.eval(
        "performance.getEntriesByType('resource').some((e) => e.name.endsWith('/static/grains.js'))",
    )?;
    ensure!(
        loaded == json!(false),
        "grains.js loaded before it was asked for"
    );
    browser.execute("document.getElementById('show-grains').click();", json!([]))?;
    browser.wait_until(
        "the grains drawn",
        "(c => c && c.dataset.grains)(document.getElementById('grains-canvas'))",
        Duration::from_secs(20),
    )?;
    let drawn = browser.eval(
        "(c => [Number(c.dataset.grains), Number(c.dataset.lines), c.width, c.height,
                Number(c.dataset.scale), Number(c.dataset.y1), Number(c.dataset.vmax)])
           (document.getElementById('grains-canvas'))",
    )?;
    let d = numbers_of(&drawn);
    ensure!(
        d[0] == n as f64 && d[1] == contacts as f64,
        "drew {} grains and {} contact lines; the snapshot has {n} and {contacts}",
        d[0],
        d[1]
    );
    // To scale: the canvas is L wide and as tall as the packing's extent, at one scale.
    let (xs, ys, rs) = (
        numbers_of(&g["x"]),
        numbers_of(&g["y"]),
        numbers_of(&g["radius"]),
    );
    let width = snap["width"].as_f64().context("width")?;
    let y0 = (0..n).map(|k| ys[k] - rs[k]).fold(f64::INFINITY, f64::min);
    let y1 = (0..n)
        .map(|k| ys[k] + rs[k])
        .fold(f64::NEG_INFINITY, f64::max);
    let scale = d[2] / width;
    ensure!(
        (d[4] - scale).abs() < 1e-9 * scale && (d[5] - y1).abs() < 1e-9,
        "scale {} px/d against {scale}, top {} against {y1}",
        d[4],
        d[5]
    );
    ensure!(
        (d[3] - (y1 - y0) * scale).abs() <= 1.0,
        "canvas {} x {} px for a packing {width} d x {} d",
        d[2],
        d[3],
        y1 - y0
    );
    let inside = browser.eval(
        "(c => c.getBoundingClientRect().right <= document.getElementById('grains').getBoundingClientRect().right)
           (document.getElementById('grains-canvas'))",
    )?;
    ensure!(inside == json!(true), "the canvas overflows its card");
    // Without the network over them, each grain's centre pixel is its colour: the speed's
    // on the colour map (256 levels from 0 to the legend's top) for a free grain, grey for
    // the floor, red for the plate.
    browser.execute(
        "const b = document.getElementById('grains-network'); b.click();",
        json!([]),
    )?;
    let centres: Vec<[f64; 2]> = (0..n)
        .map(|k| [xs[k] * scale, (y1 - ys[k]) * scale])
        .collect();
    let pixels = browser.execute(
        "const c = document.getElementById('grains-canvas');
         const ctx = c.getContext('2d');
         return arguments[0].map(([x, y]) => [...ctx.getImageData(Math.floor(x), Math.floor(y), 1, 1).data].slice(0, 3));",
        json!([centres]),
    )?;
    let expected = browser.execute(
        "const g = arguments[0], vmax = arguments[1];
         return g.x.map((_, k) => g.kind[k] === 1 ? [154, 163, 178] : g.kind[k] === 2 ? [200, 66, 59]
           : (() => { const b = Math.min(255, Math.floor(Math.hypot(g.vx[k], g.vy[k]) / vmax * 256));
                      return mapColour((b + 0.5) / 256); })());",
        json!([g, d[6]]),
    )?;
    let (pixels, expected) = (
        pixels.as_array().context("pixels")?,
        expected.as_array().context("colours")?,
    );
    let mut wrong = Vec::new();
    for k in 0..n {
        let (p, e) = (numbers_of(&pixels[k]), numbers_of(&expected[k]));
        if p.iter().zip(&e).any(|(a, b)| (a - b).abs() > 6.0) {
            wrong.push((k, p, e));
        }
    }
    ensure!(
        wrong.is_empty(),
        "{} of {n} grain centres not in their colour: {:?}",
        wrong.len(),
        &wrong[..wrong.len().min(5)]
    );
    let kinds = numbers_of(&g["kind"]);
    ensure!(
        kinds.contains(&1.0) && kinds.contains(&2.0),
        "the floor and the plate are drawn"
    );
    // With the network: the midpoint of the strongest contact is the network's dark line.
    browser.execute(
        "document.getElementById('grains-network').click();",
        json!([]),
    )?;
    let f_n = numbers_of(&snap["contacts"]["f_n"]);
    let (ci, cj) = (
        numbers_of(&snap["contacts"]["i"]),
        numbers_of(&snap["contacts"]["j"]),
    );
    let strongest = (0..contacts)
        .filter(|&k| (xs[ci[k] as usize] - xs[cj[k] as usize]).abs() < width / 2.0)
        .max_by(|&a, &b| f_n[a].total_cmp(&f_n[b]))
        .context("a contact")?;
    let (i, j) = (ci[strongest] as usize, cj[strongest] as usize);
    let mid = [
        0.5 * (xs[i] + xs[j]) * scale,
        (y1 - 0.5 * (ys[i] + ys[j])) * scale,
    ];
    let pixel = browser.execute(
        "const ctx = document.getElementById('grains-canvas').getContext('2d');
         return [...ctx.getImageData(Math.floor(arguments[0]), Math.floor(arguments[1]), 1, 1).data].slice(0, 3);",
        json!(mid),
    )?;
    let pixel = numbers_of(&pixel);
    ensure!(
        pixel.iter().all(|&c| c < 70.0),
        "the strongest contact's line at its midpoint: {pixel:?}"
    );
    // The legend names the quantities with their units.
    let legend = browser.eval("document.getElementById('grains-legend').textContent")?;
    let legend = legend.as_str().context("legend")?.to_string();
    ensure!(
        legend.contains("speed |v| of free grains [√(g d)]")
            && legend.contains("floor")
            && legend.contains("plate")
            && legend.contains("line width ∝ f_n")
            && legend.contains(" mg"),
        "legend: {legend}"
    );
    let vtp = browser.eval("document.getElementById('grains-vtp').getAttribute('href')")?;
    ensure!(
        vtp == json!(format!("/api/runs/{run}/snapshot.vtp")),
        "{vtp}"
    );
    browser.screenshot(&out.join("grains.png"))?;

    // The frame rate at 15,000 grains: a full draw from the columns every animation frame
    // for 3 s, in this headless chromium (software rendering).
    browser.execute(
        "window.__fps = null;
         grainsFrameRate(document.getElementById('grains'), 15000, 3).then((r) => { window.__fps = r; });",
        json!([]),
    )?;
    let fps = browser.wait_until("the frame rate", "window.__fps", Duration::from_secs(30))?;
    browser.screenshot(&out.join("grains-15000.png"))?;
    let rate = fps["fps"].as_f64().context("fps")?;
    let grains = fps["grains"].as_i64().context("grains")?;
    println!(
        "grains at 15,000: {} grains, {} contacts, {} frames in {:.2} s: {rate:.1} frames/s",
        grains,
        fps["contacts"],
        fps["frames"],
        fps["seconds"].as_f64().unwrap_or(0.0)
    );
    std::fs::write(
        out.join("metrics-grains.json"),
        serde_json::to_string_pretty(&fps)?,
    )?;
    ensure!(grains == 15_000, "15,000 grains: {grains}");
    ensure!(rate >= 30.0, "{rate:.1} frames/s at {grains} grains");
    let errors = console_errors(&browser)?;
    ensure!(errors.is_empty(), "console errors: {errors:?}");
    Ok(())
}
