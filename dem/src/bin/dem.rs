//! `dem`: run one uplift test, prepare a packing, or benchmark the contact phase.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use clap::{Parser, Subcommand};
use dem::{packing, uplift, Control, Limits, Packing, Scene};

/// 2D discrete-element engine for the dynamic plate uplift test (reduced units: m, d, g).
#[derive(Parser)]
#[command(name = "dem", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one uplift test: prepare the scene's packing (or load it), pull the plate, print the
    /// result as JSON (without the time series; `--out` gets the full result).
    Run {
        /// Scene file (JSON, fields of the contract; `{}` is the paper's default scene).
        scene: PathBuf,
        /// Write the full result, time series included, to this file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Use this packing (from `dem prepare`) instead of preparing one.
        #[arg(long)]
        packing: Option<PathBuf>,
        /// Rayon threads, at most the cores this process may use (default: all of them).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress lines on standard error.
        #[arg(long)]
        quiet: bool,
        /// Set the fidelity knobs of a preset over the scene's: `paper` (dt_fraction 1/20, no
        /// early stop) or `draft` (dt_fraction 1/10, early stop 1 d after the peak, no F_post);
        /// docs/accuracy.md measures what each gives up.
        #[arg(long, value_parser = ["paper", "draft"])]
        preset: Option<String>,
        /// Write the snapshot at the peak as VTK XML PolyData (`DIR/peak.vtp`: grains as
        /// points, contacts as lines, for ParaView and OVITO) into this folder, made if
        /// missing; sets `snapshot_at_peak` (the test is replayed to its peak).
        #[arg(long, value_name = "DIR")]
        vtk: Option<PathBuf>,
        /// With --vtk, also write the grains every DT [t_g] of the test (and at its first and
        /// last steps) as DIR/frame-NNNNN.vtp and their series DIR/frames.pvd (ParaView and
        /// OVITO play it); at most 2,000 frames.
        #[arg(long, value_name = "DT", requires = "vtk")]
        frame_interval: Option<f64>,
    },
    /// Prepare the settled packing of a scene and write it to a file.
    Prepare {
        /// Scene file (JSON).
        scene: PathBuf,
        /// Packing file to write.
        #[arg(long)]
        out: PathBuf,
        /// Rayon threads, at most the cores this process may use (default: all of them).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress lines on standard error.
        #[arg(long)]
        quiet: bool,
    },
    /// Benchmark the contact phase on a dense settled packing; prints one JSON line.
    Bench {
        /// Approximate number of free grains.
        #[arg(long, default_value_t = 2800)]
        grains: usize,
        /// Timed steps.
        #[arg(long, default_value_t = 20000)]
        steps: u64,
        /// Rayon threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Reuse the settled packing in this file if it exists, else prepare and write it.
        #[arg(long)]
        packing: Option<PathBuf>,
        /// Step this many side-by-side copies of the packing (a periodic packing tiles
        /// without a seam): large systems without settling them.
        #[arg(long, default_value_t = 1)]
        tile: usize,
        /// Number the free grains in this order before stepping: packing (as settled, row by
        /// row), shuffled (no spatial order) or morton (Z-order over 1 d cells).
        #[arg(long, default_value = "packing")]
        order: dem::bench::GrainOrder,
    },
    /// Write a prepared packing as a LAMMPS data file (DATA) and its include file (DATA.in:
    /// the contact law, time step and masses) for bench/lammps/in.uplift-same, which runs
    /// the same uplift test in LAMMPS. Prints the plate cut out of it as JSON.
    LammpsData {
        /// Scene file (JSON): its geometry, material and seed must be the packing's.
        scene: PathBuf,
        /// The packing (from `dem prepare`).
        #[arg(long)]
        packing: PathBuf,
        /// The data file to write (the include file goes beside it, as DATA.in).
        #[arg(long)]
        out: PathBuf,
        /// Also write the packing as LAMMPS gets it (no tangential contact history, which a
        /// data file cannot hold), for `dem run --packing`: the paired run's starting point.
        #[arg(long)]
        bare_packing: Option<PathBuf>,
        /// Also write our contact force on every grain at t = 0 (`id fx fy`, mg) from the
        /// same state, to compare with LAMMPS' setup forces.
        #[arg(long)]
        forces: Option<PathBuf>,
    },
    /// Print the scene fields (name, unit, default, range, meaning): as JSON (the table the
    /// coordinator serves as `GET /api/fields`), or as the Markdown of README's table.
    Fields {
        /// Markdown instead of JSON.
        #[arg(long)]
        markdown: bool,
        /// Rewrite the generated blocks (`<!-- begin: NAME -->` ... `<!-- end: NAME -->`)
        /// of these Markdown files in place with this build's tables.
        #[arg(long, num_args = 1.., value_name = "FILE")]
        refresh: Vec<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli: Cli = match cli::parse("dem") {
        Ok(c) => c,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dem: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// User + system CPU time of this process [s], from /proc/self/stat (Linux; `None` elsewhere).
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    // Linux reports these in clock ticks of 1/100 s (USER_HZ) on every mainstream platform.
    Some((utime + stime) / 100.0)
}

/// The rayon pool of `--threads`: at least 1 and at most the cores this process may use
/// (`available_parallelism`: the machine's, or fewer under a CPU mask or cgroup quota).
/// More threads than cores only slow a run, and an unbounded count would spawn threads
/// until the process is killed.
fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        if t == 0 {
            return Err(anyhow!("--threads must be at least 1"));
        }
        if t > cores {
            return Err(anyhow!(
                "--threads {t} is more than the {cores} cores this process may use"
            ));
        }
        b = b.num_threads(t);
    }
    b.build().context("cannot start the thread pool")
}

