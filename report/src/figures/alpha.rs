//! alpha against the paper's model: against tau (the exponent and the 1/alpha fits) and
//! against the restitution e_r.

use super::*;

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
    let by_tau = group(&rs, |r| key(r.tau));
    for (tk, g) in &by_tau {
        let tau = f64::from_bits(*tk);
        let (a, m_h, t_w, _) = alpha_group(g, 0.0);
        let model = model_alpha(m_h, t_w, tau, 2.0);
        pts.push((tau, a.mean, a.se));
        let r = a.scaled(1.0 / model);
        ratios.push((tau, r));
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
    md.push('\n');
    f0_lines(&by_tau, b, dir, &mut md)?;
    // The paper: alpha ~ 1/tau "for tau >~ 0.1 t_g".
    let tau_min = 0.1;
    let measured: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
    let slope = exponent(&measured, tau_min);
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
    if let Some((s, se, n)) = slope {
        // Against the paper's -1, and, a separate row, against the model's own exponent over
        // the same taus.
        let paper = against(s, se, -1.0, "");
        let model_pts: Vec<(f64, f64)> = measured
            .iter()
            .map(|&(t, _)| (t, model_alpha(m_h, t_w, t, 2.0)))
            .collect();
        let ms = exponent(&model_pts, tau_min).map_or(f64::NAN, |m| m.0);
        let model = against(s, se, (ms * 100.0).round() / 100.0, "");
        let _ = writeln!(
            md,
            "\nLog-log slope of alpha against tau over tau >= {tau_min} ({n} taus): {s:.2} ± {se:.2}. Against the\n\
             paper's 1/tau: {}. Against the model's {ms:.2} over the same taus (beta = 2): {}.",
            paper.text, model.text
        );
        rows.push(Row {
            figure: format!("Fig. 4: exponent of alpha(tau), tau >= {tau_min}, B = {b} d, H/B = 1"),
            paper: "-1 (alpha ~ 1/tau)".into(),
            ours: format!("{s:.2} ± {se:.2}"),
            verdict: paper.text,
        });
        rows.push(Row {
            figure: format!("Fig. 4: exponent of alpha(tau) against the model, tau >= {tau_min}"),
            paper: format!("{ms:.2} (model, beta = 2)"),
            ours: format!("{s:.2} ± {se:.2}"),
            verdict: model.text,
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
    // The paper's statements: t_peak ~ tau for tau << t_g and ~ t_g for tau >> t_g, its
    // guide (tau / t_g) / (1 + tau / t_g) drawn "for visual reference": tested as a band
    // of a factor 2 about the guide, per tau (mean over v_inf and seeds).
    let per_tau: Vec<(f64, f64)> = group(&rs, |r| key(r.tau))
        .iter()
        .map(|(tk, gt)| {
            (
                f64::from_bits(*tk),
                Est::of(gt.iter().map(|r| r.t_peak)).mean,
            )
        })
        .collect();
    const BAND: f64 = 2.0;
    let v = t_peak_against_guide(&per_tau, BAND);
    let d = Est::of(devs.iter().copied());
    let factor = 10f64.powf(d.mean);
    let _ = writeln!(
        md,
        "t_peak against the guide t_peak / t_g = (tau/t_g) / (1 + tau/t_g), within a factor {BAND}: {}\n\
         (over {} (tau, v_inf) points the mean factor is {factor:.2}; t_w = {t_w:.2} t_g here).\n",
        v.text,
        devs.len()
    );
    rows.push(Row {
        figure: "Fig. 12: t_peak against (tau / t_g) / (1 + tau / t_g)".into(),
        paper: format!("the guide, within a factor {BAND}"),
        ours: format!("mean factor {factor:.2}"),
        verdict: v.text,
    });
    Ok(Section { markdown: md, rows })
}

/// Fig. 4a: F0 against v_inf at each tau (mean ± se over seeds) with the group fit's line
/// F0 = F_s + alpha v_inf (F_s fixed by its formula) through each, the procedure by which
/// the paper reads alpha off its Fig. 4a.
fn f0_lines(by_tau: &BTreeMap<u64, Vec<&Run>>, b: f64, dir: &Path, md: &mut String) -> Result<()> {
    let mut series = Vec::new();
    for (k, (tk, g)) in by_tau.iter().enumerate() {
        let tau = f64::from_bits(*tk);
        let pts: Vec<(f64, f64, f64)> = group(g, |r| key(r.v_inf))
            .into_iter()
            .map(|(vk, gv)| {
                let e = Est::of(gv.iter().map(|r| r.f0));
                (f64::from_bits(vk), e.mean, e.se)
            })
            .collect();
        let (a, _, _, f_s) = alpha_group(g, 0.0);
        let v_max = pts.iter().map(|p| p.0).fold(0.0, f64::max);
        let line = [0.0, v_max]
            .iter()
            .map(|&v| (v, f_s + a.mean * v, 0.0))
            .collect();
        series.push(Series::new(format!("tau = {tau}"), Style::Points, k, pts));
        series.push(Series::new(
            format!("F_s + alpha v_inf, tau = {tau}"),
            Style::Line,
            k,
            line,
        ));
    }
    let _ = writeln!(
        md,
        "Fig. 4a, the fits behind this figure: F0 against v_inf at each tau, with the line\n\
         F0 = F_s + alpha v_inf of the group fit (F_s fixed by its formula).\n"
    );
    svg(
        dir,
        "fig4a-f0-vinf.svg",
        &Figure {
            title: format!("F0 against v_inf at each tau, B = {b} d, H/B = 1 (mean ± se)"),
            x_label: "v_inf [sqrt(g d)]".into(),
            y_label: "F0 [mg]".into(),
            log_x: false,
            log_y: false,
            series,
        },
        md,
    )
}

/// Fig. 5: alpha against tau for each e_r, in each of the paper's two systems (B = 20 d,
/// H/B = 1 and B = 10 d, H/B = 2), with the paper's 1/tau guide; a row per system and tau
/// tests that alpha does not depend on e_r.
pub fn alpha_against_restitution(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Fig. 5");
    if rs.is_empty() {
        return missing(dir, "fig5-restitution.svg", "Fig. 5", "validation: Fig. 5");
    }
    let systems = group(&rs, |r| (key(r.plate_width), key(r.depth_ratio)));
    let names: Vec<String> = systems
        .keys()
        .map(|(b, h)| format!("B = {} d, H/B = {}", f64::from_bits(*b), f64::from_bits(*h)))
        .collect();
    let mut md = format!(
        "## Fig. 5: alpha against tau for each e_r ({})\n\n",
        names.join("; ")
    );
    let mut series = Vec::new();
    let mut table = String::from(
        "| system | tau [t_g] | e_r | seeds | alpha | alpha / model |\n|---|---|---|---|---|---|\n",
    );
    let mut rows = Vec::new();
    let mut guide_anchor = Vec::new();
    for ((bk, hk), gs) in &systems {
        let (b, h) = (f64::from_bits(*bk), f64::from_bits(*hk));
        let name = format!("B = {b} d, H/B = {h}");
        for (ek, ge) in group(gs, |r| key(r.restitution)) {
            let e = f64::from_bits(ek);
            let mut p = Vec::new();
            for (tk, g) in group(&ge, |r| key(r.tau)) {
                let tau = f64::from_bits(tk);
                let (a, m_h, t_w, _) = alpha_group(&g, 0.0);
                let model = model_alpha(m_h, t_w, tau, 2.0);
                p.push((tau, a.mean, a.se));
                let _ = writeln!(
                    table,
                    "| {name} | {tau} | {e} | {} | {} | {:.3} |",
                    a.n,
                    a.pm(0),
                    a.mean / model
                );
            }
            if let Some(first) = p.first() {
                guide_anchor.push(*first);
            }
            series.push(Series::new(
                format!("{name}, e_r = {e}"),
                Style::Points,
                series.len(),
                p,
            ));
        }
        for (tk, g) in group(gs, |r| key(r.tau)) {
            let tau = f64::from_bits(tk);
            let ends: Vec<(f64, Est)> = group(&g, |r| key(r.restitution))
                .into_iter()
                .map(|(ek, ge)| (f64::from_bits(ek), alpha_group(&ge, 0.0).0))
                .collect();
            let (Some(lo), Some(hi)) = (ends.first(), ends.last()) else {
                continue;
            };
            if ends.len() < 2 {
                continue;
            }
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
                    "Fig. 5: alpha(e_r = {}) - alpha(e_r = {}), tau = {tau}, {name}",
                    hi.0, lo.0
                ),
                paper: "0 (alpha does not depend on e_r)".into(),
                ours: format!("{d:+.0} ± {se:.0}"),
                verdict: v,
            });
        }
    }
    // The paper's guide: a power law of exponent -1 through the first system's first point.
    if let Some(&(t0, a0, _)) = guide_anchor.first() {
        let guide = [0.05, 2.0].iter().map(|&t| (t, a0 * t0 / t, 0.0)).collect();
        series.push(Series::new(
            "1/tau (paper's guide)",
            Style::Dashed,
            6,
            guide,
        ));
    }
    svg(
        dir,
        "fig5-restitution.svg",
        &Figure {
            title: format!(
                "alpha against tau for each e_r, {} (mean ± se)",
                names.join("; ")
            ),
            x_label: "tau [t_g]".into(),
            y_label: "alpha [m sqrt(g/d)]".into(),
            log_x: true,
            log_y: true,
            series,
        },
        &mut md,
    )?;
    md.push_str(&table);
    md.push('\n');
    Ok(Section { markdown: md, rows })
}
