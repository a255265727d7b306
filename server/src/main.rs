//! `server`: the sweep coordinator (config, tracing, database, serve; the rest is the library).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Parser;
use server::sweep::SweepDefinition;

/// Coordinator of uplift-test sweeps: REST API, SQLite store, job leases for pull workers.
#[derive(Parser)]
#[command(name = "server", version, about)]
struct Cli {
    /// SQLite database file (created, with its folder, if missing).
    #[arg(long, default_value = "data/sweeps.sqlite")]
    db: PathBuf,
    /// Address to listen on (port 0: any free port; the actual address is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// Worker slots to run inside this process (0: none; use `worker` processes).
    #[arg(long, default_value_t = 0)]
    local_workers: usize,
    /// Bearer token required by writes and worker endpoints (or set SWEEP_TOKEN). Required
    /// to listen on a non-loopback address.
    #[arg(long, env = "SWEEP_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Lease length of a claimed job [s].
    #[arg(long, default_value_t = 30.0)]
    lease_s: f64,
    /// Claims after which a failure or an expired lease is final.
    #[arg(long, default_value_t = 3)]
    max_attempts: i64,
    /// Most uplift tests one sweep may expand to.
    #[arg(long, default_value_t = 100_000)]
    max_jobs: u64,
    /// Rate used for core-second estimates (a `dem bench --threads 1` figure).
    #[arg(long, default_value_t = server::DEFAULT_GRAIN_STEPS_PER_CORE_SECOND)]
    grain_steps_per_core_second: f64,
    /// Time limit of one /api/sql statement [s].
    #[arg(long, default_value_t = 2.0)]
    sql_time_limit_s: f64,
    /// Sweep file(s) to submit at start-up: one definition, or {"sweeps": [...]}.
    #[arg(long)]
    submit: Vec<PathBuf>,
}

fn main() -> ExitCode {
    let cli: Cli = match cli::parse("server") {
        Ok(c) => c,
        Err(code) => return code,
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("server: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(serve(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("server: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn seconds(name: &str, v: f64) -> Result<Duration> {
    if !(v.is_finite() && v > 0.0) {
        bail!("--{name} must be a positive number of seconds, got {v}");
    }
    Ok(Duration::from_secs_f64(v))
}

fn read_sweeps(path: &PathBuf) -> Result<Vec<SweepDefinition>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let list = match value.get("sweeps") {
        Some(list) => list.clone(),
        None => serde_json::Value::Array(vec![value]),
    };
    serde_json::from_value(list)
        .with_context(|| format!("{}: not sweep definitions", path.display()))
}

async fn serve(cli: Cli) -> Result<()> {
    if cli.token.as_deref() == Some("") {
        bail!("--token must not be empty");
    }
    if !(cli.grain_steps_per_core_second.is_finite() && cli.grain_steps_per_core_second > 0.0) {
        bail!("--grain-steps-per-core-second must be positive");
    }
    if cli.max_attempts < 1 {
        bail!("--max-attempts must be at least 1");
    }
    let config = server::Config {
        db: cli.db,
        listen: cli.listen,
        token: cli.token.clone(),
        lease: seconds("lease-s", cli.lease_s)?,
        max_attempts: cli.max_attempts,
        max_jobs: cli.max_jobs,
        grain_steps_per_core_second: cli.grain_steps_per_core_second,
        sql_time_limit: seconds("sql-time-limit-s", cli.sql_time_limit_s)?,
        ..server::Config::default()
    };
    let definitions: Vec<SweepDefinition> = cli
        .submit
        .iter()
        .map(read_sweeps)
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    let running = server::start(config).await?;
    let url = format!("http://{}", running.addr);
    // The first line on stdout is the address: scripts and tests read it.
    println!("listening on {url}");
    for def in definitions {
        let name = def.name.clone();
        match server::routes::sweeps::submit(&running.state, def).await {
            Ok(c) => {
                println!(
                    "submitted sweep {:?}: {} ({} uplift tests, {:.0} core-seconds estimated)",
                    name, c.id, c.jobs, c.estimate.core_seconds
                );
            }
            Err(e) => bail!("submitting {name:?}: {e}"),
        }
    }
    println!("page: {url}/");
    let workers = if cli.local_workers > 0 {
        let mut wc = worker::Config::new(url.clone(), cli.local_workers);
        wc.token = cli.token;
        wc.name = format!("local-{}", std::process::id());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let handle = tokio::spawn(worker::run(wc, async move {
            let _ = rx.await;
        }));
        Some((tx, handle))
    } else {
        None
    };
    stop_signal().await;
    tracing::info!("shutting down");
    if let Some((tx, handle)) = workers {
        let _ = tx.send(());
        match handle.await {
            Ok(Ok(stats)) => tracing::info!(
                jobs = stats.jobs,
                overhead_pct = 100.0 * stats.overhead,
                "local workers stopped"
            ),
            Ok(Err(e)) => tracing::error!(error = %e, "local workers"),
            Err(e) => tracing::error!(error = %e, "local workers"),
        }
    }
    running.shutdown();
    running
        .task
        .await
        .context("server task")?
        .context("serving")?;
    Ok(())
}

/// Resolves on SIGTERM or SIGINT.
async fn stop_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    let (Ok(mut term), Ok(mut int)) = (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) else {
        std::future::pending::<()>().await;
        return;
    };
    tokio::select! {
        _ = term.recv() => {}
        _ = int.recv() => {}
    }
}
