//! The OpenAPI document is the truth: schemathesis (installed by `.ci/run`) generates
//! requests from the real server's `/api/openapi.json`, about 20 per operation plus its
//! boundary cases, sends them with the token, and runs every check (no 5xx, every status and
//! content type and response schema as documented, schema-valid requests accepted, invalid
//! ones refused, declared auth enforced). It must find nothing, and the server must not
//! panic. `tests/fuzz/schemathesis.toml` says where schema-valid requests may still be
//! refused (what JSON Schema cannot express) and why.
//!
//! The two event streams are left out: they take only a sweep id (the same parser as every
//! other `{id}`) and an open stream would hold a case until its timeout.

use std::process::Command;

use anyhow::{bail, Result};
use tests::{Server, TempDir};

/// The schemathesis command: `SCHEMATHESIS` (a program, e.g. `st`) or
/// `python3 -m schemathesis.cli`.
fn schemathesis() -> Command {
    match std::env::var("SCHEMATHESIS") {
        Ok(program) => Command::new(program),
        Err(_) => {
            let mut c = Command::new("python3");
            c.args(["-m", "schemathesis.cli"]);
            c
        }
    }
}

#[test]
fn schemathesis_finds_nothing_against_the_openapi_document() -> Result<()> {
    let installed = schemathesis()
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !installed {
        bail!("schemathesis is missing: `pip install schemathesis` (.ci/run installs it)");
    }
    let dir = TempDir::new("openapi-fuzz");
    let token = "fuzz-token";
    let server = Server::start(
        &dir,
        &[
            "--token",
            token,
            "--max-claim-wait-s",
            "0.2",
            "--sql-time-limit-s",
            "0.5",
            "--max-jobs",
            "1000",
        ],
    )?;
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/schemathesis.toml");
    let out = schemathesis()
        .current_dir(&dir.0)
        .env("NO_COLOR", "1")
        .args(["--config-file", config])
        .args(["run", &format!("{}/api/openapi.json", server.url)])
        .args(["-H", &format!("Authorization: Bearer {token}")])
        // One worker: with two, hypothesis (under schemathesis) parses lambda sources in two
        // threads at once, and CPython 3.11's AST constructor then fails now and then with
        // "recursion depth mismatch", a crash of the tool that reads as a finding.
        .args(["--max-examples", "20", "--seed", "12", "--workers", "1"])
        .args(["--request-timeout", "10"])
        .args(["--exclude-path", "/api/events"])
        .args(["--exclude-path", "/api/sweeps/{id}/events"])
        .output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    let tail = lines[lines.len().saturating_sub(60)..].join("\n");
    assert!(
        out.status.success(),
        "schemathesis found something:\n{text}"
    );
    // It ran: at least 20 operations and several hundred cases.
    let generated: u64 = text
        .lines()
        .find_map(|l| l.trim().split(" generated").next()?.trim().parse().ok())
        .unwrap_or(0);
    assert!(generated >= 300, "only {generated} cases:\n{tail}");
    let tested = text
        .lines()
        .find_map(|l| {
            l.trim()
                .strip_prefix("Tested: ")?
                .trim()
                .parse::<u32>()
                .ok()
        })
        .unwrap_or(0);
    assert!(tested >= 20, "only {tested} operations tested:\n{tail}");
    let log = std::fs::read_to_string(&server.log)?;
    assert!(!log.contains("panicked"), "the server panicked:\n{log}");
    Ok(())
}
