//! A worker reaches the coordinator through an https reverse proxy: Debian's nginx running
//! the shipped `deploy/nginx/sweep-proxy.conf` (only its port, certificate paths and
//! upstream replaced), with a certificate from a throw-away CA made here with rcgen. With
//! `--ca-file` the worker (rustls) trusts it and runs a sweep to its end; without, it refuses
//! the connection with a certificate error.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, ensure, Context, Result};
use serde_json::json;
use tests::{bin, tiny_scene, wait_for, Server, TempDir};

const NGINX: &str = "/usr/sbin/nginx";

/// The nginx master process; Drop stops it (TERM: fast shutdown, workers too).
struct Nginx(Child);

impl Drop for Nginx {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let start = Instant::now();
        while self.0.try_wait().ok().flatten().is_none() {
            if start.elapsed() > Duration::from_secs(5) {
                let _ = self.0.kill();
                let _ = self.0.wait();
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// PEM of a CA, and of a certificate for localhost and 127.0.0.1 it signed, with its key.
fn certificates() -> Result<(String, String, String)> {
    use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "sweep test CA");
    let ca_key = KeyPair::generate()?;
    let ca = ca_params.self_signed(&ca_key)?;
    let params = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()])?;
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, &ca, &ca_key)?;
    Ok((ca.pem(), cert.pem(), key.serialize_pem()))
}

/// Replaces `from` by `to` in `text`, failing when `from` is not there.
fn replace(text: &str, from: &str, to: &str) -> Result<String> {
    ensure!(
        text.contains(from),
        "deploy/nginx/sweep-proxy.conf no longer has {from:?}"
    );
    Ok(text.replace(from, to))
}

fn start_nginx(dir: &TempDir, backend_port: u16) -> Result<(Nginx, u16, std::path::PathBuf)> {
    if !Path::new(NGINX).exists() {
        bail!("{NGINX} is missing: install it with `apt-get install -y --no-install-recommends nginx` (.ci/run does)");
    }
    let (ca, cert, key) = certificates()?;
    let d = &dir.0;
    let ca_file = d.join("ca.pem");
    std::fs::write(&ca_file, ca)?;
    std::fs::write(d.join("server.pem"), cert)?;
    std::fs::write(d.join("server.key"), key)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let shipped = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/nginx/sweep-proxy.conf"),
    )?;
    let site = replace(
        &shipped,
        "listen 8443 ssl;",
        &format!("listen 127.0.0.1:{port} ssl;"),
    )?;
    let site = replace(
        &site,
        "/etc/sweep/tls/server.pem",
        &d.join("server.pem").display().to_string(),
    )?;
    let site = replace(
        &site,
        "/etc/sweep/tls/server.key",
        &d.join("server.key").display().to_string(),
    )?;
    let site = replace(
        &site,
        "proxy_pass http://127.0.0.1:8080;",
        &format!("proxy_pass http://127.0.0.1:{backend_port};"),
    )?;
    std::fs::write(d.join("site.conf"), site)?;
    let p = |n: &str| d.join(n).display().to_string();
    for t in ["body", "proxy", "fastcgi", "uwsgi", "scgi"] {
        std::fs::create_dir_all(d.join(t))?;
    }
    std::fs::write(
        d.join("nginx.conf"),
        format!(
            "daemon off;\nworker_processes 1;\npid {};\nerror_log {} info;\n\
             events {{ worker_connections 256; }}\n\
             http {{\n  access_log {};\n  client_body_temp_path {};\n  proxy_temp_path {};\n  \
             fastcgi_temp_path {};\n  uwsgi_temp_path {};\n  scgi_temp_path {};\n  include {};\n}}\n",
            p("nginx.pid"),
            p("error.log"),
            p("access.log"),
            p("body"),
            p("proxy"),
            p("fastcgi"),
            p("uwsgi"),
            p("scgi"),
            p("site.conf"),
        ),
    )?;
    let child = Command::new(NGINX)
        .arg("-p")
        .arg(d)
        .arg("-e")
        .arg(d.join("error.log"))
        .arg("-c")
        .arg(d.join("nginx.conf"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(d.join("nginx.err"))?)
        .spawn()
        .context("starting nginx")?;
    let nginx = Nginx(child);
    wait_for("nginx to listen", Duration::from_secs(10), || {
        std::net::TcpStream::connect(("127.0.0.1", port)).ok()
    })
    .with_context(|| std::fs::read_to_string(d.join("error.log")).unwrap_or_default())?;
    Ok((nginx, port, ca_file))
}

#[test]
fn a_worker_runs_a_sweep_through_an_https_proxy_trusting_its_ca_file() -> Result<()> {
    let dir = TempDir::new("tls");
    let token = "tls-s3cret";
    let server = Server::start(&dir, &["--token", token])?;
    let (_nginx, port, ca_file) = start_nginx(&dir, server.port())?;
    let https = format!("https://localhost:{port}");
    let created = server.submit(&json!({"name": "tls", "scene": tiny_scene(),
                                        "grid": {"v_inf": [0.5, 1.0, 1.5, 2.0]}}))?;
    let id = created["id"].as_str().unwrap_or_default().to_string();
    let sbatch = |ca: Option<&Path>| -> Result<std::process::Output> {
        let mut c = Command::new(bin("worker"));
        c.args([
            "sbatch",
            "--server",
            &https,
            "--sweep",
            &id,
            "--worker-bin",
            "/bin/worker",
        ])
        .env("SWEEP_TOKEN", token)
        .env_remove("SLURM_CONF");
        if let Some(ca) = ca {
            c.arg("--ca-file").arg(ca);
        }
        Ok(c.output()?)
    };
    // Without the CA the certificate is refused.
    let out = sbatch(None)?;
    let err = String::from_utf8_lossy(&out.stderr);
    ensure!(!out.status.success(), "{err}");
    ensure!(err.contains("cannot reach the coordinator"), "{err}");
    // With it, the remaining work comes over https and the script names the CA file.
    let out = sbatch(Some(&ca_file))?;
    let script = String::from_utf8_lossy(&out.stdout);
    ensure!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    ensure!(
        script.contains(&format!("--ca-file {}", ca_file.display())),
        "{script}"
    );
    ensure!(
        script.contains("Work left: 5 jobs (1 packings)"),
        "{script}"
    );
    // A worker does the sweep through the proxy: claims, packing upload, results.
    let log = dir.join("worker-tls.log");
    let mut worker = Command::new(bin("worker"))
        .args([
            "--server",
            &https,
            "--threads",
            "1",
            "--exit-when-idle",
            "2",
        ])
        .arg("--ca-file")
        .arg(&ca_file)
        .env("SWEEP_TOKEN", token)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log)?)
        .spawn()?;
    let detail = server.wait_sweep(&id, Duration::from_secs(60));
    let exit = wait_for("the worker to exit idle", Duration::from_secs(30), || {
        worker.try_wait().ok().flatten()
    });
    if exit.is_err() {
        let _ = worker.kill();
        let _ = worker.wait();
    }
    let detail = detail.with_context(|| std::fs::read_to_string(&log).unwrap_or_default())?;
    ensure!(detail["progress"]["uplift"]["done"] == 4, "{detail}");
    ensure!(exit?.success(), "{}", std::fs::read_to_string(&log)?);
    let access = std::fs::read_to_string(dir.join("access.log"))?;
    for path in ["POST /api/jobs/claim", "PUT /api/packings/", "/complete"] {
        ensure!(
            access.contains(path),
            "no {path} through the proxy:\n{access}"
        );
    }
    Ok(())
}
