//! The figures of the paper, one function each: the runs it uses, its SVG, its table and its
//! verdict against the paper's numbers. Each returns a markdown section and, for the summary
//! table, (figure, paper, ours ± error, verdict).
//!
//! The figures live by subject in `figures/`: `drag` (F0 against v_inf, N_gamma),
//! `alpha` (against tau and e_r, and Fig. 4a), `collapse` (Fig. 6a, 6b, 6c), `post_peak`
//! (F_post), `traces` (F(delta_y)), `snapshots` (Figs. 8 and 11, the mechanism's figure);
//! this module holds what
//! they share.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

use anyhow::Result;
use dem::analysis::{fit_beta, model_alpha, n_gamma, FRICTION_ANGLE};
use dem::group_fit::GroupFit;

use crate::budget::verdict_with_budget;
use crate::data::Run;
use crate::plot::{Figure, Series, Style};
use crate::stats::{alpha_est, group_fit, key, Est};
use crate::verdicts::{
    against, exponent, friction_angle, linearity, t_peak_against_guide, uniform,
};

mod alpha;
mod collapse;
mod drag;
mod early_stop;
mod post_peak;
mod snapshots;
mod traces;

pub use alpha::{alpha_against_restitution, alpha_against_tau};
pub use collapse::collapse;
pub use drag::{f0_against_v, fig3_candidates, n_gamma_against_depth};
pub use early_stop::early_stop;
pub use post_peak::f_post;
pub use snapshots::{mechanism, snapshots};
pub use traces::drag_traces;

/// A row of the summary table.
pub struct Row {
    pub figure: String,
    pub paper: String,
    pub ours: String,
    pub verdict: String,
}

/// What one figure adds to the report.
pub struct Section {
    pub markdown: String,
    pub rows: Vec<Row>,
}

fn of<'a>(runs: &'a [Run], prefix: &str) -> Vec<&'a Run> {
    runs.iter()
        .filter(|r| r.sweep.starts_with(prefix))
        .collect()
}

/// The sweeps whose runs are not pooled with the others' (a figure across systems, Fig. 3's
/// readings): Fig. 10 (F_post at two taus, no fit of the full grid), the snapshots (one
/// seed) and the early stop's twin of Fig. 3's E = 1e4 system (the same scenes and seeds
/// run to 8 d, which would count that system twice).
const NOT_POOLED: [&str; 3] = [
    "validation: Fig. 10",
    "validation: Figs. 8 and 11",
    "validation: early stop",
];

/// Every run once (a run shared by two sweeps counts once), without [`NOT_POOLED`].
fn pooled(runs: &[Run]) -> Vec<&Run> {
    let mut seen = std::collections::BTreeSet::new();
    runs.iter()
        .filter(|r| !NOT_POOLED.iter().any(|p| r.sweep.starts_with(p)))
        .filter(|r| seen.insert(r.run_id))
        .collect()
}

/// The section of a figure whose sweep has no finished run yet: an empty figure (so that every
/// figure file exists) and a note.
fn missing(dir: &Path, file: &str, title: &str, sweep: &str) -> Result<Section> {
    let mut md = format!("## {title}\n\n");
    let fig = Figure {
        title: format!("{title}: no run yet"),
        x_label: String::new(),
        y_label: String::new(),
        log_x: false,
        log_y: false,
        series: Vec::new(),
    };
    svg(dir, file, &fig, &mut md)?;
    let _ = writeln!(
        md,
        "The sweep \"{sweep}\" has no finished run in this database yet.\n"
    );
    Ok(Section {
        markdown: md,
        rows: Vec::new(),
    })
}

/// Groups runs by a key.
fn group<'a, K: Ord>(runs: &[&'a Run], k: impl Fn(&Run) -> K) -> BTreeMap<K, Vec<&'a Run>> {
    let mut m: BTreeMap<K, Vec<&Run>> = BTreeMap::new();
    for r in runs {
        m.entry(k(r)).or_default().push(r);
    }
    m
}

fn mean(xs: impl Iterator<Item = f64>) -> f64 {
    Est::of(xs).mean
}

fn svg(dir: &Path, name: &str, fig: &Figure, md: &mut String) -> Result<()> {
    fig.draw(&dir.join(name))?;
    let _ = writeln!(md, "![{}](validation/{name})\n", fig.title);
    Ok(())
}

/// A group fit's second convention as an estimate: alpha with each seed's quasi-static F0
/// (its runs at v_inf <= `dem::group_fit::QUASI_STATIC_V`) as intercept, ± its jackknife
/// error, with the per-seed spread as sd [m sqrt(g/d)]; NaN without such runs.
fn alpha_qs_est(fit: &GroupFit) -> Est {
    Est {
        mean: fit.alpha_qs.unwrap_or(f64::NAN),
        // The spread of the per-seed values, as alpha's sd is.
        sd: Est::of(fit.per_seed.values().filter_map(|s| s.alpha_qs)).sd,
        se: fit.alpha_qs_error.unwrap_or(f64::NAN),
        n: fit.realizations,
    }
}

/// The group fit's alpha as an estimate, with the group's mean M_h, t_w and F_s.
fn alpha_group(runs: &[&Run], v_min: f64) -> (Est, f64, f64, f64) {
    alpha_of(&group_fit(runs, v_min))
}

/// A group fit's alpha as an estimate, with the group's mean M_h, t_w and F_s.
fn alpha_of(fit: &GroupFit) -> (Est, f64, f64, f64) {
    (alpha_est(fit), fit.m_h, fit.t_w, fit.f_s)
}
