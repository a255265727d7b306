//! The depth study of docs/validation.md: is alpha/model lower at H/B = 3 and 4 than at 1
//! and 2, and what sets it? B = 10 d, 8 realisations per point: alpha at tau = 1 and over
//! five acceleration times (the 1/alpha against tau fits give beta and an effective t_w per
//! depth), the quasi-static plateau, the elastic wave's travel time measured with a small
//! plate pulse, and the modelling choices the paper leaves open (plate construction, packing
//! protocol, domain width, floor clearance; the domain width at H/B = 4 too), each compared on
//! the same packings or seeds.
//!
//! Run (2.2e10 grain-steps of uplift tests and about 70 packings: some 20 core-minutes on an
//! idle core, 2.3 hours summed over jobs on the shared 2-core machine it was measured on).
//! Raw results are cached by job, so a second run measures only what the cache lacks and
//! re-renders; the cache is written after every packing's jobs, so an interrupted run loses
//! little:
//!   nice -n 19 cargo run --release -p dem --example depth_study
//! Options: `--cache FILE` (default docs/validation/depth-runs.json), `--out FILE` (default
//! docs/validation/depth.md), `--render-only`, `--parts depth,wave,...`.

mod analysis;
mod plan;
mod render;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use dem::packing::{prepare_with, Protocol};
use dem::wave::{Pulse, WaveMeasurement};
use dem::{uplift, Control, Packing, PackingParams};
use plan::{Job, Work};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// One finished uplift test.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    /// What ran.
    pub job: Job,
    /// Peak drag F0 [mg].
    pub f0: f64,
    /// Time of the peak [t_g].
    pub t_peak: f64,
    /// Quasi-static capacity N_gamma M_h g of the achieved plate [mg].
    pub f_s: f64,
    /// Hydrostatic mass rho B H d [m].
    pub m_h: f64,
    /// Model wave time (H/d) t_c [t_g].
    pub t_w: f64,
    /// Bulk density [m/d^3].
    pub rho: f64,
    /// Plate grains [-], achieved width [d] and depth [d], mass [m].
    pub plate_grains: usize,
    pub plate_width: f64,
    pub plate_depth: f64,
    pub plate_mass: f64,
    /// Steps and grains [-], wall time [s], ledger closure [-].
    pub steps: u64,
    pub grains: usize,
    pub wall_s: f64,
    pub closure: f64,
}

/// One wave pulse measurement.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WaveRecord {
    /// What ran.
    pub job: Job,
    /// The measurement.
    pub wave: WaveMeasurement,
    /// Loaded contacts per free grain at t = 0 (z/2 counting each contact once) [-].
    pub contacts_per_grain: f64,
    /// Wall time [s].
    pub wall_s: f64,
}

/// One prepared packing.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PackingRecord {
    /// What it was prepared for, and the protocol.
    pub params: PackingParams,
    pub protocol: String,
    /// Grains [-], packing fraction [-], bulk density [m/d^3], settling [t_g], wall [s].
    pub grains: usize,
    pub packing_fraction: f64,
    pub rho: f64,
    pub settle_time: f64,
    pub wall_s: f64,
}

/// Everything measured.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StudyData {
    /// dem::VERSION.
    pub dem_version: String,
    pub runs: Vec<Record>,
    pub waves: Vec<WaveRecord>,
    pub packings: Vec<PackingRecord>,
}

fn protocol(name: &str) -> Protocol {
    match name {
        "straightforward" => Protocol::straightforward(),
        _ => Protocol::default(),
    }
}

fn run_job(job: &Job, p: &Packing, data: &Mutex<StudyData>) {
    let t = Instant::now();
    match job.work {
        Work::Uplift => {
            let r = uplift::run_with(&job.scene, p, &job.options, &Control::none())
                .unwrap_or_else(|e| panic!("uplift {} failed: {e}", job.key()));
            let rec = Record {
                job: job.clone(),
                f0: r.f0,
                t_peak: r.t_peak,
                f_s: r.f_s,
                m_h: r.m_h,
                t_w: r.t_w,
                rho: r.rho,
                plate_grains: r.plate.grains,
                plate_width: r.plate.width,
                plate_depth: r.plate.depth,
                plate_mass: r.plate.mass,
                steps: r.steps,
                grains: r.grains,
                wall_s: r.wall_s,
                closure: r.ledger.closure,
            };
            data.lock().expect("lock").runs.push(rec);
        }
        Work::Wave => {
            let (sys, _) = uplift::initial_system(&job.scene, p, &job.options, &Control::none())
                .expect("initial system");
            let contacts = sys.sums.loaded as f64 / sys.grains.n_free as f64;
            let w = dem::wave::measure(
                &job.scene,
                p,
                &job.options,
                &Pulse::default(),
                &Control::none(),
            )
            .unwrap_or_else(|e| panic!("wave {} failed: {e}", job.key()));
            data.lock().expect("lock").waves.push(WaveRecord {
                job: job.clone(),
                wave: w,
                contacts_per_grain: contacts,
                wall_s: t.elapsed().as_secs_f64(),
            });
        }
    }
}

