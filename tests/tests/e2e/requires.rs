//! `requires` on a sweep and calibrated estimates, through the real server and worker:
//! the derived stop rule and recordings, an explicit field winning, the estimate's rate
//! source switching from the prior to the rates measured on finished jobs.

use std::time::Duration;

use anyhow::Result;
use serde_json::{json, Value};
use tests::{Server, TempDir, Worker};

/// A small scene run to 8 d (about 120 grains, E = 1e3: milliseconds per test).
fn scene() -> Value {
    json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3, "youngs_modulus": 1000})
}

fn setting<'a>(answer: &'a Value, field: &str) -> Option<&'a Value> {
    answer["settings"]
        .as_array()?
        .iter()
        .find(|s| s["field"] == field)
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Time [t_g] at which the plate pulled with v(t) = v_inf (1 - exp(-t/tau)) has risen `d`
/// [d]: delta_y(t) = v_inf (t - tau (1 - exp(-t/tau))), solved by bisection.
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

#[test]
fn requires_f0_derives_the_early_stop_and_no_series_and_an_explicit_field_wins() -> Result<()> {
    let dir = TempDir::new("requires");
    let server = Server::start(&dir, &[])?;
    let grid = json!({"v_inf": [1.0, 2.0], "tau": [0.1, 1.0]});
    let full = json!({"name": "full", "scene": scene(), "grid": grid, "realizations": 2});
    let f0 = json!({"name": "f0 only", "scene": scene(), "grid": grid, "realizations": 2,
                    "requires": ["f0"]});

    // The estimate lists each derived setting with why and what it saves on this sweep.
    let est_full = server.post("/api/sweeps/estimate", &full)?;
    assert_eq!(est_full.status, 200, "{}", est_full.body);
    let est_full = est_full.body;
    assert_eq!(
        est_full["requires"],
        json!(["f0", "t_peak", "f_post", "series"])
    );
    assert_eq!(
        est_full["settings"],
        json!([]),
        "the default derives nothing"
    );
    let est = server.post("/api/sweeps/estimate", &f0)?;
    assert_eq!(est.status, 200, "{}", est.body);
    let est = est.body;
    assert_eq!(est["requires"], json!(["f0"]));
    let stop = setting(&est, "stop_after_peak").expect("a derived early stop");
    assert_eq!(
        (&stop["value"], &stop["source"]),
        (&json!(1.0), &json!("derived"))
    );
    assert!(
        stop["why"]
            .as_str()
            .unwrap()
            .contains("f_post not required"),
        "{stop}"
    );
    let change = f(&stop["grain_steps_change"]);
    assert!(
        (-0.95..-0.3).contains(&change),
        "the early stop saves most of a run to 8 d: {stop}"
    );
    assert!(
        stop["summary"]
            .as_str()
            .unwrap()
            .starts_with("stop_after_peak = 1 d: f_post not required"),
        "{stop}"
    );
    assert!(
        setting(&est, "stop_after_peak_not_before").is_some(),
        "{est}"
    );
    let series = setting(&est, "sample_interval").expect("no series");
    assert_eq!(series["value"], json!(0.0));
    assert!(series["saves"].as_str().unwrap().contains("series storage"));
    // The saving it states is what the two estimates differ by (packings are the same).
    let uplift = |e: &Value| f(&e["grain_steps"]) - f(&e["packing_grain_steps"]);
    let ratio = uplift(&est) / uplift(&est_full);
    let guard = f(&setting(&est, "stop_after_peak_not_before").unwrap()["grain_steps_change"]);
    assert!(
        (ratio - (1.0 + change)).abs() < 1e-9,
        "ratio {ratio} against the stated change {change} (guard {guard})"
    );

    // Explicit fields win: the user's stop rule and sample interval are kept.
    let explicit = json!({"name": "explicit", "scene": {
                              "plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
                              "youngs_modulus": 1000, "stop_after_peak": 2.0,
                              "sample_interval": 0.01},
                          "grid": {"v_inf": [1.0, 2.0]}, "requires": ["f0"]});
    let c_full = server.submit(&full)?;
    let c_f0 = server.submit(&f0)?;
    let c_explicit = server.submit(&explicit)?;
    assert_eq!(c_f0["estimate"]["settings"], est["settings"]);
    let note = setting(&c_explicit["estimate"], "stop_after_peak").expect("a note");
    assert_eq!(note["source"], "explicit", "{note}");
    assert!(
        setting(&c_explicit["estimate"], "sample_interval").is_none(),
        "{c_explicit}"
    );

    let _w = Worker::start(&dir, &server, "w1", 2)?;
    let ids: Vec<String> = [&c_full, &c_f0, &c_explicit]
        .iter()
        .map(|c| c["id"].as_str().unwrap().to_string())
        .collect();
    for id in &ids {
        let d = server.wait_sweep(id, Duration::from_secs(120))?;
        assert_eq!(d["progress"]["state"], "done", "{d}");
    }
    let detail = server.get(&format!("/api/sweeps/{}", ids[1]))?.body;
    assert_eq!(detail["requires"], json!(["f0"]));
    // The derived guard depends on v_inf (the time to rise 2.5 d), yet both velocities fit
    // one alpha per tau: the guard is a stop setting, not part of the fit group.
    let fits = server.get(&format!("/api/sweeps/{}/fits", ids[1]))?.body;
    let fits = fits.as_array().expect("fits");
    assert_eq!(fits.len(), 2, "one group per tau: {fits:?}");
    assert!(
        fits.iter().all(|f| f["velocities"] == 2 && f["runs"] == 4),
        "{fits:?}"
    );
    assert_eq!(detail["settings"], est["settings"]);

    // The f0 sweep's runs: stopped after the peak, no series, no F_post, and never before
    // the guard max(2 (t_w + tau), t(delta_y = 2.5 d)), t_w = H t_c = 4 d x sqrt(1/1000) t_g.
    let rows = server.sql(&format!(
        "SELECT r.v_inf, r.tau, r.seed, r.f0, r.steps, r.dt, r.series_len, r.f_post,
                r.stop_reason, r.stop_after_peak, j.payload
         FROM runs r JOIN jobs j ON j.id = r.run_id
         WHERE r.sweep_id = '{}' ORDER BY r.run_id",
        ids[1]
    ))?;
    assert_eq!(rows.len(), 8);
    let t_w = 4.0 * (1.0f64 / 1000.0).sqrt();
    for r in &rows {
        let scene: Value = serde_json::from_str(r[10].as_str().unwrap())?;
        let guard = f(&scene["stop_after_peak_not_before"]);
        let (v, tau) = (f(&r[0]), f(&r[1]));
        let expected = (2.0 * (t_w + tau)).max(time_to_rise(v, tau, 2.5));
        assert!(
            (guard - expected).abs() < 1e-6,
            "guard {guard} for v_inf {v}, tau {tau}: expected {expected}"
        );
        assert_eq!(scene["sample_interval"], json!(0.0));
        assert_eq!(r[6], json!(0), "no series: {r:?}");
        assert!(r[7].is_null(), "no F_post: {r:?}");
        assert_eq!(r[8], json!("after_peak"), "{r:?}");
        assert_eq!(f(&r[9]), 1.0);
        let t_end = f(&r[4]) * f(&r[5]);
        assert!(
            t_end >= guard - 1e-9,
            "stopped at {t_end} before the guard {guard}"
        );
    }
    // Paired with the full runs on the same packings: the same trajectory up to the stop,
    // so F0 can only be lower, and equals the full run's where its peak came first.
    let full_rows = server.sql(&format!(
        "SELECT v_inf, tau, seed, f0, steps, series_len, f_post FROM runs
         WHERE sweep_id = '{}' ORDER BY run_id",
        ids[0]
    ))?;
    let (mut same, mut steps_f0, mut steps_full) = (0, 0.0, 0.0);
    for r in &rows {
        let full = full_rows
            .iter()
            .find(|x| x[0] == r[0] && x[1] == r[1] && x[2] == r[2])
            .expect("the paired full run");
        assert!(
            full[5].as_i64().unwrap() > 100,
            "the full run has its series"
        );
        assert!(full[6].is_number(), "the full run has F_post");
        assert!(f(&r[3]) <= f(&full[3]), "early {} > full {}", r[3], full[3]);
        same += usize::from(f(&r[3]) == f(&full[3]));
        steps_f0 += f(&r[4]);
        steps_full += f(&full[4]);
    }
    assert!(
        same >= rows.len() / 2,
        "{same} of {} early-stopped runs keep the full run's F0 exactly",
        rows.len()
    );
    assert!(
        steps_f0 < 0.7 * steps_full,
        "steps {steps_f0} against {steps_full}"
    );
    let packings = server.sql_i64(&format!(
        "SELECT COUNT(DISTINCT j.id) FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
         WHERE sj.sweep_id IN ('{}', '{}') AND j.kind = 'packing'",
        ids[0], ids[1]
    ))?;
    assert_eq!(
        packings, 2,
        "the f0 sweep shares the full sweep's two packings"
    );

    // The explicit sweep kept the user's stop rule (2 d, no guard) and its series.
    let rows = server.sql(&format!(
        "SELECT r.stop_after_peak, r.series_len, j.payload FROM runs r JOIN jobs j
         ON j.id = r.run_id WHERE r.sweep_id = '{}'",
        ids[2]
    ))?;
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert_eq!(f(&r[0]), 2.0);
        assert!(r[1].as_i64().unwrap() > 10, "{r:?}");
        let scene: Value = serde_json::from_str(r[2].as_str().unwrap())?;
        assert!(scene.get("stop_after_peak_not_before").is_none(), "{scene}");
    }
    Ok(())
}

