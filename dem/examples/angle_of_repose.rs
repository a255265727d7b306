//! The friction angle of our packings, measured as a soil mechanic would: the angle of repose
//! of a heap made by the lifted-cylinder test (in 2D, a column between two walls lifted
//! slowly), on samples cut from packings prepared exactly as the uplift tests' (B = 10 d,
//! H/B = 2, the paper's material: E = 1e4, e_r = 0.5, mu = 0.5, p = 0.3).
//!
//! `cargo run --release -p dem --example angle_of_repose -- [--seeds N] [--out FILE]`
//! (default 8 seeds, docs/validation/repose.md). For each seed:
//! 1. `packing::prepare` settles the packing; the free grains with |x - L/2| < W/2 (W = 12 d)
//!    lying wholly inside, with a top below 24 d above the floor, make the column; the floor
//!    stays.
//! 2. Two walls of touching disks (diameter 1 d, moved as the engine moves a plate) stand at
//!    the column's sides; after 2 t_g at rest they rise at v_lift (0.2, 0.05 and 0.02
//!    sqrt(g d): the angle depends on it, and the slowest lift is the angle of repose), until
//!    they clear the column's top, and the heap then settles until its kinetic energy per grain is below
//!    1e-6 m g d (at most 60 t_g more).
//! 3. The heap's surface: the top of the highest grain in columns 1 d wide; on each flank
//!    a least-squares line through the surface between 20 % and 80 % of the heap's height
//!    above the floor; the angle of repose is the mean of the two flanks' atan |slope|.
//!
//! It writes the angles per seed, their mean and standard error, and verdicts computed from
//! them against the paper's friction angle (15 deg, the phi of N_gamma = 1 + (H/B) tan phi)
//! and against mu = 0.5 (atan 0.5 = 26.6 deg, the grains' own friction).

use std::fmt::Write;
use std::path::PathBuf;

use dem::grains::{Grains, Kind};
use dem::neighbours::Domain;
use dem::system::{PlateState, System};
use dem::{packing, Control, Scene};
use glam::DVec2;

const COLUMN_WIDTH: f64 = 12.0;
const COLUMN_HEIGHT: f64 = 24.0;
/// How far the walls rise: their lowest disk (centre 1 d up) then clears the column's top [d].
const LIFT_TO: f64 = COLUMN_HEIGHT + 2.0;
const PAPER_PHI_DEG: f64 = 15.0;

struct Heap {
    variant: &'static str,
    seed: u64,
    grains: usize,
    left_deg: f64,
    right_deg: f64,
    height: f64,
    settle_t: f64,
}

/// A variant of the test: the packing protocol and the lift speed [sqrt(g d)].
struct Variant {
    name: &'static str,
    protocol: packing::Protocol,
    lift: f64,
}

