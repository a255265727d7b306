//! What a worker learns from Slurm: the job and array-task ids of its allocation (for its
//! name), the time left before the allocation's limit (its deadline), and the site limits a
//! generated job array must respect (`MaxArraySize`, a partition's `MaxTime`).
//!
//! The parsers are pure functions of the text Slurm prints (tested below); the lookups run
//! `squeue` and `scontrol` with a timeout and give `None` when Slurm is not there.

use std::collections::HashMap;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The Slurm ids of the allocation a process runs in, from its environment.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SlurmIds {
    /// `SLURM_JOB_ID`: the allocation's own job id (unique per array task).
    pub job_id: Option<String>,
    /// `SLURM_ARRAY_JOB_ID`: the array's job id.
    pub array_job_id: Option<String>,
    /// `SLURM_ARRAY_TASK_ID`: the index of this task in the array.
    pub array_task_id: Option<String>,
}

impl SlurmIds {
    /// Reads the ids from a variable lookup (`std::env::var` in the binary).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> SlurmIds {
        let clean = |k: &str| {
            get(k)
                .map(|v| v.trim().to_string())
                .filter(|v| !v.is_empty() && v.chars().all(|c| c.is_ascii_alphanumeric()))
        };
        SlurmIds {
            job_id: clean("SLURM_JOB_ID"),
            array_job_id: clean("SLURM_ARRAY_JOB_ID"),
            array_task_id: clean("SLURM_ARRAY_TASK_ID"),
        }
    }

    /// Reads the ids from this process's environment.
    pub fn from_env() -> SlurmIds {
        SlurmIds::from_lookup(|k| std::env::var(k).ok())
    }

    /// Inside an allocation.
    pub fn in_allocation(&self) -> bool {
        self.job_id.is_some()
    }

    /// The allocation as `squeue` names it: `ARRAYJOB_TASK` for an array task, else `JOB`.
    pub fn label(&self) -> Option<String> {
        match (&self.array_job_id, &self.array_task_id, &self.job_id) {
            (Some(a), Some(t), _) => Some(format!("{a}_{t}")),
            (_, _, Some(j)) => Some(j.clone()),
            _ => None,
        }
    }
}

/// The worker's default name: `HOST-slurm-ARRAYJOB_TASK` (or `HOST-slurm-JOB`) inside a
/// Slurm allocation, `HOST-PID` elsewhere.
pub fn worker_name(host: &str, pid: u32, ids: &SlurmIds) -> String {
    match ids.label() {
        Some(label) => format!("{host}-slurm-{label}"),
        None => format!("{host}-{pid}"),
    }
}

/// Parses a Slurm duration into seconds: `MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM`,
/// `D-HH:MM:SS` (the forms of `sbatch --time` and of `squeue`'s time left). `UNLIMITED`,
/// `INFINITE`, `NOT_SET`, `INVALID` and anything malformed give None.
pub fn parse_duration(text: &str) -> Option<u64> {
    let text = text.trim();
    let (days, rest) = match text.split_once('-') {
        Some((d, r)) => (Some(d.parse::<u64>().ok()?), r),
        None => (None, text),
    };
    let parts: Vec<u64> = rest
        .split(':')
        .map(|p| {
            (!p.is_empty() && p.len() <= 9 && p.bytes().all(|b| b.is_ascii_digit()))
                .then(|| p.parse().ok())
                .flatten()
        })
        .collect::<Option<_>>()?;
    let secs = match (days, parts.as_slice()) {
        (None, [m]) => m * 60,
        (None, [m, s]) => m * 60 + s,
        (None, [h, m, s]) => h * 3600 + m * 60 + s,
        (Some(d), [h]) => d * 86_400 + h * 3600,
        (Some(d), [h, m]) => d * 86_400 + h * 3600 + m * 60,
        (Some(d), [h, m, s]) => d * 86_400 + h * 3600 + m * 60 + s,
        _ => return None,
    };
    Some(secs)
}

