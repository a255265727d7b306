//! The sbatch script of a [`Plan`]: the `#SBATCH` lines (array and throttle, cpus per task,
//! time, the drain signal, partition, account, the user's own options) and the `exec` of
//! the worker with the flags that make it drain before the allocation ends. The token is
//! never written into it.

use std::fmt::Write as _;

use super::{Plan, Request, Work};
use crate::slurm::format_duration;

/// Quotes a word for bash when it needs it.
pub fn shell_quote(word: &str) -> String {
    let plain = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:=@%+,".contains(c));
    if plain {
        word.to_string()
    } else {
        format!("'{}'", word.replace('\'', r"'\''"))
    }
}

/// The sbatch script of the plan (its `--array` is the first array's; `worker sbatch --submit`
/// gives each array its own on the command line).
pub fn render(req: &Request, work: &Work, plan: &Plan) -> String {
    let mut s = String::new();
    let cpus = req.slots * req.threads;
    let _ = writeln!(s, "#!/bin/bash");
    let _ = writeln!(
        s,
        "# Workers for sweep {} ({:?}) of {}, written by `worker sbatch` (worker {}).",
        req.sweep,
        req.sweep_name,
        req.server,
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(
        s,
        "# Work left: {} jobs ({} packings), about {:.0} core s at {:.3e} grain-steps per core s;",
        work.jobs, work.packing_jobs, work.core_seconds, work.grain_steps_per_core_second
    );
    let _ = writeln!(
        s,
        "# the largest job about {:.1} core s.",
        work.largest_job_core_seconds
    );
    let _ = writeln!(
        s,
        "# {} tasks x {} slots x {} threads; --time {}: {}.",
        plan.tasks,
        req.slots,
        req.threads,
        format_duration(plan.time_s),
        plan.time_reason
    );
    let _ = writeln!(
        s,
        "# The worker drains {} s before the limit (Slurm's TERM comes then too): a job that",
        plan.signal_s
    );
    let _ = writeln!(
        s,
        "# cannot finish within {} s is handed back uncharged; a task exits after {} s without work.",
        plan.grace_s, plan.idle_s
    );
    match &req.token_file {
        Some(f) => {
            let _ = writeln!(
                s,
                "# The token is not in this file: the workers read it from {} (owner-only).",
                f.display()
            );
        }
        None => {
            let _ = writeln!(
                s,
                "# The token is not in this file: the workers read SWEEP_TOKEN from the environment"
            );
            let _ = writeln!(s, "# that sbatch passes on from the submitting shell.");
        }
    }
    if plan.arrays.len() > 1 {
        let _ = writeln!(
            s,
            "# {} arrays (at most {} tasks each): submit this file once per array:",
            plan.arrays.len(),
            plan.max_array
        );
        for c in &plan.arrays {
            let _ = writeln!(s, "#   sbatch --array={} THIS_FILE", c.spec());
        }
    }
    for note in &plan.notes {
        let _ = writeln!(s, "# Note: {note}");
    }
    let _ = writeln!(s, "#SBATCH --job-name={}", req.job_name);
    let _ = writeln!(s, "#SBATCH --array={}", plan.arrays[0].spec());
    let _ = writeln!(s, "#SBATCH --ntasks=1");
    let _ = writeln!(s, "#SBATCH --cpus-per-task={cpus}");
    let _ = writeln!(s, "#SBATCH --time={}", format_duration(plan.time_s));
    let _ = writeln!(s, "#SBATCH --signal=B:TERM@{}", plan.signal_s);
    let _ = writeln!(s, "#SBATCH --output={}", req.output);
    if let Some(p) = &req.partition {
        let _ = writeln!(s, "#SBATCH --partition={p}");
    }
    if let Some(a) = &req.account {
        let _ = writeln!(s, "#SBATCH --account={a}");
    }
    for opt in &req.sbatch_options {
        let _ = writeln!(s, "#SBATCH {opt}");
    }
    let mut cmd = vec![
        "exec".to_string(),
        shell_quote(&req.worker_bin.to_string_lossy()),
        "--server".into(),
        shell_quote(&req.server),
        "--slots".into(),
        req.slots.to_string(),
        "--threads".into(),
        req.threads.to_string(),
        "--exit-when-idle".into(),
        plan.idle_s.to_string(),
        "--drain-before".into(),
        plan.signal_s.to_string(),
        "--grace-s".into(),
        plan.grace_s.to_string(),
    ];
    if let Some(f) = &req.token_file {
        cmd.push("--token-file".into());
        cmd.push(shell_quote(&f.to_string_lossy()));
    }
    if let Some(f) = &req.ca_file {
        cmd.push("--ca-file".into());
        cmd.push(shell_quote(&f.to_string_lossy()));
    }
    let _ = writeln!(
        s,
        "# exec: the worker is the batch shell itself, so the TERM of --signal=B: reaches it."
    );
    let _ = writeln!(s, "{}", cmd.join(" "));
    s
}

#[cfg(test)]
mod tests {
    use super::super::plan;
    use super::super::tests::{request, work};
    use super::*;

    #[test]
    fn the_script_never_holds_the_token_and_runs_the_worker_as_the_batch_shell() {
        let mut req = request();
        req.partition = Some("short".into());
        req.account = Some("granular".into());
        req.sbatch_options = vec!["--qos=normal".into(), "--mem-per-cpu=2G".into()];
        req.token_file = Some("/home/u/.config/sweep/token".into());
        req.ca_file = Some("/home/u/site ca.pem".into());
        req.throttle = Some(2);
        req.tasks = Some(16);
        let w = work(16, 48.0, 3.0);
        let p = plan(&req, &w).unwrap();
        let script = render(&req, &w, &p);
        assert!(script.starts_with("#!/bin/bash\n"));
        for line in [
            "#SBATCH --array=0-15%2",
            "#SBATCH --cpus-per-task=1",
            "#SBATCH --time=00:02:00",
            "#SBATCH --signal=B:TERM@60",
            "#SBATCH --partition=short",
            "#SBATCH --account=granular",
            "#SBATCH --qos=normal",
            "#SBATCH --mem-per-cpu=2G",
        ] {
            assert!(
                script.lines().any(|l| l == line),
                "{line} missing:\n{script}"
            );
        }
        let exec = script.lines().last().unwrap();
        assert!(exec.starts_with("exec /opt/sweep/bin/worker --server https://login1.example.org:8443 --slots 1 --threads 1"), "{exec}");
        assert!(exec.contains("--token-file /home/u/.config/sweep/token"));
        assert!(exec.contains("--ca-file '/home/u/site ca.pem'"));
        assert!(exec.contains("--drain-before 60 --grace-s 45"));
        assert!(!script.contains("--token "));
        // Every #SBATCH line comes before the first command (sbatch stops reading there).
        let first_cmd = script.lines().position(|l| !l.starts_with('#')).unwrap();
        assert!(script
            .lines()
            .skip(first_cmd)
            .all(|l| !l.starts_with("#SBATCH")));
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
    }
}