fn heap(seed: u64, variant: &Variant) -> Heap {
    let scene = Scene {
        depth_ratio: 2.0,
        seed,
        ..Scene::default()
    };
    let params = scene.packing_params();
    let p = packing::prepare_with(&params, &variant.protocol, &Control::none())
        .expect("a settled packing");
    let g = &p.grains;
    let centre = 0.5 * p.width;
    let mut free = Vec::new();
    let mut fixed = Vec::new();
    for k in 0..g.len() {
        match g.kind[k] {
            Kind::Floor => fixed.push((g.pos[k], g.radius[k], Kind::Floor)),
            Kind::Free => {
                let inside = (g.pos[k].x - centre).abs() + g.radius[k] < 0.5 * COLUMN_WIDTH
                    && g.pos[k].y + g.radius[k] < COLUMN_HEIGHT;
                if inside {
                    free.push((g.pos[k], g.radius[k]));
                }
            }
            Kind::Plate => {}
        }
    }
    // The walls: touching disks of diameter 1 d just outside the column, from the floor up.
    let half = 0.5 * COLUMN_WIDTH + 0.5;
    let mut y = 1.0;
    while y < COLUMN_HEIGHT + 2.0 {
        for x in [centre - half, centre + half] {
            fixed.push((DVec2::new(x, y), 0.5, Kind::Plate));
        }
        y += 1.0;
    }
    let grains = Grains::new(&free, &fixed);
    let domain = Domain {
        width: p.width,
        height: None,
    };
    let mut sys = System::with_history(
        grains,
        domain,
        params.contact_law(),
        scene.time_step(),
        1.0,
        &[],
    );
    sys.health.ceiling = COLUMN_HEIGHT + LIFT_TO + 20.0;
    let dt = sys.dt;
    let mut t = 0.0;
    let rest = 2.0;
    let lift = variant.lift;
    let lift_end = rest + LIFT_TO / lift;
    let mut settle_t = 0.0;
    loop {
        t += dt;
        let (d, v) = if t < rest {
            (0.0, 0.0)
        } else if t < lift_end {
            ((t - rest) * lift, lift)
        } else {
            (LIFT_TO, 0.0)
        };
        sys.advance(PlateState {
            displacement: d,
            velocity: v,
        })
        .expect("a stable heap");
        if t > lift_end {
            settle_t += dt;
            let ke = sys.grains.kinetic_energy() / sys.grains.n_free as f64;
            if (ke < 1e-6 && settle_t > 2.0) || settle_t > 60.0 {
                break;
            }
        }
    }
    // The surface in columns 1 d wide around the heap (unwrapped about the centre).
    let g = &sys.grains;
    let bins = p.width.floor() as usize;
    let mut top = vec![f64::NEG_INFINITY; bins];
    for k in 0..g.n_free {
        let x = (g.pos[k].x - centre + 0.5 * p.width).rem_euclid(p.width);
        let b = ((x / p.width * bins as f64) as usize).min(bins - 1);
        top[b] = top[b].max(g.pos[k].y + g.radius[k]);
    }
    let floor_top = 0.5; // the floor grains' tops (centres at y = 0, diameter 1 d)
    let xs: Vec<(f64, f64)> = top
        .iter()
        .enumerate()
        .filter(|(_, h)| h.is_finite())
        .map(|(b, h)| {
            (
                (b as f64 + 0.5) * p.width / bins as f64 - 0.5 * p.width,
                h - floor_top,
            )
        })
        .collect();
    let height = xs.iter().map(|p| p.1).fold(0.0, f64::max);
    let flank = |left: bool| {
        let pts: Vec<(f64, f64)> = xs
            .iter()
            .copied()
            .filter(|&(x, h)| (x < 0.0) == left && h > 0.2 * height && h < 0.8 * height)
            .collect();
        let n = pts.len() as f64;
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        (sxy / sxx).abs().atan().to_degrees()
    };
    Heap {
        variant: variant.name,
        seed,
        grains: g.n_free,
        left_deg: flank(true),
        right_deg: flank(false),
        height,
        settle_t,
    }
}