/// Seconds as Slurm's `D-HH:MM:SS` (`HH:MM:SS` under a day).
pub fn format_duration(secs: u64) -> String {
    let (d, rest) = (secs / 86_400, secs % 86_400);
    let (h, m, s) = (rest / 3600, rest % 3600 / 60, rest % 60);
    if d > 0 {
        format!("{d}-{h:02}:{m:02}:{s:02}")
    } else {
        format!("{h:02}:{m:02}:{s:02}")
    }
}

/// The `KEY = VALUE` lines of `scontrol show config`.
pub fn parse_config(text: &str) -> HashMap<String, String> {
    text.lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .filter(|(k, _)| !k.is_empty() && !k.contains(' '))
        .collect()
}

/// `MaxArraySize` from `scontrol show config` text: array indices must stay below it.
pub fn max_array_size(config: &str) -> Option<u64> {
    parse_config(config)
        .get("MaxArraySize")
        .and_then(|v| v.parse().ok())
}

/// The `Key=Value` words of `scontrol show partition` (or `show job`) records, one map per
/// record (records are separated by blank lines).
pub fn parse_records(text: &str) -> Vec<HashMap<String, String>> {
    text.split("\n\n")
        .map(|rec| {
            rec.split_whitespace()
                .filter_map(|w| w.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect::<HashMap<_, _>>()
        })
        .filter(|m| !m.is_empty())
        .collect()
}

/// A partition's `MaxTime` [s] from `scontrol show partition` text: the named partition, or
/// the default one (`Default=YES`) when `name` is None. `Some(None)`: the partition exists and
/// has no limit (`UNLIMITED`/`INFINITE`); None: no such partition in the text.
pub fn partition_max_time(text: &str, name: Option<&str>) -> Option<Option<u64>> {
    let records = parse_records(text);
    let rec = records.iter().find(|r| match name {
        Some(n) => r.get("PartitionName").map(String::as_str) == Some(n),
        None => r.get("Default").map(String::as_str) == Some("YES"),
    })?;
    Some(rec.get("MaxTime").and_then(|t| parse_duration(t)))
}

/// Time left from `scontrol show job` text: `TimeLimit` less `RunTime` [s].
pub fn time_left_from_job(text: &str) -> Option<u64> {
    let rec = parse_records(text).into_iter().next()?;
    let limit = parse_duration(rec.get("TimeLimit")?)?;
    let run = parse_duration(rec.get("RunTime")?)?;
    Some(limit.saturating_sub(run))
}

/// Runs a command with a timeout; its standard output when it exits 0.
pub fn run_command(program: &str, args: &[&str], timeout: Duration) -> Result<String, String> {
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("{program}: {e}"))?;
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if start.elapsed() < timeout => std::thread::sleep(Duration::from_millis(10)),
            Ok(None) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("{program} did not answer within {timeout:?}"));
            }
            Err(e) => return Err(format!("{program}: {e}")),
        }
    };
    let mut out = String::new();
    let mut err = String::new();
    if let Some(mut s) = child.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    if let Some(mut s) = child.stderr.take() {
        let _ = s.read_to_string(&mut err);
    }
    if status.success() {
        Ok(out)
    } else {
        Err(format!("{program} {}: {}", args.join(" "), err.trim()))
    }
}

const LOOKUP_TIMEOUT: Duration = Duration::from_secs(10);

/// The time left in this allocation [s] and where it came from: `SLURM_JOB_END_TIME` (Unix
/// seconds, set by recent Slurm), else `squeue -o %L`, else `scontrol show job` (limit less
/// run time). None outside an allocation, for an unlimited job, or when Slurm does not answer.
pub fn time_left(ids: &SlurmIds) -> Option<(u64, &'static str)> {
    let job = ids.job_id.as_deref()?;
    if let Some(end) = std::env::var("SLURM_JOB_END_TIME")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
    {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        return Some((end.saturating_sub(now), "SLURM_JOB_END_TIME"));
    }
    if let Ok(out) = run_command("squeue", &["-h", "-j", job, "-o", "%L"], LOOKUP_TIMEOUT) {
        if let Some(left) = out.lines().next().and_then(parse_duration) {
            return Some((left, "squeue"));
        }
    }
    let out = run_command("scontrol", &["show", "job", job], LOOKUP_TIMEOUT).ok()?;
    time_left_from_job(&out).map(|l| (l, "scontrol"))
}

