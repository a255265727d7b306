//! Helpers of the end-to-end tests: start the real `server` and `worker` binaries on
//! loopback with a temporary SQLite file, talk to them over HTTP, poll with timeouts.
//!
//! The binaries are the ones cargo builds next to this test (`target/<profile>/server` and
//! `worker`); `cargo test --workspace` builds them because the server and worker crates have
//! integration tests of their own.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

pub mod browser;
pub mod slurm;

use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Value};

/// A tiny scene: about 120 grains, a few milliseconds per uplift test.
pub fn tiny_scene() -> Value {
    json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
           "stop_displacement": 0.5, "youngs_modulus": 1000})
}

/// A sweep of `a` x `b` tiny uplift tests (one packing), in a small body: v_inf and tau
/// vary over `a` and `b` values.
pub fn big_sweep(a: usize, b: usize) -> Value {
    let v_inf: Vec<f64> = (0..a).map(|i| 0.5 + i as f64 * 1e-3).collect();
    let tau: Vec<f64> = (0..b).map(|j| 0.1 + j as f64 * 1e-2).collect();
    json!({"name": "campaign", "scene": tiny_scene(), "grid": {"v_inf": v_inf, "tau": tau}})
}

/// A small scene whose uplift test takes about a second on one core (for tests that must
/// catch a job while it runs).
pub fn slow_scene() -> Value {
    json!({"plate_width": 4, "depth_ratio": 1, "width_ratio": 3,
           "youngs_modulus": 10000, "stop_displacement": 4})
}

/// The folder of the workspace's built binaries (`target/<profile>`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile> folder")
        .to_path_buf()
}

/// Path of a workspace binary, which must have been built.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --release -p server -p worker` (cargo test --workspace builds it)",
        path.display()
    );
    path
}

/// A temporary folder, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A fresh folder under the system temp dir.
    pub fn new(tag: &str) -> TempDir {
        static N: AtomicU64 = AtomicU64::new(0);
        let path = std::env::temp_dir().join(format!(
            "sweep-e2e-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("create temp dir");
        TempDir(path)
    }
    /// A path inside.
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Polls `f` every 20 ms until it returns Some, or fails after `timeout`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Result<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Ok(v);
        }
        if start.elapsed() > timeout {
            bail!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A field of /proc/PID/status (`VmHWM`, `VmRSS`, given in kB there) in bytes.
pub fn proc_status_bytes(pid: u32, field: &str) -> Result<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let line = text
        .lines()
        .find(|l| l.starts_with(&format!("{field}:")))
        .ok_or_else(|| anyhow!("no {field} in /proc/{pid}/status"))?;
    let kb: u64 = line
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| anyhow!("bad line {line:?}"))?;
    Ok(kb * 1024)
}

/// A running `server` process.
pub struct Server {
    child: Child,
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// The SQLite file.
    pub db: PathBuf,
    /// Bearer token used by the helpers (when the server has one).
    pub token: Option<String>,
    /// The server's log (stderr).
    pub log: PathBuf,
    http: reqwest::blocking::Client,
}

/// An HTTP answer: status and JSON body (Null when not JSON).
#[derive(Debug)]
pub struct Answer {
    pub status: u16,
    pub body: Value,
}

impl Answer {
    /// The `field` of an error body.
    pub fn field(&self) -> &str {
        self.body["field"].as_str().unwrap_or("")
    }
}

fn read_url(stdout: ChildStdout) -> Result<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut sent = false;
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if !sent {
                if let Some(url) = line.strip_prefix("listening on ") {
                    let _ = tx.send(url.trim().to_string());
                    sent = true;
                }
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(20))
        .map_err(|_| anyhow!("the server printed no address within 20 s"))
}

impl Server {
    /// Starts `server --db DIR/db.sqlite --listen 127.0.0.1:0 ARGS...`.
    pub fn start(dir: &TempDir, args: &[&str]) -> Result<Server> {
        Server::start_on(dir, "127.0.0.1:0", args)
    }

    /// Starts the server on a given address (to restart on the same port).
    pub fn start_on(dir: &TempDir, listen: &str, args: &[&str]) -> Result<Server> {
        Server::start_with_db(dir, &dir.join("db.sqlite"), listen, args)
    }

    /// Starts the server on the SQLite file `db` (anywhere; its log stays in `dir`).
    pub fn start_with_db(dir: &TempDir, db: &Path, listen: &str, args: &[&str]) -> Result<Server> {
        Server::start_exe(&bin("server"), dir, db, listen, args)
    }

