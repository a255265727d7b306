//! The figures of the paper, one function each: the runs it uses, its SVG, its table and its
//! verdict against the paper's numbers. Each returns a markdown section and, for the summary
//! table, (figure, paper, ours ± error, verdict).
//!
//! One idea, hence the length: a catalogue of the paper's figures, one function per figure,
//! each independent of the others.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

use anyhow::Result;
use dem::analysis::{fit_beta, model_alpha, n_gamma, FRICTION_ANGLE};

use crate::data::Run;
use crate::plot::{Figure, Series, Style};
use crate::stats::{alpha_per_seed, key, line, verdict, Est};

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

/// alpha per seed and its estimate, with the group's mean M_h and t_w.
fn alpha_group(runs: &[&Run], v_min: f64) -> (Est, f64, f64, f64) {
    let a = alpha_per_seed(runs, v_min);
    (
        Est::of(a.values().copied()),
        mean(runs.iter().map(|r| r.m_h)),
        mean(runs.iter().map(|r| r.t_w)),
        mean(runs.iter().map(|r| r.f_s)),
    )
}

/// Figs. 2 and 3: F0 against v_inf at tau = 1, B = 10 d, H/B = 1-4.
pub fn f0_against_v(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Figs. 2-3");
    if rs.is_empty() {
        return missing(
            dir,
            "fig2-3-f0-vinf.svg",
            "Figs. 2 and 3",
            "validation: Figs. 2-3",
        );
    }
    let mut md = String::from("## Figs. 2 and 3: F0 against v_inf (B = 10 d, tau = 1 t_g)\n\n");
    let mut series = Vec::new();
    let mut table = String::from(
        "| H/B | seeds | F_s formula [mg] | alpha (F_s fixed, all v_inf) | model (beta = 2) | alpha / model | paper |\n|---|---|---|---|---|---|---|\n",
    );
    let mut rows = Vec::new();
    let by_depth = group(&rs, |r| key(r.depth_ratio));
    for (k, (hk, g)) in by_depth.iter().enumerate() {
        let h = f64::from_bits(*hk);
        let pts: Vec<(f64, f64, f64)> = group(g, |r| key(r.v_inf))
            .iter()
            .map(|(v, gv)| {
                let e = Est::of(gv.iter().map(|r| r.f0));
                (f64::from_bits(*v), e.mean, e.sd)
            })
            .collect();
        let (a, m_h, t_w, f_s) = alpha_group(g, 0.0);
        let model = model_alpha(m_h, t_w, 1.0, 2.0);
        series.push(Series::new(
            format!("H/B = {h}"),
            Style::Points,
            k,
            pts.clone(),
        ));
        let vmax = pts.iter().map(|p| p.0).fold(0.0, f64::max);
        series.push(Series::new(
            format!("F_s + {:.0} v_inf", a.mean),
            Style::Line,
            k,
            vec![(0.0, f_s, 0.0), (vmax, f_s + a.mean * vmax, 0.0)],
        ));
        let paper = if h == 3.0 { "390 (Fig. 2)" } else { "-" };
        let ratio = Est::of(alpha_per_seed(g, 0.0).values().map(|x| x / model));
        let _ = writeln!(
            table,
            "| {h} | {} | {f_s:.0} | {} | {model:.0} | {} | {paper} |",
            a.n,
            a.pm(0),
            ratio.pm(3)
        );
        if h == 3.0 {
            series.push(Series::new(
                "paper: F_s + 390 v_inf (H/B = 3)",
                Style::Dashed,
                6,
                vec![(0.0, f_s, 0.0), (vmax, f_s + 390.0 * vmax, 0.0)],
            ));
            rows.push(Row {
                figure: "Fig. 2: alpha, B = 10 d, H/B = 3, tau = 1".into(),
                paper: "390 m sqrt(g/d)".into(),
                ours: a.pm(0),
                verdict: verdict(a, 390.0),
            });
        }
        if h == 2.0 {
            rows.push(Row {
                figure: "Fig. 3: alpha, B = 10 d, H/B = 2, tau = 1 (the paper's 330, if this is its system: the nearest of Table 1 by the model)".into(),
                paper: "330 m sqrt(g/d)".into(),
                ours: a.pm(0),
                verdict: verdict(a, 330.0),
            });
        }
    }
    // Fig. 3's third system: B = 15 d, H/B = 2 (the paper's 540 by the model, 574).
    let b15 = of(runs, "validation: Fig. 3,");
    if !b15.is_empty() {
        let pts: Vec<(f64, f64, f64)> = group(&b15, |r| key(r.v_inf))
            .iter()
            .map(|(v, gv)| {
                let e = Est::of(gv.iter().map(|r| r.f0));
                (f64::from_bits(*v), e.mean, e.sd)
            })
            .collect();
        let (a, m_h, t_w, f_s) = alpha_group(&b15, 0.0);
        let model = model_alpha(m_h, t_w, 1.0, 2.0);
        let ratio = Est::of(alpha_per_seed(&b15, 0.0).values().map(|x| x / model));
        series.push(Series::new("B = 15 d, H/B = 2", Style::Points, 5, pts));
        let _ = writeln!(
            table,
            "| 2 (B = 15 d) | {} | {f_s:.0} | {} | {model:.0} | {} | 540 (Fig. 3, if this is its system) |",
            a.n,
            a.pm(0),
            ratio.pm(3)
        );
        rows.push(Row {
            figure: "Fig. 3: alpha, B = 15 d, H/B = 2, tau = 1 (the paper's 540, if this is its system: the nearest of Table 1 by the model)".into(),
            paper: "540 m sqrt(g/d)".into(),
            ours: a.pm(0),
            verdict: verdict(a, 540.0),
        });
    }
    svg(
        dir,
        "fig2-3-f0-vinf.svg",
        &Figure {
            title: "F0 against v_inf, B = 10 d, tau = 1 (mean ± sd over seeds)".into(),
            x_label: "v_inf [sqrt(g d)]".into(),
            y_label: "F0 [mg]".into(),
            log_x: false,
            log_y: false,
            series,
        },
        &mut md,
    )?;
    md.push_str(&table);
    md.push_str(
        "\nalpha is fitted per seed over every v_inf (0.1-5) with F_s fixed by N_gamma M_h g (each run's own\n\
         measured M_h), as the paper does; errors are standard errors over seeds, bars the standard\n\
         deviation (as the paper's). The paper gives 390 for B = 10 d, H/B = 3 (Fig. 2) and 330 and\n\
         540 for two more systems of Fig. 3 that its text does not identify. By the model (beta = 2,\n\
         tau = 1) the systems of its Table 1 give 291 (B = 10 d, H/B = 2), 382 (B = 10 d, H/B = 3), 453\n\
         (B = 10 d, H/B = 4), 574 (B = 15 d, H/B = 2) and about 580 (B = 20 d, H/B = 1): 330 and 540\n\
         are nearest to B = 10 d, H/B = 2 and B = 15 d, H/B = 2, which the rows above compare with\n\
         them (the B = 15 d runs omit v_inf = 0.1 and 0.2, which do not move the fit).\n\n",
    );
    Ok(Section { markdown: md, rows })
}

