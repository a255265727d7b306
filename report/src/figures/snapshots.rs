//! The paper's Figs. 8 and 11 from the stored snapshots at the peak: the grains around the
//! plate coloured by their upward velocity over the plate's, and the contact force network
//! (a red line between the centres of each loaded contact, its width proportional to the
//! normal force), one SVG per tau; and the paper's statements about them tested on the
//! column's mobilised fraction ([`dem::snapshot::Snapshot::mobilised_fraction`]). Also the
//! mechanism study's figure (the fraction against tau / t_w at two depths beside the wave's
//! picture, from docs/validation/mechanism-runs.json).

use anyhow::Context;
use dem::snapshot::{Snapshot, ALL_OF_COLUMN, MOBILISED_SPEED, PART_OF_COLUMN};
use rusqlite::Connection;

use super::*;

/// Width of a snapshot's drawing [px].
const WIDTH_PX: f64 = 640.0;
/// The drawn window: the plate's centre ± this many plate widths [-].
const HALF_WINDOW: f64 = 1.5;
/// The widest force line, for the largest normal force [d].
const WIDEST_LINE: f64 = 0.6;

/// The colour of v_y / v_plate in [0, 1] (viridis, 5 stops) as "#rrggbb".
fn colour(f: f64) -> String {
    const MAP: [[f64; 3]; 5] = [
        [68.0, 1.0, 84.0],
        [59.0, 82.0, 139.0],
        [33.0, 145.0, 140.0],
        [94.0, 201.0, 98.0],
        [253.0, 231.0, 37.0],
    ];
    let x = f.clamp(0.0, 1.0) * 4.0;
    let k = (x.floor() as usize).min(3);
    let t = x - k as f64;
    let c: Vec<u8> = (0..3)
        .map(|i| (MAP[k][i] + t * (MAP[k + 1][i] - MAP[k][i])).round() as u8)
        .collect();
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// Writes one snapshot as SVG: the window around the plate, grains to scale (floor grey,
/// plate black, free grains by v_y / v_plate), the force network over them, and a legend.
fn draw(s: &Snapshot, caption: &str, path: &Path) -> Result<()> {
    let Some(p) = s.plate_extent() else {
        anyhow::bail!("the snapshot has no plate");
    };
    let g = &s.grains;
    let b = p.x1 - p.x0;
    let cx = 0.5 * (p.x0 + p.x1);
    // Each grain's x relative to the plate's centre, through the periodic boundary.
    let rel = |x: f64| (x - cx + 0.5 * s.width).rem_euclid(s.width) - 0.5 * s.width;
    let half = HALF_WINDOW * b;
    let inside = |k: usize| rel(g.x[k]).abs() <= half + g.radius[k];
    let y_top = (0..g.x.len())
        .filter(|&k| inside(k))
        .map(|k| g.y[k] + g.radius[k])
        .fold(p.top, f64::max)
        + 1.0;
    let y_bottom = -1.0;
    let px = WIDTH_PX / (2.0 * half);
    let height = (y_top - y_bottom) * px;
    let (sx, sy) = (|x: f64| (rel(x) + half) * px, |y: f64| (y_top - y) * px);
    let legend = 46.0;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{WIDTH_PX:.0}\" height=\"{:.0}\" viewBox=\"0 0 {WIDTH_PX:.0} {:.0}\" font-family=\"sans-serif\" font-size=\"12\">",
        height + legend,
        height + legend
    );
    let _ = writeln!(svg, "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>");
    for k in (0..g.x.len()).filter(|&k| inside(k)) {
        let fill = match g.kind[k] {
            1 => "#9aa3b2".to_string(),
            2 => "#202020".to_string(),
            _ => colour(g.vy[k] / p.v_plate),
        };
        let _ = writeln!(
            svg,
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"{:.1}\" fill=\"{fill}\"/>",
            sx(g.x[k]),
            sy(g.y[k]),
            g.radius[k] * px
        );
    }
    let c = &s.contacts;
    let f_max = c.f_n.iter().copied().fold(0.0, f64::max);
    for n in 0..c.i.len() {
        let (i, j) = (c.i[n] as usize, c.j[n] as usize);
        if i >= g.x.len() || j >= g.x.len() || !(inside(i) && inside(j)) || c.f_n[n] <= 0.0 {
            continue;
        }
        // A contact across the periodic boundary is drawn only when both ends are in view
        // on the same side.
        if (rel(g.x[i]) - rel(g.x[j])).abs() > 0.5 * s.width {
            continue;
        }
        let w = WIDEST_LINE * px * c.f_n[n] / f_max;
        let _ = writeln!(
            svg,
            "<line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#d62728\" stroke-width=\"{w:.2}\" stroke-linecap=\"round\"/>",
            sx(g.x[i]),
            sy(g.y[i]),
            sx(g.x[j]),
            sy(g.y[j])
        );
    }
    // The legend: the colour scale and the line scale, with units.
    let y0 = height + 8.0;
    for k in 0..=20 {
        let _ = writeln!(
            svg,
            "<rect x=\"{:.1}\" y=\"{y0:.1}\" width=\"6\" height=\"12\" fill=\"{}\"/>",
            8.0 + 6.0 * k as f64,
            colour(k as f64 / 20.0)
        );
    }
    let _ = writeln!(
        svg,
        "<text x=\"140\" y=\"{:.1}\">v_y / v_plate from 0 to 1 (plate black, floor grey); red: normal force, widest {f_max:.0} mg</text>",
        y0 + 11.0
    );
    let _ = writeln!(svg, "<text x=\"8\" y=\"{:.1}\">{caption}</text>", y0 + 30.0);
    svg.push_str("</svg>\n");
    std::fs::write(path, svg).with_context(|| format!("writing {}", path.display()))
}

