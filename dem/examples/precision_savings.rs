//! What a precision target saves against a fixed number of realisations (docs/precision.md).
//!
//! 1. **Measured, on the same packings.** Table 1's B = 10 d systems at E = 1e4 (H/B = 2, 3,
//!    4) as the depth study ran them: 8 seeds per (H/B, tau), tau = 0.03-3 t_g, v_inf = 1,
//!    2, 3 (docs/validation/depth-runs.json; every core-second below is a measured one). The
//!    paper's way takes seeds 1-5 of every group. The precision way replays the service's
//!    own policy (`dem::precision::decide`, min 3, max 8 seeds: all the cache holds) on the
//!    same seeds in the same order, at the target that gives the same mean standard error of
//!    alpha as 5 seeds. Both are judged by the group fit (`dem::group_fit`) and against alpha
//!    over all 8 seeds.
//! 2. **The whole of Table 1, by the estimate.** Every group of `paper-table1.json` priced
//!    with `Scene::estimate` (grain-steps at the service's prior 3.3e7 per core-second), its
//!    per-seed noise taken from the depth study at the nearest H/B and tau, 5 seeds against
//!    the expected seeds of the target that gives the same mean standard error (min 3, max
//!    20).
//!
//!   cargo run --release -p dem --example precision_savings [-- DEPTH_RUNS TABLE1 OUT]

use std::collections::BTreeMap;
use std::fmt::Write;

use dem::group_fit::{fit_group, GroupFit, GroupRun};
use dem::precision::{decide, expected_seeds, relative_error_of_alpha, Decision};
use dem::Scene;
use serde_json::Value;

/// The service's prior uplift rate [grain-steps per core-second].
const RATE: f64 = 3.3e7;
/// Table 1's B = 10 d depths at E = 1e4.
const DEPTHS: [f64; 3] = [2.0, 3.0, 4.0];
/// Seeds of the paper's way, and the precision way's min and max on the cache.
const PAPER_SEEDS: u32 = 5;
const MIN: u32 = 3;
const MAX_CACHED: u32 = 8;
/// The precision way's max for the whole of Table 1.
const MAX: u32 = 20;

/// One group of the replay: its runs by seed with their wall times, and the packings' times.
struct Group {
    depth: f64,
    tau: f64,
    runs: BTreeMap<u64, Vec<(GroupRun, f64)>>,
}

impl Group {
    /// The group fit over seeds 1..=n.
    fn fit(&self, n: u32) -> GroupFit {
        let rs: Vec<GroupRun> = self
            .runs
            .range(..=u64::from(n))
            .flat_map(|(_, v)| v.iter().map(|r| r.0))
            .collect();
        fit_group(&rs, self.tau, &BTreeMap::new())
    }
    /// Wall time of the tests of seeds 1..=n [core s].
    fn cost(&self, n: u32) -> f64 {
        self.runs
            .range(..=u64::from(n))
            .flat_map(|(_, v)| v.iter().map(|r| r.1))
            .sum()
    }
    /// The seeds the precision policy gives it at `target`, and its fit then.
    fn adaptive(&self, target: f64, max: u32) -> (u32, GroupFit) {
        let mut n = MIN;
        loop {
            let fit = self.fit(n);
            match decide(n, relative_error_of_alpha(&fit), target, max) {
                Decision::Grow { to } => n = to,
                _ => return (n, fit),
            }
        }
    }
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or(f64::NAN)
}

