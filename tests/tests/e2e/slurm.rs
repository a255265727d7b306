//! Workers started by Slurm job arrays on a real one-node Slurm cluster (tests/src/slurm.rs):
//! `worker sbatch --submit` runs a sweep to exactly one row per test through arrays split
//! under MaxArraySize, the tasks exit when the queue is empty, a `scancel`led task hands its
//! job back (re-leased, done once, no attempt charged), and a task whose time limit comes
//! drains on the TERM of `--signal=B:TERM@SECONDS` (its job handed back uncharged, the task
//! COMPLETED rather than TIMEOUT). The token never shows in the script, `scontrol` or `ps`.
//!
//! Times printed with `--nocapture`: cluster start, submit to first claim, sweep done.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, ensure, Context, Result};
use serde_json::{json, Value};
use tests::slurm::Cluster;
use tests::{bin, tiny_scene, wait_for, Server, TempDir};

/// MaxArraySize of the test cluster: the 6 tasks of the main sweep need two arrays.
const MAX_ARRAY: u64 = 4;

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// `worker sbatch --submit` for a sweep, run in `dir` with the cluster's SLURM_CONF; returns
/// its JSON answer.
fn sbatch(
    cluster: &Cluster,
    dir: &Path,
    server: &Server,
    sweep: &str,
    token: Option<&str>,
    args: &[&str],
) -> Result<Value> {
    let mut cmd = cluster.command(bin("worker").to_str().unwrap_or("worker"));
    cmd.current_dir(dir)
        .args([
            "sbatch",
            "--submit",
            "--server",
            &server.url,
            "--sweep",
            sweep,
        ])
        .args(args)
        .env("RUST_LOG", "info")
        .env_remove("SWEEP_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(t) = token {
        cmd.env("SWEEP_TOKEN", t);
    }
    let out = cmd.output().context("running worker sbatch")?;
    if !out.status.success() {
        bail!(
            "worker sbatch failed: {}\n{}",
            String::from_utf8_lossy(&out.stderr),
            cluster.logs()
        );
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

/// The array job ids of a `worker sbatch --submit` answer.
fn array_ids(answer: &Value) -> Vec<String> {
    answer["arrays"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x["job_id"].as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

/// Waits until no task of these arrays is in the queue.
fn wait_gone(cluster: &Cluster, arrays: &[String], timeout: Duration) -> Result<()> {
    wait_for("the array tasks to end", timeout, || {
        let q = cluster.queue().ok()?;
        let left = q
            .iter()
            .any(|(id, _)| arrays.iter().any(|a| id.split('_').next() == Some(a)));
        (!left).then_some(())
    })
    .with_context(|| cluster.logs())
}

/// The stats line a task's worker printed last in its output file.
fn stats_line(file: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(file).with_context(|| file.display().to_string())?;
    text.lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .and_then(|l| serde_json::from_str(l).ok())
        .ok_or_else(|| anyhow!("no stats line in {}:\n{text}", file.display()))
}

/// The task output files of a folder, for failure messages.
fn outputs(dir: &Path) -> String {
    let mut s = String::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        if e.path().extension().is_some_and(|x| x == "out") {
            let text = std::fs::read_to_string(e.path()).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            s += &format!(
                "\n--- {}\n{}",
                e.path().display(),
                lines[lines.len().saturating_sub(12)..].join("\n")
            );
        }
    }
    s
}

/// `JOB_TASK` from a worker name `HOST-slurm-JOB_TASK`.
fn slurm_label(worker: &str) -> Result<String> {
    let label = worker
        .rsplit_once("-slurm-")
        .map(|(_, l)| l)
        .ok_or_else(|| anyhow!("worker name {worker:?} does not carry the Slurm ids"))?;
    ensure!(
        label.split('_').count() == 2 && label.split('_').all(|p| p.parse::<u64>().is_ok()),
        "worker name {worker:?}"
    );
    Ok(label.to_string())
}

/// A scene held still for `stop_time` t_g: a long, steady job (about 75 steps per t_g).
fn held_scene(stop_time: f64) -> Value {
    json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3, "youngs_modulus": 10000,
           "v_inf": 0, "stop_time": stop_time, "sample_interval": 1})
}

/// Events of a job: (event, worker, attempt).
fn events(server: &Server, job: i64) -> Result<Vec<(String, String, i64)>> {
    Ok(server
        .sql(&format!(
            "SELECT event, COALESCE(worker, ''), COALESCE(attempt, -1) FROM job_events
             WHERE job_id = {job} ORDER BY id"
        ))?
        .into_iter()
        .map(|r| {
            (
                r[0].as_str().unwrap_or("").to_string(),
                r[1].as_str().unwrap_or("").to_string(),
                r[2].as_i64().unwrap_or(-1),
            )
        })
        .collect())
}

/// The first leased uplift job of the coordinator: (id, worker).
fn leased_uplift(server: &Server) -> Option<(i64, String)> {
    let rows = server
        .sql("SELECT id, worker FROM jobs WHERE kind = 'uplift' AND state = 'leased' ORDER BY id")
        .ok()?;
    let r = rows.first()?;
    Some((r[0].as_i64()?, r[1].as_str()?.to_string()))
}

#[test]
fn a_sweep_runs_on_slurm_job_arrays_and_survives_scancel_and_time_limits() -> Result<()> {
    let cluster = Cluster::start(16, MAX_ARRAY)?;
    eprintln!(
        "slurm: cluster started in {:.2} s",
        cluster.started_in.as_secs_f64()
    );
    let work = TempDir::new("slurm-work");
    // The limit is real: Slurm refuses an array of MaxArraySize tasks or more.
    let probe = work.join("probe.sh");
    std::fs::write(&probe, "#!/bin/bash\ntrue\n")?;
    let refused = cluster.run(
        "sbatch",
        &[
            &format!("--array=0-{MAX_ARRAY}"),
            probe.to_str().unwrap_or(""),
        ],
    )?;
    ensure!(
        !refused.status.success(),
        "sbatch took an array past MaxArraySize"
    );

    main_sweep(&cluster, &work)?;
    // The two faults run side by side, each with its own coordinator.
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| scancel_hands_the_job_back(&cluster, &work));
        let b = s.spawn(|| time_limit_drains_on_term(&cluster, &work));
        (a.join(), b.join())
    });
    a.map_err(|_| anyhow!("the scancel case panicked"))??;
    b.map_err(|_| anyhow!("the time-limit case panicked"))??;
    Ok(())
}

