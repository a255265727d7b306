//! The `server` binary's command line: help, bad flags, and the loopback rule.

use std::process::Command;

fn server() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_server"));
    c.env_remove("SWEEP_TOKEN");
    c
}

#[test]
fn help_succeeds_and_names_the_flags() {
    let out = server().arg("--help").output().expect("run server");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for flag in ["--db", "--listen", "--local-workers", "--token"] {
        assert!(text.contains(flag), "help lacks {flag}:\n{text}");
    }
}

#[test]
fn a_bad_flag_is_a_one_line_error() {
    let out = server().arg("--bogus").output().expect("run server");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("--bogus"), "{err}");
}

#[test]
fn listening_off_loopback_needs_a_token() {
    let dir = std::env::temp_dir().join(format!("server-cli-{}", std::process::id()));
    let out = server()
        .args(["--listen", "0.0.0.0:0", "--db"])
        .arg(dir.join("db.sqlite"))
        .output()
        .expect("run server");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("without a token"), "{err}");
}

#[test]
fn backup_has_help_and_refuses_a_missing_database_in_one_line() {
    let out = server()
        .args(["backup", "--help"])
        .output()
        .expect("run server");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("--db") && text.contains("--to"), "{text}");
    let dir = std::env::temp_dir().join(format!("server-backup-cli-{}", std::process::id()));
    let out = server()
        .args(["backup", "--db"])
        .arg(dir.join("none.sqlite"))
        .arg("--to")
        .arg(dir.join("copy.sqlite"))
        .output()
        .expect("run server");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("does not exist"), "{err}");
    assert!(
        !dir.join("none.sqlite").exists(),
        "a backup created its source"
    );
}
