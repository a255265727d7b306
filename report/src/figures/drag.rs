//! The drag law's two terms: F0 against v_inf at each depth (the slope alpha, the
//! intercept F_s) and the quasi-static N_gamma against depth, each against the paper.

use super::*;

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
    let b = rs.first().map_or(f64::NAN, |r| r.plate_width);
    let mut md = format!("## Figs. 2 and 3: F0 against v_inf (B = {b} d, tau = 1 t_g)\n\n");
    let mut series = Vec::new();
    let mut table = String::from(
        "| H/B | seeds | F_s formula [mg] | alpha (F_s fixed, all v_inf) | alpha (each seed's F0 at v_inf <= 0.1 as intercept) | model (beta = 2) | alpha / model | paper |\n|---|---|---|---|---|---|---|---|\n",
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
        let fit = group_fit(g, 0.0);
        let (a, m_h, t_w, f_s) = alpha_of(&fit);
        let qs = alpha_qs_est(&fit);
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
        let ratio = a.scaled(1.0 / model);
        let _ = writeln!(
            table,
            "| {h} | {} | {f_s:.0} | {} | {} | {model:.0} | {} | {paper} |",
            a.n,
            a.pm(0),
            qs.pm(0),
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
                figure: format!("Fig. 2: alpha, B = {b} d, H/B = 3, tau = 1"),
                paper: "390 m sqrt(g/d)".into(),
                ours: a.pm(0),
                verdict: verdict_with_budget(a, 390.0, 3.0),
            });
            rows.push(Row {
                figure: format!(
                    "Fig. 2: alpha with each seed's measured quasi-static F0 as intercept, B = {b} d, H/B = 3"
                ),
                paper: "390 m sqrt(g/d) (fitted with F_s by the formula)".into(),
                ours: qs.pm(0),
                verdict: verdict_with_budget(qs, 390.0, 3.0),
            });
        }
    }
    // B = 15 d, H/B = 2 on the same figure (one of Fig. 3's candidates).
    let b15 = of(runs, "validation: Fig. 3,");
    if !b15.is_empty() {
        let pts: Vec<(f64, f64, f64)> = group(&b15, |r| key(r.v_inf))
            .iter()
            .map(|(v, gv)| {
                let e = Est::of(gv.iter().map(|r| r.f0));
                (f64::from_bits(*v), e.mean, e.sd)
            })
            .collect();
        let fit = group_fit(&b15, 0.0);
        let (a, m_h, t_w, f_s) = alpha_of(&fit);
        let model = model_alpha(m_h, t_w, 1.0, 2.0);
        let ratio = a.scaled(1.0 / model);
        series.push(Series::new("B = 15 d, H/B = 2", Style::Points, 5, pts));
        let _ = writeln!(
            table,
            "| 2 (B = 15 d) | {} | {f_s:.0} | {} | {} | {model:.0} | {} | - |",
            a.n,
            a.pm(0),
            alpha_qs_est(&fit).pm(0),
            ratio.pm(3)
        );
    }
    svg(
        dir,
        "fig2-3-f0-vinf.svg",
        &Figure {
            title: format!("F0 against v_inf, B = {b} d, tau = 1 (mean ± sd over seeds)"),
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
         measured M_h), as the paper does; the second convention takes each seed's measured\n\
         quasi-static F0 (its runs at v_inf <= 0.1) as the intercept instead, over the faster runs\n\
         (\"-\" where a system has no such run). Errors are standard errors over seeds, bars the standard\n\
         deviation (as the paper's). The paper gives 390 for B = 10 d, H/B = 3 (Fig. 2); its 330 and\n\
         540 (Fig. 3) are for systems its text does not identify: the next section sets every\n\
         candidate's reading beside them.\n\n",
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
        let fit = group_fit(&g, 0.0);
        let seed_alpha = |s: i64| fit.per_seed.get(&(s as u64)).and_then(|a| a.alpha);
        let qs = |r: &Run| (r.f0 - seed_alpha(r.seed).unwrap_or(0.0) * r.v_inf) / r.m_h;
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
    // tan phi from N_gamma - 1 = (H/B) tan phi: through the formula's intercept 1 (the
    // paper's formula, the main row) and by a free line (the second row), per run.
    let n_gammas: Vec<f64> = ys.iter().map(|y| y + 1.0).collect();
    let (phi, phi_se, _) =
        friction_angle(&xs, &n_gammas, false).unwrap_or((f64::NAN, f64::NAN, 1.0));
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
    let (phi_free, phi_free_se, icpt) =
        friction_angle(&xs, &n_gammas, true).unwrap_or((f64::NAN, f64::NAN, f64::NAN));
    let main = against(phi, phi_se, 15.0, " deg");
    let free = against(phi_free, phi_free_se, 15.0, " deg");
    // Whether the measured N_gamma sits above the formula by the same amount at every depth.
    let offsets: Vec<(f64, f64)> = offsets_by_depth(&xs, &n_gammas);
    let offset_sentence = match uniform(&offsets) {
        Some((u, m)) if u.agrees => format!(
            "the measured N_gamma lies {m:+.2} from the formula at every depth ({})",
            u.text
        ),
        Some((u, _)) => format!(
            "its offset from the formula changes with depth ({}: {})",
            u.text,
            offsets
                .iter()
                .map(|(o, se)| format!("{o:+.2} ± {se:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => "one depth only: no offset across depths to judge".into(),
    };
    let _ = writeln!(
        md,
        "\nN_gamma is the quasi-static F0 less its inertial part alpha v_inf (alpha of the same seed),\n\
         over M_h g; the fits use H/B = 1-3, the range the paper states N_gamma for. Through the\n\
         formula's intercept 1, N_gamma - 1 = (H/B) tan phi gives phi = {phi:.1} ± {phi_se:.1} deg\n\
         (paper: 15 deg): {}. A free line N_gamma = a + (H/B) tan phi gives a = {icpt:.2} (the\n\
         formula: 1) and phi = {phi_free:.1} ± {phi_free_se:.1} deg: {}; {offset_sentence}. F0 is\n\
         the maximum of the drag, so it carries the fluctuations of the force about its plateau.\n",
        main.text, free.text
    );
    let _ = FRICTION_ANGLE;
    Ok(Section {
        markdown: md,
        rows: vec![
            Row {
                figure: "N_gamma = 1 + (H/B) tan phi against H/B (quasi-static, v_inf = 0.1)"
                    .into(),
                paper: "phi = 15 deg".into(),
                ours: format!("phi = {phi:.1} ± {phi_se:.1} deg (through N_gamma(0) = 1)"),
                verdict: main.text,
            },
            Row {
                figure: "N_gamma, free line a + (H/B) tan phi".into(),
                paper: "a = 1, phi = 15 deg".into(),
                ours: format!("phi = {phi_free:.1} ± {phi_free_se:.1} deg, a = {icpt:.2}"),
                verdict: free.text,
            },
        ],
    })
}

/// Per depth (in ascending order) the mean of N_gamma less the formula 1 + (H/B) tan 15 deg,
/// and its standard error over the runs.
fn offsets_by_depth(xs: &[f64], n_gammas: &[f64]) -> Vec<(f64, f64)> {
    let mut by: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for (x, n) in xs.iter().zip(n_gammas) {
        by.entry(key(*x)).or_default().push(n - n_gamma(*x));
    }
    by.values()
        .map(|v| Est::of(v.iter().copied()))
        .filter(|e| e.n >= 2)
        .map(|e| (e.mean, e.se))
        .collect()
}

/// Fig. 3's unidentified systems: every system of the validation sweeps measured at tau = 1
/// (B, H/B, E, e_r), its alpha beside the paper's 330 and 540, and which readings agree.
pub fn fig3_candidates(runs: &[Run]) -> Section {
    let mut md = String::from(
        "## Fig. 3: which systems are the paper's 330 and 540?\n\n\
         The paper's Fig. 3 gives alpha = 330 and 540 m sqrt(g/d) (tau = 1) for two systems of its\n\
         Table 1 that its text does not name. Every system measured at tau = 1 by the validation\n\
         sweeps, each read against both numbers (the verdict rule of the summary, with the error\n\
         budget measured at the nearest depth):\n\n\
         | system | seeds | alpha | against 330 | against 540 |\n|---|---|---|---|---|\n",
    );
    let at_tau1: Vec<&Run> = pooled(runs).into_iter().filter(|r| r.tau == 1.0).collect();
    let systems = group(&at_tau1, |r| {
        (
            key(r.plate_width),
            key(r.depth_ratio),
            key(r.youngs_modulus),
            key(r.restitution),
        )
    });
    let mut matches: [Vec<String>; 2] = [Vec::new(), Vec::new()];
    let mut read = 0;
    for ((b, h, e, er), g) in &systems {
        let velocities = group(g, |r| key(r.v_inf)).len();
        if velocities < 2 {
            continue;
        }
        read += 1;
        let a = alpha_est(&group_fit(g, 0.0));
        let name = format!(
            "B = {} d, H/B = {}, E = {:.0e}, e_r = {}",
            f64::from_bits(*b),
            f64::from_bits(*h),
            f64::from_bits(*e),
            f64::from_bits(*er)
        );
        let v: Vec<String> = [330.0, 540.0]
            .iter()
            .map(|&p| verdict_with_budget(a, p, f64::from_bits(*h)))
            .collect();
        for (i, text) in v.iter().enumerate() {
            if text.starts_with("agrees") {
                matches[i].push(name.clone());
            }
        }
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} | {} |",
            a.n,
            a.pm(0),
            v[0],
            v[1]
        );
    }
    let say = |m: &[String]| {
        if m.is_empty() {
            "no measured system".to_string()
        } else {
            m.join("; ")
        }
    };
    let _ = writeln!(
        md,
        "\n330 agrees with: {}. 540 agrees with: {}.\n",
        say(&matches[0]),
        say(&matches[1])
    );
    let rows = [330.0, 540.0]
        .iter()
        .zip(&matches)
        .map(|(p, m)| Row {
            figure: format!("Fig. 3: the system of alpha = {p} (tau = 1)"),
            paper: format!("{p} m sqrt(g/d), system not named"),
            ours: format!("{} of {read} measured systems agree", m.len()),
            verdict: if m.is_empty() {
                format!("differs: no measured system at tau = 1 reads {p}")
            } else {
                format!("agrees: {}", say(m))
            },
        })
        .collect();
    Section { markdown: md, rows }
}
