//! `worker sbatch`: the sbatch script of a job array of workers sized to a sweep's remaining
//! work. Pure functions: [`plan`] turns the coordinator's answer ([`Work`]) and the user's
//! flags ([`Request`]) into a [`Plan`] (tasks, arrays, time limit, drain settings), and
//! [`render`] writes the script. The token never appears in the script: the workers read it
//! from the environment sbatch passes on (`SWEEP_TOKEN`) or from a file only its owner reads.
//!
//! Sizing (all times in seconds; W the core-seconds left, J the jobs left, M the largest
//! job's core-seconds, S slots and T threads per task, m the margin):
//! - tasks: `--tasks`; else with `--time` given, as many as the work needs to fit in it,
//!   `ceil(W / (S T (U/m - M/T)))` with U the time left for jobs (see below); else enough for
//!   each slot to get about `--work-per-slot` seconds of work (default 600: a task is worth
//!   its wait in the queue), `ceil(W / (S T w))`; always at least 1, at most one job per
//!   slot, `ceil(J / S)`, and at most `--max-tasks`;
//! - time: `--time`, else `m (W / (tasks S T) + M / T)` (the list-scheduling bound: a slot's
//!   share plus one largest job) plus the drain lead and [`STARTUP_S`], rounded up to whole
//!   minutes and cut to the partition's `MaxTime`;
//! - arrays of at most `MaxArraySize` (or `--max-array`) tasks each, the throttle `%K`
//!   shared among them so that at most K tasks run at once in all.
//!
//! The speed of a slot is taken as T times the coordinator's one-core rate: right for scenes
//! large enough to use T threads (above about 4,096 grains), optimistic below; keep T = 1 for
//! small scenes.
//!
//! The sizing is this module's; the arrays under `MaxArraySize` are [`split`]'s
//! (`sbatch/arrays.rs`), the script is [`render`]'s (`sbatch/render.rs`).

use std::path::PathBuf;

use crate::slurm::format_duration;

mod arrays;
mod render;

pub use arrays::{split, Chunk};
pub use render::{render, shell_quote};

/// Start-up allowance of a task: the worker's start and first packing fetch [s].
pub const STARTUP_S: u64 = 30;

/// Tasks per array when neither Slurm nor `--max-array` says (Slurm's default
/// `MaxArraySize` is 1001: indices 0 to 1000).
pub const DEFAULT_MAX_ARRAY: u64 = 1001;

/// Options generated from flags of their own; passing them through `--sbatch-option` is
/// refused with the flag to use.
const MANAGED: &[(&str, &str)] = &[
    ("--array", "--tasks/--max-array/--throttle"),
    ("-a", "--tasks/--max-array/--throttle"),
    ("--time", "--time"),
    ("-t", "--time"),
    ("--partition", "--partition"),
    ("-p", "--partition"),
    ("--account", "--account"),
    ("-A", "--account"),
    ("--cpus-per-task", "--slots/--threads"),
    ("-c", "--slots/--threads"),
    ("--ntasks", "--slots"),
    ("-n", "--slots"),
    ("--signal", "--signal-s"),
    ("--job-name", "--job-name"),
    ("-J", "--job-name"),
    ("--output", "--output"),
    ("-o", "--output"),
];

/// The coordinator's account of a sweep's remaining work (`remaining` in
/// `GET /api/sweeps/{id}`).
#[derive(Clone, Debug, PartialEq)]
pub struct Work {
    /// Jobs not yet ended (packing and uplift).
    pub jobs: u64,
    /// Of those, packing jobs.
    pub packing_jobs: u64,
    /// Estimated core-seconds left [core s].
    pub core_seconds: f64,
    /// The largest single job left [core s].
    pub largest_job_core_seconds: f64,
    /// The coordinator's one-core rate [grain-steps per core second].
    pub grain_steps_per_core_second: f64,
}