#[test]
fn requires_that_an_explicit_field_cannot_deliver_is_refused_naming_it() -> Result<()> {
    let dir = TempDir::new("requires-bad");
    let server = Server::start(&dir, &[])?;
    let cases = [
        (
            json!({"grid": {"v_inf": [1]}, "requires": []}),
            422,
            "requires",
        ),
        (
            json!({"grid": {"v_inf": [1]}, "requires": ["f1"]}),
            400,
            "requires[0]",
        ),
        (
            json!({"scene": {"stop_displacement": 2}, "grid": {"v_inf": [1]},
                   "requires": ["f_post"]}),
            422,
            "scene.stop_displacement",
        ),
        (
            json!({"grid": {"v_inf": [1], "stop_after_peak": [null, 1]},
                   "requires": ["f_post"]}),
            422,
            "grid.stop_after_peak",
        ),
        (
            json!({"scene": {"sample_interval": 0}, "grid": {"v_inf": [1]},
                   "requires": ["series"]}),
            422,
            "scene.sample_interval",
        ),
        (
            json!({"grid": {"v_inf": [1]}, "preset": "fast"}),
            400,
            "preset",
        ),
    ];
    for (def, status, field) in cases {
        let a = server.post("/api/sweeps/estimate", &def)?;
        assert_eq!((a.status, a.field()), (status, field), "{def}: {}", a.body);
    }
    // The draft preset: its knobs where the definition sets none, with the reasons.
    let a = server.post(
        "/api/sweeps/estimate",
        &json!({"scene": scene(), "grid": {"v_inf": [1, 2]}, "preset": "draft"}),
    )?;
    assert_eq!(a.status, 200, "{}", a.body);
    assert_eq!(a.body["uplift_tests"], 6, "3 realisations: {}", a.body);
    assert_eq!(a.body["requires"], json!(["f0", "t_peak", "series"]));
    for (field, source) in [
        ("dt_fraction", "preset"),
        ("stop_after_peak", "preset"),
        ("realizations", "preset"),
    ] {
        let s = setting(&a.body, field).unwrap_or(&Value::Null);
        assert_eq!(s["source"], source, "{field}: {}", a.body);
    }
    assert_eq!(
        setting(&a.body, "dt_fraction").unwrap()["value"],
        json!(0.1)
    );
    Ok(())
}

