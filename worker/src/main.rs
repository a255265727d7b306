//! `worker --server URL [--slots N] [--token T]`: a pull worker for the sweep coordinator.
//! `worker sbatch --server URL --sweep ID [--submit]`: the Slurm job array of workers for a
//! sweep's remaining work.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use clap::{Args, Parser, Subcommand};
use worker::sbatch::{self, PlanError};
use worker::{http, slurm, submit};

/// Pull worker: claims uplift-sweep jobs from the coordinator and runs them with dem.
#[derive(Parser)]
#[command(
    name = "worker",
    version,
    about,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Print (or with --submit, submit) an sbatch job array of workers sized to a sweep's
    /// remaining work. The token never goes into the script or on a command line.
    Sbatch(Box<SbatchArgs>),
}

#[derive(Args)]
struct RunArgs {
    /// Base URL of the coordinator, e.g. http://127.0.0.1:8080 or https://login1:8443.
    #[arg(long, required = true)]
    server: Option<String>,
    /// Jobs run at once; they share the cores (default: the cores, or 1 with --threads).
    #[arg(long)]
    slots: Option<usize>,
    /// Cores the worker uses (default: all this process may use; with --threads, slots x
    /// threads).
    #[arg(long)]
    cores: Option<usize>,
    /// Bearer token of the coordinator (or set SWEEP_TOKEN; a command line shows in `ps`,
    /// prefer the variable or --token-file).
    #[arg(long, env = "SWEEP_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// File holding the token, readable only by its owner (chmod 600); wins over --token.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// PEM file of CA certificates to trust besides the system's (an https proxy's own CA).
    #[arg(long)]
    ca_file: Option<PathBuf>,
    /// Threads per job, fixed. Default: chosen per job by its grain count, as measured on a
    /// 2-core machine (docs/performance.md, "Threads per slot"): one thread per 20,000
    /// grains, at least 1, at most --cores. Up to 22,000 grains two tests side by side, one
    /// core each, finish 1.16-1.69x the tests per hour of one after the other on both cores;
    /// they break even near 40,000. A job holds one core per thread and waits for them.
    #[arg(long)]
    threads: Option<usize>,
    /// Name reported to the coordinator (default: host-pid, or host-slurm-JOB_TASK in a
    /// Slurm allocation).
    #[arg(long)]
    name: Option<String>,
    /// Once draining, how long running jobs may finish before being handed back [s]; a job
    /// projected to need longer is handed back at once.
    #[arg(long, default_value_t = 60.0)]
    grace_s: f64,
    /// Exit (status 0) after this many seconds without a job, e.g. to free an allocation.
    #[arg(long, value_name = "SECONDS")]
    exit_when_idle: Option<f64>,
    /// When this worker must be gone: Unix time [s], or +SECONDS from now. Default in Slurm:
    /// the allocation's end (SLURM_JOB_END_TIME, else squeue/scontrol). Jobs are claimed only
    /// if their estimate fits before the deadline less --drain-before.
    #[arg(long)]
    deadline: Option<String>,
    /// Stop claiming and drain this many seconds before the deadline.
    #[arg(long, default_value_t = 0.0, value_name = "SECONDS")]
    drain_before: f64,
    /// Speed of one slot for deadline-aware claims [estimated grain-steps/s] (default:
    /// measured from finished jobs; the coordinator's one-core rate before the first).
    #[arg(long)]
    rate: Option<f64>,
}

