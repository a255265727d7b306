//! The paper's Fig. 6: alpha of every system against tau as it is (6a), normalised by the
//! quasi-static drag and sqrt(g d) (6b), and by the model's t_w and M_h (6c), with a
//! collapse test on each ([`crate::verdicts::collapse_test`]: the paper says 6a and 6b do
//! not collapse and 6c does), and beta of the model fitted over the groups.

use dem::group_fit::jackknife_error;

use super::*;

/// Fig. 6c: the collapse alpha t_w / M_h against tau / t_w over every group of every sweep.
pub fn collapse(runs: &[Run], dir: &Path) -> Result<Section> {
    if runs.is_empty() {
        return missing(dir, "fig6c-collapse.svg", "Fig. 6c", "validation: Fig. 6c");
    }
    let rs = pooled(runs);
    let mut md = String::from(
        "## Fig. 6: alpha of every system as it is (6a), over F_s (6b), and collapsed by t_w and M_h (6c)\n\n",
    );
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
    let mut systems: BTreeMap<(u64, u64, u64, u64), Vec<SystemPoint>> = BTreeMap::new();
    for ((ek, bk, hk, rk, _), g) in &groups {
        // Only the inertial regime (v_inf >= 0.5) and groups with at least two velocities.
        let (a, m_h, t_w, f_s) = alpha_group(g, 0.5);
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
        systems
            .entry((*ek, *bk, *hk, *rk))
            .or_default()
            .push(SystemPoint {
                tau,
                alpha: a,
                f_s,
                m_h,
                t_w,
            });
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
    let beta_se = jackknife_error(jack.iter().copied()).unwrap_or(f64::NAN);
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
    let mut rows = normalisations(&systems, dir, &mut md)?;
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
    let jse =
        |pick: fn(&(f64, f64)) -> f64| jackknife_error(jk.iter().map(pick)).unwrap_or(f64::NAN);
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
         tau / (beta M_h) + f t_w / M_h gives beta = {beta2:.2} ± {beta2_se:.2} and t_w' = ({f2:.2} ± {f2_se:.2}) H t_c\n\
         (the depth study below measures both per depth): {}; beta then {}.\n",
        rms.exp(),
        {
            let zf = (f2 - 1.0) / f2_se;
            if zf.abs() <= 2.0 {
                format!("the wave time agrees with the model's H t_c ({zf:+.1} se), so the distance of the points from the paper's curve is not the wave time's")
            } else if f2 > 1.0 {
                format!("the column is set in motion in {f2:.1} H t_c rather than the model's H t_c ({zf:+.1} se), which moves the points below the paper's curve")
            } else {
                format!("the column is set in motion in {f2:.1} H t_c, sooner than the model's H t_c ({zf:+.1} se), which moves the points above the paper's curve")
            }
        },
        if ((beta2 - 2.0) / beta2_se).abs() <= 2.0 {
            format!("agrees with 2 ({:+.1} se)", (beta2 - 2.0) / beta2_se)
        } else {
            format!("differs from 2 by {:+.2} ({:+.1} se)", beta2 - 2.0, (beta2 - 2.0) / beta2_se)
        }
    );
    rows.extend([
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
            ours: format!("beta = {beta2:.2} ± {beta2_se:.2}, t_w' = ({f2:.2} ± {f2_se:.2}) H t_c"),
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
    ]);
    Ok(Section { markdown: md, rows })
}

/// One group's alpha in a system's curve.
struct SystemPoint {
    /// [t_g]
    tau: f64,
    /// [m sqrt(g/d)]
    alpha: Est,
    /// The formula's quasi-static drag [mg].
    f_s: f64,
    /// [m]
    m_h: f64,
    /// [t_g]
    t_w: f64,
}

