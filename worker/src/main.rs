//! `worker --server URL [--slots N] [--token T]`: a pull worker for the sweep coordinator.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;

/// Pull worker: claims uplift-sweep jobs from the coordinator and runs them with dem.
#[derive(Parser)]
#[command(name = "worker", version, about)]
struct Cli {
    /// Base URL of the coordinator, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// Jobs run at once; the cores are shared among them.
    #[arg(long, default_value_t = 1)]
    slots: usize,
    /// Bearer token of the coordinator (or set SWEEP_TOKEN).
    #[arg(long, env = "SWEEP_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Rayon threads per slot (default: cores / slots).
    #[arg(long)]
    threads: Option<usize>,
    /// Name reported to the coordinator (default: host-pid).
    #[arg(long)]
    name: Option<String>,
    /// After SIGTERM, how long running jobs may finish before being handed back [s].
    #[arg(long, default_value_t = 60.0)]
    grace_s: f64,
}

fn main() -> ExitCode {
    let cli: Cli = match cli::parse("worker") {
        Ok(c) => c,
        Err(code) => return code,
    };
    if !cli.server.starts_with("http://") {
        // The HTTP client is built without TLS: an https:// URL would fail at every call.
        eprintln!(
            "worker: --server must be an http:// URL (TLS is not supported; put a TLS proxy in front), got {:?}",
            cli.server
        );
        return ExitCode::from(2);
    }
    if !(cli.grace_s.is_finite() && cli.grace_s >= 0.0) {
        eprintln!("worker: --grace-s must be a number of seconds >= 0");
        return ExitCode::from(2);
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let mut config = worker::Config::new(cli.server, cli.slots);
    if let Some(t) = cli.threads {
        config.threads_per_slot = t.max(1);
    }
    if let Some(n) = cli.name {
        config.name = n;
    }
    config.token = cli.token;
    config.grace = Duration::from_secs_f64(cli.grace_s);
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("worker: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let outcome = runtime.block_on(worker::run(config, stop_signal()));
    match outcome {
        Ok(stats) => {
            println!("{}", serde_json::to_string(&stats).unwrap_or_default());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("worker: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Resolves on the first SIGTERM or SIGINT. A second one ends the process at once.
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
    tokio::spawn(async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = int.recv() => {}
        }
        eprintln!("worker: second signal, exiting now");
        std::process::exit(130);
    });
}