#[derive(Args)]
struct SbatchArgs {
    /// Base URL of the coordinator as the compute nodes reach it.
    #[arg(long)]
    server: String,
    /// Sweep id.
    #[arg(long)]
    sweep: String,
    /// Submit the script (written to --script) instead of printing it.
    #[arg(long)]
    submit: bool,
    /// Where --submit writes the script (default: ./JOB_NAME.sbatch).
    #[arg(long)]
    script: Option<PathBuf>,
    /// Worker slots per task.
    #[arg(long, default_value_t = 1)]
    slots: usize,
    /// Rayon threads per slot (cpus per task = slots x threads).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Number of array tasks (default: from the remaining jobs, see --max-tasks and --time).
    #[arg(long)]
    tasks: Option<u64>,
    /// At most this many tasks in all (sites ask for at most about 1,000 queued jobs).
    #[arg(long, default_value_t = 1000)]
    max_tasks: u64,
    /// Without --tasks and --time: aim at this much work per slot [s] (a task should be
    /// worth its wait in the queue).
    #[arg(long, default_value_t = 600.0, value_name = "SECONDS")]
    work_per_slot: f64,
    /// Time limit per task, in Slurm's format (MM, HH:MM:SS, D-HH:MM...); default from the
    /// estimate with --time-margin.
    #[arg(long)]
    time: Option<String>,
    /// Factor on the estimate for the time limit and the idle time.
    #[arg(long, default_value_t = 2.0)]
    time_margin: f64,
    /// Slurm partition.
    #[arg(long)]
    partition: Option<String>,
    /// Slurm account.
    #[arg(long)]
    account: Option<String>,
    /// An extra sbatch option, written as `#SBATCH OPT` (repeatable), e.g. --qos=short.
    #[arg(long = "sbatch-option", value_name = "OPT", allow_hyphen_values = true)]
    sbatch_options: Vec<String>,
    /// At most K tasks running at once (the array's %K, shared among split arrays).
    #[arg(long, value_name = "K")]
    throttle: Option<u64>,
    /// At most this many tasks per array (default: the site's MaxArraySize from
    /// `scontrol show config`, else 1001).
    #[arg(long)]
    max_array: Option<u64>,
    /// Slurm sends TERM this long before the limit and the worker drains then [s].
    #[arg(long, default_value_t = 60)]
    signal_s: u64,
    /// How long a running job may finish once a task drains [s] (default: signal-s - 15).
    #[arg(long)]
    grace_s: Option<u64>,
    /// A task exits after this long without a job [s] (default: the largest job's time
    /// with the margin, 30 to 600).
    #[arg(long)]
    idle_s: Option<u64>,
    /// Token file the tasks read (chmod 600); default: SWEEP_TOKEN from the environment
    /// sbatch passes on.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// CA file the tasks trust (and this command, to reach an https coordinator).
    #[arg(long)]
    ca_file: Option<PathBuf>,
    /// The worker binary the tasks run (default: this one).
    #[arg(long)]
    worker_bin: Option<PathBuf>,
    /// Slurm job name (default: sweep-ID8).
    #[arg(long)]
    job_name: Option<String>,
    /// Slurm output file pattern (default: JOB_NAME-%A_%a.out).
    #[arg(long)]
    output: Option<String>,
}

fn main() -> ExitCode {
    let cli: Cli = match cli::parse("worker") {
        Ok(c) => c,
        Err(code) => return code,
    };
    match cli.command {
        Some(Command::Sbatch(args)) => sbatch_main(*args),
        None => run_main(cli.run),
    }
}

fn runtime() -> Result<tokio::runtime::Runtime, ExitCode> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| {
            eprintln!("worker: cannot start the runtime: {e}");
            ExitCode::FAILURE
        })
}

fn usage(line: impl std::fmt::Display) -> ExitCode {
    eprintln!("worker: {line}");
    ExitCode::from(2)
}

/// `--deadline`: Unix seconds, or +SECONDS from now.
fn parse_deadline(text: &str) -> Result<Instant, String> {
    let bad = || format!("--deadline must be Unix seconds or +SECONDS, got {text:?}");
    let now = Instant::now();
    if let Some(rel) = text.strip_prefix('+') {
        let secs: f64 = rel.parse().map_err(|_| bad())?;
        if !(secs.is_finite() && (0.0..1e9).contains(&secs)) {
            return Err(bad());
        }
        return Ok(now + Duration::from_secs_f64(secs));
    }
    let at: f64 = text.parse().map_err(|_| bad())?;
    let unix_now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    if !(at.is_finite() && at > 0.0 && at - unix_now < 1e9) {
        return Err(bad());
    }
    Ok(now + Duration::from_secs_f64((at - unix_now).max(0.0)))
}