/// N_gamma against H/B from the quasi-static runs.
pub fn n_gamma_against_depth(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Figs. 2-3");
    if !rs.iter().any(|r| r.v_inf == 0.1) {
        return missing(
            dir,
            "n-gamma.svg",
            "N_gamma against H/B",
            "validation: Figs. 2-3",
        );
    }
    let mut md = String::from("## N_gamma against H/B (quasi-static runs)\n\n");
    let mut pts = Vec::new();
    let mut pts2 = Vec::new();
    let mut table = String::from(
        "| H/B | seeds | F0 / (M_h g) at v_inf = 0.1 | (F0 - alpha v_inf) / (M_h g) at v_inf = 0.1 | at v_inf = 0.2 | 1 + (H/B) tan 15 deg |\n|---|---|---|---|---|---|\n",
    );
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for (hk, g) in group(&rs, |r| key(r.depth_ratio)) {
        let h = f64::from_bits(hk);
        // F0 less the inertial part alpha v_inf (alpha of the same seed, F_s fixed).
        let alpha = alpha_per_seed(&g, 0.0);
        let qs = |r: &Run| (r.f0 - alpha.get(&r.seed).copied().unwrap_or(0.0) * r.v_inf) / r.m_h;
        let at = |v: f64| Est::of(g.iter().filter(|r| r.v_inf == v).map(|r| qs(r)));
        let raw = Est::of(g.iter().filter(|r| r.v_inf == 0.1).map(|r| r.f0 / r.m_h));
        let (a, b) = (at(0.1), at(0.2));
        // The paper states N_gamma for 1 <= H/B <= 3 ("In our system (1 <= H/B <= 3 ...)").
        for r in g.iter().filter(|r| r.v_inf == 0.1 && h <= 3.0) {
            xs.push(h);
            ys.push(qs(r) - 1.0);
        }
        pts.push((h, a.mean, a.se));
        pts2.push((h * 1.02, b.mean, b.se));
        let _ = writeln!(
            table,
            "| {h} | {} | {} | {} | {} | {:.3} |",
            a.n,
            raw.pm(3),
            a.pm(3),
            b.pm(3),
            n_gamma(h)
        );
    }
    let guide: Vec<(f64, f64, f64)> = (0..=40)
        .map(|k| {
            let h = 0.8 + 0.1 * k as f64;
            (h, n_gamma(h), 0.0)
        })
        .collect();
    // tan phi from N_gamma - 1 = (H/B) tan phi, least squares through the origin, per run.
    let sxx: f64 = xs.iter().map(|x| x * x).sum();
    let tan = xs.iter().zip(&ys).map(|(x, y)| x * y).sum::<f64>() / sxx;
    let res: f64 = xs.iter().zip(&ys).map(|(x, y)| (y - tan * x).powi(2)).sum();
    let tan_se = (res / (xs.len() as f64 - 1.0) / sxx).sqrt();
    let phi = tan.atan().to_degrees();
    let phi_se = tan_se / (1.0 + tan * tan) * 180.0 / std::f64::consts::PI;
    svg(
        dir,
        "n-gamma.svg",
        &Figure {
            title: "N_gamma = F0 / (M_h g) in the quasi-static regime (mean ± se)".into(),
            x_label: "H/B [-]".into(),
            y_label: "N_gamma [-]".into(),
            log_x: false,
            log_y: false,
            series: vec![
                Series::new("(F0 - alpha v) / M_h g, v_inf = 0.1", Style::Points, 0, pts),
                Series::new(
                    "(F0 - alpha v) / M_h g, v_inf = 0.2",
                    Style::Points,
                    1,
                    pts2,
                ),
                Series::new("1 + (H/B) tan 15 deg (paper)", Style::Dashed, 6, guide),
            ],
        },
        &mut md,
    )?;
    md.push_str(&table);
    // The free line N_gamma = a + (H/B) tan phi: the frustum's angle from the slope alone.
    let (slope, slope_se, icpt) = line(&xs, &ys).unwrap_or((f64::NAN, f64::NAN, f64::NAN));
    let icpt = icpt + 1.0;
    let phi_free = slope.atan().to_degrees();
    let phi_free_se = slope_se / (1.0 + slope * slope) * 180.0 / std::f64::consts::PI;
    let z = (phi_free - 15.0) / phi_free_se;
    let v = if z.abs() <= 2.0 {
        format!(
            "the slope agrees: phi = {phi_free:.1} ± {phi_free_se:.1} deg ({z:+.1} se); the peak sits {:.2} M_h g above the formula at every depth",
            icpt - 1.0
        )
    } else {
        format!("differs: phi = {phi_free:.1} ± {phi_free_se:.1} deg against 15 deg ({z:+.1} se)")
    };
    let _ = writeln!(
        md,
        "\nN_gamma is the quasi-static F0 less its inertial part alpha v_inf (alpha of the same seed),\n\
         over M_h g; the fits use H/B = 1-3, the range the paper states N_gamma for. Through the origin, N_gamma - 1 = (H/B) tan phi gives phi = {phi:.1} ± {phi_se:.1}\n\
         deg; a free line N_gamma = a + (H/B) tan phi gives a = {icpt:.2} (the formula: 1) and phi =\n\
         {phi_free:.1} ± {phi_free_se:.1} deg (paper: 15 deg): {v}. F0 is the maximum of the drag, so\n\
         it carries the fluctuations of the force about its plateau; the mean drag over the plateau\n\
         (1-2 d) is within 10 % of F_s at H/B = 1-3 (`dem/tests/engine/depth.rs`).\n"
    );
    let _ = FRICTION_ANGLE;
    Ok(Section {
        markdown: md,
        rows: vec![Row {
            figure: "N_gamma against H/B (quasi-static, v_inf = 0.1)".into(),
            paper: "phi = 15 deg".into(),
            ours: format!(
                "phi = {phi_free:.1} ± {phi_free_se:.1} deg (free line; intercept {icpt:.2})"
            ),
            verdict: v,
        }],
    })
}

