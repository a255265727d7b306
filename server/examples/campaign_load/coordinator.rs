//! The coordinator under test (the real `server` binary on a temp SQLite file, with a
//! token) and what the parts measure it with: its CPU time and peak RSS from `/proc`, an
//! HTTP client, latency summaries.

use super::*;

/// The `server` or `worker` binary: `CAMPAIGN_SERVER` / `CAMPAIGN_WORKER` when set (to run a
/// part against another build, side by side), else the one next to this example.
pub(crate) fn bin(name: &str) -> Result<PathBuf> {
    if let Some(p) = std::env::var_os(format!("CAMPAIGN_{}", name.to_uppercase())) {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe()?;
    // target/release/examples/campaign_load
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .context("target folder")?;
    let path = dir.join(name);
    ensure!(
        path.exists(),
        "{} is missing: cargo build --release -p server -p worker",
        path.display()
    );
    Ok(path)
}

/// A `server` process on a temp file.
pub(crate) struct Coordinator {
    pub(crate) child: Child,
    pub(crate) url: String,
    pub(crate) dir: PathBuf,
    pub(crate) args: Vec<String>,
}

impl Coordinator {
    pub(crate) fn start(dir: &Path, listen: &str, args: &[&str]) -> Result<Coordinator> {
        std::fs::create_dir_all(dir)?;
        let db = dir.join("db.sqlite");
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join("server.log"))?;
        let mut child = Command::new(bin("server")?)
            .arg("--db")
            .arg(&db)
            .args(["--listen", listen, "--token", TOKEN])
            .args(args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()?;
        let stdout = child.stdout.take().context("stdout")?;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            let mut sent = false;
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if !sent {
                    if let Some(url) = line.strip_prefix("listening on ") {
                        let _ = tx.send(url.trim().to_string());
                        sent = true;
                    }
                }
            }
        });
        let url = rx
            .recv_timeout(Duration::from_secs(60))
            .context("the server printed no address")?;
        Ok(Coordinator {
            child,
            url,
            dir: dir.to_path_buf(),
            args: args.iter().map(|a| a.to_string()).collect(),
        })
    }
    pub(crate) fn port(&self) -> String {
        self.url.rsplit(':').next().unwrap_or("0").to_string()
    }
    pub(crate) fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    /// kill -9, then (after `down`) a new process on the same port and file.
    pub(crate) fn restart(&mut self, down: Duration) -> Result<()> {
        self.kill9();
        std::thread::sleep(down);
        let args: Vec<&str> = self.args.iter().map(String::as_str).collect();
        let listen = format!("127.0.0.1:{}", self.port());
        *self = Coordinator::start(&self.dir, &listen, &args)?;
        Ok(())
    }
    /// CPU time the coordinator process has used so far, user and system [s].
    pub(crate) fn cpu_s(&self) -> f64 {
        cpu_seconds(&format!("/proc/{}/stat", self.child.id()))
    }
    /// Peak resident memory [MB].
    pub(crate) fn peak_rss_mb(&self) -> f64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .unwrap_or_default();
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    }
}

impl Drop for Coordinator {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// CPU time (utime + stime) of the process whose `/proc/PID/stat` is `stat` [s]; NaN when
/// it cannot be read.
pub(crate) fn cpu_seconds(stat: &str) -> f64 {
    // Clock ticks per second: 100 on every Linux this runs on (USER_HZ).
    const TICKS_PER_S: f64 = 100.0;
    let text = std::fs::read_to_string(stat).unwrap_or_default();
    // The fields after the command name, which is in parentheses and may hold spaces.
    let fields: Vec<&str> = text
        .rsplit_once(')')
        .map_or(vec![], |(_, rest)| rest.split_whitespace().collect());
    // utime and stime are fields 14 and 15 of stat(5): 12 and 13 after the name.
    match (fields.get(11), fields.get(12)) {
        (Some(u), Some(s)) => match (u.parse::<f64>(), s.parse::<f64>()) {
            (Ok(u), Ok(s)) => (u + s) / TICKS_PER_S,
            _ => f64::NAN,
        },
        _ => f64::NAN,
    }
}

pub(crate) fn client() -> Result<reqwest::Client> {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(
        reqwest::header::AUTHORIZATION,
        format!("Bearer {TOKEN}").parse()?,
    );
    Ok(reqwest::Client::builder()
        .default_headers(headers)
        .tcp_nodelay(true)
        .timeout(Duration::from_secs(600))
        .build()?)
}

/// p50, p99, max of latencies [ms].
pub(crate) fn summary(mut xs: Vec<f64>) -> Value {
    if xs.is_empty() {
        return json!(null);
    }
    xs.sort_by(f64::total_cmp);
    let at = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize];
    json!({"n": xs.len(), "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": xs[xs.len() - 1]})
}
