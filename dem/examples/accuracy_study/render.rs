//! Renders the study as markdown: one table per knob and system (deviation from the finest
//! setting against cost, via `dem::convergence`), the realisations, the savings of running
//! only what a scene requires, the stability scan, and the presets.

use std::collections::BTreeMap;
use std::fmt::Write;

use dem::convergence::{self, Knob, KnobStudy, Metric, RunRecord};
use dem::Scene;

use super::plan::{self, SEEDS, SYSTEMS, V_INF};
use super::{key, Record, StudyData};

/// Records by canonical scene.
struct Index<'a>(BTreeMap<String, &'a Record>);

impl<'a> Index<'a> {
    fn new(d: &'a StudyData) -> Self {
        Index(d.runs.iter().map(|r| (key(&r.scene), r)).collect())
    }
    fn get(&self, s: &Scene) -> Option<&'a Record> {
        self.0.get(&key(s)).copied()
    }
}

fn record(r: &Record, knob_value: Option<f64>) -> RunRecord {
    RunRecord {
        knob_value,
        group: r.system.clone(),
        v_inf: r.scene.v_inf,
        seed: r.scene.seed,
        f0: r.f0,
        f_post: r.f_post,
        f_s: r.f_s,
        steps: r.steps,
        grains: r.grains,
        wall_s: r.wall_s,
    }
}

/// The records of one knob on one system: the reference scenes with the knob varied.
fn knob_records(ix: &Index, field: &str, values: &[Option<f64>], depth: f64) -> Vec<RunRecord> {
    let mut out = Vec::new();
    for seed in SEEDS {
        for v in V_INF {
            for &val in values {
                let s = plan::with(&plan::base(depth, seed, v), field, val);
                if let Some(r) = ix.get(&s) {
                    out.push(record(r, val));
                }
            }
        }
    }
    out
}

fn pct(m: &Option<Metric>, is_finest: bool) -> String {
    if is_finest {
        return "reference".into();
    }
    match m {
        None => "-".into(),
        Some(m) => {
            let answer = if m.within_noise {
                "within noise"
            } else {
                "**beyond noise**"
            };
            let paired = match (m.paired_bias, m.paired_noise, m.detectable) {
                (Some(b), Some(se), Some(d)) => {
                    let own = if (b - m.bias).abs() > 1e-12 {
                        format!(" (paired {:+.2} %)", 100.0 * b)
                    } else {
                        String::new()
                    };
                    format!(
                        "{own} ± {:.2} % paired ({})",
                        100.0 * se,
                        if d { "detectable" } else { "not detectable" }
                    )
                }
                _ => String::new(),
            };
            format!(
                "{:+.2} %{paired}; rms {:.2} % vs noise {:.2} %: {answer}",
                100.0 * m.bias,
                100.0 * m.deviation,
                100.0 * m.noise
            )
        }
    }
}

fn value_text(field: &str, v: Option<f64>) -> String {
    match (field, v) {
        (_, None) => "off".into(),
        ("dt_fraction", Some(x)) => format!("1/{:.0}", 1.0 / x),
        ("youngs_modulus", Some(x)) => format!("{x:.0e}"),
        (_, Some(x)) => format!("{x}"),
    }
}

fn study_table(out: &mut String, field: &str, st: &KnobStudy) {
    let per = if field == "realisations" {
        "setting"
    } else {
        "test"
    };
    let _ = writeln!(
        out,
        "| {field} | F0 | F_post | alpha | grain-steps / {per} | cost | wall s / {per} |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|");
    for p in &st.points {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {:.2e} | {:.2} | {:.2} |",
            value_text(field, p.value),
            pct(&p.f0, p.is_finest),
            pct(&p.f_post, p.is_finest),
            pct(&p.alpha, p.is_finest),
            p.cost.grain_steps,
            p.cost.relative,
            p.cost.wall_s
        );
    }
    let _ = writeln!(out);
}