fn save(data: &Mutex<StudyData>, cache: &PathBuf) {
    let d = data.lock().expect("lock");
    let json = serde_json::to_vec(&*d).expect("serialises");
    let tmp = cache.with_extension("json.tmp");
    std::fs::write(&tmp, json)
        .and_then(|_| std::fs::rename(&tmp, cache))
        .unwrap_or_else(|e| die(&format!("{}: {e}", cache.display())));
}

fn measure(previous: StudyData, parts: &Option<Vec<String>>, cache: &PathBuf) -> StudyData {
    let mut have: std::collections::BTreeSet<String> =
        previous.runs.iter().map(|r| r.job.key()).collect();
    have.extend(previous.waves.iter().map(|w| w.job.key()));
    let mut todo: BTreeMap<String, (usize, Vec<Job>)> = BTreeMap::new();
    for (order, job) in plan::jobs().into_iter().enumerate() {
        if parts.as_ref().is_some_and(|p| !p.contains(&job.part)) || !have.insert(job.key()) {
            continue;
        }
        let e = todo.entry(job.packing_key()).or_insert((order, Vec::new()));
        e.1.push(job);
    }
    let mut groups: Vec<(usize, Vec<Job>)> = todo.into_values().collect();
    groups.sort_by_key(|g| g.0);
    let total: usize = groups.iter().map(|g| g.1.len()).sum();
    eprintln!("{} packings, {total} jobs to run", groups.len());
    let data = Mutex::new(StudyData {
        dem_version: dem::VERSION.to_string(),
        ..previous
    });
    let done = std::sync::atomic::AtomicUsize::new(0);
    let started = Instant::now();
    groups.par_iter().for_each(|(_, jobs)| {
        let t = Instant::now();
        let params = jobs[0].scene.packing_params();
        let p = prepare_with(&params, &protocol(&jobs[0].protocol), &Control::none())
            .unwrap_or_else(|e| panic!("packing failed: {e}"));
        let rec = PackingRecord {
            params: params.clone(),
            protocol: jobs[0].protocol.clone(),
            grains: p.grains.len(),
            packing_fraction: p.stats.packing_fraction,
            rho: p.stats.bulk_density,
            settle_time: p.stats.settle_time,
            wall_s: t.elapsed().as_secs_f64(),
        };
        data.lock().expect("lock").packings.push(rec);
        // The row plate is built and settled once per packing.
        let row = jobs.iter().any(|j| j.options.plate.resettles()).then(|| {
            dem::plate::with_row_plate(&p, &jobs[0].scene, &Control::none())
                .unwrap_or_else(|e| panic!("row plate failed: {e}"))
        });
        for job in jobs {
            match (&row, job.options.plate.resettles()) {
                (Some(r), true) => run_job(job, r, &data),
                _ => run_job(job, &p, &data),
            }
        }
        let n = done.fetch_add(jobs.len(), std::sync::atomic::Ordering::Relaxed) + jobs.len();
        eprintln!(
            "  {n}/{total} jobs ({:.0} s; packing H/B = {} seed {} {})",
            started.elapsed().as_secs_f64(),
            params.depth_ratio,
            params.seed,
            jobs[0].protocol
        );
        save(&data, cache);
    });
    data.into_inner().expect("lock")
}

fn main() {
    let mut out = PathBuf::from("docs/validation/depth.md");
    let mut cache = PathBuf::from("docs/validation/depth-runs.json");
    let mut render_only = false;
    let mut parts: Option<Vec<String>> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => {
                out = args
                    .next()
                    .map(PathBuf::from)
                    .unwrap_or_else(|| die("--out needs a path"))
            }
            "--cache" => {
                cache = args
                    .next()
                    .map(PathBuf::from)
                    .unwrap_or_else(|| die("--cache needs a path"))
            }
            "--render-only" => render_only = true,
            "--parts" => {
                parts = Some(
                    args.next()
                        .unwrap_or_else(|| die("--parts needs a list"))
                        .split(',')
                        .map(str::to_string)
                        .collect(),
                )
            }
            "--help" | "-h" => {
                println!(
                    "depth_study [--out FILE.md] [--cache FILE.json] [--render-only] [--parts depth,wave,plate,protocol,domain]\n\
                     Measures alpha against depth, the wave speed and the modelling choices; writes docs/validation/depth.md."
                );
                return;
            }
            other => die(&format!("unknown argument {other}")),
        }
    }
    // Every test runs on one core; the packings run side by side on all cores.
    dem::par::set_min_parallel_items(usize::MAX);
    let previous: StudyData = match std::fs::read(&cache) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .unwrap_or_else(|e| die(&format!("{}: {e}", cache.display()))),
        Err(_) => StudyData::default(),
    };
    if let Some(dir) = cache.parent() {
        let _ = std::fs::create_dir_all(dir);
    }
    let data = if render_only {
        previous
    } else {
        measure(previous, &parts, &cache)
    };
    if !render_only {
        save(&Mutex::new(data.clone()), &cache);
    }
    let text = render::markdown(&data);
    std::fs::write(&out, text).unwrap_or_else(|e| die(&format!("{}: {e}", out.display())));
    eprintln!("wrote {}", out.display());
}

fn die(msg: &str) -> ! {
    eprintln!("depth_study: {msg}");
    std::process::exit(2)
}
