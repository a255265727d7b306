//! `server`: the sweep coordinator (command line, tracing, serve; the rest is the library).
//! The command line is the library's [`server::Config`] plus the binary's own flags.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Parser;
use server::definition::SweepDefinition;

/// Coordinator of uplift-test sweeps: REST API, SQLite store, job leases for pull workers.
#[derive(Parser)]
#[command(
    name = "server",
    version,
    about,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    config: server::Config,
    /// Worker slots to run inside this process (0: none; use `worker` processes).
    #[arg(long, default_value_t = 0)]
    local_workers: usize,
    /// Sweep file(s) to submit at start-up: one definition, or {"sweeps": [...]}.
    #[arg(long)]
    submit: Vec<PathBuf>,
}

/// Commands besides serving (the default).
#[derive(clap::Subcommand)]
enum Command {
    /// Copy a database consistently while a coordinator may be writing to it (SQLite's
    /// VACUUM INTO, checked, then renamed into place); prints one line with its size and
    /// the time taken. Restore: stop the coordinator, replace its file by the copy (removing
    /// the old -wal and -shm), start it again.
    Backup {
        /// The database to copy (the coordinator's --db).
        #[arg(long)]
        db: PathBuf,
        /// Where to write the copy; must not exist.
        #[arg(long)]
        to: PathBuf,
    },
}

fn main() -> ExitCode {
    // The SQL console's child: one statement, then exit (see server::store::console).
    if std::env::args_os().nth(1).as_deref()
        == Some(std::ffi::OsStr::new(server::store::console::CHILD_ARG))
    {
        return server::store::console::child_main();
    }
    let mut cli: Cli = match cli::parse("server") {
        Ok(c) => c,
        Err(code) => return code,
    };
    if let Some(Command::Backup { db, to }) = cli.command.take() {
        return match server::store::backup::backup(&db, &to) {
            Ok(r) => {
                say(format_args!(
                    "backup: {} -> {} ({} bytes, {} finished uplift tests, {:.2} s)",
                    db.display(),
                    r.to.display(),
                    r.bytes,
                    r.results,
                    r.took.as_secs_f64()
                ));
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("server backup: {e}");
                ExitCode::FAILURE
            }
        };
    }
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
    let token = cli.config.token.clone();
    let definitions: Vec<SweepDefinition> = cli
        .submit
        .iter()
        .map(read_sweeps)
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    let running = server::start(cli.config).await?;
    let url = format!("http://{}", running.addr);
    // The first line on stdout is the address: scripts and tests read it.
    say(format_args!("listening on {url}"));
    for def in definitions {
        let name = def.name.clone();
        match server::jobs::submission::submit_sweep(&running.state, def).await {
            Ok(c) => {
                say(format_args!(
                    "submitted sweep {:?}: {} ({} uplift tests, {:.0} core-seconds estimated)",
                    name, c.id, c.jobs, c.estimate.core_seconds
                ));
            }
            Err(e) => bail!("submitting {name:?}: {e}"),
        }
    }
    say(format_args!("page: {url}/"));
    let workers = if cli.local_workers > 0 {
        let mut wc = worker::Config::new(url.clone(), cli.local_workers);
        wc.token = token;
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

/// One line on stdout; a closed stdout (a reader that took the first line and left) is not
/// an error of the server, so unlike `println!` this never panics.
fn say(line: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}").and_then(|_| out.flush());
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