fn main() {
    let mut seeds = 8u64;
    let mut out = PathBuf::from("docs/validation/repose.md");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--seeds" => {
                seeds = args
                    .get(i + 1)
                    .and_then(|s| s.parse().ok())
                    .unwrap_or(seeds)
            }
            "--out" => out = args.get(i + 1).map(PathBuf::from).unwrap_or(out),
            other => {
                eprintln!("angle_of_repose: unknown argument {other} (--seeds N, --out FILE)");
                std::process::exit(2);
            }
        }
        i += 2;
    }
    let variants = [
        (
            Variant {
                name: "default protocol, lift 0.2",
                protocol: packing::Protocol::default(),
                lift: 0.2,
            },
            seeds,
        ),
        (
            Variant {
                name: "straightforward protocol, lift 0.2",
                protocol: packing::Protocol::straightforward(),
                lift: 0.2,
            },
            seeds,
        ),
        (
            Variant {
                name: "default protocol, lift 0.05",
                protocol: packing::Protocol::default(),
                lift: 0.05,
            },
            seeds.div_ceil(2),
        ),
        (
            Variant {
                name: "default protocol, lift 0.02",
                protocol: packing::Protocol::default(),
                lift: 0.02,
            },
            seeds.div_ceil(2),
        ),
        (
            Variant {
                name: "straightforward protocol, lift 0.02",
                protocol: packing::Protocol::straightforward(),
                lift: 0.02,
            },
            seeds.div_ceil(2),
        ),
    ];
    let mu_deg = 0.5f64.atan().to_degrees();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "### The friction angle: the angle of repose of a lifted column\n\n\
         Generated by `cargo run --release -p dem --example angle_of_repose` (its doc states the \
         protocol): a column {COLUMN_WIDTH} d wide and {COLUMN_HEIGHT} d high cut from a packing \
         prepared as the uplift tests' (B = 10 d, H/B = 2, E = 1e4, e_r = 0.5, μ = 0.5, p = 0.3; the \
         default protocol, and the depth study's straightforward one), its two walls lifted at \
         v_lift [√(gd)]; the angle is the mean of the two flanks' least-squares slopes between \
         20 % and 80 % of the heap's height.\n"
    );
    let _ = writeln!(
        md,
        "| variant | seed | grains | left [deg] | right [deg] | heap height [d] | settling after the lift [t_g] |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    let mut summary = Vec::new();
    for (v, n_seeds) in &variants {
        let heaps: Vec<Heap> = (1..=*n_seeds)
            .map(|s| {
                let h = heap(s, v);
                eprintln!(
                    "{} seed {s}: {:.1} / {:.1} deg, height {:.1} d",
                    v.name, h.left_deg, h.right_deg, h.height
                );
                h
            })
            .collect();
        for h in &heaps {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} |",
                h.variant, h.seed, h.grains, h.left_deg, h.right_deg, h.height, h.settle_t
            );
        }
        let angles: Vec<f64> = heaps
            .iter()
            .map(|h| 0.5 * (h.left_deg + h.right_deg))
            .collect();
        let n = angles.len() as f64;
        let mean = angles.iter().sum::<f64>() / n;
        let sd = (angles.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        summary.push((v.name, angles.len(), mean, sd, sd / n.sqrt()));
    }
    let verdict = |mean: f64, se: f64, target: f64| {
        let z = (mean - target) / se;
        if z.abs() <= 2.0 {
            format!("agrees: {:+.1} ± {se:.1} deg", mean - target)
        } else {
            format!(
                "differs: {:+.1} ± {se:.1} deg, {:.1} σ",
                mean - target,
                z.abs()
            )
        }
    };
    let _ = writeln!(
        md,
        "\n| variant | heaps | angle of repose [deg] | sd [deg] | against the paper's {PAPER_PHI_DEG} deg (φ of N_γ = 1 + (H/B) tan φ) | against atan μ = {mu_deg:.1} deg |\n|---|---|---|---|---|---|"
    );
    for (name, n, mean, sd, se) in &summary {
        let _ = writeln!(
            md,
            "| {name} | {n} | {mean:.1} ± {se:.1} | {sd:.1} | {} | {} |",
            verdict(*mean, *se, PAPER_PHI_DEG),
            verdict(*mean, *se, mu_deg)
        );
    }
    // The conclusion, from the numbers: the slowest lift of each protocol is its angle of
    // repose; the fastest lift against it says whether the angle still moves with the lift.
    let slowest = variants
        .iter()
        .map(|(v, _)| v.lift)
        .fold(f64::INFINITY, f64::min);
    let at = |lift: f64| {
        variants
            .iter()
            .zip(&summary)
            .filter(|((v, _), _)| v.lift == lift)
            .map(|(_, s)| s)
            .collect::<Vec<_>>()
    };
    let slow = at(slowest);
    let pooled = slow.iter().map(|s| s.2).sum::<f64>() / slow.len() as f64;
    let pooled_se = (slow.iter().map(|s| s.4 * s.4).sum::<f64>()).sqrt() / slow.len() as f64;
    // Per protocol, the fastest lift against the slowest: is the fast heap flatter?
    let fastest = variants.iter().map(|(v, _)| v.lift).fold(0.0, f64::max);
    let protocol_of = |name: &str| name.split(", lift").next().unwrap_or(name).to_string();
    let mut by_lift = Vec::new();
    for fast in at(fastest) {
        let Some(slow) = slow
            .iter()
            .find(|s| protocol_of(s.0) == protocol_of(fast.0))
        else {
            continue;
        };
        let (d, se) = (fast.2 - slow.2, (fast.4 * fast.4 + slow.4 * slow.4).sqrt());
        let word = if (d / se).abs() <= 2.0 {
            "as steep as".to_string()
        } else if d < 0.0 {
            format!("{:.1} deg flatter ({:.1} σ) than", -d, (d / se).abs())
        } else {
            format!("{d:.1} deg steeper ({:.1} σ) than", (d / se).abs())
        };
        by_lift.push(format!(
            "with the {}, the heaps at lift {fastest} are {word} at {slowest}",
            protocol_of(fast.0)
        ));
    }
    let _ = writeln!(
        md,
        "\nAt the slowest lift ({slowest} √(gd)) the angle of repose is {pooled:.1} ± {pooled_se:.1} deg \
         over both protocols; the paper's friction angle of {PAPER_PHI_DEG} deg {} it. Against the \
         lift speed: {}.\n",
        if ((pooled - PAPER_PHI_DEG) / pooled_se).abs() <= 2.0 {
            "agrees with"
        } else if pooled > PAPER_PHI_DEG {
            "lies below"
        } else {
            "lies above"
        },
        by_lift.join("; ")
    );
    if let Err(e) = std::fs::write(&out, md) {
        eprintln!("angle_of_repose: cannot write {}: {e}", out.display());
        std::process::exit(1);
    }
    eprintln!("wrote {}", out.display());
}