/// alpha fitted over the reference scenes of a system (F_s fixed), with its standard error
/// over seeds, and the mean F_s [m sqrt(g/d), mg].
fn reference_alpha(ix: &Index, depth: f64) -> (f64, f64, f64) {
    let recs: Vec<RunRecord> = SEEDS
        .iter()
        .flat_map(|&seed| V_INF.iter().map(move |&v| plan::base(depth, seed, v)))
        .filter_map(|s| ix.get(&s))
        .map(|r| record(r, None))
        .collect();
    let refs: Vec<&RunRecord> = recs.iter().collect();
    let (alpha, se) = convergence::alpha_estimate(&refs).unwrap_or((f64::NAN, f64::NAN));
    (alpha, se, mean(recs.iter().map(|r| r.f_s)))
}

/// The elasto-inertial model's alpha (beta = 2) for a system at stiffness E, with M_h from
/// the measured F_s = N_gamma M_h g and the nominal depth H = (H/B) B [m sqrt(g/d)].
fn model_alpha(f_s: f64, depth_ratio: f64, youngs_modulus: f64) -> f64 {
    let h = depth_ratio * 10.0;
    let m_h = f_s / dem::analysis::n_gamma(depth_ratio);
    let t_w = h * (1.0 / youngs_modulus).sqrt();
    dem::analysis::model_alpha(m_h, t_w, 1.0, 2.0)
}

