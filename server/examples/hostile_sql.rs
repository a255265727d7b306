//! Hostile `/api/sql` statements against a real coordinator: the answer time of each, four at
//! once, and the peak resident memory of the coordinator and of its console children.
//!
//! ```text
//! cargo build --release -p server --bin server --example hostile_sql
//! target/release/examples/hostile_sql [REPEATS] [TIME_LIMIT_S]
//! ```
//!
//! Starts the `server` binary built beside this example (`target/release/server`) with a
//! token and `--sql-time-limit-s TIME_LIMIT_S` (default 2, the server's default) on a temp
//! SQLite file, then for each statement of [`HOSTILE`] (the issue's table, plus one long
//! function call and a runaway count), REPEATS times (default 3): resets the coordinator's
//! peak RSS (`/proc/PID/clear_refs` 5), posts the statement four times at once, and samples
//! the RSS of the console's children every 5 ms. Prints one line per statement: status,
//! answer time range over the 4 x REPEATS answers, the coordinator's peak RSS (`VmHWM`) and
//! the children's peak summed RSS, then a JSON line with everything. Goal (issue 12): every
//! answer within the limit + 0.5 s, coordinator RSS < 300 MB.
//!
//! The list is public through this file only; `campaign_load`'s "sql" part can run this
//! binary and read its JSON line.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Value};

/// The statements: the issue's table, one naive substring search of 16 M positions x 100 kB
/// (all inside one function call) and a runaway recursive count.
const HOSTILE: &[(&str, &str)] = &[
    (
        "printf 999 MB",
        "SELECT length(printf('%.*c', 999000000, 'x'))",
    ),
    ("randomblob 1 GB", "SELECT randomblob(1e9)"),
    (
        "doubling zeroblob",
        "WITH RECURSIVE d(b, n) AS (SELECT zeroblob(1000000), 0 UNION ALL \
         SELECT b || b, n + 1 FROM d WHERE n < 40) SELECT n, length(b) FROM d",
    ),
    ("printf 300 MB", "SELECT printf('%.*c', 300000000, 'x')"),
    (
        "long instr call",
        "SELECT instr(printf('%.*c', 16000000, 'a'), printf('%.*c', 100000, 'a') || 'b')",
    ),
    (
        "runaway count",
        "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) SELECT COUNT(*) FROM c",
    ),
];

