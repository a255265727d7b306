//! The accuracy study of `docs/accuracy.md`: what each fidelity knob costs in error and what
//! it saves in time, on the paper's B = 10 d systems with H/B = 1 and 2.
//!
//! Run (about 10 minutes on 2 cores; the raw results are cached by scene, so a second run
//! measures only what the cache lacks and re-renders):
//!   cargo run --release -p dem --example accuracy_study -- --out docs/accuracy.md
//! Options: `--cache FILE` (default docs/accuracy-runs.json), `--rerun` (ignore the cache).
//!
//! Every uplift test runs on one core (systems below 4,096 grains stay serial) and the tests
//! run side by side on all cores; costs are reported as steps and grain-steps (exact) and
//! wall seconds (of this machine, while it ran).

mod plan;
mod render;
mod stability;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use dem::{packing, uplift, Control, Packing, PackingParams, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// One finished uplift test of the study.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    /// The system it belongs to ("H/B = 1" or "H/B = 2").
    pub system: String,
    /// The scene as run.
    pub scene: Scene,
    /// Peak drag F0 [mg].
    pub f0: f64,
    /// Post-peak drag F_post [mg], when the test reached 8 d.
    pub f_post: Option<f64>,
    /// Quasi-static capacity F_s [mg].
    pub f_s: f64,
    /// Time of the peak [t_g].
    pub t_peak: f64,
    /// Steps taken [-].
    pub steps: u64,
    /// Grains [-].
    pub grains: usize,
    /// Wall time [s].
    pub wall_s: f64,
    /// Energy ledger closure [-].
    pub closure: f64,
    /// Largest overlap / smaller diameter [-].
    pub max_overlap: f64,
    /// Samples in the series [-].
    pub series_len: usize,
    /// Bytes of the snapshot as JSON, when one was taken.
    pub snapshot_bytes: Option<usize>,
}

/// One prepared packing of the study.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PackingRecord {
    /// What it was prepared for.
    pub params: PackingParams,
    /// Grains, free and floor [-].
    pub grains: usize,
    /// Simulated settling time [t_g].
    pub settle_time: f64,
    /// Steps of the preparation [-].
    pub settle_steps: u64,
    /// Wall time [s].
    pub wall_s: f64,
    /// Packing fraction [-].
    pub packing_fraction: f64,
}

/// Everything the study measured.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StudyData {
    /// dem::VERSION of the engine that produced it.
    pub dem_version: String,
    /// Uplift tests.
    pub runs: Vec<Record>,
    /// Packings.
    pub packings: Vec<PackingRecord>,
    /// The dt_fraction scan towards instability.
    pub stability: Vec<stability::Probe>,
    /// The corners of the paper's parameter range.
    #[serde(default)]
    pub corners: Vec<stability::Corner>,
}

/// Canonical key of a scene (its JSON).
pub fn key(s: &Scene) -> String {
    serde_json::to_string(s).expect("a scene serialises")
}

fn packing_key(p: &PackingParams) -> String {
    serde_json::to_string(p).expect("packing params serialise")
}

/// Prepares every packing the scenes need, in parallel.
fn prepare_all(scenes: &[Scene]) -> (BTreeMap<String, Packing>, Vec<PackingRecord>) {
    let mut wanted: BTreeMap<String, PackingParams> = BTreeMap::new();
    for s in scenes {
        let p = s.packing_params();
        wanted.insert(packing_key(&p), p);
    }
    let total = wanted.len();
    eprintln!("preparing {total} packings");
    let done: Vec<(String, Packing, PackingRecord)> = wanted
        .into_par_iter()
        .map(|(k, p)| {
            let t = Instant::now();
            let pk = packing::prepare(&p, &Control::none())
                .unwrap_or_else(|e| panic!("packing {k} failed: {e}"));
            let rec = PackingRecord {
                params: p,
                grains: pk.grains.len(),
                settle_time: pk.stats.settle_time,
                settle_steps: pk.stats.settle_steps,
                wall_s: t.elapsed().as_secs_f64(),
                packing_fraction: pk.stats.packing_fraction,
            };
            eprintln!("  packing {} grains in {:.1} s", rec.grains, rec.wall_s);
            (k, pk, rec)
        })
        .collect();
    let mut map = BTreeMap::new();
    let mut recs = Vec::new();
    for (k, p, r) in done {
        map.insert(k, p);
        recs.push(r);
    }
    (map, recs)
}

