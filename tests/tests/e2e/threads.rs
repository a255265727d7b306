//! Threads per job chosen by the worker: a worker left to choose (no --threads) on 2 cores
//! runs small tests side by side, one thread each.

use std::time::Duration;

use anyhow::Result;
use serde_json::json;
use tests::{tiny_scene, Server, TempDir, Worker};

#[test]
fn a_worker_left_to_choose_runs_two_small_tests_at_once_on_one_thread_each() -> Result<()> {
    let dir = TempDir::new("threads");
    let server = Server::start(&dir, &[])?;
    let def = json!({"name": "tiny", "scene": tiny_scene(),
                     "grid": {"v_inf": [0.5, 1.0, 2.0, 3.0], "tau": [0.1, 1.0]}, "realizations": 1});
    let id = server.submit(&def)?["id"].as_str().unwrap().to_string();
    // Two cores, slots and threads per job left to the worker: two slots.
    let worker = Worker::start_args(&dir, &server, "auto", &["--cores", "2"])?;
    let detail = server.wait_sweep(&id, Duration::from_secs(60))?;
    assert_eq!(detail["progress"]["uplift"]["done"], 8, "{detail}");
    let stats = worker.terminate()?;
    assert_eq!(stats["jobs"], 9, "8 tests and their packing: {stats}");

    // Every job ran on one thread (a tiny scene has ~100 grains).
    let log = std::fs::read_to_string(dir.join("worker-auto.log"))?;
    let done: Vec<&str> = log.lines().filter(|l| l.contains("job done")).collect();
    assert_eq!(done.len(), 9, "{log}");
    assert!(done.iter().all(|l| l.contains("threads=1")), "{log}");
    // And two at once: some pair of uplift jobs ran over the same time.
    let overlapping = server.sql_i64(
        "SELECT COUNT(*) FROM jobs a JOIN jobs b ON a.id < b.id \
         WHERE a.kind = 'uplift' AND b.kind = 'uplift' \
         AND a.started_ms < b.finished_ms AND b.started_ms < a.finished_ms",
    )?;
    assert!(overlapping >= 1, "no two tests ran at once");
    Ok(())
}
