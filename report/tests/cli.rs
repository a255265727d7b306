//! The `validation-report` binary at its edge: `--help`, and one clear line with a non-zero
//! status for a database it cannot open. (Also what makes `cargo test --workspace` build the
//! binary that the e2e tests run on their databases.)

use std::process::Command;

const EXE: &str = env!("CARGO_BIN_EXE_validation-report");

#[test]
fn help_names_the_options() {
    let out = Command::new(EXE).arg("--help").output().expect("runs");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for option in [
        "--db",
        "--out",
        "--fits-json",
        "--depth-runs",
        "--mechanism",
    ] {
        assert!(text.contains(option), "--help lacks {option}:\n{text}");
    }
}

#[test]
fn a_database_that_cannot_be_opened_fails_in_one_line() {
    let dir = std::env::temp_dir().join(format!("report-cli-{}", std::process::id()));
    let out = Command::new(EXE)
        .arg("--db")
        .arg(dir.join("no-such.sqlite"))
        .arg("--out")
        .arg(dir.join("validation.md"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].starts_with("validation-report: opening") && lines[0].contains("no-such.sqlite"),
        "{err}"
    );
    assert!(!dir.join("validation.md").exists());
}