/// What the user asked for (flags of `worker sbatch`, and what Slurm said of its limits).
#[derive(Clone, Debug)]
pub struct Request {
    /// Coordinator URL the workers use.
    pub server: String,
    /// Sweep id and name.
    pub sweep: String,
    pub sweep_name: String,
    /// Slots per task, rayon threads per slot.
    pub slots: usize,
    pub threads: usize,
    /// Number of tasks, when given.
    pub tasks: Option<u64>,
    /// At most this many tasks in all (the site's guidance on queued jobs).
    pub max_tasks: u64,
    /// Seconds of work aimed at per slot when neither tasks nor time are given [s].
    pub work_per_slot_s: f64,
    /// Time limit per task, when given [s].
    pub time_s: Option<u64>,
    /// Factor on the estimate (>= 1).
    pub margin: f64,
    /// The partition's `MaxTime` [s], when Slurm told one.
    pub partition_max_time_s: Option<u64>,
    /// The site's `MaxArraySize`, when Slurm told it.
    pub site_max_array: Option<u64>,
    /// `--max-array`: at most this many tasks per array.
    pub max_array: Option<u64>,
    /// `%K`: at most this many tasks running at once, over all arrays.
    pub throttle: Option<u64>,
    pub partition: Option<String>,
    pub account: Option<String>,
    /// Extra `#SBATCH` options, passed through.
    pub sbatch_options: Vec<String>,
    /// Slurm sends TERM this long before the limit; the worker drains then [s].
    pub signal_s: u64,
    /// How long a running job may finish once draining starts [s] (default: the lead less
    /// 15 s).
    pub grace_s: Option<u64>,
    /// A task exits after this long without a job [s] (default from the largest job).
    pub idle_s: Option<u64>,
    /// Token file the workers read (else SWEEP_TOKEN from the environment).
    pub token_file: Option<PathBuf>,
    /// CA file the workers trust.
    pub ca_file: Option<PathBuf>,
    /// The worker binary the tasks run.
    pub worker_bin: PathBuf,
    pub job_name: String,
    /// Slurm output pattern.
    pub output: String,
}

/// The sized job arrays.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub tasks: u64,
    pub arrays: Vec<Chunk>,
    /// `--time` [s] (whole minutes).
    pub time_s: u64,
    pub signal_s: u64,
    pub grace_s: u64,
    pub idle_s: u64,
    /// Tasks per array at most (from the site and `--max-array`).
    pub max_array: u64,
    /// How the time was found, for the script's header.
    pub time_reason: String,
    /// Things the user should know (caps that bit).
    pub notes: Vec<String>,
}

/// Why no script can be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlanError {
    #[error("sweep {0} has no work left to run")]
    NoWork(String),
    #[error("{flag} {problem}")]
    Flag { flag: &'static str, problem: String },
    #[error(
        "the largest job left needs about {needed_s:.0} s (margin included) but a task has \
         {usable_s} s for jobs: give --time of at least {suggest}, or more --threads"
    )]
    JobTooLong {
        needed_s: f64,
        usable_s: u64,
        suggest: String,
    },
}

fn flag(flag: &'static str, problem: impl Into<String>) -> PlanError {
    PlanError::Flag {
        flag,
        problem: problem.into(),
    }
}