/// Fig. 4: alpha against tau at one depth, and Fig. 12: t_peak against tau.
pub fn alpha_against_tau(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Figs. 4 and 12");
    if rs.is_empty() {
        let mut a = missing(
            dir,
            "fig4-alpha-tau.svg",
            "Fig. 4",
            "validation: Figs. 4 and 12",
        )?;
        let b = missing(
            dir,
            "fig12-t-peak.svg",
            "Fig. 12",
            "validation: Figs. 4 and 12",
        )?;
        a.markdown.push_str(&b.markdown);
        return Ok(a);
    }
    let b = rs.first().map_or(f64::NAN, |r| r.plate_width);
    let mut md = format!("## Fig. 4: alpha against tau (B = {b} d, H/B = 1)\n\n");
    let mut pts = Vec::new();
    let mut model_pts = Vec::new();
    let mut table = String::from(
        "| tau [t_g] | seeds | alpha | model (beta = 2) | alpha / model |\n|---|---|---|---|---|\n",
    );
    let mut ratios = Vec::new();
    let mut loglog = (Vec::new(), Vec::new());
    let by_tau = group(&rs, |r| key(r.tau));
    for (tk, g) in &by_tau {
        let tau = f64::from_bits(*tk);
        let (a, m_h, t_w, _) = alpha_group(g, 0.0);
        let model = model_alpha(m_h, t_w, tau, 2.0);
        pts.push((tau, a.mean, a.se));
        let r = Est::of(alpha_per_seed(g, 0.0).values().map(|x| x / model));
        ratios.push((tau, r));
        if tau >= 0.3 {
            loglog.0.push(tau.ln());
            loglog.1.push(a.mean.ln());
        }
        let _ = writeln!(
            table,
            "| {tau} | {} | {} | {model:.0} | {} |",
            a.n,
            a.pm(0),
            r.pm(3)
        );
    }
    let (m_h, t_w) = (
        mean(rs.iter().map(|r| r.m_h)),
        mean(rs.iter().map(|r| r.t_w)),
    );
    for k in 0..=60 {
        let tau = 0.008 * (600.0f64).powf(k as f64 / 60.0);
        model_pts.push((tau, model_alpha(m_h, t_w, tau, 2.0), 0.0));
    }
    let anchor = pts.iter().find(|p| p.0 == 1.0).map_or(f64::NAN, |p| p.1);
    let guide: Vec<(f64, f64, f64)> = [0.1, 5.0].iter().map(|&t| (t, anchor / t, 0.0)).collect();
    svg(
        dir,
        "fig4-alpha-tau.svg",
        &Figure {
            title: format!("alpha against tau, B = {b} d, H/B = 1 (mean ± se)"),
            x_label: "tau [t_g]".into(),
            y_label: "alpha [m sqrt(g/d)]".into(),
            log_x: true,
            log_y: true,
            series: vec![
                Series::new("measured", Style::Points, 0, pts.clone()),
                Series::new("model, beta = 2", Style::Line, 1, model_pts),
                Series::new("1/tau (paper's guide)", Style::Dashed, 6, guide),
            ],
        },
        &mut md,
    )?;
    md.push_str(&table);
    let slope = line(&loglog.0, &loglog.1);
    let all = Est::of(ratios.iter().map(|(_, r)| r.mean));
    let plateau = match (by_tau.get(&key(0.01)), by_tau.get(&key(0.03))) {
        (Some(a), Some(b)) => {
            let (x, y) = (alpha_group(a, 0.0).0, alpha_group(b, 0.0).0);
            Some((
                x.mean / y.mean,
                ((x.se / x.mean).powi(2) + (y.se / y.mean).powi(2)).sqrt() * x.mean / y.mean,
            ))
        }
        _ => None,
    };
    let mut rows = Vec::new();
    if let Some((s, se, _)) = slope {
        // The model's own exponent over the same taus.
        let mx: Vec<f64> = loglog.0.clone();
        let my: Vec<f64> = mx
            .iter()
            .map(|lt| model_alpha(m_h, t_w, lt.exp(), 2.0).ln())
            .collect();
        let ms = line(&mx, &my).map_or(f64::NAN, |l| l.0);
        let v = if (s - ms).abs() <= 2.0 * se {
            format!("agrees with the model's {ms:.2} over the same taus ({:+.1} se); the paper's 1/tau is the model's limit tau >> beta t_w", (s - ms) / se)
        } else {
            format!(
                "differs from the model's {ms:.2} by {:+.2} ({:+.1} se)",
                s - ms,
                (s - ms) / se
            )
        };
        let _ = writeln!(md, "\nLog-log slope of alpha against tau over tau >= 0.3: {s:.2} ± {se:.2} (paper: 1/tau for tau > ~0.1 t_g): {v}.");
        rows.push(Row {
            figure: format!("Fig. 4: exponent of alpha(tau), tau >= 0.3, B = {b} d, H/B = 1"),
            paper: "-1 (guide)".into(),
            ours: format!("{s:.2} ± {se:.2}"),
            verdict: v,
        });
    }
    if let Some((p, pse)) = plateau {
        let model = model_alpha(m_h, t_w, 0.01, 2.0) / model_alpha(m_h, t_w, 0.03, 2.0);
        let z = (p - model) / pse;
        let v = if z.abs() <= 2.0 {
            format!("agrees: a plateau, as the model's {model:.3} ({z:+.1} se)")
        } else {
            format!(
                "differs from the model's plateau {model:.3} by {:+.3} ({z:+.1} se)",
                p - model
            )
        };
        let _ = writeln!(
            md,
            "alpha(tau = 0.01) / alpha(tau = 0.03) = {p:.3} ± {pse:.3} (paper: a plateau below ~0.1 t_g; the model with beta = 2 gives {model:.3}): {v}."
        );
        rows.push(Row {
            figure: format!("Fig. 4: plateau, alpha(0.01) / alpha(0.03), B = {b} d, H/B = 1"),
            paper: format!("plateau (model {model:.3})"),
            ours: format!("{p:.3} ± {pse:.3}"),
            verdict: v,
        });
    }
    let _ = writeln!(
        md,
        "alpha / model averaged over tau: {:.3} (spread over tau {:.3}).\n",
        all.mean, all.sd
    );

    // Fig. 12: t_peak against tau.
    let _ = writeln!(md, "## Fig. 12: t_peak against tau (B = {b} d, H/B = 1)\n");
    let mut series = Vec::new();
    let mut devs = Vec::new();
    for (k, (vk, g)) in group(&rs, |r| key(r.v_inf)).iter().enumerate() {
        let v = f64::from_bits(*vk);
        let p: Vec<(f64, f64, f64)> = group(g, |r| key(r.tau))
            .iter()
            .map(|(tk, gt)| {
                let tau = f64::from_bits(*tk);
                let e = Est::of(gt.iter().map(|r| r.t_peak));
                devs.push((e.mean / (tau / (1.0 + tau))).log10());
                (tau, e.mean, e.se)
            })
            .collect();
        series.push(Series::new(format!("v_inf = {v}"), Style::Points, k, p));
    }
    let guide: Vec<(f64, f64, f64)> = (0..=60)
        .map(|k| {
            let tau = 0.008 * (600.0f64).powf(k as f64 / 60.0);
            (tau, tau / (1.0 + tau), 0.0)
        })
        .collect();
    series.push(Series::new(
        "tau / (1 + tau) (paper's guide)",
        Style::Dashed,
        6,
        guide,
    ));
    svg(
        dir,
        "fig12-t-peak.svg",
        &Figure {
            title: format!("t_peak against tau, B = {b} d, H/B = 1 (mean ± se)"),
            x_label: "tau [t_g]".into(),
            y_label: "t_peak [t_g]".into(),
            log_x: true,
            log_y: true,
            series,
        },
        &mut md,
    )?;
    let mut t12 = String::from(
        "| tau [t_g] | runs | t_peak [t_g] (mean ± se over v_inf and seeds) | guide tau / (1 + tau) | ratio |\n|---|---|---|---|---|\n",
    );
    for (tk, gt) in group(&rs, |r| key(r.tau)) {
        let tau = f64::from_bits(tk);
        let e = Est::of(gt.iter().map(|r| r.t_peak));
        let guide = tau / (1.0 + tau);
        let _ = writeln!(
            t12,
            "| {tau} | {} | {} | {guide:.3} | {:.2} |",
            e.n,
            e.pm(3),
            e.mean / guide
        );
    }
    md.push_str(&t12);
    md.push('\n');
    let d = Est::of(devs.iter().copied());
    let factor = 10f64.powf(d.mean);
    let rms =
        10f64.powf((devs.iter().map(|x| x * x).sum::<f64>() / devs.len().max(1) as f64).sqrt());
    let v = format!(
        "differs from the paper's visual guide: a factor {factor:.2} above it on average (rms factor {rms:.2} over {} (tau, v_inf) points), most at small tau, where the peak waits for the wave (t_w = {t_w:.2} t_g here) rather than the end of the acceleration",
        devs.len()
    );
    let _ = writeln!(
        md,
        "t_peak against the guide t_peak / t_g = (tau/t_g) / (1 + tau/t_g): {v}.\n"
    );
    rows.push(Row {
        figure: "Fig. 12: t_peak against tau / (1 + tau)".into(),
        paper: "guide".into(),
        ours: format!("mean factor {factor:.2}, rms factor {rms:.2}"),
        verdict: v,
    });
    Ok(Section { markdown: md, rows })
}