/// ~20 tiny tests through `worker sbatch --submit`: two arrays (MaxArraySize 4, 6 tasks),
/// exactly one row per test, every task gone within its idle time; then a task that finds
/// the queue empty exits within the idle time.
fn main_sweep(cluster: &Cluster, work: &TempDir) -> Result<()> {
    let token = "slurm-s3cret-token";
    let dir = work.join("main");
    std::fs::create_dir_all(&dir)?;
    let server = Server::start(work, &["--token", token])?;
    let v: Vec<f64> = (0..20).map(|i| 0.5 + 0.1 * f64::from(i)).collect();
    let created = server.submit(&json!({"name": "slurm", "scene": tiny_scene(),
                                        "grid": {"v_inf": v}}))?;
    let id = created["id"].as_str().unwrap_or_default().to_string();
    ensure!(created["jobs"] == 20, "{created}");
    let submitted_ms = now_ms();
    let answer = sbatch(
        cluster,
        &dir,
        &server,
        &id,
        Some(token),
        &[
            "--slots",
            "2",
            "--tasks",
            "6",
            "--throttle",
            "4",
            "--idle-s",
            "3",
        ],
    )?;
    let arrays = array_ids(&answer);
    ensure!(
        arrays.len() == 2,
        "6 tasks under MaxArraySize {MAX_ARRAY}: {answer}"
    );
    ensure!(
        answer["arrays"]
            .as_array()
            .is_some_and(|a| a.iter().all(|x| x["tasks"].as_u64() <= Some(MAX_ARRAY))),
        "{answer}"
    );
    let script_path = dir.join(answer["script"].as_str().unwrap_or_default());
    let script = std::fs::read_to_string(&script_path)?;
    ensure!(
        !script.contains(token),
        "the token is in the script:\n{script}"
    );
    // While tasks run: the token is on no command line and not in scontrol's account.
    wait_for("a running task", Duration::from_secs(30), || {
        cluster
            .queue()
            .ok()
            .filter(|q| q.iter().any(|(_, s)| s == "RUNNING"))
    })?;
    for a in &arrays {
        let shown = cluster.ok("scontrol", &["show", "job", a])?;
        ensure!(!shown.contains(token), "scontrol shows the token");
    }
    let mut leaked = false;
    wait_for("a worker process in /proc", Duration::from_secs(15), || {
        let mut seen = false;
        for entry in std::fs::read_dir("/proc").ok()?.flatten() {
            let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
                continue;
            };
            let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
            if cmdline.contains("worker --server") {
                seen = true;
                leaked |= cmdline.contains(token);
            }
        }
        seen.then_some(())
    })
    .with_context(|| outputs(&dir))?;
    ensure!(!leaked, "a worker's command line holds the token");
    let detail = server.wait_sweep(&id, Duration::from_secs(120))?;
    ensure!(detail["progress"]["state"] == "done", "{detail}");
    let first_claim =
        server.sql_i64("SELECT MIN(at_ms) FROM job_events WHERE event = 'claimed'")?;
    let done_ms = detail["finished_ms"].as_i64().unwrap_or(0);
    eprintln!(
        "slurm: submit to first claim {:.2} s, submit to sweep done {:.2} s ({} tasks in {} arrays)",
        (first_claim - submitted_ms) as f64 / 1000.0,
        (done_ms - submitted_ms) as f64 / 1000.0,
        answer["tasks"],
        arrays.len()
    );
    // Every test is exactly one row; every job ran once, by a worker named for its task.
    let rows = server.sql(&format!(
        "SELECT COUNT(*), COUNT(DISTINCT run_id), COUNT(DISTINCT point)
         FROM runs WHERE sweep_id = '{id}'"
    ))?;
    ensure!(rows[0] == vec![json!(20), json!(20), json!(20)], "{rows:?}");
    let jobs =
        server.sql("SELECT state, attempts, expirations, COUNT(*) FROM jobs GROUP BY 1, 2, 3")?;
    ensure!(
        jobs == vec![vec![json!("done"), json!(1), json!(0), json!(21)]],
        "{jobs:?}"
    );
    // The page's runs table (GET /api/sweeps/{id}/runs) shows the task of every run.
    let runs = server.get(&format!("/api/sweeps/{id}/runs"))?.body;
    let runs = runs.as_array().cloned().unwrap_or_default();
    ensure!(runs.len() == 20, "{} runs", runs.len());
    for r in &runs {
        slurm_label(r["worker"].as_str().unwrap_or(""))?;
    }
    for r in server.sql("SELECT DISTINCT worker FROM jobs")? {
        let label = slurm_label(r[0].as_str().unwrap_or(""))?;
        ensure!(
            arrays.iter().any(|a| label.starts_with(&format!("{a}_"))),
            "{label} is not a task of {arrays:?}"
        );
    }
    // With the queue empty every task exits (0) within its idle time.
    wait_gone(cluster, &arrays, Duration::from_secs(60))?;
    let gone_ms = now_ms();
    eprintln!(
        "slurm: last task gone {:.2} s after the sweep was done (idle 3 s)",
        (gone_ms - done_ms) as f64 / 1000.0
    );
    for (a, chunk) in arrays
        .iter()
        .zip(answer["arrays"].as_array().into_iter().flatten())
    {
        for t in 0..chunk["tasks"].as_u64().unwrap_or(0) {
            let job = cluster.job(&format!("{a}_{t}"))?;
            ensure!(
                job.get("JobState").map(String::as_str) == Some("COMPLETED")
                    && job.get("ExitCode").map(String::as_str) == Some("0:0"),
                "task {a}_{t}: {job:?}"
            );
            let stats = stats_line(&dir.join(format!("sweep-{}-{a}_{t}.out", &id[..8])))?;
            ensure!(stats["stopped"] == "idle", "{stats}");
        }
    }
    // A task that finds the queue empty exits within the idle time.
    let again = {
        let mut c = cluster.command("sbatch");
        c.current_dir(&dir)
            .env("SWEEP_TOKEN", token)
            .args(["--parsable", "--array=0-0"])
            .arg(&script_path);
        let out = c.output()?;
        ensure!(out.status.success(), "sbatch: {out:?}");
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    };
    wait_gone(
        cluster,
        std::slice::from_ref(&again),
        Duration::from_secs(30),
    )?;
    let stats = stats_line(&dir.join(format!("sweep-{}-{again}_0.out", &id[..8])))?;
    ensure!(stats["stopped"] == "idle" && stats["jobs"] == 0, "{stats}");
    let wall = stats["wall_s"].as_f64().unwrap_or(f64::MAX);
    ensure!(
        (3.0..5.0).contains(&wall),
        "idle exit after {wall} s (idle 3 s)"
    );
    let job = cluster.job(&format!("{again}_0"))?;
    ensure!(
        job.get("ExitCode").map(String::as_str) == Some("0:0"),
        "{job:?}"
    );
    eprintln!("slurm: a task on an empty queue exited after {wall:.2} s (idle 3 s)");
    Ok(())
}

