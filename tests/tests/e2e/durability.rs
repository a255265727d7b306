//! Nothing lost when the disk fills or a second coordinator starts on the same file.
//!
//! The full-disk test runs the coordinator on a small tmpfs that it mounts itself (the tests
//! run as root, as CI does), fills it mid-sweep and frees it again.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Value};
use tests::{big_sweep, bin, tiny_scene, wait_for, Server, TempDir, Worker};

/// A tmpfs of a given size mounted on a folder; unmounted on drop.
struct SmallFs(PathBuf);

impl SmallFs {
    fn mount(at: PathBuf, mib: u64) -> Result<SmallFs> {
        std::fs::create_dir_all(&at)?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(&at)
            .output()
            .context("running mount")?;
        ensure!(
            out.status.success(),
            "mount -t tmpfs failed (this test needs root, as CI has): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Ok(SmallFs(at))
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Sweeps of the file at `db` whose submission has not finished (hidden, `submitting`),
/// read straight from the file (the API never shows them).
fn half_stored(db: &Path) -> Result<i64> {
    let conn = rusqlite::Connection::open(db)?;
    Ok(conn.query_row(
        "SELECT COUNT(*) FROM sweeps WHERE submitting = 1",
        [],
        |r| r.get(0),
    )?)
}

/// Writes zeros into `path` until the filesystem refuses (ENOSPC); returns the bytes written.
fn fill(path: &Path) -> Result<u64> {
    let mut f = std::fs::File::create(path)?;
    let block = vec![0u8; 64 << 10];
    let mut written = 0u64;
    loop {
        match f.write(&block) {
            Ok(0) => break,
            Ok(n) => written += n as u64,
            Err(e) if e.raw_os_error() == Some(28) => break,
            Err(e) => return Err(e.into()),
        }
    }
    // The last partial blocks, byte by byte in small writes, so nothing is left.
    let small = [0u8; 512];
    while let Ok(n) = f.write(&small) {
        if n == 0 {
            break;
        }
        written += n as u64;
    }
    Ok(written)
}

#[test]
fn a_full_disk_mid_sweep_refuses_writes_then_the_sweep_completes_without_a_restart() -> Result<()> {
    let dir = TempDir::new("full-disk");
    let fs = SmallFs::mount(dir.join("fs"), 24)?;
    let db = fs.0.join("db.sqlite");
    let server = Server::start_with_db(&dir, &db, "127.0.0.1:0", &["--lease-s", "30"])?;
    // 4 packings (one per realisation) and 120 uplift tests of a few tens of ms each.
    let mut scene = tiny_scene();
    scene["stop_displacement"] = json!(1.5);
    let v_inf: Vec<f64> = (0..30).map(|i| 0.2 + 0.05 * i as f64).collect();
    let created = server.submit(&json!({"name": "full-disk", "scene": scene,
        "grid": {"v_inf": v_inf}, "realizations": 4}))?;
    let id = created["id"].as_str().context("sweep id")?.to_string();
    let uplifts = created["jobs"].as_i64().context("jobs")?;
    let worker = Worker::start(&dir, &server, "w", 2)?;
    wait_for("the first results", Duration::from_secs(60), || {
        let n = server.sql_i64("SELECT COUNT(*) FROM results").ok()?;
        (n >= 8).then_some(n)
    })?;

    // The disk fills while the worker keeps completing.
    let filler = fs.0.join("filler");
    let filled = fill(&filler)?;
    let full_since = Instant::now();
    // /healthz turns 503 and says why (a probe that passed is reused for 1 s, and commits
    // may still fit in WAL frames already allocated for a moment).
    let health = wait_for(
        "healthz to report the full disk",
        Duration::from_secs(30),
        || {
            let a = server.get("/healthz").ok()?;
            let why = a.body["error"].as_str().unwrap_or("").to_string();
            (a.status == 503 && why.contains("disk is full")).then_some(why)
        },
    )?;
    // Writes are refused with 507 and a clear message; reads keep answering.
    // A commit may still fit in WAL frames that SQLite reuses after a checkpoint, so a small
    // write can pass now and then while the disk is full; submissions are tried until one
    // meets the full disk (any that passed are ordinary sweeps the worker runs).
    let mut tries = 0;
    let message = wait_for(
        "a submission refused with 507",
        Duration::from_secs(30),
        || {
            tries += 1;
            let a = server
                .post(
                    "/api/sweeps",
                    &json!({"name": format!("while-full-{tries}"), "scene": tiny_scene(),
                        "grid": {"v_inf": [0.3, 0.4]}}),
                )
                .ok()?;
            assert!(matches!(a.status, 201 | 507), "{} {}", a.status, a.body);
            (a.status == 507).then(|| a.body["error"].as_str().unwrap_or("").to_string())
        },
    )?;
    assert!(message.contains("disk is full"), "{message}");
    // A big submission into a little space fails part-way (its first chunks may fit), and
    // what it stored is removed, at once or once space returns. Should it fit after all
    // (WAL frames reused), it is cancelled, so that its 10,000 tests do not run.
    let little = std::fs::metadata(&filler)?.len().saturating_sub(512 << 10);
    std::fs::OpenOptions::new()
        .write(true)
        .open(&filler)?
        .set_len(little)?;
    let big = server.post("/api/sweeps", &big_sweep(100, 100))?;
    assert!(
        matches!(big.status, 201 | 507),
        "{} {}",
        big.status,
        big.body
    );
    let hidden_after_big = half_stored(&db)?;
    fill(&fs.0.join("filler-2"))?;
    let read = server.get(&format!("/api/sweeps/{id}"))?;
    assert_eq!(
        read.status, 200,
        "a read while the disk is full: {}",
        read.body
    );
    let listed = server.get("/api/sweeps")?;
    assert_eq!(listed.status, 200, "{}", listed.body);
    // Held full for a few seconds: the job writer, fits refresh and uploads all meet it.
    std::thread::sleep(Duration::from_secs(3));
    let during = server.sql_i64("SELECT COUNT(*) FROM results")?;
    std::fs::remove_file(&filler)?;
    std::fs::remove_file(fs.0.join("filler-2"))?;
    let full_for = full_since.elapsed();

    // Space is back: the sweep completes on the same process.
    let detail = server.wait_sweep(&id, Duration::from_secs(120))?;
    assert_eq!(detail["progress"]["state"], "done", "{detail}");
    assert_eq!(detail["progress"]["uplift"]["done"], uplifts, "{detail}");
    if big.status == 201 {
        let big_id = big.body["id"].as_str().context("big sweep id")?.to_string();
        wait_for("the big sweep cancelled", Duration::from_secs(30), || {
            let a = server
                .post(&format!("/api/sweeps/{big_id}/cancel"), &json!({}))
                .ok()?;
            (a.status == 200 || a.status == 409).then_some(())
        })?;
    }
    wait_for("every sweep to end", Duration::from_secs(120), || {
        let n = server
            .sql_i64("SELECT COUNT(*) FROM sweeps WHERE state = 'active'")
            .ok()?;
        (n == 0).then_some(())
    })?;
    let stats = worker.terminate()?;
    let health_after = server.get("/healthz")?;
    assert_eq!(health_after.status, 200, "{}", health_after.body);
    // The refused submission left nothing behind (removed at once, or retried until it was).
    wait_for("no half-stored sweep", Duration::from_secs(20), || {
        (half_stored(&db).ok()? == 0).then_some(())
    })?;
    // Its jobs too: every job belongs to a sweep, or was cancelled with the one removed.
    assert_eq!(
        server.sql_i64(
            "SELECT COUNT(*) FROM jobs j WHERE j.state != 'cancelled'
               AND NOT EXISTS (SELECT 1 FROM sweep_jobs sj WHERE sj.job_id = j.id)"
        )?,
        0,
        "jobs of a removed submission"
    );
    // Every acknowledged result stored exactly once: the worker's acknowledged jobs are the
    // stored ones, and every uplift test has one result and one `done` event.
    let done = server.sql_i64("SELECT COUNT(*) FROM jobs WHERE state = 'done'")?;
    assert_eq!(stats["jobs"].as_i64(), Some(done), "worker stats {stats}");
    assert_eq!(
        server.sql_i64(&format!(
            "SELECT COUNT(*) FROM runs WHERE sweep_id = '{id}'"
        ))?,
        uplifts,
        "one result per uplift test of the sweep"
    );
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM results")?,
        server.sql_i64("SELECT COUNT(*) FROM jobs WHERE kind = 'uplift' AND state = 'done'")?,
        "one result per finished uplift test"
    );
    assert_eq!(
        server.sql_i64(
            "SELECT COUNT(*) FROM (SELECT job_id FROM job_events WHERE event = 'done'
             GROUP BY job_id HAVING COUNT(*) != 1)"
        )?,
        0,
        "a job with other than one done event"
    );
    // Every uploaded packing is present.
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM packings WHERE data IS NULL OR bytes = 0")?,
        0,
        "a packing without its data"
    );
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM fits WHERE sweep_id = (SELECT id FROM sweeps WHERE name = 'full-disk')")?,
        1,
        "the sweep's fit"
    );
    server.assert_counts_kept()?;
    drop(server);
    let conn = rusqlite::Connection::open(&db)?;
    let check: String = conn.query_row("PRAGMA integrity_check", [], |r| r.get(0))?;
    assert_eq!(check, "ok");
    eprintln!(
        "full disk: {tries} submission(s) until one met the full disk, the big one {}; \
         {filled} bytes of filler, full for {full_for:?}, {during} of {uplifts} \
         results stored before space returned, {hidden_after_big} half-stored sweep(s) right \
         after the big submission; healthz said {health:?}",
        big.status
    );
    Ok(())
}