fn status_kb(pid: u32, field: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Summed RSS of the children of `pid` (of any of its threads) [kB].
fn children_rss_kb(pid: u32) -> u64 {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return 0;
    };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("children")).ok())
        .flat_map(|list| {
            list.split_whitespace()
                .filter_map(|c| c.parse::<u32>().ok())
                .collect::<Vec<_>>()
        })
        .filter_map(|c| status_kb(c, "VmRSS:"))
        .sum()
}

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let repeats: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(3);
    let limit_s: f64 = args.next().map(|a| a.parse()).transpose()?.unwrap_or(2.0);
    let exe = std::env::current_exe()?;
    let bin: PathBuf = exe
        .parent()
        .and_then(|d| d.parent())
        .map(|d| d.join("server"))
        .ok_or_else(|| anyhow!("no folder above {}", exe.display()))?;
    if !bin.is_file() {
        bail!(
            "{} is missing: cargo build --release -p server --bin server",
            bin.display()
        );
    }
    let dir = std::env::temp_dir().join(format!("hostile-sql-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let token = "hostile-sql-bench";
    let mut child = Command::new(&bin)
        .arg("--db")
        .arg(dir.join("db.sqlite"))
        .args(["--listen", "127.0.0.1:0", "--token", token])
        .args(["--sql-time-limit-s", &limit_s.to_string()])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the server")?;
    let pid = child.id();
    let stdout = child.stdout.take().context("server stdout")?;
    let mut reader = std::io::BufReader::new(stdout);
    let mut line = String::new();
    std::io::BufRead::read_line(&mut reader, &mut line)?;
    // Keep reading what the server prints after its address.
    std::thread::spawn(move || std::io::copy(&mut reader, &mut std::io::sink()));
    let url = line
        .trim()
        .strip_prefix("listening on ")
        .ok_or_else(|| anyhow!("unexpected first line {line:?}"))?
        .to_string();
    let result = run(&url, token, pid, repeats, limit_s);
    let _ = child.kill();
    let _ = child.wait();
    let _ = std::fs::remove_dir_all(&dir);
    let report = result?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

fn run(url: &str, token: &str, pid: u32, repeats: usize, limit_s: f64) -> Result<Value> {
    let http = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()?;
    let mut rows = Vec::new();
    println!(
        "{:<20} {:>7} {:>15} {:>16} {:>16}   (limit {limit_s} s, 4 at once, {repeats} repeats)",
        "statement", "status", "answer s", "coord. VmHWM MB", "children RSS MB"
    );
    let mut overall_peak_kb = 0u64;
    for (name, sql) in HOSTILE {
        let mut times = Vec::new();
        let mut statuses = std::collections::BTreeSet::new();
        let mut coord_peak_kb = 0u64;
        let mut children_peak_kb = 0u64;
        for _ in 0..repeats {
            // Reset the peak so VmHWM is this round's.
            std::fs::write(format!("/proc/{pid}/clear_refs"), "5")
                .context("resetting VmHWM (needs Linux and the same user)")?;
            let stop = Arc::new(AtomicBool::new(false));
            let peak_children = Arc::new(AtomicU64::new(0));
            let sampler = {
                let (stop, peak) = (stop.clone(), peak_children.clone());
                std::thread::spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        peak.fetch_max(children_rss_kb(pid), Ordering::Relaxed);
                        std::thread::sleep(Duration::from_millis(5));
                    }
                })
            };
            let answers: Vec<Result<(u16, f64)>> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..4)
                    .map(|_| {
                        s.spawn(|| -> Result<(u16, f64)> {
                            let start = Instant::now();
                            let resp = http
                                .post(format!("{url}/api/sql"))
                                .bearer_auth(token)
                                .json(&json!({ "sql": sql }))
                                .send()?;
                            let status = resp.status().as_u16();
                            let _ = resp.bytes()?;
                            Ok((status, start.elapsed().as_secs_f64()))
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().map_err(|_| anyhow!("a client panicked"))?)
                    .collect()
            });
            stop.store(true, Ordering::Relaxed);
            let _ = sampler.join();
            for a in answers {
                let (status, t) = a?;
                statuses.insert(status);
                times.push(t);
            }
            coord_peak_kb = coord_peak_kb.max(status_kb(pid, "VmHWM:").unwrap_or(0));
            children_peak_kb = children_peak_kb.max(peak_children.load(Ordering::Relaxed));
        }
        overall_peak_kb = overall_peak_kb.max(coord_peak_kb);
        let (lo, hi) = times
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &t| (l.min(t), h.max(t)));
        let statuses: Vec<u16> = statuses.into_iter().collect();
        println!(
            "{:<20} {:>7} {:>15} {:>16.1} {:>16.1}",
            name,
            statuses
                .iter()
                .map(u16::to_string)
                .collect::<Vec<_>>()
                .join("/"),
            format!("{lo:.2}-{hi:.2}"),
            coord_peak_kb as f64 / 1024.0,
            children_peak_kb as f64 / 1024.0
        );
        rows.push(json!({
            "statement": name, "statuses": statuses, "answer_s_min": lo, "answer_s_max": hi,
            "within_limit_plus_half_s": hi <= limit_s + 0.5,
            "coordinator_vmhwm_mb": coord_peak_kb as f64 / 1024.0,
            "children_peak_rss_mb": children_peak_kb as f64 / 1024.0,
        }));
    }
    Ok(json!({
        "bench": "hostile_sql", "limit_s": limit_s, "at_once": 4, "repeats": repeats,
        "coordinator_vmhwm_mb_max": overall_peak_kb as f64 / 1024.0, "statements": rows,
    }))
}