fn check(req: &Request) -> Result<(), PlanError> {
    if req.slots == 0 || req.slots > 1024 {
        return Err(flag("--slots", "must be 1 to 1024"));
    }
    if req.threads == 0 || req.threads > 1024 {
        return Err(flag("--threads", "must be 1 to 1024"));
    }
    if !(req.margin.is_finite() && (1.0..=100.0).contains(&req.margin)) {
        return Err(flag("--time-margin", "must be a factor from 1 to 100"));
    }
    if req.tasks == Some(0) {
        return Err(flag("--tasks", "must be at least 1"));
    }
    if req.max_tasks == 0 {
        return Err(flag("--max-tasks", "must be at least 1"));
    }
    if !(req.work_per_slot_s.is_finite() && req.work_per_slot_s >= 1.0) {
        return Err(flag("--work-per-slot", "must be at least 1 s"));
    }
    if req.max_array == Some(0) {
        return Err(flag("--max-array", "must be at least 1"));
    }
    if req.throttle == Some(0) {
        return Err(flag("--throttle", "must be at least 1"));
    }
    if let Some(t) = req.time_s {
        if t < 60 {
            return Err(flag("--time", "must be at least 1 minute (Slurm's unit)"));
        }
        if req.signal_s * 2 > t {
            return Err(flag(
                "--signal-s",
                format!(
                    "({} s) must be at most half of --time ({t} s)",
                    req.signal_s
                ),
            ));
        }
    }
    if req.signal_s > 3600 {
        return Err(flag("--signal-s", "must be at most 3600 s"));
    }
    if let Some(g) = req.grace_s {
        if g > req.signal_s {
            return Err(flag("--grace-s", "must not exceed --signal-s"));
        }
    }
    for name in [&req.partition, &req.account].into_iter().flatten() {
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        {
            return Err(flag(
                "--partition/--account",
                format!("{name:?}: letters, digits, _ - . only"),
            ));
        }
    }
    for opt in &req.sbatch_options {
        if !opt.starts_with('-') || opt.contains(['\n', '\r', '\0']) {
            return Err(flag(
                "--sbatch-option",
                format!("{opt:?}: one sbatch option per flag, starting with -"),
            ));
        }
        let name = opt.split(['=', ' ']).next().unwrap_or("");
        if let Some((_, instead)) = MANAGED.iter().find(|(m, _)| *m == name) {
            return Err(flag(
                "--sbatch-option",
                format!("{opt:?}: {name} is generated; use {instead}"),
            ));
        }
        if name == "--export" && req.token_file.is_none() {
            return Err(flag(
                "--sbatch-option",
                format!(
                    "{opt:?}: with --export the SWEEP_TOKEN of this shell may not reach the \
                     tasks; give the token with --token-file"
                ),
            ));
        }
    }
    if req.job_name.is_empty() || req.job_name.contains(['\n', '\r', '\0', ' ']) {
        return Err(flag("--job-name", "one word"));
    }
    if req.output.is_empty() || req.output.contains(['\n', '\r', '\0']) {
        return Err(flag("--output", "one line"));
    }
    Ok(())
}

/// Rounds seconds up to whole minutes.
fn whole_minutes(s: f64) -> u64 {
    ((s.max(60.0) / 60.0).ceil() as u64) * 60
}