/// Figs. 8 and 11: one seed's snapshots at the peak at each tau.
pub fn snapshots(db: &Connection, runs: &[Run], dir: &Path) -> Result<Section> {
    const SWEEP: &str = "validation: Figs. 8 and 11";
    let rs = of(runs, SWEEP);
    let mut md =
        String::from("## Figs. 8 and 11: the grains and the force network at the peak\n\n");
    let mut rows = Vec::new();
    let mut points = Vec::new();
    let mut table = String::from(
        "| tau [t_g] | t_peak [t_g] | tau / t_w | v_plate / v_inf | column mobilised | wave's picture min(1, t_peak / t_w) |\n|---|---|---|---|---|---|\n",
    );
    for (tk, g) in group(&rs, |r| key(r.tau)) {
        let tau = f64::from_bits(tk);
        let Some(r) = g.iter().min_by_key(|r| r.seed) else {
            continue;
        };
        let Some(s) = crate::data::snapshot(db, r.run_id)? else {
            continue;
        };
        let Some((mobilised, v_plate)) = s.mobilised_fraction(MOBILISED_SPEED) else {
            continue;
        };
        let file = format!("fig8-11-tau-{tau}.svg");
        let caption = format!(
            "tau = {tau} t_g, t = t_peak = {:.3} t_g, B = {} d, H/B = {}, v_inf = {}: {:.0} % of the column mobilised",
            r.t_peak,
            r.plate_width,
            r.depth_ratio,
            r.v_inf,
            100.0 * mobilised
        );
        draw(&s, &caption, &dir.join(&file))?;
        let _ = writeln!(md, "![{caption}](validation/{file})\n");
        let model = (r.t_peak / r.t_w).min(1.0);
        let _ = writeln!(
            table,
            "| {tau} | {:.3} | {:.3} | {:.2} | {mobilised:.2} | {model:.2} |",
            r.t_peak,
            tau / r.t_w,
            v_plate / r.v_inf
        );
        points.push((tau, r.t_peak, r.t_w, mobilised, v_plate / r.v_inf));
    }
    if points.is_empty() {
        let _ = writeln!(
            md,
            "The sweep \"{SWEEP}\" has no finished run with a snapshot in this database yet.\n"
        );
        return Ok(Section { markdown: md, rows });
    }
    let _ = writeln!(
        md,
        "One seed per tau. A grain of the column (free, its centre within the plate's x-range\n\
         and above its top) is mobilised when it moves upward faster than {MOBILISED_SPEED} of the\n\
         plate's speed at t_peak (the paper averages velocities from 0 to t_peak; these are the\n\
         instantaneous ones).\n"
    );
    md.push_str(&table);
    md.push('\n');
    // The paper's statements (its Sec. 6 on Fig. 8), tested at its tau = 1e-3 and 2 t_g
    // (else at the smallest and largest tau there is).
    let at = |tau: f64| points.iter().find(|p| p.0 == tau);
    if let (Some(lo), Some(hi)) = (at(1e-3).or(points.first()), at(2.0).or(points.last())) {
        let (part, all) = (lo.3 <= PART_OF_COLUMN, hi.3 >= ALL_OF_COLUMN);
        // Per end: (point, the column's statement, whether it holds, the plate's statement,
        // the paper's words, whether it holds).
        let statements = [
            (
                lo,
                format!("most grains not moved (at most {PART_OF_COLUMN})"),
                part,
                "the plate has finished accelerating",
                "t_peak > tau, v_plate / v_inf >= 0.95",
                lo.1 > lo.0 && lo.4 >= 0.95,
            ),
            (
                hi,
                format!("all the column (at least {ALL_OF_COLUMN})"),
                all,
                "the plate still accelerates",
                "t_peak < tau, v_plate < v_inf",
                hi.1 < hi.0 && hi.4 < 1.0,
            ),
        ];
        let word = |ok: bool| if ok { "agrees" } else { "differs" };
        for (p, column, column_ok, plate, plate_paper, plate_ok) in statements {
            let &(tau, t_peak, _, m, v) = p;
            rows.push(Row {
                figure: format!("Fig. 8: column mobilised at the peak, tau = {tau}"),
                paper: column,
                ours: format!("{m:.2} (one seed)"),
                verdict: format!(
                    "{}: {:.0} % of the column moves",
                    word(column_ok),
                    100.0 * m
                ),
            });
            rows.push(Row {
                figure: format!("Fig. 8: {plate}, tau = {tau}"),
                paper: plate_paper.into(),
                ours: format!("t_peak = {t_peak:.3}, v_plate / v_inf = {v:.2}"),
                verdict: word(plate_ok).into(),
            });
        }
        // Its central rows, t_c < tau < t_w (tau = 0.01 and 0.1 t_g): "only the first layers
        // of grains that are the closest to the plate are mobilised": not all of the column.
        for p in [0.01, 0.1].iter().filter_map(|&t| at(t)) {
            let &(tau, _, _, m, _) = p;
            rows.push(Row {
                figure: format!("Fig. 8: column mobilised at the peak, tau = {tau}"),
                paper: format!("only the first layers (less than {ALL_OF_COLUMN})"),
                ours: format!("{m:.2} (one seed)"),
                verdict: format!(
                    "{}: {:.0} % of the column moves",
                    word(m < ALL_OF_COLUMN),
                    100.0 * m
                ),
            });
        }
        let _ = writeln!(
            md,
            "At tau = {} the column is {:.0} % mobilised at the peak ({} the paper's \"most of the grains\n\
             above the plate have not significantly moved\"); at tau = {} it is {:.0} % ({} \"all the\n\
             grains located in the column above the plate ... are mobilised\").\n",
            lo.0,
            100.0 * lo.3,
            if part { "as" } else { "unlike" },
            hi.0,
            100.0 * hi.3,
            if all { "as" } else { "unlike" }
        );
    }
    Ok(Section { markdown: md, rows })
}