fn read_scene(path: &Path) -> Result<Scene> {
    read_scene_with(path, None)
}

/// Reads a scene, sets the knobs of `preset` over it, and validates the result.
fn read_scene_with(path: &Path, preset: Option<dem::Preset>) -> Result<Scene> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut scene: Scene = serde_json::from_str(&text)
        .with_context(|| format!("{}: invalid scene", path.display()))?;
    if let Some(p) = preset {
        p.apply(&mut scene);
        // The draft's early stop gets the guard the service derives for it (docs/service.md).
        if scene.stop_after_peak.is_some() && scene.stop_after_peak_not_before.is_none() {
            scene.stop_after_peak_not_before = Some(scene.peak_guard_time());
        }
    }
    scene
        .validate(&Limits::default())
        .with_context(|| format!("{}: invalid scene", path.display()))?;
    Ok(scene)
}

/// A progress printer for standard error: one line per 10 %.
fn progress(label: &'static str, quiet: bool) -> impl Fn(f64) + Sync {
    let last = std::sync::atomic::AtomicU32::new(0);
    move |f: f64| {
        let decile = (f * 10.0).floor() as u32;
        if !quiet && decile > last.swap(decile, std::sync::atomic::Ordering::Relaxed) {
            eprintln!("{label}: {:>3.0} %", f * 100.0);
        }
    }
}

/// Most frames `dem run --frame-interval` writes.
const MAX_FRAMES: usize = 2_000;