fn mean(xs: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = xs.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The whole of docs/accuracy.md.
pub fn markdown(d: &StudyData) -> String {
    let ix = Index::new(d);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Accuracy against cost: the fidelity knobs, measured\n\n\
         Generated by `cargo run --release -p dem --example accuracy_study -- --out docs/accuracy.md`\n\
         (dem {}; raw results in `docs/accuracy-runs.json`; add `--rerun` to measure again, about\n\
         10 minutes on 2 cores). Do not edit by hand.\n",
        d.dem_version
    );
    let _ = writeln!(
        out,
        "## Set-up\n\n\
         Systems: B = 10 d with H/B = 1 and H/B = 2 (L/B = 8, clearance B, e_r = 0.5, mu = 0.5,\n\
         polydispersity 0.3, tau = 1 t_g), v_inf = {:?} sqrt(gd), packing seeds {:?}. The reference\n\
         is the paper's setting (dt = t_c/20, E = 1e4 mg/d^2, L/B = 8, run to 8 d, 5 realisations);\n\
         each table varies one knob and keeps the rest at the reference. alpha is fitted per seed\n\
         over the three velocities with F_s fixed by its formula (F0 = F_s + alpha v_inf).\n\n\
         How to read a cell: the bias of F0, F_post and alpha against the finest setting of the\n\
         knob (mean over the v_inf points of m_k / m_f - 1) ± its standard error from the\n\
         per-seed paired differences (every setting runs on the same 5 packings, so the\n\
         realisation scatter common to both cancels); then the rms deviation over the points\n\
         against the noise, the standard error of the finest setting's answer from its 5\n\
         realisations. Two verdicts answer two questions. \"within noise\" (deviation <= noise):\n\
         a user's answer does not change beyond its own realisation noise (a shift below one\n\
         standard error raises the total error by at most sqrt(2)). \"detectable\" (|bias| > t\n\
         x paired standard error, t = 2.78 for 5 seeds, the two-sided 95 % Student quantile):\n\
         the bias is real at this number of seeds, whether or not it matters to a user. The time\n\
         step and the stop rules run on the very same packings; E and L/B change the packing\n\
         itself, so their pairs share the seed only and their paired error is close to the\n\
         unpaired one. Cost is\n\
         per uplift test (packing excluded) and relative to the finest setting; wall seconds are\n\
         of one core of this machine while the study ran two tests side by side.\n",
        V_INF, SEEDS
    );
    for (name, depth) in SYSTEMS {
        let (a, se, fs) = reference_alpha(&ix, depth);
        let _ = writeln!(
            out,
            "Reference, {name}: F_s = {fs:.1} mg, alpha = {a:.0} ± {se:.0} m sqrt(g/d) (mean ± standard error over 5 realisations); the elasto-inertial model (beta = 2) gives {:.0}.\n",
            model_alpha(fs, depth, 1e4)
        );
    }

    let titles: BTreeMap<&str, &str> = [
        (
            "dt_fraction",
            "Time step (dt_fraction of min(t_c, tau, t_p))",
        ),
        (
            "youngs_modulus",
            "Stiffness (E, mg/d^2; the paper uses 1e3 and 1e4)",
        ),
        ("width_ratio", "Domain width (L/B)"),
        (
            "stop_after_peak",
            "Early stop (1 d past the peak) against running to 8 d",
        ),
        (
            "stop_displacement",
            "Stop displacement (2 d: F0 only; 8 d: F_post too)",
        ),
    ]
    .into_iter()
    .collect();
    let mut studies: BTreeMap<(&str, &str), KnobStudy> = BTreeMap::new();
    for k in plan::knobs() {
        let Some(knob) = Knob::from_field(k.field) else {
            continue;
        };
        let _ = writeln!(out, "## {}\n", titles.get(k.field).unwrap_or(&k.field));
        for (name, depth) in SYSTEMS {
            let recs = knob_records(&ix, k.field, &k.values, depth);
            let st = convergence::study(knob, &recs);
            let _ = writeln!(out, "{name}:\n");
            study_table(&mut out, k.field, &st);
            if k.field == "youngs_modulus" {
                let (_, _, fs) = reference_alpha(&ix, depth);
                let reference = model_alpha(fs, depth, 1e4);
                let parts: Vec<String> = k
                    .values
                    .iter()
                    .flatten()
                    .filter(|&&e| e != 1e4)
                    .map(|&e| {
                        format!(
                            "{:+.1} % at E = {e:.0e}",
                            100.0 * (model_alpha(fs, depth, e) / reference - 1.0)
                        )
                    })
                    .collect();
                let _ = writeln!(
                    out,
                    "The model predicts alpha to change by {} ({name}): softer grains lengthen the\n\
                     elastic wave time t_w = (H/d) t_c, and alpha with it. E is a physical parameter of the\n\
                     paper (Fig. 6 uses both 1e3 and 1e4), not a free fidelity knob: a softer E is a\n\
                     cheaper, different material.\n",
                    parts.join(", ")
                );
            }
            studies.insert((k.field, name), st);
        }
    }

    let _ = writeln!(out, "## Realisations (1, 3 or 5 packings per setting)\n");
    let _ = writeln!(
        out,
        "Deviation of the mean over the first k realisations from the mean over all 5 (so the\n\
         5-realisation row is the reference by construction), with the 5-realisation standard\n\
         error as the noise; a subset of the same seeds has no paired difference.\n"
    );
    for (name, depth) in SYSTEMS {
        let mut recs = Vec::new();
        for seed in SEEDS {
            for v in V_INF {
                if let Some(r) = ix.get(&plan::base(depth, seed, v)) {
                    recs.push(record(r, None));
                }
            }
        }
        let st = convergence::realisations_study(&recs, &[1, 3, 5]);
        let _ = writeln!(out, "{name}:\n");
        study_table(&mut out, "realisations", &st);
    }

    savings(&mut out, d, &ix, &studies);
    stability(&mut out, d);
    presets(&mut out, &ix, &studies);
    out
}