/// `scancel` of a task mid-job: the worker drains on the TERM, hands the job back
/// (`released`, no attempt charged), another task claims it and it completes once.
fn scancel_hands_the_job_back(cluster: &Cluster, work: &TempDir) -> Result<()> {
    let dir = work.join("scancel");
    std::fs::create_dir_all(&dir)?;
    let token = "scancel-token-file-s3cret";
    let token_file = dir.join("token");
    std::fs::write(&token_file, token)?;
    std::fs::set_permissions(&token_file, std::fs::Permissions::from_mode(0o600))?;
    let sdir = TempDir::new("slurm-scancel-db");
    let server = Server::start(&sdir, &["--token", token])?;
    // Two held tests of about 8 s on one packing (tau does not change the packing).
    let created = server.submit(&json!({"name": "scancel", "scene": held_scene(600.0),
                                        "grid": {"tau": [1.0, 2.0]}}))?;
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let answer = sbatch(
        cluster,
        &dir,
        &server,
        &id,
        None,
        &[
            "--tasks",
            "3",
            "--grace-s",
            "1",
            "--idle-s",
            "60",
            "--token-file",
            token_file.to_str().unwrap_or(""),
        ],
    )?;
    let arrays = array_ids(&answer);
    let (job, victim) = wait_for("a leased uplift job", Duration::from_secs(90), || {
        leased_uplift(&server)
    })
    .with_context(|| server.log_tail())?;
    let label = slurm_label(&victim)?;
    let cancelled_at = Instant::now();
    cluster.ok("scancel", &[&label])?;
    wait_for("the job to be handed back", Duration::from_secs(20), || {
        events(&server, job)
            .ok()?
            .iter()
            .any(|(e, w, _)| e == "released" && *w == victim)
            .then_some(())
    })
    .with_context(|| server.log_tail())?;
    let released_in = cancelled_at.elapsed();
    server.wait_sweep(&id, Duration::from_secs(120))?;
    let ev = events(&server, job)?;
    let names: Vec<&str> = ev.iter().map(|(e, _, _)| e.as_str()).collect();
    ensure!(
        names == ["claimed", "released", "claimed", "done"],
        "{ev:?}"
    );
    ensure!(
        ev[2].1 != victim,
        "the same worker claimed it again: {ev:?}"
    );
    let row = server.sql(&format!(
        "SELECT attempts, expirations, state, (SELECT COUNT(*) FROM results WHERE job_id = {job})
         FROM jobs WHERE id = {job}"
    ))?;
    ensure!(
        row[0] == vec![json!(1), json!(0), json!("done"), json!(1)],
        "{row:?}"
    );
    let state = cluster.job(&label)?;
    ensure!(
        state.get("JobState").map(String::as_str) == Some("CANCELLED"),
        "{state:?}"
    );
    eprintln!(
        "slurm: scancel {label}: job {job} handed back in {:.2} s, re-leased by {}, done once \
         (attempts 1, expirations 0)",
        released_in.as_secs_f64(),
        ev[2].1
    );
    cluster.ok(
        "scancel",
        &arrays.iter().map(String::as_str).collect::<Vec<_>>(),
    )?;
    wait_gone(cluster, &arrays, Duration::from_secs(30))
}

