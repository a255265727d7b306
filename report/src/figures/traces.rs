//! The drag traces F(delta_y), drawn from the stored series (the paper's Figs. 2a and 9):
//! one seed's tests at each v_inf (Fig. 2a, B = 10 d, tau = 1) and at each tau (Fig. 9,
//! v_inf = 3). Each figure's sentence says, from the traces, where the peaks lie.

use rusqlite::Connection;

use super::*;

/// One run's trace: the value of the varied quantity, the (delta_y [d], F [mg], 0) samples,
/// the peak F0 [mg] and the delta_y of the peak [d].
struct Trace {
    value: f64,
    points: Vec<(f64, f64, f64)>,
    f0: f64,
    at: f64,
}

/// One trace per value of `by` (v_inf or tau) among `runs` (one seed, one system).
fn traces(db: &Connection, runs: &[&Run], by: fn(&Run) -> f64) -> Result<Vec<Trace>> {
    let mut out = Vec::new();
    for (k, g) in group(runs, |r| key(by(r))) {
        let Some(r) = g.first() else { continue };
        let s = crate::data::series(db, r.run_id)?;
        if s.f.is_empty() {
            continue;
        }
        let pts: Vec<(f64, f64, f64)> = s
            .delta_y
            .iter()
            .zip(&s.f)
            .map(|(d, f)| (*d, *f, 0.0))
            .collect();
        let (i, f0) =
            s.f.iter()
                .copied()
                .enumerate()
                .fold(
                    (0, f64::NEG_INFINITY),
                    |a, (i, f)| if f > a.1 { (i, f) } else { a },
                );
        out.push(Trace {
            value: f64::from_bits(k),
            points: pts,
            f0,
            at: s.delta_y[i],
        });
    }
    Ok(out)
}

/// The note of a figure without traces: a sweep with runs but no stored series says so.
fn no_series(markdown: &str, has_runs: bool) -> String {
    if has_runs {
        markdown.replace(
            "has no finished run in this database yet",
            "has runs but no stored series (its definition must require `series`)",
        )
    } else {
        markdown.to_string()
    }
}

/// The runs of one seed (the smallest) of `runs` at depth `h`.
fn one_seed<'a>(runs: &[&'a Run], h: Option<f64>) -> Vec<&'a Run> {
    let seed = runs.iter().map(|r| r.seed).min().unwrap_or(0);
    runs.iter()
        .copied()
        .filter(|r| r.seed == seed && h.is_none_or(|h| r.depth_ratio == h))
        .collect()
}

/// Draws one traces figure and its sentence: `what` names the varied quantity.
fn figure(
    dir: &Path,
    md: &mut String,
    file: &str,
    title: String,
    what: &str,
    tr: &[Trace],
) -> Result<()> {
    let series: Vec<Series> = tr
        .iter()
        .enumerate()
        .map(|(k, t)| {
            Series::new(
                format!("{what} = {}", t.value),
                Style::Line,
                k,
                t.points.clone(),
            )
        })
        .collect();
    svg(
        dir,
        file,
        &Figure {
            title,
            x_label: "delta_y [d]".into(),
            y_label: "F [mg]".into(),
            log_x: false,
            log_y: false,
            series,
        },
        md,
    )?;
    let peaks: Vec<String> = tr
        .iter()
        .map(|t| {
            format!(
                "{what} = {}: F0 = {:.0} mg at delta_y = {:.2} d",
                t.value, t.f0, t.at
            )
        })
        .collect();
    let rising = tr.windows(2).filter(|w| w[1].f0 > w[0].f0).count();
    let _ = writeln!(
        md,
        "{}. F0 rises from one {what} to the next in {rising} of {} steps.\n",
        peaks.join("; "),
        tr.len().saturating_sub(1)
    );
    Ok(())
}

/// Figs. 2a and 9: F(delta_y) of one seed, from the stored series.
pub fn drag_traces(db: &Connection, runs: &[Run], dir: &Path) -> Result<Section> {
    let mut md = String::from("## Figs. 2a and 9: the drag F(delta_y), from the stored series\n\n");
    let f2 = of(runs, "validation: Figs. 2-3");
    let depths: Vec<f64> = group(&f2, |r| key(r.depth_ratio))
        .keys()
        .map(|k| f64::from_bits(*k))
        .collect();
    // The paper's Fig. 2: H/B = 3 (else the deepest there is).
    let h = depths
        .iter()
        .copied()
        .find(|&h| h == 3.0)
        .or(depths.last().copied());
    let t2 = traces(db, &one_seed(&f2, h), |r| r.v_inf)?;
    if t2.is_empty() {
        let m = missing(dir, "fig2a-traces.svg", "Fig. 2a", "validation: Figs. 2-3")?;
        md.push_str(&no_series(&m.markdown, !f2.is_empty()));
    } else {
        let b = f2.first().map_or(f64::NAN, |r| r.plate_width);
        figure(
            dir,
            &mut md,
            "fig2a-traces.svg",
            format!(
                "F(delta_y), B = {b} d, H/B = {}, tau = 1, one seed",
                h.unwrap_or(f64::NAN)
            ),
            "v_inf",
            &t2,
        )?;
    }
    let f9 = of(runs, "validation: Figs. 4 and 12");
    let vmax = f9.iter().map(|r| r.v_inf).fold(f64::NEG_INFINITY, f64::max);
    let at_v: Vec<&Run> = f9.iter().copied().filter(|r| r.v_inf == vmax).collect();
    let t9 = traces(db, &one_seed(&at_v, None), |r| r.tau)?;
    if t9.is_empty() {
        let m = missing(
            dir,
            "fig9-traces.svg",
            "Fig. 9",
            "validation: Figs. 4 and 12",
        )?;
        md.push_str(&no_series(&m.markdown, !f9.is_empty()));
    } else {
        let b = f9.first().map_or(f64::NAN, |r| r.plate_width);
        figure(
            dir,
            &mut md,
            "fig9-traces.svg",
            format!("F(delta_y), B = {b} d, H/B = 1, v_inf = {vmax}, one seed"),
            "tau",
            &t9,
        )?;
    }
    Ok(Section {
        markdown: md,
        rows: Vec::new(),
    })
}
