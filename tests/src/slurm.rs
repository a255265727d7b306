//! A real one-node Slurm cluster in a scratch folder, for the cluster tests: its own munge
//! key and socket, slurm.conf with free ports, `slurmctld -c` (clean state) and `slurmd`,
//! all started as background processes and stopped by their PIDs (see `shared/slurm.md`).
//!
//! [`Cluster`]'s Drop cancels every job, waits (bounded) for the queue to empty, kills any
//! job process still carrying this cluster's `SLURM_CONF`, then stops slurmd, slurmctld and
//! munged: nothing outlives a test, even one that fails.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

use crate::{wait_for, TempDir};

/// The packages `.ci/run` installs for these tests.
pub const PACKAGES: &str = "slurmctld slurmd slurm-client munge";

/// A running one-node cluster.
pub struct Cluster {
    /// Scratch folder holding every file of the cluster.
    pub dir: TempDir,
    /// Its slurm.conf (export as SLURM_CONF for the client commands).
    pub conf: PathBuf,
    daemons: Vec<(&'static str, Child)>,
    /// From the first daemon's start to the node reported `idle`.
    pub started_in: Duration,
}

fn find(program: &str) -> Result<PathBuf> {
    for dir in [
        "/usr/sbin",
        "/usr/bin",
        "/sbin",
        "/bin",
        "/usr/local/sbin",
        "/usr/local/bin",
    ] {
        let p = Path::new(dir).join(program);
        if p.exists() {
            return Ok(p);
        }
    }
    bail!(
        "{program} is missing: install Slurm with `apt-get install -y --no-install-recommends {PACKAGES}` (.ci/run does)"
    )
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn is_root() -> bool {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata("/proc/self").is_ok_and(|m| m.uid() == 0)
}

impl Cluster {
    /// Starts a cluster whose node advertises `cpus` CPUs, with `MaxArraySize` as given,
    /// `KillWait=5` and the main scheduling pass every 2 s (default 60 s: a task released by
    /// an array's throttle could wait that long to start).
    pub fn start(cpus: usize, max_array_size: u64) -> Result<Cluster> {
        if !is_root() {
            bail!("the Slurm tests run slurmctld and slurmd as root (CI runs as root)");
        }
        let (munged, mungekey) = (find("munged")?, find("mungekey")?);
        let (slurmctld, slurmd) = (find("slurmctld")?, find("slurmd")?);
        find("sbatch")?;
        let dir = TempDir::new("slurm");
        let d = dir.0.clone();
        for (sub, mode) in [
            ("key", 0o700),
            ("sock", 0o755),
            ("state", 0o755),
            ("spool", 0o755),
        ] {
            let p = d.join(sub);
            std::fs::create_dir_all(&p)?;
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode))?;
        }
        let key = d.join("key/munge.key");
        let out = Command::new(&mungekey)
            .arg("--create")
            .arg(format!("--keyfile={}", key.display()))
            .output()?;
        if !out.status.success() {
            bail!("mungekey: {}", String::from_utf8_lossy(&out.stderr));
        }
        let socket = d.join("sock/munge.socket");
        let conf = d.join("slurm.conf");
        let (ctld_port, d_port) = (free_port()?, free_port()?);
        let p = |name: &str| d.join(name).display().to_string();
        std::fs::write(
            &conf,
            format!(
                "ClusterName=sweeptest\nSlurmctldHost=localhost\nSlurmctldPort={ctld_port}\n\
                 SlurmdPort={d_port}\nSlurmUser=root\nSlurmdUser=root\nAuthType=auth/munge\n\
                 CredType=cred/munge\nAuthInfo=socket={}\nStateSaveLocation={}\n\
                 SlurmdSpoolDir={}\nSlurmctldPidFile={}\nSlurmdPidFile={}\n\
                 SlurmctldLogFile={}\nSlurmdLogFile={}\nProctrackType=proctrack/linuxproc\n\
                 TaskPlugin=task/none\nSelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
                 AccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\n\
                 JobCompType=jobcomp/none\nMpiDefault=none\nMailProg=/usr/bin/true\nReturnToService=2\n\
                 KillWait=5\nMaxArraySize={max_array_size}\nSlurmdParameters=config_overrides\n\
                 SchedulerParameters=sched_interval=2\n\
                 NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
                 PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
                socket.display(),
                p("state"),
                p("spool"),
                p("slurmctld.pid"),
                p("slurmd.pid"),
                p("slurmctld.log"),
                p("slurmd.log"),
            ),
        )?;
        let started = Instant::now();
        let mut cluster = Cluster {
            dir,
            conf: conf.clone(),
            daemons: Vec::new(),
            started_in: Duration::ZERO,
        };
        let log =
            |name: &str| -> Result<std::fs::File> { Ok(std::fs::File::create(d.join(name))?) };
        let child = Command::new(&munged)
            .arg("--foreground")
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--pid-file={}", p("munged.pid")))
            .arg(format!("--log-file={}", p("munged.log")))
            .arg(format!("--seed-file={}", p("state/munge.seed")))
            .stdin(Stdio::null())
            .stdout(log("munged.out")?)
            .stderr(log("munged.err")?)
            .spawn()
            .context("starting munged")?;
        cluster.daemons.push(("munged", child));
        wait_for("the munge socket", Duration::from_secs(10), || {
            socket.exists().then_some(())
        })
        .with_context(|| cluster.logs())?;
        let child = Command::new(&slurmctld)
            .args(["-c", "-D", "-f"])
            .arg(&conf)
            .env("SLURM_CONF", &conf)
            .stdin(Stdio::null())
            .stdout(log("slurmctld.out")?)
            .stderr(log("slurmctld.err")?)
            .spawn()
            .context("starting slurmctld")?;
        cluster.daemons.push(("slurmctld", child));
        let child = Command::new(&slurmd)
            .args(["-D", "-N", "localhost", "-f"])
            .arg(&conf)
            .env("SLURM_CONF", &conf)
            .stdin(Stdio::null())
            .stdout(log("slurmd.out")?)
            .stderr(log("slurmd.err")?)
            .spawn()
            .context("starting slurmd")?;
        cluster.daemons.push(("slurmd", child));
        wait_for("the Slurm node to be idle", Duration::from_secs(30), || {
            let out = cluster.run("sinfo", &["-h", "-o", "%T"]).ok()?;
            (String::from_utf8_lossy(&out.stdout).trim() == "idle").then_some(())
        })
        .with_context(|| cluster.logs())?;
        cluster.started_in = started.elapsed();
        Ok(cluster)
    }