fn seconds(flag: &str, v: f64) -> Result<Duration, String> {
    if v.is_finite() && (0.0..1e9).contains(&v) {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(format!("{flag} must be a number of seconds >= 0"))
    }
}

fn run_main(cli: RunArgs) -> ExitCode {
    let Some(server) = cli.server else {
        return usage("--server is required");
    };
    if let Err(e) = http::check_url(&server) {
        return usage(e);
    }
    let grace = match seconds("--grace-s", cli.grace_s) {
        Ok(g) => g,
        Err(e) => return usage(e),
    };
    let drain_before = match seconds("--drain-before", cli.drain_before) {
        Ok(g) => g,
        Err(e) => return usage(e),
    };
    let idle = match cli.exit_when_idle.map(|v| seconds("--exit-when-idle", v)) {
        Some(Err(e)) => return usage(e),
        Some(Ok(d)) => Some(d),
        None => None,
    };
    if let Some(r) = cli.rate {
        if !(r.is_finite() && r > 0.0) {
            return usage("--rate must be a positive number of grain-steps per second");
        }
    }
    let token = match &cli.token_file {
        Some(path) => match http::read_token_file(path) {
            Ok(t) => Some(t),
            Err(e) => return usage(e),
        },
        None => cli.token.filter(|t| !t.is_empty()),
    };
    let ids = slurm::SlurmIds::from_env();
    let (deadline, deadline_source) = match &cli.deadline {
        Some(text) => match parse_deadline(text) {
            Ok(d) => (Some(d), "--deadline".to_string()),
            Err(e) => return usage(e),
        },
        None => match slurm::time_left(&ids) {
            Some((left, source)) => (
                Some(Instant::now() + Duration::from_secs(left)),
                source.to_string(),
            ),
            None => (None, String::new()),
        },
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    if let Some(d) = deadline {
        tracing::info!(
            left_s = d.saturating_duration_since(Instant::now()).as_secs(),
            source = %deadline_source,
            "deadline"
        );
    }
    let fixed = cli.threads.map(|t| t.max(1));
    let cores = match (cli.cores, fixed) {
        (Some(0), _) => return usage("--cores must be at least 1"),
        (Some(c), _) => c,
        (None, Some(t)) => cli.slots.unwrap_or(1).max(1) * t,
        (None, None) => worker::available_cores(),
    };
    let slots = cli.slots.unwrap_or(if fixed.is_some() { 1 } else { cores });
    if slots == 0 {
        return usage("--slots must be at least 1");
    }
    let mut config = worker::Config::new(server, slots);
    config.cores = cores;
    config.threads_per_job = fixed;
    if let Some(n) = cli.name {
        config.name = n;
    }
    config.token = token;
    config.ca_file = cli.ca_file;
    config.grace = grace;
    config.exit_when_idle = idle;
    config.deadline = deadline;
    config.drain_before = drain_before;
    config.rate = cli.rate;
    let runtime = match runtime() {
        Ok(r) => r,
        Err(code) => return code,
    };
    match runtime.block_on(worker::run(config, stop_signal())) {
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

fn sbatch_main(a: SbatchArgs) -> ExitCode {
    if let Err(e) = http::check_url(&a.server) {
        return usage(e);
    }
    if a.sweep.is_empty()
        || a.sweep.len() > 64
        || !a.sweep.chars().all(|c| c.is_ascii_hexdigit() || c == '-')
    {
        return usage(format!(
            "--sweep must be a sweep id (UUID), got {:?}",
            a.sweep
        ));
    }
    let time_s = match a.time.as_deref().map(slurm::parse_duration) {
        Some(None) => {
            return usage(format!(
                "--time must be in Slurm's format (MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM, D-HH:MM:SS), got {:?}",
                a.time.unwrap_or_default()
            ))
        }
        Some(Some(t)) => Some(t),
        None => None,
    };
    if let Some(path) = &a.token_file {
        // Fails here, once, rather than in every task.
        if let Err(e) = http::read_token_file(path) {
            return usage(e);
        }
    } else if std::env::var("SWEEP_TOKEN").map_or(true, |t| t.is_empty()) {
        eprintln!(
            "worker sbatch: note: no SWEEP_TOKEN in this environment and no --token-file: the \
             workers will send no token (fine only if the coordinator has none)"
        );
    }
    let worker_bin = match a
        .worker_bin
        .clone()
        .map(Ok)
        .unwrap_or_else(|| std::env::current_exe().and_then(|p| p.canonicalize()))
    {
        Ok(p) => p,
        Err(e) => {
            eprintln!(
                "worker sbatch: cannot tell the worker binary's path: {e}; give --worker-bin"
            );
            return ExitCode::FAILURE;
        }
    };
    let short: String = a.sweep.chars().take(8).collect();
    let job_name = a.job_name.clone().unwrap_or(format!("sweep-{short}"));
    let output = a.output.clone().unwrap_or(format!("{job_name}-%A_%a.out"));
    let runtime = match runtime() {
        Ok(r) => r,
        Err(code) => return code,
    };
    let client = match http::client(None, a.ca_file.as_deref()) {
        Ok(c) => c,
        Err(e) => return usage(e),
    };
    let (sweep_name, work) =
        match runtime.block_on(submit::fetch_work(&client, &a.server, &a.sweep)) {
            Ok(x) => x,
            Err(e) => {
                eprintln!("worker sbatch: {e}");
                return ExitCode::FAILURE;
            }
        };
    let req = sbatch::Request {
        server: a.server.trim_end_matches('/').to_string(),
        sweep: a.sweep.clone(),
        sweep_name,
        slots: a.slots,
        threads: a.threads,
        tasks: a.tasks,
        max_tasks: a.max_tasks,
        work_per_slot_s: a.work_per_slot,
        time_s,
        margin: a.time_margin,
        partition_max_time_s: slurm::cluster_partition_max_time(a.partition.as_deref()).flatten(),
        site_max_array: slurm::cluster_max_array_size(),
        max_array: a.max_array,
        throttle: a.throttle,
        partition: a.partition.clone(),
        account: a.account.clone(),
        sbatch_options: a.sbatch_options.clone(),
        signal_s: a.signal_s,
        grace_s: a.grace_s,
        idle_s: a.idle_s,
        token_file: a.token_file.clone(),
        ca_file: a.ca_file.clone(),
        worker_bin,
        job_name: job_name.clone(),
        output,
    };
    let plan = match sbatch::plan(&req, &work) {
        Ok(p) => p,
        Err(PlanError::NoWork(id)) => {
            eprintln!("worker sbatch: sweep {id} has no work left to run: nothing to submit");
            return ExitCode::SUCCESS;
        }
        Err(e @ PlanError::Flag { .. }) => return usage(e),
        Err(e) => {
            eprintln!("worker sbatch: {e}");
            return ExitCode::FAILURE;
        }
    };
    let script = sbatch::render(&req, &work, &plan);
    for note in &plan.notes {
        eprintln!("worker sbatch: {note}");
    }
    if !a.submit {
        print!("{script}");
        return ExitCode::SUCCESS;
    }
    let path = a
        .script
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("{job_name}.sbatch")));
    if let Err(e) = std::fs::write(&path, &script) {
        eprintln!("worker sbatch: cannot write {}: {e}", path.display());
        return ExitCode::FAILURE;
    }
    match submit::submit(&path, &plan) {
        Ok(ids) => {
            let arrays: Vec<_> = ids
                .iter()
                .zip(&plan.arrays)
                .map(
                    |(id, c)| serde_json::json!({"job_id": id, "array": c.spec(), "tasks": c.size}),
                )
                .collect();
            println!(
                "{}",
                serde_json::json!({
                    "script": path.to_string_lossy(),
                    "tasks": plan.tasks,
                    "time": slurm::format_duration(plan.time_s),
                    "arrays": arrays,
                })
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("worker sbatch: {e}");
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