/// The pid and first line of a second `server` started on `db`, which must exit at once.
fn second_server(db: &Path) -> Result<(Duration, String)> {
    let started = Instant::now();
    let out = Command::new(bin("server"))
        .arg("--db")
        .arg(db)
        .args(["--listen", "127.0.0.1:0"])
        .env_remove("SWEEP_TOKEN")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .context("running a second server")?;
    let took = started.elapsed();
    if out.status.success() {
        bail!("the second server exited 0");
    }
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let lines: Vec<&str> = stderr.lines().collect();
    ensure!(lines.len() == 1, "one line, not {stderr:?}");
    Ok((took, lines[0].to_string()))
}

#[test]
fn a_second_coordinator_on_the_same_file_exits_at_once_even_during_a_big_submission() -> Result<()>
{
    let dir = TempDir::new("second-coordinator");
    let server = Server::start(&dir, &[])?;
    let db = server.db.clone();
    let pid = server.pid().to_string();
    let (took, line) = second_server(&db)?;
    assert!(line.contains(&db.display().to_string()), "{line}");
    assert!(line.contains(&format!("pid {pid}")), "{line}");
    assert!(took < Duration::from_secs(5), "took {took:?}");

    // A 100,000-job submission in flight: a second start must not touch it.
    let (url, body) = (server.url.clone(), big_sweep(1000, 100));
    let submit = std::thread::spawn(move || -> Result<Value> {
        let r = reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(300))
            .build()?
            .post(format!("{url}/api/sweeps"))
            .json(&body)
            .send()?;
        let status = r.status().as_u16();
        let body: Value = r.json()?;
        ensure!(status == 201, "submission: {status} {body}");
        Ok(body)
    });
    wait_for(
        "the submission to be storing",
        Duration::from_secs(60),
        || {
            let conn = rusqlite::Connection::open(&db).ok()?;
            let n: i64 = conn
                .query_row("SELECT COUNT(*) FROM jobs", [], |r| r.get(0))
                .ok()?;
            (n > 1000).then_some(())
        },
    )?;
    let (took_during, line_during) = second_server(&db)?;
    let during = half_stored(&db)?;
    let created = submit
        .join()
        .map_err(|_| anyhow::anyhow!("submit thread"))??;
    assert!(line_during.contains(&format!("pid {pid}")), "{line_during}");
    assert!(took_during < Duration::from_secs(5), "took {took_during:?}");
    assert_eq!(
        during, 1,
        "the second start came while the submission was storing"
    );
    assert_eq!(created["jobs"], 100_000, "{created}");
    let id = created["id"].as_str().context("id")?;
    let d = server.get(&format!("/api/sweeps/{id}"))?;
    assert_eq!(
        d.body["progress"]["uplift"]["waiting"], 100_000,
        "{}",
        d.body
    );
    assert_eq!(
        server.sql_i64("SELECT COUNT(*) FROM jobs WHERE state = 'cancelled'")?,
        0
    );
    server.assert_counts_kept()?;
    eprintln!(
        "second coordinator: refused in {took:?} idle and {took_during:?} mid-submission: {line}"
    );
    Ok(())
}

