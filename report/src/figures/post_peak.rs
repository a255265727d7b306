//! The drag after the peak, F_post, against v_inf: its linear growth at large tau and its
//! drop at small tau, at each plate width the sweeps ran (the paper's Fig. 10: B = 20 d and
//! 30 d, H/B = 1).

use super::*;

/// Fig. 10: F_post against v_inf at tau = 0.1 and 4, per plate width.
pub fn f_post(runs: &[Run], dir: &Path) -> Result<Section> {
    let rs = of(runs, "validation: Fig. 10");
    if rs.is_empty() {
        return missing(dir, "fig10-f-post.svg", "Fig. 10", "validation: Fig. 10");
    }
    let by_b = group(&rs, |r| key(r.plate_width));
    let widths: Vec<String> = by_b
        .keys()
        .map(|k| format!("{} d", f64::from_bits(*k)))
        .collect();
    let mut md = format!(
        "## Fig. 10: F_post against v_inf (H/B = 1, B = {})\n\n",
        widths.join(" and ")
    );
    let mut series = Vec::new();
    let mut rows = Vec::new();
    let mut table = String::from("| B [d] | tau [t_g] | v_inf | seeds | F_post [mg] (mean ± se) | F_s [mg] |\n|---|---|---|---|---|---|\n");
    let mut k = 0;
    for (bk, gb) in &by_b {
        let b = f64::from_bits(*bk);
        for (tk, g) in &group(gb, |r| key(r.tau)) {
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
                    "| {b} | {tau} | {v} | {} | {} | {:.0} |",
                    e.n,
                    e.pm(0),
                    mean(gv.iter().map(|r| r.f_s))
                );
            }
            series.push(Series::new(
                format!("B = {b} d, tau = {tau}"),
                Style::Points,
                k,
                p,
            ));
            k += 1;
            if tau >= 1.0 {
                let (xs, ys): (Vec<f64>, Vec<f64>) = g
                    .iter()
                    .filter_map(|r| r.f_post.map(|f| (r.v_inf, f)))
                    .unzip();
                // The paper: F_post "linearly increases with" v_inf at tau = 4: growth, and no
                // curvature a quadratic would take up.
                if let Some((lin, s, se)) = linearity(&xs, &ys) {
                    let grows = s > 2.0 * se;
                    let v = match (grows, lin.agrees) {
                        (true, true) => format!(
                            "agrees: F_post grows with v_inf ({s:.0} ± {se:.0} mg per sqrt(gd)) and {}",
                            lin.text.trim_start_matches("agrees: ")
                        ),
                        (true, false) => format!(
                            "differs: it grows ({s:.0} ± {se:.0} mg per sqrt(gd)) but not linearly; {}",
                            lin.text.trim_start_matches("differs: ")
                        ),
                        (false, _) => {
                            format!("differs: no significant growth (slope {s:.0} ± {se:.0})")
                        }
                    };
                    rows.push(Row {
                        figure: format!("Fig. 10: F_post(v_inf) at tau = {tau}, B = {b} d"),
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
                    figure: format!("Fig. 10: fluidisation at tau = {tau}, B = {b} d"),
                    paper: "drop to a small value for v_inf > ~2".into(),
                    ours: format!("F_post({vmax}) / F_post(2) = {r:.2} ± {se:.2}"),
                    verdict: v,
                });
            }
        }
    }
    svg(
        dir,
        "fig10-f-post.svg",
        &Figure {
            title: format!(
                "F_post against v_inf, H/B = 1, B = {} (mean ± sd)",
                widths.join(" and ")
            ),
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
