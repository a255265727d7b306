//! The `worker` binary's command line: help and bad flags.

use std::process::Command;

#[test]
fn help_succeeds_and_a_bad_flag_is_a_one_line_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_worker"))
        .arg("--help")
        .output()
        .expect("run worker");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for flag in ["--server", "--slots", "--token"] {
        assert!(text.contains(flag), "help lacks {flag}:\n{text}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_worker"))
        .args(["--slots", "two"])
        .output()
        .expect("run worker");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn a_url_that_is_neither_http_nor_https_is_refused_up_front() {
    let out = Command::new(env!("CARGO_BIN_EXE_worker"))
        .args(["--server", "ftp://127.0.0.1:9"])
        .output()
        .expect("run worker");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("https://"), "{err}");
}

#[test]
fn a_token_file_others_can_read_is_refused_before_anything_runs() {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("worker-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let token = dir.join("token");
    std::fs::write(&token, "s3cret").unwrap();
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o640)).unwrap();
    for args in [
        vec!["--server", "http://127.0.0.1:9", "--token-file"],
        vec![
            "sbatch",
            "--server",
            "http://127.0.0.1:9",
            "--sweep",
            "0b6c3f6e-0000-4000-8000-000000000000",
            "--token-file",
        ],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_worker"))
            .args(&args)
            .arg(&token)
            .output()
            .expect("run worker");
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains("chmod 600"), "{err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sbatch_refuses_bad_flags_with_one_line() {
    for (args, expect) in [
        (vec!["--sweep", "x y"], "--sweep"),
        (
            vec![
                "--sweep",
                "0b6c3f6e-0000-4000-8000-000000000000",
                "--time",
                "soon",
            ],
            "--time",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_worker"))
            .args(["sbatch", "--server", "http://127.0.0.1:9"])
            .args(&args)
            .output()
            .expect("run worker");
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(expect), "{err}");
    }
}
