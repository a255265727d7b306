//! The `dem` binary: help, one-line errors, and the contract's result fields.

use std::process::Command;

fn dem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dem"))
}

fn scene_file(name: &str, json: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("dem-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join(name);
    std::fs::write(&path, json).expect("write scene");
    path
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["run", "--help"],
        vec!["prepare", "--help"],
        vec!["bench", "--help"],
    ] {
        let out = dem().args(&args).output().expect("runs");
        assert!(out.status.success(), "{args:?} exits {:?}", out.status);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("Usage"), "{args:?}: {text}");
    }
}

#[test]
fn bad_flags_give_one_line_and_a_non_zero_exit() {
    let out = dem()
        .args(["run", "--no-such-flag", "x.json"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "stderr: {err}");
    assert!(err.contains("--no-such-flag"), "{err}");
}

#[test]
fn bad_scenes_name_the_field() {
    let path = scene_file("bad.json", r#"{"restitution": 1.5}"#);
    let out = dem().arg("run").arg(&path).output().expect("runs");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "stderr: {err}");
    assert!(err.contains("restitution"), "{err}");
    let path = scene_file("typo.json", r#"{"v_infinity": 1.0}"#);
    let out = dem().arg("run").arg(&path).output().expect("runs");
    assert!(String::from_utf8_lossy(&out.stderr).contains("v_infinity"));
}

#[test]
fn run_prints_the_contract_fields() {
    let path = scene_file(
        "tiny.json",
        r#"{"plate_width": 4, "width_ratio": 3, "stop_displacement": 0.5, "youngs_modulus": 1000}"#,
    );
    let out = dem()
        .arg("run")
        .arg(&path)
        .arg("--quiet")
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON result");
    for field in ["f0", "t_peak", "f_s", "m_h", "steps", "grains", "wall_s"] {
        assert!(v[field].is_number(), "{field} missing in {v}");
    }
    // Stopped before delta_y = 8 d: no F_post.
    assert!(v["f_post"].is_null());
    assert!(v["f0"].as_f64().unwrap_or(0.0) > 0.0);
}

#[test]
fn the_draft_preset_halves_the_time_step_and_stops_after_the_peak() {
    // t_c = sqrt(1 / E) = 0.0316 t_g at E = 1e3; draft: dt = t_c / 10; early stop 1 d past
    // the peak, well before the 3 d asked for.
    let path = scene_file(
        "draft.json",
        r#"{"plate_width": 4, "width_ratio": 3, "stop_displacement": 3.0, "youngs_modulus": 1000,
            "v_inf": 2.0}"#,
    );
    let out = dem()
        .arg("run")
        .arg(&path)
        .args(["--quiet", "--preset", "draft"])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON result");
    let dt = v["dt"].as_f64().unwrap_or(0.0);
    assert!((dt - 0.1 * (1e-3f64).sqrt()).abs() < 1e-12, "dt {dt}");
    assert_eq!(v["stop_reason"], "after_peak", "{v}");
    assert!(v["f_post"].is_null());
    let bad = dem()
        .arg("run")
        .arg(&path)
        .args(["--preset", "sloppy"])
        .output()
        .expect("runs");
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("sloppy"));
}

#[test]
fn threads_beyond_the_cores_are_refused_in_one_line_before_any_thread_starts() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let path = scene_file("threads.json", r#"{"plate_width": 4, "width_ratio": 3}"#);
    for threads in [cores + 1, 100_000] {
        let started = std::time::Instant::now();
        let out = dem()
            .args(["run", "--quiet", "--threads", &threads.to_string()])
            .arg(&path)
            .output()
            .expect("runs");
        assert_eq!(out.status.code(), Some(1), "--threads {threads}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "stderr: {err}");
        assert!(
            err.contains(&format!("--threads {threads}"))
                && err.contains(&format!("{cores} cores")),
            "{err}"
        );
        // Refused at once: no packing was prepared, no thread spawned.
        assert!(started.elapsed() < std::time::Duration::from_secs(5));
    }
}