#[test]
fn twenty_four_concurrent_100000_job_estimates_stay_within_400_mb_and_others_are_answered(
) -> Result<()> {
    let dir = TempDir::new("estimate-flood");
    let server = Server::start(&dir, &[])?;
    let before = server.proc_status_bytes("VmHWM")?;
    let body = Arc::new(serde_json::to_vec(&big_sweep(1000, 100))?);
    let url = server.url.clone();
    let barrier = Arc::new(std::sync::Barrier::new(24));
    let floods: Vec<_> = (0..24)
        .map(|_| {
            let (url, body, barrier) = (url.clone(), body.clone(), barrier.clone());
            std::thread::spawn(move || -> Result<(u16, Option<String>, Value)> {
                let client = reqwest::blocking::Client::builder()
                    .timeout(Duration::from_secs(120))
                    .build()?;
                barrier.wait();
                let r = client
                    .post(format!("{url}/api/sweeps/estimate"))
                    .header("content-type", "application/json")
                    .body(body.as_ref().clone())
                    .send()?;
                let status = r.status().as_u16();
                let retry = r
                    .headers()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok())
                    .map(str::to_string);
                Ok((status, retry, r.json().unwrap_or(Value::Null)))
            })
        })
        .collect();
    // Meanwhile other requests are answered, and quickly.
    let mut slowest = Duration::ZERO;
    for _ in 0..20 {
        let t = Instant::now();
        let a = server.get("/api/sweeps")?;
        assert_eq!(a.status, 200, "{}", a.body);
        let h = server.get("/healthz")?;
        assert_eq!(h.status, 200, "{}", h.body);
        slowest = slowest.max(t.elapsed());
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut answered = 0;
    let mut busy = 0;
    for f in floods {
        let (status, retry, body) = f.join().map_err(|_| anyhow::anyhow!("flood thread"))??;
        match status {
            200 => {
                assert_eq!(body["uplift_tests"], 100_000, "{body}");
                answered += 1;
            }
            429 => {
                assert!(retry.is_some(), "429 without Retry-After");
                busy += 1;
            }
            other => bail!("estimate answered {other}: {body}"),
        }
    }
    let peak = server.proc_status_bytes("VmHWM")?;
    assert!(answered >= 1, "no estimate was answered");
    assert_eq!(answered + busy, 24);
    assert!(
        peak < 400 << 20,
        "peak RSS {} MB (before {} MB)",
        peak >> 20,
        before >> 20
    );
    // Once the flood is over, an estimate is answered again.
    let again = server.post("/api/sweeps/estimate", &big_sweep(1000, 100))?;
    assert_eq!(again.status, 200, "{}", again.body);
    eprintln!(
        "estimate flood: {answered} answered, {busy} refused with 429; peak RSS {} MB \
         (idle {} MB); slowest other request {slowest:?}",
        peak >> 20,
        before >> 20
    );
    Ok(())
}