/// Runs the test writing each frame as `dir/frame-NNNNN.vtp` as it comes, then
/// `dir/frames.pvd`, their series with each frame's time [t_g].
fn run_with_frames(
    scene: &Scene,
    packing: &Packing,
    ctl: &Control,
    interval: f64,
    dir: &Path,
) -> Result<uplift::UpliftResult> {
    let mut written: Vec<(f64, String)> = Vec::new();
    let mut failed: Option<anyhow::Error> = None;
    let mut on_frame = |snap: dem::snapshot::Snapshot| {
        let name = format!("frame-{:05}.vtp", written.len());
        let path = dir.join(&name);
        match std::fs::write(&path, dem::vtk::polydata(&snap)) {
            Ok(()) => {
                written.push((snap.t, name));
                std::ops::ControlFlow::Continue(())
            }
            Err(e) => {
                failed = Some(anyhow!(e).context(format!("cannot write {}", path.display())));
                std::ops::ControlFlow::Break(())
            }
        }
    };
    let result = uplift::run_with_frames(
        scene,
        packing,
        &uplift::Options::default(),
        ctl,
        interval,
        &mut on_frame,
    );
    if let Some(e) = failed {
        return Err(e);
    }
    let result = result?;
    let frames: Vec<dem::vtk::Frame<'_>> = written
        .iter()
        .map(|(t, file)| dem::vtk::Frame { t: *t, file })
        .collect();
    let pvd = dir.join("frames.pvd");
    std::fs::write(&pvd, dem::vtk::collection(&frames))
        .with_context(|| format!("cannot write {}", pvd.display()))?;
    Ok(result)
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            scene,
            out,
            packing: packing_file,
            threads,
            quiet,
            preset,
            vtk,
            frame_interval,
        } => {
            let preset = preset.as_deref().and_then(dem::Preset::from_name);
            let mut scene = read_scene_with(&scene, preset)?;
            if let Some(dt) = frame_interval {
                if !(dt.is_finite() && dt > 0.0) {
                    return Err(anyhow!(
                        "--frame-interval must be a time above 0 t_g, got {dt}"
                    ));
                }
                // Frames at t = 0, every dt and at the end: as many as the series would hold.
                let frames = (scene.expected_duration() / dt).floor() + 2.0;
                if frames > MAX_FRAMES as f64 {
                    return Err(anyhow!(
                        "--frame-interval {dt} t_g makes about {frames:.0} frames of this {:.3} t_g test, more than {MAX_FRAMES}: choose at least {:.3e} t_g",
                        scene.expected_duration(),
                        scene.expected_duration() / (MAX_FRAMES - 2) as f64
                    ));
                }
            }
            if let Some(dir) = &vtk {
                scene.snapshot_at_peak = true;
                // Made before the run, so that a folder that cannot be written fails at once.
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot make {}", dir.display()))?;
            }
            let pool = pool(threads)?;
            pool.install(|| -> Result<()> {
                let packing = match packing_file {
                    Some(p) => {
                        let bytes = std::fs::read(&p)
                            .with_context(|| format!("cannot read {}", p.display()))?;
                        Packing::from_bytes(&bytes).with_context(|| format!("{}", p.display()))?
                    }
                    None => {
                        let report = progress("packing", quiet);
                        let ctl = Control {
                            progress: Some(&report),
                            cancel: None,
                        };
                        packing::prepare(&scene.packing_params(), &ctl)?
                    }
                };
                let report = progress("uplift", quiet);
                let ctl = Control {
                    progress: Some(&report),
                    cancel: None,
                };
                let result = match (frame_interval, &vtk) {
                    (Some(dt), Some(dir)) => run_with_frames(&scene, &packing, &ctl, dt, dir)?,
                    _ => uplift::run(&scene, &packing, &ctl)?,
                };
                for w in &result.warnings {
                    eprintln!("dem: warning: {w}");
                }
                if let Some(dir) = &vtk {
                    let snapshot = result
                        .snapshot
                        .as_ref()
                        .ok_or_else(|| anyhow!("the run recorded no snapshot for --vtk"))?;
                    let path = dir.join("peak.vtp");
                    std::fs::write(&path, dem::vtk::polydata(snapshot))
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    if !quiet {
                        eprintln!(
                            "dem: wrote {} ({} grains, {} contacts at t = {} t_g)",
                            path.display(),
                            snapshot.len(),
                            snapshot.contacts.i.len(),
                            snapshot.t
                        );
                    }
                }
                if let Some(path) = out {
                    let text = serde_json::to_string_pretty(&result)?;
                    std::fs::write(&path, text)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                }
                let mut summary = serde_json::to_value(&result)?;
                if let Some(obj) = summary.as_object_mut() {
                    obj.remove("series");
                    obj.remove("snapshot");
                    obj.insert("packing".into(), serde_json::to_value(packing.stats)?);
                }
                let mut stdout = std::io::stdout().lock();
                writeln!(stdout, "{}", serde_json::to_string_pretty(&summary)?)?;
                Ok(())
            })
        }
        Command::Prepare {
            scene,
            out,
            threads,
            quiet,
        } => {
            let scene = read_scene(&scene)?;
            let pool = pool(threads)?;
            let packing = pool.install(|| {
                let report = progress("packing", quiet);
                let ctl = Control {
                    progress: Some(&report),
                    cancel: None,
                };
                packing::prepare(&scene.packing_params(), &ctl)
            })?;
            std::fs::write(&out, packing.to_bytes())
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "{}",
                serde_json::json!({
                    "out": out,
                    "grains": packing.grains.len(),
                    "stats": packing.stats,
                })
            );
            Ok(())
        }
        Command::LammpsData {
            scene,
            packing,
            out,
            bare_packing,
            forces,
        } => {
            let scene = read_scene(&scene)?;
            let bytes = std::fs::read(&packing)
                .with_context(|| format!("cannot read {}", packing.display()))?;
            let packing =
                Packing::from_bytes(&bytes).with_context(|| format!("{}", packing.display()))?;
            let export = dem::lammps::export(&scene, &packing)?;
            let write = |path: &Path, text: &[u8]| {
                std::fs::write(path, text)
                    .with_context(|| format!("cannot write {}", path.display()))
            };
            write(&out, export.data.as_bytes())?;
            let mut include = out.clone().into_os_string();
            include.push(".in");
            write(Path::new(&include), export.include.as_bytes())?;
            if let Some(p) = bare_packing {
                write(&p, &export.packing.to_bytes())?;
            }
            if let Some(p) = forces {
                let mut text =
                    String::from("# id fx fy: contact force on the grain at t = 0 [mg]\n");
                for (k, f) in export.forces.iter().enumerate() {
                    text.push_str(&format!("{} {:.17e} {:.17e}\n", k + 1, f.x, f.y));
                }
                write(&p, text.as_bytes())?;
            }
            println!(
                "{}",
                serde_json::json!({"atoms": export.forces.len(), "plate": export.plate,
                                   "contacts_per_grain": export.contacts_per_grain,
                                   "packing": packing.stats, "dt": scene.time_step()})
            );
            Ok(())
        }
        Command::Fields { markdown, refresh } => {
            for path in &refresh {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                let (fresh, stale) = dem::fields::markdown::refresh(&text);
                if !stale.is_empty() {
                    std::fs::write(path, fresh)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    eprintln!("{}: refreshed {}", path.display(), stale.join(", "));
                }
            }
            if !refresh.is_empty() {
                return Ok(());
            }
            if markdown {
                print!("{}", dem::fields::markdown::scene_table());
            } else {
                println!(
                    "{}",
                    serde_json::to_string_pretty(dem::fields::SCENE_FIELDS)?
                );
            }
            Ok(())
        }
        Command::Bench {
            grains,
            steps,
            threads,
            packing: packing_file,
            tile,
            order,
        } => {
            if grains < 100 {
                return Err(anyhow!("--grains must be at least 100"));
            }
            let pool = pool(Some(threads))?;
            let result = pool.install(|| -> Result<_> {
                let packing = match &packing_file {
                    Some(p) if p.exists() => {
                        let bytes = std::fs::read(p)
                            .with_context(|| format!("cannot read {}", p.display()))?;
                        Packing::from_bytes(&bytes).with_context(|| format!("{}", p.display()))?
                    }
                    _ => dem::bench::bench_packing(grains)?,
                };
                if let Some(p) = packing_file.as_ref().filter(|p| !p.exists()) {
                    std::fs::write(p, packing.to_bytes())
                        .with_context(|| format!("cannot write {}", p.display()))?;
                }
                let packing = if tile > 1 {
                    dem::bench::tiled(&packing, tile)
                } else {
                    packing
                };
                let packing = dem::bench::reordered(&packing, order);
                let cpu0 = process_cpu_seconds();
                let r = dem::bench::run(&packing, steps, threads)?;
                Ok((r, cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a)))
            })?;
            let (result, cpu) = result;
            let mut line = serde_json::to_value(&result)?;
            if let (Some(obj), Some(cpu)) = (line.as_object_mut(), cpu) {
                // CPU time of the process over the timed steps (all threads): on a shared
                // machine, grain-steps per CPU second is what the code costs.
                obj.insert("cpu_s".into(), cpu.into());
                if cpu > 0.0 {
                    let per_cpu = result.grains as f64 * result.steps as f64 / cpu;
                    obj.insert("grain_steps_per_cpu_s".into(), per_cpu.into());
                }
            }
            if let (Some(obj), Some(rss)) = (line.as_object_mut(), peak_rss_bytes()) {
                // Peak RSS of the whole process (packing, system, allocator) over the run.
                obj.insert("peak_rss_bytes".into(), rss.into());
                obj.insert(
                    "rss_bytes_per_grain".into(),
                    (rss as f64 / result.grains as f64).into(),
                );
            }
            println!("{}", serde_json::to_string(&line)?);
            Ok(())
        }
    }
}

/// Peak resident set size of this process so far (VmHWM of /proc/self/status) [bytes];
/// `None` where that file does not exist.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