/// Fig. 5: alpha against e_r.
pub fn alpha_against_restitution(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Fig. 5");
    if rs.is_empty() {
        return missing(dir, "fig5-restitution.svg", "Fig. 5", "validation: Fig. 5");
    }
    let mut md = String::from("## Fig. 5: alpha against e_r (B = 10 d, H/B = 2)\n\n");
    let mut series = Vec::new();
    let mut table = String::from(
        "| tau [t_g] | e_r | seeds | alpha | alpha / model |\n|---|---|---|---|---|\n",
    );
    let mut rows = Vec::new();
    for (k, (tk, g)) in group(&rs, |r| key(r.tau)).iter().enumerate() {
        let tau = f64::from_bits(*tk);
        let mut p = Vec::new();
        let mut ends = Vec::new();
        for (ek, ge) in group(g, |r| key(r.restitution)) {
            let e = f64::from_bits(ek);
            let (a, m_h, t_w, _) = alpha_group(&ge, 0.0);
            let model = model_alpha(m_h, t_w, tau, 2.0);
            p.push((e, a.mean, a.se));
            ends.push((e, a));
            let _ = writeln!(
                table,
                "| {tau} | {e} | {} | {} | {:.3} |",
                a.n,
                a.pm(0),
                a.mean / model
            );
        }
        series.push(Series::new(format!("tau = {tau}"), Style::Points, k, p));
        if let (Some(lo), Some(hi)) = (ends.first(), ends.last()) {
            let d = hi.1.mean - lo.1.mean;
            let se = (hi.1.se.powi(2) + lo.1.se.powi(2)).sqrt();
            let z = d / se;
            let v = if z.abs() <= 2.0 {
                format!(
                    "agrees: no dependence on e_r ({:+.0} %, {z:+.1} se)",
                    100.0 * d / lo.1.mean
                )
            } else {
                format!(
                    "differs: alpha changes by {:+.0} % from e_r = {} to {} ({z:+.1} se)",
                    100.0 * d / lo.1.mean,
                    lo.0,
                    hi.0
                )
            };
            rows.push(Row {
                figure: format!(
                    "Fig. 5: alpha(e_r = {}) - alpha(e_r = {}), tau = {tau}",
                    hi.0, lo.0
                ),
                paper: "0 (alpha does not depend on e_r)".into(),
                ours: format!("{d:+.0} ± {se:.0}"),
                verdict: v,
            });
        }
    }
    svg(
        dir,
        "fig5-restitution.svg",
        &Figure {
            title: "alpha against e_r, B = 10 d, H/B = 2 (mean ± se)".into(),
            x_label: "e_r [-]".into(),
            y_label: "alpha [m sqrt(g/d)]".into(),
            log_x: false,
            log_y: true,
            series,
        },
        &mut md,
    )?;
    md.push_str(&table);
    md.push('\n');
    Ok(Section { markdown: md, rows })
}