#[test]
fn a_backup_taken_during_a_stream_of_completions_starts_a_coordinator_with_every_earlier_result(
) -> Result<()> {
    let dir = TempDir::new("backup");
    let server = Server::start(&dir, &[])?;
    let v_inf: Vec<f64> = (0..60).map(|i| 0.2 + 0.05 * i as f64).collect();
    let created = server.submit(&json!({"name": "backup", "scene": tiny_scene(),
        "grid": {"v_inf": v_inf}, "realizations": 4}))?;
    let id = created["id"].as_str().context("id")?.to_string();
    let worker = Worker::start(&dir, &server, "w", 2)?;
    wait_for("a stream of completions", Duration::from_secs(60), || {
        let n = server.sql_i64("SELECT COUNT(*) FROM results").ok()?;
        (n >= 20).then_some(())
    })?;
    // Every result acknowledged so far: a completion is answered after its COMMIT, so what a
    // reader sees now was acknowledged before the backup begins.
    let before: Vec<i64> = {
        let conn = rusqlite::Connection::open(&server.db)?;
        let mut stmt = conn.prepare("SELECT job_id FROM results ORDER BY job_id")?;
        let rows = stmt.query_map([], |r| r.get(0))?;
        rows.collect::<Result<_, _>>()?
    };
    let copy = dir.join("backup.sqlite");
    let out = Command::new(bin("server"))
        .args(["backup", "--db"])
        .arg(&server.db)
        .arg("--to")
        .arg(&copy)
        .output()?;
    ensure!(
        out.status.success(),
        "backup failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let during = server.sql_i64("SELECT COUNT(*) FROM results")?;
    // A second backup onto the same path is refused; the first stays whole.
    let again = Command::new(bin("server"))
        .args(["backup", "--db"])
        .arg(&server.db)
        .arg("--to")
        .arg(&copy)
        .output()?;
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));

    // A coordinator started on the backup (its own file, so its own lock).
    let restored_dir = TempDir::new("restored");
    let restored = Server::start_with_db(&restored_dir, &copy, "127.0.0.1:0", &[])?;
    let rows = restored.sql("SELECT job_id FROM results ORDER BY job_id")?;
    let in_copy: std::collections::HashSet<i64> =
        rows.iter().filter_map(|r| r[0].as_i64()).collect();
    let missing: Vec<&i64> = before.iter().filter(|j| !in_copy.contains(j)).collect();
    assert!(
        missing.is_empty(),
        "results acknowledged before the backup but missing: {missing:?}"
    );
    let d = restored.get(&format!("/api/sweeps/{id}"))?;
    assert_eq!(d.status, 200, "{}", d.body);
    restored.assert_counts_kept()?;
    drop(restored);
    let conn = rusqlite::Connection::open(&copy)?;
    let check: String = conn.query_row("PRAGMA integrity_check", [], |r| r.get(0))?;
    assert_eq!(check, "ok");
    // The live sweep went on meanwhile and finishes.
    let detail = server.wait_sweep(&id, Duration::from_secs(120))?;
    assert_eq!(detail["progress"]["state"], "done", "{detail}");
    worker.terminate()?;
    eprintln!(
        "backup: {line}; {} results acknowledged before it, {} in the copy, {during} on the \
         live file right after",
        before.len(),
        in_copy.len()
    );
    Ok(())
}