#[test]
fn the_estimate_reports_its_rate_source_and_switches_to_measured_rates() -> Result<()> {
    let dir = TempDir::new("rates");
    // Priors far from the engine's speed, so that the switch shows.
    let server = Server::start(
        &dir,
        &[
            "--grain-steps-per-core-second",
            "1e5",
            "--packing-grain-steps-per-core-second",
            "2e5",
        ],
    )?;
    let def = json!({"scene": scene(), "grid": {"v_inf": [1.0, 2.0]}, "realizations": 3});
    let before = server.post("/api/sweeps/estimate", &def)?.body;
    assert_eq!(before["rate_source"], "prior", "{before}");
    let rates = before["rates"].as_array().unwrap();
    assert_eq!(rates.len(), 2, "one band of each kind: {before}");
    for r in rates {
        assert_eq!(r["source"], "prior");
        let prior = if r["kind"] == "uplift" { 1e5 } else { 2e5 };
        assert_eq!(f(&r["grain_steps_per_core_second"]), prior);
    }
    let priced = f(&before["uplift_core_seconds"]) * 1e5 + f(&before["packing_core_seconds"]) * 2e5;
    assert!((priced / f(&before["grain_steps"]) - 1.0).abs() < 1e-9);

    let created = server.submit(&def)?;
    let id = created["id"].as_str().unwrap();
    let _w = Worker::start(&dir, &server, "w1", 1)?;
    server.wait_sweep(id, Duration::from_secs(120))?;

    // Every job reported its work: grain-steps as the engine counted them, CPU time no more
    // than the wall time of its one thread.
    let jobs = server.sql(
        "SELECT j.kind, j.grain_steps, j.grains, j.core_seconds, j.wall_seconds, j.threads,
                r.steps * r.grains
         FROM jobs j LEFT JOIN results r ON r.job_id = j.id ORDER BY j.id",
    )?;
    assert_eq!(jobs.len(), 9, "3 packings and 6 tests: {jobs:?}");
    for j in &jobs {
        let (gs, cs, wall) = (f(&j[1]), f(&j[3]), f(&j[4]));
        assert!(gs > 0.0 && cs > 0.0, "{j:?}");
        assert_eq!(j[5], json!(1));
        assert!(
            cs <= wall * 1.05 + 0.02,
            "CPU {cs} s beyond one thread's wall {wall} s"
        );
        if j[0] == "uplift" {
            assert_eq!(gs, f(&j[6]), "uplift grain-steps are steps x grains");
        }
    }
    let measured: Vec<Vec<Value>> = server.sql(
        "SELECT kind, TOTAL(grain_steps) / TOTAL(core_seconds) FROM jobs GROUP BY kind ORDER BY kind",
    )?;

    // The next estimate prices at the measured rates and says so.
    let after = server
        .post(
            "/api/sweeps/estimate",
            &json!({"scene": scene(), "grid": {"v_inf": [3.0]}, "realizations": 3}),
        )?
        .body;
    assert_eq!(after["rate_source"], "measured", "{after}");
    for r in after["rates"].as_array().unwrap() {
        assert_eq!(r["source"], "measured_band", "{r}");
        assert_eq!(r["jobs"], if r["kind"] == "uplift" { 6 } else { 3 });
        let m = measured.iter().find(|m| m[0] == r["kind"]).unwrap();
        let rate = f(&r["grain_steps_per_core_second"]);
        assert!((rate / f(&m[1]) - 1.0).abs() < 1e-9, "{r} vs {m:?}");
        assert!(
            rate > 1e6,
            "the engine runs far faster than the prior: {rate}"
        );
    }
    // The ended sweep shows its predicted and actual core-seconds.
    let detail = server.get(&format!("/api/sweeps/{id}"))?.body;
    let actual = &detail["actual"];
    assert_eq!(actual["measured_jobs"], 9, "{actual}");
    let total = server.sql("SELECT TOTAL(core_seconds) FROM jobs")?;
    assert!((f(&actual["core_seconds"]) - f(&total[0][0])).abs() < 1e-9);
    assert!(
        (f(&actual["predicted_core_seconds"]) - f(&created["estimate"]["core_seconds"])).abs()
            < 1e-6
    );
    assert!(
        (f(&actual["ratio"]) - f(&actual["core_seconds"]) / f(&actual["predicted_core_seconds"]))
            .abs()
            < 1e-9
    );
    assert_eq!(detail["estimate"]["rate_source"], "prior");
    Ok(())
}
