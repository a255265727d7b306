//! The drag traces F(delta_y), drawn from the stored series (the paper's Figs. 1c, 2a, 2c
//! and 9): one seed's slowest test beside the formula's F_s (Fig. 1c), its tests at each
//! v_inf in the quasi-static regime (Fig. 2a, v_inf <= 0.2) and the inertial one (Fig. 2c),
//! B = 10 d, H/B = 3, tau = 1, and at each tau (Fig. 9, v_inf = 3). Each figure's sentence
//! says, from the traces, where the peaks lie.

use rusqlite::Connection;

use super::*;

/// One run's trace: the value of the varied quantity, the (delta_y [d], F [mg], 0) samples,
/// the peak F0 [mg] and the delta_y of the peak [d].
#[derive(Clone)]
struct Trace {
    value: f64,
    f_s: f64,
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
            f_s: r.f_s,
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
    extra: Vec<Series>,
) -> Result<()> {
    let mut series: Vec<Series> = tr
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
    series.extend(extra);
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
    let trend = if tr.len() > 1 {
        format!(
            " F0 rises from one {what} to the next in {rising} of {} steps.",
            tr.len() - 1
        )
    } else {
        String::new()
    };
    let _ = writeln!(md, "{}.{trend}\n", peaks.join("; "));
    Ok(())
}

/// Figs. 1c, 2a, 2c and 9: F(delta_y) of one seed, from the stored series.
pub fn drag_traces(db: &Connection, runs: &[Run], dir: &Path) -> Result<Section> {
    let mut md =
        String::from("## Figs. 1c, 2a, 2c and 9: the drag F(delta_y), from the stored series\n\n");
    let f2 = of(runs, "validation: Figs. 2-3");
    let depths: Vec<f64> = group(&f2, |r| key(r.depth_ratio))
        .keys()
        .map(|k| f64::from_bits(*k))
        .collect();
    // The paper's Figs. 1c and 2: H/B = 3 (else the deepest there is).
    let h = depths
        .iter()
        .copied()
        .find(|&h| h == 3.0)
        .or(depths.last().copied());
    let t2 = traces(db, &one_seed(&f2, h), |r| r.v_inf)?;
    let b = f2.first().map_or(f64::NAN, |r| r.plate_width);
    let h = h.unwrap_or(f64::NAN);
    // The paper's split: quasi-static v_inf <~ sqrt(gd) / 10 (2a), inertial beyond (2c); our
    // grid's 0.2 belongs to the first.
    let (slow, fast): (Vec<Trace>, Vec<Trace>) = t2.iter().cloned().partition(|t| t.value <= 0.2);
    for (file, fig, regime, tr) in [
        (
            "fig2a-traces.svg",
            "Fig. 2a",
            "quasi-static, v_inf <= 0.2",
            &slow,
        ),
        (
            "fig2c-traces.svg",
            "Fig. 2c",
            "inertial, v_inf >= 0.5",
            &fast,
        ),
    ] {
        if tr.is_empty() {
            let m = missing(dir, file, fig, "validation: Figs. 2-3")?;
            md.push_str(&no_series(&m.markdown, !f2.is_empty()));
            continue;
        }
        let _ = writeln!(md, "{fig} ({regime}):\n");
        figure(
            dir,
            &mut md,
            file,
            format!("{fig}: F(delta_y), B = {b} d, H/B = {h}, tau = 1, one seed, {regime}"),
            "v_inf",
            tr,
            Vec::new(),
        )?;
    }
    if let Some(t) = slow.first() {
        // Fig. 1c: the slowest pull, whose peak is the quasi-static capacity, beside the
        // formula's F_s = N_gamma M_h g.
        let x_max = t.points.iter().map(|p| p.0).fold(0.0, f64::max);
        let line = vec![(0.0, t.f_s, 0.0), (x_max, t.f_s, 0.0)];
        let _ = writeln!(md, "Fig. 1c (the slowest pull beside the formula's F_s):\n");
        figure(
            dir,
            &mut md,
            "fig1c-trace.svg",
            format!("Fig. 1c: F(delta_y), B = {b} d, H/B = {h}, tau = 1, one seed"),
            "v_inf",
            std::slice::from_ref(t),
            vec![Series::new("F_s (formula)", Style::Dashed, 6, line)],
        )?;
        let last = t.points.last().map_or(f64::NAN, |p| p.1);
        let _ = writeln!(
            md,
            "Its peak is {:.2} of the formula's F_s = {:.0} mg; at the trace's end (delta_y = {x_max:.2} d) the drag is {:.2} of the peak.\n",
            t.f0 / t.f_s,
            t.f_s,
            last / t.f0
        );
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
        let _ = writeln!(md, "Fig. 9 (v_inf = {vmax}, each tau):\n");
        figure(
            dir,
            &mut md,
            "fig9-traces.svg",
            format!("Fig. 9: F(delta_y), B = {b} d, H/B = 1, v_inf = {vmax}, one seed"),
            "tau",
            &t9,
            Vec::new(),
        )?;
    }
    Ok(Section {
        markdown: md,
        rows: Vec::new(),
    })
}