/// Fig. 6c: the collapse alpha t_w / M_h against tau / t_w over every group of every sweep.
pub fn collapse(runs: &[Run], dir: &Path) -> Result<Section> {
    if runs.is_empty() {
        return missing(dir, "fig6c-collapse.svg", "Fig. 6c", "validation: Fig. 6c");
    }
    let rs: Vec<&Run> = runs
        .iter()
        .filter(|r| !r.sweep.starts_with("validation: Fig. 10"))
        .collect();
    let mut md = String::from("## Fig. 6c: the collapse alpha t_w / M_h against tau / t_w\n\n");
    let groups = group(&rs, |r| {
        (
            key(r.youngs_modulus),
            key(r.plate_width),
            key(r.depth_ratio),
            key(r.restitution),
            key(r.tau),
        )
    });
    let mut hard = Vec::new();
    let mut soft = Vec::new();
    let mut fit = Vec::new();
    let mut logres = Vec::new();
    for ((ek, ..), g) in &groups {
        // Only the inertial regime (v_inf >= 0.5) and groups with at least two velocities.
        let (a, m_h, t_w, _) = alpha_group(g, 0.5);
        if a.mean.is_nan() || a.mean <= 0.0 || a.n < 2 {
            continue;
        }
        let tau = g[0].tau;
        let x = tau / t_w;
        let p = (x, a.mean * t_w / m_h, a.se * t_w / m_h);
        if f64::from_bits(*ek) < 5e3 {
            soft.push(p)
        } else {
            hard.push(p)
        }
        fit.push((a.mean, m_h, t_w, tau));
        logres.push((a.mean / model_alpha(m_h, t_w, tau, 2.0)).ln());
    }
    let beta = fit_beta(&fit).unwrap_or(f64::NAN);
    // Bootstrap-free error of beta: refit with each group left out (jackknife).
    let n = fit.len();
    let jack: Vec<f64> = (0..n)
        .filter_map(|i| {
            let sub: Vec<_> = fit
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, g)| *g)
                .collect();
            fit_beta(&sub)
        })
        .collect();
    let jm = Est::of(jack.iter().copied()).mean;
    let beta_se =
        ((n as f64 - 1.0) / n as f64 * jack.iter().map(|b| (b - jm).powi(2)).sum::<f64>()).sqrt();
    let curve = |beta: f64| -> Vec<(f64, f64, f64)> {
        (0..=60)
            .map(|k| {
                let x = 0.01 * (1e4f64).powf(k as f64 / 60.0);
                (x, 1.0 / (x / beta + 1.0), 0.0)
            })
            .collect()
    };
    svg(
        dir,
        "fig6c-collapse.svg",
        &Figure {
            title: "alpha t_w / M_h against tau / t_w, every group (mean ± se)".into(),
            x_label: "tau / t_w [-]".into(),
            y_label: "alpha t_w / M_h [-]".into(),
            log_x: true,
            log_y: true,
            series: vec![
                Series::new("E = 1e4", Style::Points, 6, hard),
                Series::new("E = 1e3", Style::Points, 1, soft),
                Series::new("model, beta = 2 (paper)", Style::Line, 0, curve(2.0)),
                Series::new(
                    format!("model, beta = {beta:.2} (fitted)"),
                    Style::Dashed,
                    2,
                    curve(beta),
                ),
            ],
        },
        &mut md,
    )?;
    let rms = (logres.iter().map(|x| x * x).sum::<f64>() / logres.len().max(1) as f64).sqrt();
    // The model's two parameters apart: 1/alpha = tau / (beta M_h) + f t_w / M_h, least squares
    // on 1/alpha relative to each group's own value (so every group counts alike), jackknife
    // over groups for the errors.
    let two = |gs: &[(f64, f64, f64, f64)]| -> Option<(f64, f64)> {
        let (mut s11, mut s12, mut s22, mut s1y, mut s2y) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(a, m_h, t_w, tau) in gs {
            let y = 1.0 / a;
            let w = 1.0 / (y * y);
            let (x1, x2) = (tau / m_h, t_w / m_h);
            s11 += w * x1 * x1;
            s12 += w * x1 * x2;
            s22 += w * x2 * x2;
            s1y += w * x1 * y;
            s2y += w * x2 * y;
        }
        let det = s11 * s22 - s12 * s12;
        let c1 = (s1y * s22 - s2y * s12) / det;
        let c2 = (s11 * s2y - s12 * s1y) / det;
        (det.abs() > 0.0 && c1 > 0.0).then(|| (1.0 / c1, c2))
    };
    let (beta2, f2) = two(&fit).unwrap_or((f64::NAN, f64::NAN));
    let jk: Vec<(f64, f64)> = (0..n)
        .filter_map(|i| {
            let sub: Vec<_> = fit
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, g)| *g)
                .collect();
            two(&sub)
        })
        .collect();
    let jse = |pick: fn(&(f64, f64)) -> f64| {
        let m = Est::of(jk.iter().map(pick)).mean;
        ((n as f64 - 1.0) / n as f64 * jk.iter().map(|x| (pick(x) - m).powi(2)).sum::<f64>()).sqrt()
    };
    let (beta2_se, f2_se) = (jse(|x| x.0), jse(|x| x.1));
    let z = (beta - 2.0) / beta_se;
    let v = if z.abs() <= 2.0 {
        format!("agrees: beta = {beta:.2} ± {beta_se:.2} ({z:+.1} se)")
    } else {
        format!("differs: beta = {beta:.2} ± {beta_se:.2} against 2 ({z:+.1} se)")
    };
    let _ = writeln!(
        md,
        "{n} groups (every (E, B, H/B, e_r, tau) of the validation sweeps with v_inf >= 0.5 at two\n\
         velocities or more; alpha with F_s fixed). beta fitted on log alpha over all groups:\n\
         {beta:.2} ± {beta_se:.2} (jackknife over groups); the model with beta = 2 misses the groups by a\n\
         factor exp(rms log residual) = {:.2}. {v}. With the wave time free as well, 1/alpha =\n\
         tau / (beta M_h) + f t_w / M_h gives beta = {beta2:.2} ± {beta2_se:.2} and t_w' = ({f2:.2} ± {f2_se:.2}) H t_c:\n\
         the points lie below the paper's curve mostly because the column is set in motion in about\n\
         {f2:.1} H t_c rather than H t_c (the depth study below measures both per depth); beta then\n\
         {}.\n",
        rms.exp(),
        if ((beta2 - 2.0) / beta2_se).abs() <= 2.0 {
            format!("agrees with 2 ({:+.1} se)", (beta2 - 2.0) / beta2_se)
        } else {
            format!("differs from 2 by {:+.2} ({:+.1} se)", beta2 - 2.0, (beta2 - 2.0) / beta2_se)
        }
    );
    Ok(Section {
        markdown: md,
        rows: vec![
            Row {
                figure: "Fig. 6c: beta of the collapse (t_w = H t_c), all groups, E = 1e3 and 1e4"
                    .into(),
                paper: "2".into(),
                ours: format!("{beta:.2} ± {beta_se:.2}"),
                verdict: v,
            },
            Row {
                figure: "Fig. 6c: beta and t_w' / (H t_c) fitted together, all groups".into(),
                paper: "beta = 2, t_w = H t_c".into(),
                ours: format!(
                    "beta = {beta2:.2} ± {beta2_se:.2}, t_w' = ({f2:.2} ± {f2_se:.2}) H t_c"
                ),
                verdict: format!(
                    "beta {}; t_w' {}",
                    if ((beta2 - 2.0) / beta2_se).abs() <= 2.0 {
                        "agrees with 2"
                    } else {
                        "differs from 2"
                    },
                    if ((f2 - 1.0) / f2_se).abs() <= 2.0 {
                        "agrees with H t_c".to_string()
                    } else {
                        format!("is {:.2} H t_c ({:+.1} se)", f2, (f2 - 1.0) / f2_se)
                    }
                ),
            },
        ],
    })
}