/// `MaxArraySize` of the cluster, from `scontrol show config`; None without Slurm.
pub fn cluster_max_array_size() -> Option<u64> {
    let out = run_command("scontrol", &["show", "config"], LOOKUP_TIMEOUT).ok()?;
    max_array_size(&out)
}

/// `MaxTime` of a partition (or the default one) [s], from `scontrol show partition`:
/// `Some(None)` when unlimited, None without Slurm or without such a partition.
pub fn cluster_partition_max_time(name: Option<&str>) -> Option<Option<u64>> {
    let mut args = vec!["show", "partition"];
    if let Some(n) = name {
        args.push(n);
    }
    let out = run_command("scontrol", &args, LOOKUP_TIMEOUT).ok()?;
    partition_max_time(&out, name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse_in_every_slurm_form() {
        assert_eq!(parse_duration("5"), Some(300));
        assert_eq!(parse_duration("5:30"), Some(330));
        assert_eq!(parse_duration("01:02:03"), Some(3723));
        assert_eq!(parse_duration("2-3"), Some(2 * 86_400 + 3 * 3600));
        assert_eq!(parse_duration("2-03:04"), Some(2 * 86_400 + 3 * 3600 + 240));
        assert_eq!(parse_duration("1-00:00:01"), Some(86_401));
        assert_eq!(parse_duration(" 0:56\n"), Some(56));
        for bad in [
            "",
            "UNLIMITED",
            "INFINITE",
            "NOT_SET",
            "1:2:3:4",
            "a:b",
            "-1",
            "1-",
            "1--2",
        ] {
            assert_eq!(parse_duration(bad), None, "{bad:?}");
        }
        for s in [0, 59, 3600, 86_399, 86_400, 3 * 86_400 + 7] {
            assert_eq!(parse_duration(&format_duration(s)), Some(s));
        }
        assert_eq!(format_duration(90), "00:01:30");
        assert_eq!(format_duration(86_400 + 61), "1-00:01:01");
    }

    #[test]
    fn names_carry_the_array_job_and_task_ids() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                pairs
                    .iter()
                    .find(|(n, _)| *n == k)
                    .map(|(_, v)| v.to_string())
            }
        };
        let task = SlurmIds::from_lookup(env(&[
            ("SLURM_JOB_ID", "1043"),
            ("SLURM_ARRAY_JOB_ID", "1040"),
            ("SLURM_ARRAY_TASK_ID", "3"),
        ]));
        assert_eq!(worker_name("node7", 99, &task), "node7-slurm-1040_3");
        let job = SlurmIds::from_lookup(env(&[("SLURM_JOB_ID", "77")]));
        assert_eq!(worker_name("node7", 99, &job), "node7-slurm-77");
        let none = SlurmIds::from_lookup(env(&[("SLURM_JOB_ID", "7 7; rm")]));
        assert!(!none.in_allocation());
        assert_eq!(worker_name("node7", 99, &none), "node7-99");
    }

    #[test]
    fn site_limits_are_read_from_scontrol_text() {
        let config = "Configuration data as of 2026-12-15T08:28:54\n\
                      KillWait                = 5 sec\n\
                      MaxArraySize            = 1001\n\
                      MaxJobCount             = 10000\n";
        assert_eq!(max_array_size(config), Some(1001));
        assert_eq!(max_array_size("KillWait = 5 sec\n"), None);
        let partitions = "PartitionName=debug\n   AllowGroups=ALL Default=YES MaxTime=INFINITE\n\n\
                          PartitionName=short\n   Default=NO MaxTime=04:00:00 State=UP\n";
        assert_eq!(partition_max_time(partitions, None), Some(None));
        assert_eq!(
            partition_max_time(partitions, Some("short")),
            Some(Some(14_400))
        );
        assert_eq!(partition_max_time(partitions, Some("long")), None);
        let job = "JobId=2 ArrayJobId=1 ArrayTaskId=0 JobName=job.sh\n   \
                   RunTime=00:00:04 TimeLimit=00:01:00 TimeMin=N/A\n";
        assert_eq!(time_left_from_job(job), Some(56));
    }
}