/// The mechanism study's figure and summary rows, from its points (written by the dem
/// example `mechanism` as mechanism-runs.json): the mobilised fraction against tau / t_w at
/// each depth, beside the wave's picture min(1, t_peak / t_w).
pub fn mechanism(points_path: &Path, dir: &Path) -> Result<Section> {
    let mut md = String::new();
    let text = match std::fs::read_to_string(points_path) {
        Ok(t) => t,
        Err(e) => {
            let _ = writeln!(
                md,
                "(The mechanism's points {} are missing: {e}.)\n",
                points_path.display()
            );
            return Ok(Section {
                markdown: md,
                rows: Vec::new(),
            });
        }
    };
    let pts: Vec<serde_json::Value> = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", points_path.display()))?;
    let num = |p: &serde_json::Value, k: &str| p[k].as_f64().unwrap_or(f64::NAN);
    let mut by: BTreeMap<u64, Vec<(f64, f64, f64, f64)>> = BTreeMap::new();
    for p in &pts {
        by.entry(key(num(p, "depth_ratio"))).or_default().push((
            num(p, "tau_over_t_w"),
            num(p, "mobilised"),
            num(p, "mobilised_se"),
            num(p, "model"),
        ));
    }
    let mut series = Vec::new();
    let mut rows = Vec::new();
    for (k, (hk, ps)) in by.iter().enumerate() {
        let h = f64::from_bits(*hk);
        series.push(Series::new(
            format!("measured, H/B = {h}"),
            Style::Points,
            k,
            ps.iter().map(|p| (p.0, p.1, p.2)).collect(),
        ));
        series.push(Series::new(
            format!("wave's picture min(1, t_peak / t_w), H/B = {h}"),
            Style::Dashed,
            k,
            ps.iter().map(|p| (p.0, p.3, 0.0)).collect(),
        ));
        if let (Some(lo), Some(hi)) = (ps.first(), ps.last()) {
            rows.push(Row {
                figure: format!(
                    "Mechanism: column mobilised at tau / t_w = {:.3}, H/B = {h}",
                    lo.0
                ),
                paper: format!("part of it (at most {PART_OF_COLUMN})"),
                ours: format!("{:.2} ± {:.2}", lo.1, lo.2),
                verdict: if lo.1 <= PART_OF_COLUMN {
                    "agrees"
                } else {
                    "differs"
                }
                .into(),
            });
            rows.push(Row {
                figure: format!(
                    "Mechanism: column mobilised at tau / t_w = {:.1}, H/B = {h}",
                    hi.0
                ),
                paper: format!("all of it (at least {ALL_OF_COLUMN})"),
                ours: format!("{:.2} ± {:.2}", hi.1, hi.2),
                verdict: if hi.1 >= ALL_OF_COLUMN {
                    "agrees"
                } else {
                    "differs"
                }
                .into(),
            });
        }
    }
    svg(
        dir,
        "mechanism.svg",
        &Figure {
            title: "Mobilised fraction of the column at t_peak against tau / t_w (mean ± se)"
                .into(),
            x_label: "tau / t_w [-]".into(),
            y_label: "mobilised fraction [-]".into(),
            log_x: true,
            log_y: false,
            series,
        },
        &mut md,
    )?;
    Ok(Section { markdown: md, rows })
}
