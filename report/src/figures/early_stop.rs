//! What the service's derived early stop changes, paired on the same packings: Fig. 3's
//! E = 1e4 system (B = 20 d, H/B = 1, tau = 1) as the validation sweep runs it (it requires
//! f0 and t_peak, so the service stops each test after the peak, guarded), against the same
//! scenes and seeds run to 8 d (the sweep "validation: early stop ...", which requires
//! f_post). The early stop is harmless to the figure when alpha's paired shift lies within
//! a quarter of alpha's statistical error (the jackknife over seeds): then no verdict of the
//! figure could turn on it.

use super::*;

/// The largest paired shift of alpha that leaves the figure's verdicts alone, as a fraction
/// of alpha's statistical error [-].
const HARMLESS: f64 = 0.25;

/// The paired comparison of the early stop with running to 8 d.
pub fn early_stop(runs: &[Run]) -> Section {
    let mut md = String::from("## The early stop, paired: what it changes in Fig. 3's numbers\n\n");
    let full = of(runs, "validation: early stop");
    let Some(first) = full.first() else {
        let _ = writeln!(
            md,
            "The sweep \"validation: early stop ...\" has no finished run in this database yet.\n"
        );
        return Section {
            markdown: md,
            rows: Vec::new(),
        };
    };
    let system = |r: &Run| {
        r.plate_width == first.plate_width
            && r.depth_ratio == first.depth_ratio
            && r.youngs_modulus == first.youngs_modulus
            && r.restitution == first.restitution
            && r.tau == first.tau
    };
    let early: Vec<&Run> = of(runs, "validation: Fig. 3 candidates")
        .into_iter()
        .filter(|r| system(r))
        .collect();
    let pair_key = |r: &Run| (key(r.v_inf), r.seed);
    let by_early: BTreeMap<(u64, i64), &Run> = early.iter().map(|r| (pair_key(r), *r)).collect();
    let pairs: Vec<(&Run, &Run)> = full
        .iter()
        .filter_map(|f| by_early.get(&pair_key(f)).map(|e| (*e, *f)))
        .collect();
    if pairs.is_empty() {
        let _ = writeln!(
            md,
            "No test of the early-stopped sweep pairs with one run to 8 d yet.\n"
        );
        return Section {
            markdown: md,
            rows: Vec::new(),
        };
    }
    let d_f0 = Est::of(pairs.iter().map(|(e, f)| e.f0 / f.f0 - 1.0));
    let same_f0 = pairs.iter().filter(|(e, f)| e.f0 == f.f0).count();
    let same_peak = pairs.iter().filter(|(e, f)| e.t_peak == f.t_peak).count();
    let (e_runs, f_runs): (Vec<&Run>, Vec<&Run>) = pairs.iter().copied().unzip();
    let (fe, ff) = (group_fit(&e_runs, 0.0), group_fit(&f_runs, 0.0));
    let d_alpha = Est::of(fe.per_seed.iter().filter_map(|(s, a)| {
        let b = ff.per_seed.get(s)?.alpha?;
        Some(a.alpha? / b - 1.0)
    }));
    let cost = e_runs.iter().map(|r| r.grain_steps).sum::<f64>()
        / f_runs.iter().map(|r| r.grain_steps).sum::<f64>();
    let a = alpha_est(&ff);
    let stat = a.se / a.mean;
    let harmless = d_alpha.mean.abs() <= HARMLESS * stat;
    let _ = writeln!(
        md,
        "B = {} d, H/B = {}, E = {:e}, tau = {}: {} pairs (same scene and seed, hence the same\n\
         packing) over {} seeds. F0 is identical in {same_f0} of them and t_peak in {same_peak}; the\n\
         early-stopped F0 differs by {:+.3} % ± {:.3} % on average. alpha per seed shifts by\n\
         {:+.3} % ± {:.3} %, against alpha's statistical error of {:.1} % ({} ± {} run to 8 d);\n\
         the early stop costs {:.0} % of the grain-steps of running to 8 d.\n",
        first.plate_width,
        first.depth_ratio,
        first.youngs_modulus,
        first.tau,
        pairs.len(),
        d_alpha.n,
        100.0 * d_f0.mean,
        100.0 * d_f0.se,
        100.0 * d_alpha.mean,
        100.0 * d_alpha.se,
        100.0 * stat,
        a.mean.round(),
        a.se.round(),
        100.0 * cost
    );
    let verdict = format!(
        "{}: alpha shifts by {:+.3} %, {} {HARMLESS} of its {:.1} % statistical error",
        if harmless { "agrees" } else { "differs" },
        100.0 * d_alpha.mean,
        if harmless { "within" } else { "beyond" },
        100.0 * stat
    );
    let _ = writeln!(md, "Verdict: {verdict}.\n");
    Section {
        markdown: md,
        rows: vec![Row {
            figure: format!(
                "Early stop against running to 8 d, Fig. 3's B = {} d, H/B = {}, E = {:e} system",
                first.plate_width, first.depth_ratio, first.youngs_modulus
            ),
            paper: "(the service's rule) the same alpha".into(),
            ours: format!(
                "alpha {:+.3} % ± {:.3} %, F0 identical in {same_f0} of {}, {:.0} % of the cost",
                100.0 * d_alpha.mean,
                100.0 * d_alpha.se,
                pairs.len(),
                100.0 * cost
            ),
            verdict,
        }],
    }
}
