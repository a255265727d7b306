//! The paper's mechanism, measured: how much of the column above the plate is set in motion
//! when the drag peaks, against tau / t_w, at two depths (docs/validation/mechanism.md).
//!
//! The paper's claim (its Fig. 8 and the model of its Sec. 5): at small tau only part of
//! the column above the plate is mobilised when the drag peaks, at large tau all of it; the
//! model pictures the elastic wave travelling up the column at d / t_c, so that by t_peak it
//! has set in motion the height c t_peak of it, a fraction min(1, t_peak / t_w) with
//! t_w = H t_c.
//!
//! For each (H/B, tau, seed): B = 10 d, v_inf = 2 sqrt(gd), the paper's material, run to
//! delta_y = 2 d with the snapshot at t_peak. A grain of the column (free, its centre within
//! the plate's x-range and above the plate's top) counts as mobilised when it moves upward
//! faster than `FRACTION` of the plate's speed at that instant. The mobilised fraction is
//! the mobilised grains' mass (m (D/d)^2) over the column's.
//!
//! Verdicts, each computed: the fraction at the smallest tau / t_w is "part" (at most 0.5),
//! at the largest "all" (at least 0.9), and it against the model's min(1, t_peak / t_w)
//! (rms difference at most 0.2).
//!
//!   cargo run --release -p dem --example mechanism [-- --seeds N] [--out FILE]

use std::collections::BTreeMap;
use std::fmt::Write;

use dem::{packing, uplift, Control, Scene};

/// A grain is mobilised when it moves up faster than this fraction of the plate [-].
const FRACTION: f64 = 0.2;
/// Depths H/B and acceleration times tau [t_g].
const DEPTHS: [f64; 2] = [1.0, 3.0];
const TAUS: [f64; 8] = [0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0];
/// Thresholds of "part" and "all" of the column, and of the model's agreement [-].
const PART: f64 = 0.5;
const ALL: f64 = 0.9;
const MODEL_RMS: f64 = 0.2;

/// One test: tau / t_w, the mobilised fraction, and the model's min(1, t_peak / t_w).
struct Point {
    depth: f64,
    tau: f64,
    ratio: f64,
    mobilised: f64,
    model: f64,
}