/// Figs. 6a and 6b drawn, and the collapse test of 6a, 6b and 6c: a row each, against the
/// paper's statement (6a and 6b do not collapse, 6c does), and a sentence comparing them.
fn normalisations(
    systems: &BTreeMap<(u64, u64, u64, u64), Vec<SystemPoint>>,
    dir: &Path,
    md: &mut String,
) -> Result<Vec<Row>> {
    let name = |(e, b, h, r): &(u64, u64, u64, u64)| {
        format!(
            "E = {:e}, B = {} d, H/B = {}, e_r = {}",
            f64::from_bits(*e),
            f64::from_bits(*b),
            f64::from_bits(*h),
            f64::from_bits(*r)
        )
    };
    type Norm = fn(&SystemPoint) -> (f64, f64);
    let views: [(&str, &str, &str, &str, &str, bool, Norm); 3] = [
        (
            "6a",
            "fig6a-alpha-tau.svg",
            "alpha against tau, every system",
            "tau [t_g]",
            "alpha [m sqrt(g/d)]",
            false,
            |p| (p.tau, 1.0),
        ),
        (
            "6b",
            "fig6b-alpha-fs.svg",
            "alpha sqrt(gd) / F_s against tau, every system",
            "tau [t_g]",
            "alpha sqrt(gd) / F_s [-]",
            false,
            |p| (p.tau, 1.0 / p.f_s),
        ),
        (
            "6c",
            "",
            "alpha t_w / M_h against tau / t_w",
            "",
            "",
            true,
            |p| (p.tau / p.t_w, p.t_w / p.m_h),
        ),
    ];
    let mut rows = Vec::new();
    let mut spreads = Vec::new();
    let _ = writeln!(
        md,
        "Figs. 6a and 6b: the same groups as they are and normalised by the quasi-static drag\n\
         (here the formula's F_s, which alpha is fitted with) and sqrt(g d); the paper shows that\n\
         only 6c's normalisation collapses the systems.\n"
    );
    for (fig, file, title, x_label, y_label, paper_collapses, norm) in views {
        let curves: Vec<Vec<(f64, f64, f64)>> = systems
            .values()
            .map(|pts| {
                pts.iter()
                    .map(|p| {
                        let (x, k) = norm(p);
                        (x, p.alpha.mean * k, p.alpha.se * k)
                    })
                    .collect()
            })
            .collect();
        if !file.is_empty() {
            let series = systems
                .keys()
                .zip(&curves)
                .enumerate()
                .map(|(i, (k, c))| Series::new(name(k), Style::Points, i, c.clone()))
                .collect();
            svg(
                dir,
                file,
                &Figure {
                    title: format!("Fig. {fig}: {title} (mean ± se)"),
                    x_label: x_label.into(),
                    y_label: y_label.into(),
                    log_x: true,
                    log_y: true,
                    series,
                },
                md,
            )?;
        }
        let Some(c) = crate::verdicts::collapse_test(&curves) else {
            continue;
        };
        spreads.push((fig, c.rms_pct));
        let agrees = c.collapses == paper_collapses;
        let ours = format!(
            "{} (chi^2 = {:.0} on {:.0} dof, 95 % point {:.0}; systems {:.0} % apart, rms)",
            if c.collapses {
                "collapse"
            } else {
                "no collapse"
            },
            c.chi2,
            c.dof,
            c.q95,
            c.rms_pct
        );
        rows.push(Row {
            figure: format!("Fig. {fig}: {title}, {} systems", curves.len()),
            paper: if paper_collapses {
                "collapse"
            } else {
                "no collapse"
            }
            .into(),
            ours: ours.clone(),
            verdict: format!("{}: {ours}", if agrees { "agrees" } else { "differs" }),
        });
    }
    if let Some(&(_, c)) = spreads.iter().find(|s| s.0 == "6c") {
        let others: Vec<String> = spreads
            .iter()
            .filter(|s| s.0 != "6c")
            .map(|(f, p)| format!("{p:.0} % in {f}"))
            .collect();
        let tighter = spreads.iter().filter(|s| s.0 != "6c").all(|s| s.1 > c);
        let _ =
            writeln!(
            md,
            "Collapse tests (points of each system against the others, interpolated in log-log):\n\
             the systems lie {c:.0} % apart in 6c against {}; 6c's normalisation {} the others'.\n",
            others.join(" and "),
            if tighter { "is tighter than" } else { "is not tighter than all of" }
        );
    }
    Ok(rows)
}
