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
