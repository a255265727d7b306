//! The coordinator's configuration: one struct that is both the `server` command line (clap
//! derives the flags, their help and their checks from it) and what [`crate::start`] takes,
//! so the two cannot drift. [`Config::default`] is the command line without flags.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::builder::TypedValueParser as _;

/// Everything the server can be told at start-up.
#[derive(Clone, Debug, clap::Args)]
pub struct Config {
    /// SQLite database file (created, with its folder, if missing).
    #[arg(long, default_value = "data/sweeps.sqlite")]
    pub db: PathBuf,
    /// Address to listen on (port 0: any free port; the actual address is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Bearer token required by writes and worker endpoints (or set SWEEP_TOKEN). Required
    /// to listen on a non-loopback address.
    #[arg(long, env = "SWEEP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Lease length of a claimed job [s].
    #[arg(long = "lease-s", value_name = "SECONDS", default_value = "30", value_parser = seconds)]
    pub lease: Duration,
    /// Attempts after which a reported failure is final (a lost lease is not charged: see
    /// `leases`).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(i64).range(1..))]
    pub max_attempts: i64,
    /// Most uplift tests one sweep may expand to (at most 10,000,000).
    #[arg(long, default_value_t = 100_000, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub max_jobs: u64,
    /// Prior rate of uplift tests for core-second estimates, used until finished jobs have
    /// reported their own (`server::analysis::rates`) [grain-steps per core-second].
    #[arg(long, default_value_t = DEFAULT_GRAIN_STEPS_PER_CORE_SECOND, value_parser = positive)]
    pub grain_steps_per_core_second: f64,
    /// Prior rate of packing preparation (estimated grain-steps of the settling), used until
    /// finished packing jobs have reported their own [grain-steps per core-second].
    #[arg(long, default_value_t = DEFAULT_PACKING_GRAIN_STEPS_PER_CORE_SECOND, value_parser = positive)]
    pub packing_grain_steps_per_core_second: f64,
    /// Time limit of one /api/sql statement [s].
    #[arg(long = "sql-time-limit-s", value_name = "SECONDS", default_value = "2", value_parser = seconds)]
    pub sql_time_limit: Duration,
    /// Row cap of one /api/sql answer.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u32).range(1..=1_000_000).map(|v| v as usize))]
    pub sql_max_rows: usize,
    /// Byte cap of one /api/sql answer's rows (JSON) [MiB].
    #[arg(long = "sql-max-mib", value_name = "MIB", default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=1024).map(|v| v as usize))]
    pub sql_max_mib: usize,
    /// Memory ceiling of one /api/sql statement (SQLite's heap in its child process) [MiB].
    #[arg(long = "sql-memory-mib", value_name = "MIB", default_value_t = 64, value_parser = clap::value_parser!(u32).range(8..=16_384).map(|v| v as usize))]
    pub sql_memory_mib: usize,
    /// Most /api/sql statements running at once (more are answered 429 with Retry-After).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=256).map(|v| v as usize))]
    pub sql_concurrency: usize,
    /// The executable run as the SQL console's child (`EXE __sql-console`); default: this
    /// process's own executable. Not a flag: for programs that embed the server.
    #[arg(skip)]
    pub sql_console_exe: Option<PathBuf>,
    /// Longest a claim long-polls before answering 204 [s].
    #[arg(long = "max-claim-wait-s", value_name = "SECONDS", default_value = "30", value_parser = seconds)]
    pub max_claim_wait: Duration,
    /// Most event streams (`/api/events`, `/api/sweeps/{id}/events`) open at once; past
    /// it a new one is answered 429 with Retry-After.
    #[arg(long, default_value_t = 1000, value_parser = stream_cap)]
    pub max_streams: usize,
}

/// Prior of the uplift rate: one core of the development machine ran uplift tests at
/// 3-4e7 grain-steps per core-second (docs/performance.md; `dem run` of the paper's scene,
/// H/B = 1-2); the estimate used the fixed 1.5e7 of a `dem bench` before rates were learnt.
/// Override with `--grain-steps-per-core-second`.
pub const DEFAULT_GRAIN_STEPS_PER_CORE_SECOND: f64 = 3.3e7;

/// Prior of the packing rate (see [`crate::analysis::rates`]): preparation measured on one core
/// against `PackingParams::estimated_grain_steps`.
pub const DEFAULT_PACKING_GRAIN_STEPS_PER_CORE_SECOND: f64 = 3.0e7;

/// The longest duration a flag accepts (a year) [s]: beyond it a lease or a time limit is
/// meaningless and the arithmetic on deadlines would overflow.
const MAX_SECONDS: f64 = 365.0 * 24.0 * 3600.0;

/// A positive number of seconds, at most [`MAX_SECONDS`].
fn seconds(text: &str) -> Result<Duration, String> {
    let v: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= MAX_SECONDS) {
        return Err(format!(
            "must be a positive number of seconds, at most {MAX_SECONDS}, got {text}"
        ));
    }
    Ok(Duration::from_secs_f64(v))
}

/// A number of streams from 1 to 100,000.
fn stream_cap(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(v) if (1..=100_000).contains(&v) => Ok(v),
        _ => Err(format!(
            "must be a whole number from 1 to 100000, got {text}"
        )),
    }
}

/// A positive, finite number.
fn positive(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("must be a positive number, got {text}")),
    }
}

impl Default for Config {
    /// The defaults of the command line, without reading the environment (no token).
    fn default() -> Self {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            config: Config,
        }
        let mut config = <Only as clap::Parser>::try_parse_from(["server"])
            .map(|o| o.config)
            .unwrap_or_else(|e| unreachable!("the defaults parse: {e}"));
        config.token = None;
        config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_command_line_s() {
        let c = Config::default();
        assert_eq!(c.listen, SocketAddr::from(([127, 0, 0, 1], 8080)));
        assert_eq!(c.db, PathBuf::from("data/sweeps.sqlite"));
        assert_eq!(c.lease, Duration::from_secs(30));
        assert_eq!(c.sql_time_limit, Duration::from_secs(2));
        assert_eq!(c.max_claim_wait, Duration::from_secs(30));
        assert_eq!(
            (c.max_attempts, c.max_jobs, c.sql_max_rows),
            (3, 100_000, 10_000)
        );
        assert!(c.token.is_none());
    }

    #[test]
    fn durations_and_rates_are_checked_at_parse_time() {
        assert!(seconds("0.5").is_ok());
        for bad in ["0", "-1", "nan", "inf", "1e20", "x"] {
            assert!(seconds(bad).is_err(), "{bad}");
        }
        assert!(positive("1e7").is_ok());
        assert!(positive("0").is_err() && positive("nan").is_err());
    }
}