    /// A client command of this cluster (`SLURM_CONF` set).
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf).stdin(Stdio::null());
        c
    }

    /// Runs a client command to its end (at most 60 s).
    pub fn run(&self, program: &str, args: &[&str]) -> Result<Output> {
        let mut child = self
            .command(program)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("running {program}"))?;
        let start = Instant::now();
        while child.try_wait()?.is_none() {
            if start.elapsed() > Duration::from_secs(60) {
                let _ = child.kill();
                bail!("{program} {args:?} did not end within 60 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(child.wait_with_output()?)
    }

    /// Runs a client command and returns its standard output; fails unless it exits 0.
    pub fn ok(&self, program: &str, args: &[&str]) -> Result<String> {
        let out = self.run(program, args)?;
        if !out.status.success() {
            bail!(
                "{program} {args:?}: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// Job ids in the queue (`JOB_TASK` for array tasks), with their state.
    pub fn queue(&self) -> Result<Vec<(String, String)>> {
        Ok(self
            .ok("squeue", &["-h", "-o", "%i %T"])?
            .lines()
            .filter_map(|l| l.split_once(' '))
            .map(|(i, s)| (i.to_string(), s.trim().to_string()))
            .collect())
    }

    /// `scontrol show job ID` as Key=Value pairs (finished jobs stay for MinJobAge, 300 s).
    pub fn job(&self, id: &str) -> Result<HashMap<String, String>> {
        let text = self.ok("scontrol", &["show", "job", id])?;
        Ok(text
            .split_whitespace()
            .filter_map(|w| w.split_once('='))
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect())
    }

    /// The daemons' log tails, for failure messages.
    pub fn logs(&self) -> String {
        let mut s = String::new();
        for name in ["munged.log", "munged.err", "slurmctld.log", "slurmd.log"] {
            let text = std::fs::read_to_string(self.dir.join(name)).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            s += &format!(
                "--- {name}\n{}\n",
                lines[lines.len().saturating_sub(15)..].join("\n")
            );
        }
        s
    }

    /// Kills (KILL) every process that runs with this cluster's SLURM_CONF and a job id: job
    /// processes left behind.
    fn kill_job_processes(&self) {
        let needle = format!("SLURM_CONF={}", self.conf.display());
        let Ok(entries) = std::fs::read_dir("/proc") else {
            return;
        };
        let me = std::process::id();
        for e in entries.flatten() {
            let Some(pid) = e.file_name().to_str().and_then(|p| p.parse::<u32>().ok()) else {
                continue;
            };
            if pid == me {
                continue;
            }
            let Ok(env) = std::fs::read(format!("/proc/{pid}/environ")) else {
                continue;
            };
            let vars: Vec<&[u8]> = env.split(|b| *b == 0).collect();
            let ours = vars.contains(&needle.as_bytes());
            let job = vars.iter().any(|v| v.starts_with(b"SLURM_JOB_ID="));
            if ours && job {
                let _ = Command::new("kill")
                    .args(["-KILL", &pid.to_string()])
                    .status();
            }
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.run("scancel", &["--user=root"]);
        let _ = wait_for("the queue to empty", Duration::from_secs(20), || {
            self.queue().ok().filter(|q| q.is_empty()).map(|_| ())
        });
        self.kill_job_processes();
        // slurmd, then slurmctld, then munged.
        while let Some((_, mut child)) = self.daemons.pop() {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let start = Instant::now();
            while child.try_wait().ok().flatten().is_none() {
                if start.elapsed() > Duration::from_secs(5) {
                    let _ = child.kill();
                    let _ = child.wait();
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        self.kill_job_processes();
    }
}
