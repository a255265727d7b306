//! The collapse of alpha with beta fitted over the groups (the paper's Fig. 7).

use super::*;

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