/// Sizes the arrays. See the module doc for the rules.
pub fn plan(req: &Request, work: &Work) -> Result<Plan, PlanError> {
    check(req)?;
    if work.jobs == 0 {
        return Err(PlanError::NoWork(req.sweep.clone()));
    }
    let (s, t, m) = (req.slots as f64, req.threads as f64, req.margin);
    let w = work.core_seconds.max(0.0);
    let largest = work.largest_job_core_seconds.max(0.0) / t;
    let by_jobs = work.jobs.div_ceil(req.slots as u64);
    let mut notes = Vec::new();
    let overhead = req.signal_s + STARTUP_S;
    // Tasks needed for the work to fit in `time_s` at this sizing.
    let tasks_for = |time_s: u64| -> Result<u64, PlanError> {
        let usable = time_s.saturating_sub(overhead);
        let per_task = usable as f64 / m - largest;
        if per_task <= 0.0 {
            return Err(PlanError::JobTooLong {
                needed_s: largest * m,
                usable_s: usable,
                suggest: format_duration(whole_minutes(largest * m + overhead as f64)),
            });
        }
        Ok(((w / (s * t * per_task)).ceil() as u64).clamp(1, by_jobs))
    };
    let (mut tasks, time_s, time_reason) = match req.time_s {
        Some(time_s) => {
            let tasks = match req.tasks {
                Some(n) => {
                    tasks_for(time_s)?;
                    n
                }
                None => tasks_for(time_s)?,
            };
            (tasks, time_s, "given (--time)".to_string())
        }
        None => {
            let by_work = (w / (s * t * req.work_per_slot_s)).ceil() as u64;
            let tasks = req
                .tasks
                .unwrap_or(by_work.min(by_jobs))
                .min(req.max_tasks)
                .max(1);
            let need = m * (w / (tasks as f64 * s * t) + largest) + overhead as f64;
            let mut time_s = whole_minutes(need);
            let mut reason = format!(
                "{m} x ({w:.0} core s / ({tasks} tasks x {} slots x {} threads) + largest job \
                 {largest:.0} s) + {} s drain + {STARTUP_S} s start-up = {need:.0} s, in whole minutes",
                req.slots, req.threads, req.signal_s
            );
            if let Some(max) = req.partition_max_time_s {
                if time_s > max {
                    time_s = max / 60 * 60;
                    reason =
                        format!("the partition's MaxTime (the estimate asked for {need:.0} s)");
                    let needed = tasks_for(time_s)?;
                    if needed > tasks {
                        notes.push(format!(
                            "At {tasks} tasks the work needs more than the partition's MaxTime: \
                             the workers drain at the limit; run `worker sbatch` again for what is left."
                        ));
                    }
                }
            }
            (tasks, time_s, reason)
        }
    };
    if req.time_s.is_some() && req.tasks.is_none() && tasks > req.max_tasks {
        notes.push(format!(
            "The work needs {tasks} tasks of {} to fit; capped at --max-tasks {}: run \
             `worker sbatch` again when these end.",
            format_duration(time_s),
            req.max_tasks
        ));
        tasks = req.max_tasks;
    }
    let max_array = match (req.site_max_array, req.max_array) {
        (Some(site), Some(flag)) => site.min(flag),
        (Some(site), None) => site,
        (None, Some(flag)) => flag,
        (None, None) => DEFAULT_MAX_ARRAY,
    }
    .max(1);
    let arrays = split(tasks, max_array, req.throttle);
    if arrays.len() > 1 {
        notes.push(format!(
            "{tasks} tasks exceed {max_array} per array (MaxArraySize or --max-array): split into {} arrays.",
            arrays.len()
        ));
    }
    if let Some(k) = req.throttle {
        if (arrays.len() as u64) > k {
            notes.push(format!(
                "The throttle %{k} is below the number of arrays: each runs one task at a time."
            ));
        }
    }
    let grace_s = req.grace_s.unwrap_or(req.signal_s.saturating_sub(15));
    let idle_s = req
        .idle_s
        .unwrap_or_else(|| ((largest * m).ceil() as u64).clamp(30, 600));
    Ok(Plan {
        tasks,
        arrays,
        time_s,
        signal_s: req.signal_s,
        grace_s,
        idle_s,
        max_array,
        time_reason,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn request() -> Request {
        Request {
            server: "https://login1.example.org:8443".into(),
            sweep: "0b6c3f6e-0000-4000-8000-000000000000".into(),
            sweep_name: "small".into(),
            slots: 1,
            threads: 1,
            tasks: None,
            max_tasks: 1000,
            work_per_slot_s: 600.0,
            time_s: None,
            margin: 2.0,
            partition_max_time_s: None,
            site_max_array: Some(1001),
            max_array: None,
            throttle: None,
            partition: None,
            account: None,
            sbatch_options: vec![],
            signal_s: 60,
            grace_s: None,
            idle_s: None,
            token_file: None,
            ca_file: None,
            worker_bin: "/opt/sweep/bin/worker".into(),
            job_name: "sweep-0b6c3f6e".into(),
            output: "sweep-0b6c3f6e-%A_%a.out".into(),
        }
    }

    pub(super) fn work(jobs: u64, core_seconds: f64, largest: f64) -> Work {
        Work {
            jobs,
            packing_jobs: 1,
            core_seconds,
            largest_job_core_seconds: largest,
            grain_steps_per_core_second: 2.0e7,
        }
    }

    #[test]
    fn without_a_time_every_slot_gets_its_share_and_the_time_covers_it_and_the_largest() {
        let mut req = request();
        req.slots = 4;
        // 10 minutes of work per slot: 28 core s is one task.
        assert_eq!(plan(&req, &work(18, 28.0, 5.0)).unwrap().tasks, 1);
        // 15 core hours over 3,500 jobs: 23 tasks of 4 slots.
        assert_eq!(plan(&req, &work(3500, 54_000.0, 60.0)).unwrap().tasks, 23);
        req.work_per_slot_s = 10.0;
        let p = plan(&req, &work(17, 400.0, 30.0)).unwrap();
        assert_eq!(p.tasks, 5); // ceil(17 / 4): no slot without a job
                                // 2 x (400 / 20 + 30) + 60 + 30 = 190 s -> 4 minutes.
        assert_eq!(p.time_s, 240);
        assert_eq!(
            p.arrays,
            vec![Chunk {
                size: 5,
                throttle: None
            }]
        );
        assert_eq!(p.grace_s, 45);
        assert_eq!(p.idle_s, 60); // 2 x 30 s
    }

    #[test]
    fn with_a_time_only_the_tasks_the_work_needs() {
        let mut req = request();
        req.time_s = Some(3600);
        // usable 3600 - 90 = 3510 s; per task 3510 / 2 - 100 = 1655 s of work.
        let p = plan(&req, &work(3500, 165_500.0, 100.0)).unwrap();
        assert_eq!(p.tasks, 100);
        assert_eq!(p.time_s, 3600);
        // A job that cannot fit is refused with the time to ask for.
        let err = plan(&req, &work(10, 10_000.0, 2000.0)).unwrap_err();
        assert!(
            matches!(err, PlanError::JobTooLong { ref suggest, .. } if suggest == "01:09:00"),
            "{err}"
        );
    }

    #[test]
    fn arrays_stay_under_max_array_size_and_share_the_throttle() {
        let mut req = request();
        req.site_max_array = Some(1001);
        req.max_tasks = 5000;
        req.work_per_slot_s = 1.0;
        req.throttle = Some(100);
        let p = plan(&req, &work(3500, 3500.0, 1.0)).unwrap();
        assert_eq!(p.tasks, 3500);
        assert_eq!(p.arrays.len(), 4);
        assert!(p.arrays.iter().all(|c| c.size <= 1001));
        assert_eq!(p.arrays.iter().map(|c| c.size).sum::<u64>(), 3500);
        assert_eq!(p.arrays.iter().filter_map(|c| c.throttle).sum::<u64>(), 100);
        assert!(p.notes.iter().any(|n| n.contains("split into 4 arrays")));
        // --max-array below the site's limit wins.
        req.max_array = Some(10);
        req.throttle = None;
        let p = plan(&req, &work(25, 25.0, 1.0)).unwrap();
        let sizes: Vec<u64> = p.arrays.iter().map(|c| c.size).collect();
        assert_eq!(sizes, vec![9, 8, 8]);
        assert_eq!(p.arrays[0].spec(), "0-8");
        let tight = split(5, 2, Some(1));
        assert_eq!(tight.len(), 3);
        assert!(tight.iter().all(|c| c.size == 1 || c.throttle == Some(1)));
        // A throttle at or above a chunk's size is no throttle.
        assert_eq!(
            split(4, 10, Some(8)),
            vec![Chunk {
                size: 4,
                throttle: None
            }]
        );
    }

    #[test]
    fn the_partition_max_time_caps_the_time() {
        let mut req = request();
        req.partition_max_time_s = Some(4 * 3600);
        req.max_tasks = 10;
        req.work_per_slot_s = 1.0;
        let p = plan(&req, &work(100, 1.0e6, 100.0)).unwrap();
        assert_eq!(p.tasks, 10);
        assert_eq!(p.time_s, 4 * 3600);
        assert!(
            p.notes.iter().any(|n| n.contains("MaxTime")),
            "{:?}",
            p.notes
        );
    }

    #[test]
    fn bad_flags_are_refused_naming_the_flag() {
        let mut req = request();
        req.sbatch_options = vec!["--time=10".into()];
        assert!(plan(&req, &work(1, 1.0, 1.0))
            .unwrap_err()
            .to_string()
            .contains("use --time"));
        req.sbatch_options = vec!["--export=NONE".into()];
        assert!(plan(&req, &work(1, 1.0, 1.0))
            .unwrap_err()
            .to_string()
            .contains("--token-file"));
        req.sbatch_options = vec!["--qos=short\n#SBATCH --x".into()];
        assert!(plan(&req, &work(1, 1.0, 1.0)).is_err());
        let mut req = request();
        req.time_s = Some(60);
        assert!(plan(&req, &work(1, 1.0, 1.0))
            .unwrap_err()
            .to_string()
            .contains("--signal-s"));
        let req = request();
        assert_eq!(
            plan(&req, &work(0, 0.0, 0.0)).unwrap_err(),
            PlanError::NoWork(req.sweep.clone())
        );
    }
}