fn mobilised_fraction(s: &dem::snapshot::Snapshot) -> Option<(f64, f64)> {
    let g = &s.grains;
    let plate: Vec<usize> = (0..g.x.len()).filter(|&k| g.kind[k] == 2).collect();
    if plate.is_empty() {
        return None;
    }
    let x0 = plate
        .iter()
        .map(|&k| g.x[k] - g.radius[k])
        .fold(f64::INFINITY, f64::min);
    let x1 = plate
        .iter()
        .map(|&k| g.x[k] + g.radius[k])
        .fold(f64::NEG_INFINITY, f64::max);
    let top = plate
        .iter()
        .map(|&k| g.y[k] + g.radius[k])
        .fold(f64::NEG_INFINITY, f64::max);
    let v_plate = plate.iter().map(|&k| g.vy[k]).sum::<f64>() / plate.len() as f64;
    let (mut all, mut moving) = (0.0, 0.0);
    for k in 0..g.x.len() {
        if g.kind[k] != 0 || g.x[k] < x0 || g.x[k] > x1 || g.y[k] < top {
            continue;
        }
        let m = (2.0 * g.radius[k]).powi(2);
        all += m;
        if g.vy[k] > FRACTION * v_plate {
            moving += m;
        }
    }
    (all > 0.0).then_some((moving / all, v_plate))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!("mechanism [--seeds N] [--out FILE]: writes docs/validation/mechanism.md");
        return Ok(());
    }
    let opt = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let seeds: u64 = opt("--seeds").map_or(Ok(8), |s| s.parse())?;
    let out = opt("--out").unwrap_or_else(|| "docs/validation/mechanism.md".into());
    let mut points = Vec::new();
    let mut core_s = 0.0;
    for &depth in &DEPTHS {
        for seed in 1..=seeds {
            let base = Scene {
                plate_width: 10.0,
                depth_ratio: depth,
                v_inf: 2.0,
                seed,
                stop_displacement: 2.0,
                snapshot_at_peak: true,
                ..Scene::default()
            };
            let t = std::time::Instant::now();
            let p = packing::prepare(&base.packing_params(), &Control::none())?;
            core_s += t.elapsed().as_secs_f64();
            for &tau in &TAUS {
                let scene = Scene {
                    tau,
                    ..base.clone()
                };
                let r = uplift::run(&scene, &p, &Control::none())?;
                core_s += r.wall_s;
                let snap = r.snapshot.as_ref().ok_or("no snapshot")?;
                let (mobilised, _) = mobilised_fraction(snap).ok_or("no column")?;
                points.push(Point {
                    depth,
                    tau,
                    ratio: tau / r.t_w,
                    mobilised,
                    model: (r.t_peak / r.t_w).min(1.0),
                });
                eprintln!(
                    "H/B {depth} seed {seed} tau {tau}: t_peak {:.3} t_w {:.3}, mobilised {mobilised:.2}",
                    r.t_peak, r.t_w
                );
            }
        }
    }
    let mut md = String::new();
    let _ = writeln!(
        md,
        "Generated by `cargo run --release -p dem --example mechanism` (dem {}; {seeds} seeds per\n\
         point, {:.0} core-seconds on this machine); do not edit by hand.\n\n\
         B = 10 d, v_inf = 2 sqrt(gd), E = 1e4, run to 2 d with the snapshot at t_peak. A grain of the\n\
         column above the plate (free, its centre within the plate's x-range and above its top) is\n\
         mobilised when it moves upward faster than {FRACTION} of the plate's speed at t_peak; the\n\
         mobilised fraction is their mass over the column's. The model's picture: the elastic wave,\n\
         travelling up at d / t_c, has reached the height c t_peak by the peak, a fraction\n\
         min(1, t_peak / t_w) of the column (t_w = H t_c).\n",
        dem::VERSION,
        core_s
    );
    let _ = writeln!(
        md,
        "| H/B | tau [t_g] | tau / t_w | mobilised fraction (mean ± se) | model min(1, t_peak / t_w) |\n|---|---|---|---|---|"
    );
    let mut by: BTreeMap<(u64, u64), Vec<&Point>> = BTreeMap::new();
    for p in &points {
        by.entry((p.depth.to_bits(), p.tau.to_bits()))
            .or_default()
            .push(p);
    }
    let stat = |xs: &[f64]| {
        let (m, sd) = dem::analysis::mean_std(xs);
        (m, sd / (xs.len() as f64).sqrt())
    };
    let mut verdicts = Vec::new();
    for &depth in &DEPTHS {
        let rows: Vec<(f64, f64, f64, f64, f64)> = TAUS
            .iter()
            .filter_map(|&tau| by.get(&(depth.to_bits(), tau.to_bits())))
            .map(|ps| {
                let (m, se) = stat(&ps.iter().map(|p| p.mobilised).collect::<Vec<_>>());
                let (model, _) = stat(&ps.iter().map(|p| p.model).collect::<Vec<_>>());
                let ratio = ps.iter().map(|p| p.ratio).sum::<f64>() / ps.len() as f64;
                (ps[0].tau, ratio, m, se, model)
            })
            .collect();
        for r in &rows {
            let _ = writeln!(
                md,
                "| {depth} | {} | {:.3} | {:.2} ± {:.2} | {:.2} |",
                r.0, r.1, r.2, r.3, r.4
            );
        }
        if let (Some(lo), Some(hi)) = (rows.first(), rows.last()) {
            let part = lo.2 <= PART;
            let all = hi.2 >= ALL;
            let rms =
                (rows.iter().map(|r| (r.2 - r.4).powi(2)).sum::<f64>() / rows.len() as f64).sqrt();
            let bias = rows.iter().map(|r| r.2 - r.4).sum::<f64>() / rows.len() as f64;
            verdicts.push(format!(
                "- H/B = {depth}: at tau / t_w = {:.3} the mobilised fraction is {:.2} ± {:.2}: {} (\"part\": at most {PART}); at tau / t_w = {:.1} it is {:.2} ± {:.2}: {} (\"all\": at least {ALL}). Against the wave's travel min(1, t_peak / t_w): rms difference {rms:.2}, {} (at most {MODEL_RMS}); the measured fraction lies {} the wave's picture by {:.2} on average{}.",
                lo.1,
                lo.2,
                lo.3,
                if part { "agrees, part of the column" } else { "differs, more than part of it" },
                hi.1,
                hi.2,
                hi.3,
                if all { "agrees, all of it" } else { "differs, not all of it" },
                if rms <= MODEL_RMS { "agrees" } else { "differs" },
                if bias < 0.0 { "below" } else { "above" },
                bias.abs(),
                if bias < 0.0 {
                    ": the column is set in motion later than a wave at d / t_c would set it"
                } else {
                    ""
                },
            ));
        }
    }
    let _ = writeln!(md, "\n### Verdicts\n\n{}\n", verdicts.join("\n"));
    std::fs::write(&out, md)?;
    eprintln!("wrote {out}");
    Ok(())
}
