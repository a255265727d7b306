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
fn an_https_server_url_is_refused_up_front() {
    // The client has no TLS: refusing at start beats failing at every call.
    let out = Command::new(env!("CARGO_BIN_EXE_worker"))
        .args(["--server", "https://127.0.0.1:9"])
        .output()
        .expect("run worker");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("TLS"), "{err}");
}