/// Runs every scene (once per distinct scene), in parallel.
fn run_all(jobs: &[(String, Scene)], packings: &BTreeMap<String, Packing>) -> Vec<Record> {
    let total = jobs.len();
    let counter = std::sync::atomic::AtomicUsize::new(0);
    let started = Instant::now();
    jobs.par_iter()
        .map(|(system, s)| {
            let p = &packings[&packing_key(&s.packing_params())];
            let r = uplift::run(s, p, &Control::none())
                .unwrap_or_else(|e| panic!("uplift {} failed: {e}", key(s)));
            let n = counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n.is_multiple_of(20) || n == total {
                eprintln!(
                    "  {n}/{total} uplift tests ({:.0} s)",
                    started.elapsed().as_secs_f64()
                );
            }
            Record {
                system: system.clone(),
                scene: s.clone(),
                f0: r.f0,
                f_post: r.f_post,
                f_s: r.f_s,
                t_peak: r.t_peak,
                steps: r.steps,
                grains: r.grains,
                wall_s: r.wall_s,
                closure: r.ledger.closure,
                max_overlap: r.max_overlap,
                series_len: r.series.len(),
                snapshot_bytes: r
                    .snapshot
                    .as_ref()
                    .map(|snap| serde_json::to_vec(snap).map_or(0, |v| v.len())),
            }
        })
        .collect()
}

/// Measures what `previous` lacks: the uplift tests of the plan not in it, and the stability
/// scan if it has none.
fn measure(previous: StudyData) -> StudyData {
    let have: std::collections::BTreeSet<String> =
        previous.runs.iter().map(|r| key(&r.scene)).collect();
    let jobs: Vec<(String, Scene)> = plan::jobs()
        .into_iter()
        .filter(|(_, s)| !have.contains(&key(s)))
        .collect();
    if jobs.is_empty() && !previous.stability.is_empty() && !previous.corners.is_empty() {
        return previous;
    }
    let scenes: Vec<Scene> = jobs.iter().map(|(_, s)| s.clone()).collect();
    let t = Instant::now();
    let (packings, packing_records) = prepare_all(&scenes);
    eprintln!(
        "packings ready in {:.0} s; {} uplift tests",
        t.elapsed().as_secs_f64(),
        jobs.len()
    );
    let mut runs = previous.runs;
    runs.extend(run_all(&jobs, &packings));
    let mut packing_records_all = previous.packings;
    packing_records_all.extend(packing_records);
    let stability = if previous.stability.is_empty() {
        eprintln!("stability scan");
        stability::scan()
    } else {
        previous.stability
    };
    let corners = if previous.corners.is_empty() {
        eprintln!("corners of the parameter range");
        stability::corners()
    } else {
        previous.corners
    };
    StudyData {
        dem_version: dem::VERSION.to_string(),
        runs,
        packings: packing_records_all,
        stability,
        corners,
    }
}

fn main() {
    let mut out: Option<PathBuf> = None;
    let mut cache = PathBuf::from("docs/accuracy-runs.json");
    let mut rerun = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = args.next().map(PathBuf::from),
            "--cache" => {
                cache = args
                    .next()
                    .map(PathBuf::from)
                    .unwrap_or_else(|| die("--cache needs a path"))
            }
            "--rerun" => rerun = true,
            "--help" | "-h" => {
                println!(
                    "accuracy_study [--out FILE.md] [--cache FILE.json] [--rerun]\n\
                     Measures error and cost of each fidelity knob and writes docs/accuracy.md."
                );
                return;
            }
            other => die(&format!("unknown argument {other}")),
        }
    }
    let previous = match std::fs::read(&cache) {
        Ok(bytes) if !rerun => {
            let d: StudyData = serde_json::from_slice(&bytes)
                .unwrap_or_else(|e| die(&format!("{}: {e}", cache.display())));
            if d.dem_version != dem::VERSION {
                eprintln!(
                    "note: {} was measured with dem {}, this is {}",
                    cache.display(),
                    d.dem_version,
                    dem::VERSION
                );
            }
            d
        }
        _ => StudyData::default(),
    };
    let before = (
        previous.runs.len(),
        previous.stability.len(),
        previous.corners.len(),
    );
    let data = measure(previous);
    if (data.runs.len(), data.stability.len(), data.corners.len()) != before {
        let json = serde_json::to_vec(&data).expect("study data serialises");
        std::fs::write(&cache, json).unwrap_or_else(|e| die(&format!("{}: {e}", cache.display())));
        eprintln!("raw results written to {}", cache.display());
    }
    let text = render::markdown(&data);
    match out {
        Some(path) => {
            std::fs::write(&path, text)
                .unwrap_or_else(|e| die(&format!("{}: {e}", path.display())));
            eprintln!("wrote {}", path.display());
        }
        None => print!("{text}"),
    }
}

fn die(msg: &str) -> ! {
    eprintln!("accuracy_study: {msg}");
    std::process::exit(2)
}