/// A task whose time limit comes while its job runs: Slurm's TERM (`--signal=B:TERM@100`)
/// makes the worker hand the job back (`released`, attempts 0) and exit 0 before the limit.
/// Slurm's smallest limit is a minute and it signals on a ~30 s tick, so the task starts with
/// 10 minutes and, once its job runs, the limit is cut with `scontrol update` to leave 40 to
/// 100 s: the TERM comes at the next tick.
fn time_limit_drains_on_term(cluster: &Cluster, work: &TempDir) -> Result<()> {
    let dir = work.join("timelimit");
    std::fs::create_dir_all(&dir)?;
    let sdir = TempDir::new("slurm-timelimit-db");
    let server = Server::start(&sdir, &[])?;
    // One held test of about 80 s: far longer than the TERM takes to come.
    let created = server.submit(&json!({"name": "time limit", "scene": held_scene(6000.0),
                                        "grid": {"tau": [1.0]}}))?;
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let answer = sbatch(
        cluster,
        &dir,
        &server,
        &id,
        None,
        &[
            "--tasks",
            "1",
            "--time",
            "10",
            "--signal-s",
            "100",
            "--grace-s",
            "1",
            "--idle-s",
            "30",
        ],
    )?;
    let arrays = array_ids(&answer);
    let (job, worker) = wait_for("the long job to be leased", Duration::from_secs(90), || {
        leased_uplift(&server)
    })
    .with_context(|| server.log_tail())?;
    let label = slurm_label(&worker)?;
    let run_s = cluster
        .job(&label)?
        .get("RunTime")
        .and_then(|t| worker::slurm::parse_duration(t))
        .ok_or_else(|| anyhow!("no RunTime for {label}"))?;
    let minutes = (run_s + 40).div_ceil(60);
    let cut_at = Instant::now();
    cluster.ok(
        "scontrol",
        &[
            "update",
            &format!("JobId={label}"),
            &format!("TimeLimit={minutes}"),
        ],
    )?;
    wait_gone(cluster, &arrays, Duration::from_secs(80))?;
    let drained_in = cut_at.elapsed();
    let state = cluster.job(&label)?;
    ensure!(
        state.get("JobState").map(String::as_str) == Some("COMPLETED")
            && state.get("ExitCode").map(String::as_str) == Some("0:0"),
        "the task should drain and exit 0 before its limit: {state:?}"
    );
    let ev = events(&server, job)?;
    let names: Vec<&str> = ev.iter().map(|(e, _, _)| e.as_str()).collect();
    ensure!(names == ["claimed", "released"], "{ev:?}");
    let row = server.sql(&format!(
        "SELECT attempts, expirations, state, (SELECT COUNT(*) FROM results WHERE job_id = {job})
         FROM jobs WHERE id = {job}"
    ))?;
    ensure!(
        row[0] == vec![json!(0), json!(0), json!("queued"), json!(0)],
        "{row:?}"
    );
    let out = dir.join(format!("sweep-{}-{label}.out", &id[..8]));
    let stats = stats_line(&out)?;
    ensure!(
        stats["stopped"] == "signal" && stats["released"] == 1,
        "{stats}"
    );
    let log = std::fs::read_to_string(&out)?;
    ensure!(
        log.contains("source=squeue") || log.contains("source=SLURM_JOB_END_TIME"),
        "the worker did not read its deadline from Slurm:\n{log}"
    );
    eprintln!(
        "slurm: time limit cut to {minutes} min at run time {run_s} s: TERM, job {job} handed \
         back uncharged and the task COMPLETED {:.1} s later",
        drained_in.as_secs_f64()
    );
    let _ = server.post(&format!("/api/sweeps/{id}/cancel"), &json!({}))?;
    Ok(())
}