/// Fig. 10: F_post against v_inf at tau = 0.1 and 4.
pub fn f_post(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Fig. 10");
    if rs.is_empty() {
        return missing(dir, "fig10-f-post.svg", "Fig. 10", "validation: Fig. 10");
    }
    let b = rs.first().map_or(f64::NAN, |r| r.plate_width);
    let mut md = format!("## Fig. 10: F_post against v_inf (B = {b} d, H/B = 1)\n\n");
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut table = String::from("| tau [t_g] | v_inf | seeds | F_post [mg] (mean ± se) | F_s [mg] |\n|---|---|---|---|---|\n");
    for (k, (tk, g)) in group(&rs, |r| key(r.tau)).iter().enumerate() {
        let tau = f64::from_bits(*tk);
        let mut p = Vec::new();
        let mut by_v = BTreeMap::new();
        for (vk, gv) in group(g, |r| key(r.v_inf)) {
            let v = f64::from_bits(vk);
            let e = Est::of(gv.iter().filter_map(|r| r.f_post));
            p.push((v, e.mean, e.sd));
            by_v.insert(vk, e);
            let _ = writeln!(
                table,
                "| {tau} | {v} | {} | {} | {:.0} |",
                e.n,
                e.pm(0),
                mean(gv.iter().map(|r| r.f_s))
            );
        }
        series.push(Series::new(format!("tau = {tau}"), Style::Points, k, p));
        if tau >= 1.0 {
            let (xs, ys): (Vec<f64>, Vec<f64>) = g
                .iter()
                .filter_map(|r| r.f_post.map(|f| (r.v_inf, f)))
                .unzip();
            if let Some((s, se, _)) = line(&xs, &ys) {
                let v = if s > 2.0 * se {
                    format!(
                        "agrees: F_post grows with v_inf, slope {s:.0} ± {se:.0} mg per sqrt(gd)"
                    )
                } else {
                    format!("differs: no significant growth (slope {s:.0} ± {se:.0})")
                };
                rows.push(Row {
                    figure: format!("Fig. 10: F_post(v_inf) at tau = {tau}"),
                    paper: "linear growth".into(),
                    ours: format!("slope {s:.0} ± {se:.0} mg/sqrt(gd)"),
                    verdict: v,
                });
            }
        } else if let (Some(at2), Some(hi)) =
            (by_v.get(&key(2.0)), by_v.iter().next_back().map(|x| *x.1))
        {
            let vmax = by_v
                .keys()
                .next_back()
                .map_or(f64::NAN, |k| f64::from_bits(*k));
            let r = hi.mean / at2.mean;
            let se = r * ((hi.se / hi.mean).powi(2) + (at2.se / at2.mean).powi(2)).sqrt();
            let v = if r + 2.0 * se < 1.0 {
                format!("agrees: F_post drops beyond v_inf = 2 (F_post({vmax}) / F_post(2) = {r:.2} ± {se:.2})")
            } else {
                format!("differs: no drop beyond v_inf = 2 (F_post({vmax}) / F_post(2) = {r:.2} ± {se:.2})")
            };
            rows.push(Row {
                figure: format!("Fig. 10: fluidisation at tau = {tau}"),
                paper: "drop to a small value for v_inf > ~2".into(),
                ours: format!("F_post({vmax}) / F_post(2) = {r:.2} ± {se:.2}"),
                verdict: v,
            });
        }
    }
    svg(
        dir,
        "fig10-f-post.svg",
        &Figure {
            title: format!("F_post against v_inf, B = {b} d, H/B = 1 (mean ± sd)"),
            x_label: "v_inf [sqrt(g d)]".into(),
            y_label: "F_post [mg]".into(),
            log_x: false,
            log_y: false,
            series,
        },
        &mut md,
    )?;
    md.push_str(&table);
    md.push('\n');
    Ok(Section { markdown: md, rows })
}