fn mean(xs: impl IntoIterator<Item = f64>) -> f64 {
    let v: Vec<f64> = xs.into_iter().collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The largest target in [1e-3, 1] whose mean achieved relative error is at most `want`
/// (bisection on log t; the mean falls as the target falls, stepwise).
fn target_for(want: f64, mean_error: impl Fn(f64) -> f64) -> f64 {
    let (mut lo, mut hi) = (1e-3f64.ln(), 0.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if mean_error(mid.exp()) <= want {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo.exp()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!(
            "precision_savings [DEPTH_RUNS.json] [TABLE1.json] [OUT.md]: writes docs/precision.md"
        );
        return Ok(());
    }
    let arg = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let depth_runs = arg(0, "docs/validation/depth-runs.json");
    let table1 = arg(1, "../shared/examples/paper-table1.json");
    let out = arg(2, "docs/precision.md");
    let data: Value = serde_json::from_str(&std::fs::read_to_string(&depth_runs)?)?;

    // The groups of the replay: the depth study's baseline runs (part "depth") at v > 0.1.
    let mut groups: BTreeMap<(u64, u64), Group> = BTreeMap::new();
    for r in data["runs"].as_array().ok_or("no runs")? {
        let s = &r["job"]["scene"];
        let (depth, tau, v) = (num(s, "depth_ratio"), num(s, "tau"), num(s, "v_inf"));
        if r["job"]["part"] != "depth"
            || v <= dem::group_fit::QUASI_STATIC_V
            || !DEPTHS.contains(&depth)
        {
            continue;
        }
        let seed = s["seed"].as_u64().ok_or("seed")?;
        let run = GroupRun {
            seed,
            v_inf: v,
            f0: num(r, "f0"),
            f_s: num(r, "f_s"),
            m_h: num(r, "m_h"),
            t_w: num(r, "t_w"),
        };
        groups
            .entry((depth.to_bits(), tau.to_bits()))
            .or_insert_with(|| Group {
                depth,
                tau,
                runs: BTreeMap::new(),
            })
            .runs
            .entry(seed)
            .or_default()
            .push((run, num(r, "wall_s")));
    }
    // Packing preparation per (depth, seed) [core s].
    let mut packing: BTreeMap<(u64, u64), f64> = BTreeMap::new();
    for p in data["packings"].as_array().ok_or("no packings")? {
        let q = &p["params"];
        if p["protocol"] == "default"
            && num(q, "width_ratio") == 8.0
            && num(q, "clearance_ratio") == 1.0
        {
            let key = (
                num(q, "depth_ratio").to_bits(),
                q["seed"].as_u64().unwrap_or(0),
            );
            packing.insert(key, num(p, "wall_s"));
        }
    }
    let groups: Vec<Group> = groups
        .into_values()
        .filter(|g| g.runs.len() as u32 >= MAX_CACHED)
        .collect();
    if groups.is_empty() {
        return Err("no group of the depth study with 8 seeds".into());
    }
    let packing_cost = |seeds: &dyn Fn(f64) -> u32| -> f64 {
        DEPTHS
            .iter()
            .map(|&d| {
                (1..=u64::from(seeds(d)))
                    .map(|s| packing.get(&(d.to_bits(), s)).copied().unwrap_or(0.0))
                    .sum::<f64>()
            })
            .sum()
    };
    let rel = |f: &GroupFit| relative_error_of_alpha(f).unwrap_or(f64::NAN);
    // The paper's way.
    let paper_fits: Vec<GroupFit> = groups.iter().map(|g| g.fit(PAPER_SEEDS)).collect();
    let paper_error = mean(paper_fits.iter().map(rel));
    let paper_cost =
        groups.iter().map(|g| g.cost(PAPER_SEEDS)).sum::<f64>() + packing_cost(&|_| PAPER_SEEDS);
    // The precision way at the target that gives the same mean standard error.
    let mean_error = |t: f64| mean(groups.iter().map(|g| rel(&g.adaptive(t, MAX_CACHED).1)));
    let target = target_for(paper_error, mean_error);
    let adaptive: Vec<(u32, GroupFit)> = groups
        .iter()
        .map(|g| g.adaptive(target, MAX_CACHED))
        .collect();
    let adaptive_error = mean(adaptive.iter().map(|a| rel(&a.1)));
    let most = |d: f64| {
        groups
            .iter()
            .zip(&adaptive)
            .filter(|(g, _)| g.depth == d)
            .map(|(_, a)| a.0)
            .max()
            .unwrap_or(0)
    };
    let adaptive_cost = groups
        .iter()
        .zip(&adaptive)
        .map(|(g, a)| g.cost(a.0))
        .sum::<f64>()
        + packing_cost(&most);
    // Against alpha over all 8 seeds: the error each way actually makes.
    let reference: Vec<f64> = groups
        .iter()
        .map(|g| g.fit(MAX_CACHED).alpha.unwrap_or(f64::NAN))
        .collect();
    let rms = |alphas: &[f64]| {
        mean(
            alphas
                .iter()
                .zip(&reference)
                .map(|(a, r)| (a / r - 1.0).powi(2)),
        )
        .sqrt()
    };
    let paper_dev = rms(&paper_fits
        .iter()
        .map(|f| f.alpha.unwrap_or(f64::NAN))
        .collect::<Vec<_>>());
    let adaptive_dev = rms(&adaptive
        .iter()
        .map(|a| a.1.alpha.unwrap_or(f64::NAN))
        .collect::<Vec<_>>());
    let seeds_total: u32 = adaptive.iter().map(|a| a.0).sum();
    // A second match, on what the answers actually miss: the largest target (on a log grid
    // of 1-30 %) whose rms deviation from the 8-seed alpha is at most the paper way's.
    let run_at = |t: f64| -> (Vec<(u32, GroupFit)>, f64, f64) {
        let a: Vec<(u32, GroupFit)> = groups.iter().map(|g| g.adaptive(t, MAX_CACHED)).collect();
        let dev = rms(&a
            .iter()
            .map(|x| x.1.alpha.unwrap_or(f64::NAN))
            .collect::<Vec<_>>());
        let cost = groups.iter().zip(&a).map(|(g, x)| g.cost(x.0)).sum::<f64>()
            + packing_cost(&|d: f64| {
                groups
                    .iter()
                    .zip(&a)
                    .filter(|(g, _)| g.depth == d)
                    .map(|(_, x)| x.0)
                    .max()
                    .unwrap_or(0)
            });
        (a, dev, cost)
    };
    let matched = (0..=60)
        .map(|k| 0.01 * 30f64.powf(f64::from(k) / 60.0))
        .filter(|&t| run_at(t).1 <= paper_dev)
        .fold(None, |best: Option<f64>, t| {
            Some(best.map_or(t, |b| b.max(t)))
        });

    let mut md = String::new();
    let _ = writeln!(
        md,
        "# What a precision target saves\n\n\
         Generated by `cargo run --release -p dem --example precision_savings` from\n\
         `{depth_runs}` and `{table1}`; do not edit by hand. The precision way is the service's\n\
         own policy (`dem::precision`, docs/service.md \"Precision\"), judged by its own group fit\n\
         (`dem::group_fit`: relative standard error = jackknife error over |alpha|).\n\n\
         ## Measured: Table 1's B = 10 d systems on the same packings\n\n\
         H/B = {DEPTHS:?} at E = 1e4, {} groups (H/B, tau), v_inf = 1, 2, 3 sqrt(gd), every test\n\
         measured on this 2-core machine (one core each). Seeds are taken in the same order both\n\
         ways. The precision way runs {MIN} seeds, then follows the policy up to {MAX_CACHED} (all the\n\
         cache holds), at the target t = {:.2} % found to give the same mean relative standard\n\
         error as {PAPER_SEEDS} seeds.\n",
        groups.len(),
        100.0 * target
    );
    let _ = writeln!(
        md,
        "| way | seeds (all groups) | mean relative se of alpha | rms deviation from 8 seeds | core-hours (tests + packings) |\n|---|---|---|---|---|\n\
         | paper: {PAPER_SEEDS} seeds each | {} | {:.2} % | {:.2} % | {:.3} |\n\
         | precision: t = {:.2} % | {seeds_total} | {:.2} % | {:.2} % | {:.3} |\n",
        PAPER_SEEDS as usize * groups.len(),
        100.0 * paper_error,
        100.0 * paper_dev,
        paper_cost / 3600.0,
        100.0 * target,
        100.0 * adaptive_error,
        100.0 * adaptive_dev,
        adaptive_cost / 3600.0
    );
    let deviation_match = matched.map(|t| (t, run_at(t)));
    match &deviation_match {
        Some((t, (a, dev, cost))) => {
            let _ = writeln!(
                md,
                "Matched instead on the deviation from 8 seeds (the largest target whose rms deviation is at\n\
                 most the paper way's): t = {:.2} %, {} seeds, mean relative se {:.2} %, rms deviation {:.2} %,\n\
                 {:.3} core-hours: {} {:.0} % against the paper way.\n",
                100.0 * t,
                a.iter().map(|x| x.0).sum::<u32>(),
                100.0 * mean(a.iter().map(|x| rel(&x.1))),
                100.0 * dev,
                cost / 3600.0,
                if *cost <= paper_cost { "a saving of" } else { "an extra" },
                100.0 * (1.0 - cost / paper_cost).abs()
            );
        }
        None => {
            let _ = writeln!(
                md,
                "No target between 1 % and 30 % brings the rms deviation from 8 seeds down to the paper\n\
                 way's {:.2} % within the cache's 8 seeds.\n",
                100.0 * paper_dev
            );
        }
    }
    let _ = writeln!(
        md,
        "| H/B | tau [t_g] | paper: se | precision: seeds | se | decision |\n|---|---|---|---|---|---|"
    );
    for ((g, p), a) in groups.iter().zip(&paper_fits).zip(&adaptive) {
        let end = decide(a.0, relative_error_of_alpha(&a.1), target, MAX_CACHED);
        let _ = writeln!(
            md,
            "| {} | {} | {:.2} % | {} | {:.2} % | {} |",
            g.depth,
            g.tau,
            100.0 * rel(p),
            a.0,
            100.0 * rel(&a.1),
            match end {
                Decision::Met => "met",
                Decision::MaxReached => "max (8) reached",
                _ => "-",
            }
        );
    }
    let saving = 1.0 - adaptive_cost / paper_cost;
    let _ = writeln!(
        md,
        "\nAt the same mean standard error ({:.2} % against {:.2} %), the precision way {} {:.0} % of the\n\
         core-hours ({:.3} against {:.3}); its answers lie {:.2} % (rms) from the 8-seed alpha against the\n\
         paper way's {:.2} %, so {}. {} of {} groups stopped at {MIN} seeds; {} reached the cache's {MAX_CACHED}.\n\
         The policy meets a target only when the 80 % upper bound of a unit's error is within it\n\
         (2.12 times a 3-seed estimate); a stopping rule that reads the same seeds' scatter is still\n\
         optimistic for the groups it stops early, which is why the deviation from all 8 seeds is\n\
         the fairer judge.\n",
        100.0 * adaptive_error,
        100.0 * paper_error,
        if saving >= 0.0 { "saves" } else { "costs an extra" },
        100.0 * saving.abs(),
        adaptive_cost / 3600.0,
        paper_cost / 3600.0,
        100.0 * adaptive_dev,
        100.0 * paper_dev,
        if adaptive_dev <= paper_dev * 1.1 {
            "the saving does not come at the price of a worse answer"
        } else {
            "part of the saving is paid for by answers further from the 8-seed alpha"
        },
        adaptive.iter().filter(|a| a.0 == MIN).count(),
        groups.len(),
        adaptive.iter().filter(|a| a.0 == MAX_CACHED).count(),
    );

    // The whole of Table 1, by the estimate.
    let table: Value = serde_json::from_str(&std::fs::read_to_string(&table1)?)?;
    // Noise per (H/B, tau): the per-seed spread over 8 seeds, from every depth of the cache.
    let mut noise: Vec<(f64, f64, f64)> = Vec::new();
    for g in &groups {
        let f = g.fit(MAX_CACHED);
        if let (Some(sd), Some(a)) = (f.alpha_spread, f.alpha) {
            noise.push((g.depth, g.tau, sd / a.abs()));
        }
    }
    let noise_at = |depth: f64, tau: f64| {
        noise
            .iter()
            .min_by(|a, b| {
                let da = (a.0 - depth).abs() + (a.1.ln() - tau.ln()).abs();
                let db = (b.0 - depth).abs() + (b.1.ln() - tau.ln()).abs();
                da.total_cmp(&db)
            })
            .map_or(0.12, |n| n.2)
    };
    let mut rows: Vec<(String, f64, f64)> = Vec::new(); // (sweep, noise, core s per seed)
    for sweep in table["sweeps"].as_array().ok_or("no sweeps")? {
        let base = &sweep["scene"];
        let grid = &sweep["grid"];
        let vs: Vec<f64> = grid["v_inf"]
            .as_array()
            .ok_or("v_inf")?
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        let taus: Vec<f64> = grid["tau"]
            .as_array()
            .ok_or("tau")?
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        let ers: Vec<f64> = grid["restitution"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_else(|| vec![Scene::default().restitution]);
        for &tau in &taus {
            for &er in &ers {
                let mut cost = 0.0;
                for &v in &vs {
                    let s = Scene {
                        plate_width: num(base, "plate_width"),
                        depth_ratio: num(base, "depth_ratio"),
                        youngs_modulus: num(base, "youngs_modulus"),
                        restitution: er,
                        tau,
                        v_inf: v,
                        ..Scene::default()
                    };
                    let e = s.estimate();
                    cost += e.grains as f64 * e.steps as f64 / RATE;
                }
                rows.push((
                    sweep["name"].as_str().unwrap_or("").to_string(),
                    noise_at(num(base, "depth_ratio"), tau),
                    cost,
                ));
            }
        }
    }
    let paper_se = mean(rows.iter().map(|r| r.1 / f64::from(PAPER_SEEDS).sqrt()));
    let expected_se = |t: f64| {
        mean(
            rows.iter()
                .map(|r| r.1 / f64::from(expected_seeds(r.1, t, MIN, MAX)).sqrt()),
        )
    };
    let t_all = target_for(paper_se, expected_se);
    let paper_all: f64 = rows.iter().map(|r| r.2 * f64::from(PAPER_SEEDS)).sum();
    let precision_all: f64 = rows
        .iter()
        .map(|r| r.2 * f64::from(expected_seeds(r.1, t_all, MIN, MAX)))
        .sum();
    let _ = writeln!(
        md,
        "## The whole of Table 1, by the estimate\n\n\
         {} groups in {} sweeps (every (tau, e_r) of every system; the grid's 8 velocities each),\n\
         priced with `Scene::estimate` at {RATE:.1e} grain-steps per core-second (packings left\n\
         out). Each group's per-seed noise of alpha is the depth study's at the nearest H/B and tau\n\
         ({:.1}-{:.1} %; the B = 15, 20 and 30 d systems take B = 10 d's, an assumption). At the\n\
         target t = {:.2} %, which gives the same mean expected standard error as {PAPER_SEEDS} seeds\n\
         ({:.2} % against {:.2} %; min {MIN}, max {MAX}), the estimate expects {:.1} core-hours against\n\
         the paper's {:.1}: {} {:.0} %.\n",
        rows.len(),
        table["sweeps"].as_array().map_or(0, Vec::len),
        100.0 * noise.iter().map(|n| n.2).fold(f64::INFINITY, f64::min),
        100.0 * noise.iter().map(|n| n.2).fold(0.0, f64::max),
        100.0 * t_all,
        100.0 * expected_se(t_all),
        100.0 * paper_se,
        precision_all / 3600.0,
        paper_all / 3600.0,
        if precision_all <= paper_all { "a saving of" } else { "an extra" },
        100.0 * (1.0 - precision_all / paper_all).abs(),
    );
    std::fs::write(&out, md)?;
    eprintln!("wrote {out}");
    Ok(())
}