fn relative_cost(studies: &BTreeMap<(&str, &str), KnobStudy>, field: &str, value: f64) -> f64 {
    let v: Vec<f64> = studies
        .iter()
        .filter(|((f, _), _)| *f == field)
        .filter_map(|(_, st)| {
            st.points
                .iter()
                .find(|p| p.value == Some(value))
                .map(|p| p.cost.relative)
        })
        .collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn savings(
    out: &mut String,
    d: &StudyData,
    ix: &Index,
    studies: &BTreeMap<(&str, &str), KnobStudy>,
) {
    let _ = writeln!(out, "## What running only what a scene requires saves\n");
    let early = relative_cost(studies, "stop_after_peak", 1.0);
    let f0_only = relative_cost(studies, "stop_displacement", 2.0);
    let narrow =
        relative_cost(studies, "width_ratio", 4.0) / relative_cost(studies, "width_ratio", 8.0);
    let _ = writeln!(
        out,
        "- Early stop 1 d after the peak instead of running to 8 d: {:.0} % of the cost ({:.1}x fewer grain-steps); no F_post.",
        100.0 * early,
        1.0 / early
    );
    let _ = writeln!(
        out,
        "- F0 only (stop at 2 d) instead of F0 and F_post (8 d): {:.0} % of the cost ({:.1}x).",
        100.0 * f0_only,
        1.0 / f0_only
    );
    let _ = writeln!(
        out,
        "- The domain the scene asks for: L/B = 4 costs {:.0} % of L/B = 8 per test (grains and packing scale with L).",
        100.0 * narrow
    );
    // Series and snapshots, on H/B = 1, seed 1, v_inf = 1.
    let b = plan::base(1.0, 1, 1.0);
    let none = ix.get(&b);
    let default = ix.get(&Scene {
        sample_interval: None,
        ..b.clone()
    });
    let dense = ix.get(&Scene {
        sample_interval: Some(0.001),
        ..b.clone()
    });
    if let (Some(n), Some(df), Some(dn)) = (none, default, dense) {
        let _ = writeln!(
            out,
            "- Series (H/B = 1, seed 1, v_inf = 1, one test each): none {:.2} s, default ({} samples) {:.2} s, every 0.001 t_g ({} samples) {:.2} s; the differences are within the machine's noise: the samples cost the engine nothing measurable, the saving is in storage and transfer (12 bytes a sample in SQLite).",
            n.wall_s, df.series_len, df.wall_s, dn.series_len, dn.wall_s
        );
    }
    for (name, depth) in SYSTEMS {
        let b = plan::base(depth, 1, 1.0);
        let snap = ix.get(&Scene {
            snapshot_at_peak: true,
            ..b.clone()
        });
        if let (Some(s), Some(n)) = (snap, ix.get(&b)) {
            let _ = writeln!(
                out,
                "- Snapshot at t_peak, {name}: the replay to the peak takes {:.2} s on top of {:.2} s (t_peak = {:.2} t_g), and the snapshot is {:.0} kB of JSON ({} grains).",
                (s.wall_s - n.wall_s).max(0.0),
                n.wall_s,
                s.t_peak,
                s.snapshot_bytes.unwrap_or(0) as f64 / 1e3,
                s.grains
            );
        }
    }
    // Packing reuse: a Table-1-like group of 5 v_inf x 5 tau x 5 realisations shares 5
    // packings; without reuse each of the 125 tests would prepare its own.
    for (name, depth) in SYSTEMS {
        let pk: Vec<&super::PackingRecord> = d
            .packings
            .iter()
            .filter(|p| {
                p.params.depth_ratio == depth
                    && p.params.width_ratio == 8.0
                    && p.params.youngs_modulus == 1e4
                    && p.params.restitution == 0.5
            })
            .collect();
        let prep = mean(pk.iter().map(|p| p.wall_s));
        let test = mean(
            SEEDS
                .iter()
                .flat_map(|&s| V_INF.iter().map(move |&v| (s, v)))
                .filter_map(|(s, v)| ix.get(&plan::base(depth, s, v)))
                .map(|r| r.wall_s),
        );
        let with_reuse = 5.0 * prep + 125.0 * test;
        let without = 125.0 * (prep + test);
        let _ = writeln!(
            out,
            "- Packing reuse, {name}: a packing takes {prep:.1} s ({:.0} t_g of settling), a test to 8 d {test:.1} s; a 5 v_inf x 5 tau x 5 realisations group costs {with_reuse:.0} s with reuse against {without:.0} s without ({:.2}x).",
            mean(pk.iter().map(|p| p.settle_time)),
            without / with_reuse
        );
    }
    let _ = writeln!(out);
}

fn stability(out: &mut String, d: &StudyData) {
    let _ = writeln!(
        out,
        "## Stability: the largest dt_fraction\n\n\
         dt_fraction raised by 0.025 from 0.1 on B = 10 d, H/B = 1, v_inf = 1, tau = 1, to 2 d\n\
         (seed 1), until the energy ledger no longer closes. Below the onset the closure grows\n\
         as dt^2 and stays below 1e-2; one step beyond, it jumps to 0.3-0.9 (energy is created)\n\
         and F0 is off by several per cent to tens of per cent; further on the run fails on an\n\
         overlap. The dashpot sets the limit: the lower e_r, the stronger the damping and the\n\
         lower the limit. The engine refuses dt_fraction above 0.8 x the onset\n\
         (`dem::scene::stability_limit`, polydispersity included) unless `allow_unsafe` is set,\n\
         and then stores a warning with the result.\n"
    );
    let _ = writeln!(
        out,
        "| e_r | last closing dt_fraction (closure) | first failing (closure or error) | engine's onset table | accepted up to |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|");
    for &e in &super::stability::RESTITUTIONS {
        let probes: Vec<&super::stability::Probe> =
            d.stability.iter().filter(|p| p.restitution == e).collect();
        let bad = probes
            .iter()
            .find(|p| p.closure.is_none_or(|c| c > 1e-2))
            .copied();
        let bad_f = bad.map_or(f64::INFINITY, |p| p.dt_fraction);
        let good = probes
            .iter()
            .rfind(|p| p.dt_fraction < bad_f && p.closure.is_some())
            .copied();
        let table = dem::scene::stability_limit(e, 0.3);
        let accepted = dem::scene::safe_dt_fraction(e, 0.3);
        let good_text = good.map_or("-".into(), |p| {
            format!(
                "{:.3} ({:.1e})",
                p.dt_fraction,
                p.closure.unwrap_or(f64::NAN)
            )
        });
        let bad_text = bad.map_or("none up to 1".into(), |p| match (&p.closure, &p.error) {
            (Some(c), _) => format!("{:.3} (closure {c:.2})", p.dt_fraction),
            (None, Some(e)) => format!(
                "{:.3} ({})",
                p.dt_fraction,
                e.split(';').next().unwrap_or(e)
            ),
            _ => format!("{:.3}", p.dt_fraction),
        });
        let _ = writeln!(
            out,
            "| {e} | {good_text} | {bad_text} | {table:.3} | {accepted:.3} |"
        );
    }
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "### The corners of the paper's range\n\n\
         Each at the default dt_fraction 1/20 (B = 10 d, H/B = 1 unless stated); the test\n\
         `extremes_of_the_paper_range_finish_cleanly` asserts the overlap bound (a plate at v_inf\n\
         compresses a contact by about v_inf t_c; twice that on the smallest grain, 0.7 d, plus\n\
         0.02 of static load) and a ledger closure below 1e-3.\n"
    );
    let _ = writeln!(
        out,
        "| case | grains | steps | max overlap / d_min | bound | ledger closure | F0 / F_s |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|");
    for c in &d.corners {
        let _ = writeln!(
            out,
            "| `{}` | {} | {} | {:.4} | {:.4} | {:.1e} | {:.2} |",
            c.case, c.grains, c.steps, c.max_overlap, c.overlap_bound, c.closure, c.f0_over_f_s
        );
    }
    let _ = writeln!(out);
}