    /// Starts the server binary `exe` (another build than this test's) on the SQLite file
    /// `db`.
    pub fn start_exe(
        exe: &Path,
        dir: &TempDir,
        db: &Path,
        listen: &str,
        args: &[&str],
    ) -> Result<Server> {
        let db = db.to_path_buf();
        let log = dir.join(&format!("server-{}.log", listen.replace([':', '.'], "_")));
        let log_file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)?;
        let mut child = Command::new(exe)
            .arg("--db")
            .arg(&db)
            .args(["--listen", listen])
            .args(args)
            .env_remove("SWEEP_TOKEN")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log_file)
            .spawn()
            .context("spawning server")?;
        let stdout = child.stdout.take().context("server stdout")?;
        let url = match read_url(stdout) {
            Ok(u) => u,
            Err(e) => {
                let _ = child.kill();
                let text = std::fs::read_to_string(&log).unwrap_or_default();
                bail!("{e}; server log:\n{text}");
            }
        };
        let token = args
            .iter()
            .position(|a| *a == "--token")
            .and_then(|i| args.get(i + 1))
            .map(|t| t.to_string());
        Ok(Server {
            child,
            url,
            db,
            token,
            log,
            http: reqwest::blocking::Client::builder()
                .timeout(Duration::from_secs(30))
                .build()?,
        })
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// A field of /proc/PID/status in bytes (`VmHWM`: peak resident set; `VmRSS`: now).
    pub fn proc_status_bytes(&self, field: &str) -> Result<u64> {
        proc_status_bytes(self.child.id(), field)
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.url
            .rsplit(':')
            .next()
            .and_then(|p| p.parse().ok())
            .unwrap_or(0)
    }

    fn answer(resp: reqwest::blocking::Response) -> Result<Answer> {
        let status = resp.status().as_u16();
        let text = resp.text()?;
        let body = serde_json::from_str(&text).unwrap_or(Value::Null);
        Ok(Answer { status, body })
    }

    fn authed(&self, req: reqwest::blocking::RequestBuilder) -> reqwest::blocking::RequestBuilder {
        match &self.token {
            Some(t) => req.bearer_auth(t),
            None => req,
        }
    }

    /// GET a path.
    pub fn get(&self, path: &str) -> Result<Answer> {
        Server::answer(
            self.authed(self.http.get(format!("{}{path}", self.url)))
                .send()?,
        )
    }

    /// POST JSON to a path (with the token when there is one).
    pub fn post(&self, path: &str, body: &Value) -> Result<Answer> {
        Server::answer(
            self.authed(self.http.post(format!("{}{path}", self.url)))
                .json(body)
                .send()?,
        )
    }

    /// POST raw bytes with a content type (with the token when there is one).
    pub fn post_raw(&self, path: &str, content_type: &str, body: Vec<u8>) -> Result<Answer> {
        Server::answer(
            self.authed(self.http.post(format!("{}{path}", self.url)))
                .header("content-type", content_type)
                .body(body)
                .send()?,
        )
    }

    /// PUT raw bytes (with the token when there is one).
    pub fn put_bytes(&self, path: &str, body: Vec<u8>) -> Result<Answer> {
        Server::answer(
            self.authed(self.http.put(format!("{}{path}", self.url)))
                .header("content-type", "application/octet-stream")
                .body(body)
                .send()?,
        )
    }

    /// A request without any token (for the auth tests).
    pub fn client(&self) -> &reqwest::blocking::Client {
        &self.http
    }

    /// The text of `GET /api/sweeps/{id}/runs.csv`.
    pub fn runs_csv(&self, id: &str) -> Result<String> {
        Ok(self
            .authed(
                self.http
                    .get(format!("{}/api/sweeps/{id}/runs.csv", self.url)),
            )
            .send()?
            .text()?)
    }

    /// Submits a sweep; fails unless 201. Returns the answer body.
    pub fn submit(&self, def: &Value) -> Result<Value> {
        let a = self.post("/api/sweeps", def)?;
        if a.status != 201 {
            bail!("submission failed: {} {}", a.status, a.body);
        }
        Ok(a.body)
    }

    /// Runs a query over `/api/sql` and returns its rows.
    pub fn sql(&self, sql: &str) -> Result<Vec<Vec<Value>>> {
        let a = self.post("/api/sql", &json!({ "sql": sql }))?;
        if a.status != 200 {
            bail!("sql {sql:?}: {} {}", a.status, a.body);
        }
        Ok(serde_json::from_value(a.body["rows"].clone())?)
    }

    /// Checks the kept progress counts (`sweep_counts`, kept by triggers and by the job
    /// writer as jobs change state) against a count over the jobs themselves: per sweep,
    /// kind and state the same number of jobs and expirations, and the same estimated
    /// grain-steps (all and not reused) to 1e-9 relative (the sums run in another order).
    pub fn assert_counts_kept(&self) -> Result<()> {
        let kept = self.sql(
            "SELECT sweep_id, kind, state, n, grain_steps, new_grain_steps, expirations
             FROM sweep_counts WHERE n != 0 ORDER BY 1, 2, 3",
        )?;
        let counted = self.sql(
            "SELECT sj.sweep_id, j.kind, j.state, COUNT(*), TOTAL(j.est_grain_steps),
                    TOTAL(CASE WHEN sj.reused THEN 0.0 ELSE j.est_grain_steps END),
                    SUM(j.expirations)
             FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
             GROUP BY 1, 2, 3 ORDER BY 1, 2, 3",
        )?;
        let close = |a: &Value, b: &Value| match (a.as_f64(), b.as_f64()) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0),
            _ => a == b,
        };
        let same = kept.len() == counted.len()
            && kept
                .iter()
                .zip(&counted)
                .all(|(k, c)| k.len() == c.len() && k.iter().zip(c).all(|(a, b)| close(a, b)));
        if !same {
            bail!("sweep_counts drifted from the jobs:\nkept    {kept:?}\ncounted {counted:?}");
        }
        Ok(())
    }

    /// The single integer answered by a query.
    pub fn sql_i64(&self, sql: &str) -> Result<i64> {
        self.sql(sql)?
            .first()
            .and_then(|r| r.first())
            .and_then(Value::as_i64)
            .ok_or_else(|| anyhow!("{sql:?} gave no integer"))
    }

    /// Waits until the sweep is no longer active; returns its detail.
    pub fn wait_sweep(&self, id: &str, timeout: Duration) -> Result<Value> {
        wait_for(&format!("sweep {id} to end"), timeout, || {
            let a = self.get(&format!("/api/sweeps/{id}")).ok()?;
            let ended = a.status == 200 && a.body["progress"]["state"] != "active";
            ended.then_some(a.body)
        })
        .with_context(|| self.log_tail())
    }

    /// The last lines of the server log, for failure messages.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        format!(
            "server log tail:\n{}",
            lines[lines.len().saturating_sub(30)..].join("\n")
        )
    }

    /// kill -9.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM; waits up to `timeout` for the exit and returns how long it took.
    pub fn terminate(&mut self, timeout: Duration) -> Result<Duration> {
        let t = Instant::now();
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()?;
        if !status.success() {
            bail!("kill -TERM failed");
        }
        wait_for("the server to exit", timeout, || {
            self.child.try_wait().ok().flatten()
        })?;
        Ok(t.elapsed())
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// A running `worker` process.
pub struct Worker {
    child: Child,
    /// Its log (stderr).
    pub log: PathBuf,
}

impl Worker {
    /// Starts `worker --server URL --slots N --threads 1 --name NAME [--token T]`.
    pub fn start(dir: &TempDir, server: &Server, name: &str, slots: usize) -> Result<Worker> {
        let slots = slots.to_string();
        Worker::start_args(dir, server, name, &["--slots", &slots, "--threads", "1"])
    }

    /// Starts `worker --server URL ARGS --name NAME [--token T]`.
    pub fn start_args(dir: &TempDir, server: &Server, name: &str, args: &[&str]) -> Result<Worker> {
        Worker::start_exe(&bin("worker"), dir, server, name, args)
    }

    /// Starts the worker binary `exe` (another build than this test's) with `ARGS`.
    pub fn start_exe(
        exe: &Path,
        dir: &TempDir,
        server: &Server,
        name: &str,
        args: &[&str],
    ) -> Result<Worker> {
        let log = dir.join(&format!("worker-{name}.log"));
        let mut cmd = Command::new(exe);
        cmd.args(["--server", &server.url])
            .args(args)
            .args(["--name", name, "--grace-s", "20"])
            .env_remove("SWEEP_TOKEN")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log)?);
        if let Some(t) = &server.token {
            cmd.args(["--token", t]);
        }
        let child = cmd.spawn().context("spawning worker")?;
        Ok(Worker { child, log })
    }

    /// kill -9.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then waits for the exit; returns the stats line it printed.
    pub fn terminate(mut self) -> Result<Value> {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()?;
        if !status.success() {
            bail!("kill -TERM failed");
        }
        let pid = self.child.id();
        let exit = wait_for(
            &format!("worker {pid} to exit"),
            Duration::from_secs(30),
            || self.child.try_wait().ok().flatten(),
        )?;
        let mut out = String::new();
        if let Some(mut s) = self.child.stdout.take() {
            std::io::Read::read_to_string(&mut s, &mut out)?;
        }
        if !exit.success() {
            bail!("worker exited with {exit}");
        }
        Ok(serde_json::from_str(out.trim())?)
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.kill9();
    }
}