/// The draft preset (seeds 1-3) against the paper's settings (seeds 1-5), measured: the
/// draft's records carry knob value 0.1 and the paper's 0.05, so that the paper is the finest.
fn preset_table(out: &mut String, ix: &Index) -> Vec<f64> {
    let _ = writeln!(
        out,
        "Measured directly: the draft preset on seeds 1-3 against the paper's settings on\n\
         seeds 1-5 (deviation of the means, noise from both spreads). Speed-up counts the\n\
         grain-steps of a whole setting (all its realisations and velocities).\n"
    );
    let _ = writeln!(
        out,
        "| system | F0 | alpha | grain-steps per setting, paper | draft | speed-up | wall s per setting, paper | draft |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    let mut speedups = Vec::new();
    for (name, depth) in SYSTEMS {
        let mut recs = Vec::new();
        let (mut gs_p, mut gs_d, mut w_p, mut w_d) = (0.0, 0.0, 0.0, 0.0);
        for seed in SEEDS {
            for v in V_INF {
                let b = plan::base(depth, seed, v);
                if let Some(r) = ix.get(&b) {
                    recs.push(record(r, Some(0.05)));
                    gs_p += r.steps as f64 * r.grains as f64;
                    w_p += r.wall_s;
                }
                if seed <= 3 {
                    if let Some(r) = ix.get(&plan::draft(&b)) {
                        recs.push(record(r, Some(0.1)));
                        gs_d += r.steps as f64 * r.grains as f64;
                        w_d += r.wall_s;
                    }
                }
            }
        }
        let st = convergence::study(Knob::DtFraction, &recs);
        let Some(p) = st.points.iter().find(|p| p.value == Some(0.1)) else {
            continue;
        };
        let speedup = gs_p / gs_d.max(1.0);
        speedups.push(speedup);
        let _ = writeln!(
            out,
            "| {name} | {} | {} | {gs_p:.2e} | {gs_d:.2e} | {speedup:.1}x | {w_p:.1} | {w_d:.1} |",
            pct(&p.f0, false),
            pct(&p.alpha, false)
        );
    }
    let _ = writeln!(out);
    speedups
}

fn presets(out: &mut String, ix: &Index, studies: &BTreeMap<(&str, &str), KnobStudy>) {
    let _ = writeln!(out, "## Presets\n");
    let speedups = preset_table(out, ix);
    let _ = writeln!(
        out,
        "`dem::Preset` sets these knobs (`dem run --preset draft`); the measured speed-up of\n\
         draft over paper is {}.\n",
        speedups
            .iter()
            .zip(SYSTEMS)
            .map(|(s, (n, _))| format!("{s:.1}x on {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let dt10 =
        relative_cost(studies, "dt_fraction", 0.1) / relative_cost(studies, "dt_fraction", 0.05);
    let early = relative_cost(studies, "stop_after_peak", 1.0);
    let f0_bias: Vec<String> = SYSTEMS
        .iter()
        .filter_map(|(name, _)| {
            let st = studies.get(&("stop_after_peak", *name))?;
            let p = st.points.iter().find(|p| p.value == Some(1.0))?;
            let m = p.f0.as_ref()?;
            Some(format!(
                "{:+.1} % ± {:.1} % on {name}",
                100.0 * m.bias,
                100.0 * m.noise
            ))
        })
        .collect();
    let _ = writeln!(
        out,
        "- **paper**: dt_fraction 1/20, E = 1e4, L/B = 8, run to 8 d, 5 realisations: the\n\
         reference of every table above; F0, F_post and alpha as the paper measures them.\n\
         - **draft**: dt_fraction 1/10, early stop 1 d after the peak, 3 realisations, the rest\n\
         as paper: {:.1}x fewer grain-steps per test from the time step, {:.1}x from the early stop,\n\
         5/3 from the realisations, about {:.0}x in all. It gives up F_post, misses the rare late\n\
         maxima of F (F0 {}), and leaves alpha to the spread of 3 rather than 5 realisations (the\n\
         realisations table gives that deviation). The paired figures of the table above are\n\
         what the draft's knobs alone change on the seeds both settings share; the rest of the\n\
         difference of the means is that of 3 realisations against 5.\n\
         - Not in either preset: E (it changes the physics, see above), and L/B = 4 (a third of\n\
         the cost of L/B = 12; no bias detectable with 5 seeds, but its deviation exceeds the\n\
         noise on H/B = 1, and the plate's failure wedge reaches further\n\
         sideways at larger H/B).\n",
        1.0 / dt10,
        1.0 / early,
        5.0 / 3.0 / dt10 / early,
        f0_bias.join(", ")
    );
}
