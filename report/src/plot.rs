//! One kind of figure, drawn as SVG with `plotters`: markers with vertical error bars, solid
//! and dashed lines, linear or logarithmic axes, a legend. A log axis labels only its ticks
//! at 1, 2 and 5 times a power of ten (the others collide); the legend goes to the corner
//! with the fewest points; past the palette's 8 colours, markers are hollow.

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Style {
    /// Markers with error bars (the third coordinate: half-height of the bar).
    Points,
    /// A solid line.
    Line,
    /// A dashed line.
    Dashed,
}

/// One series of a figure.
pub struct Series {
    pub name: String,
    pub style: Style,
    /// Palette index.
    pub color: usize,
    /// (x, y, error of y).
    pub points: Vec<(f64, f64, f64)>,
}

impl Series {
    pub fn new(
        name: impl Into<String>,
        style: Style,
        color: usize,
        points: Vec<(f64, f64, f64)>,
    ) -> Self {
        Series {
            name: name.into(),
            style,
            color,
            points: points
                .into_iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect(),
        }
    }
}

/// A figure: axes and series.
pub struct Figure {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    pub series: Vec<Series>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(0, 0, 0),
    RGBColor(127, 127, 127),
];

fn range(vals: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let v: Vec<f64> = vals
        .filter(|x| x.is_finite() && (!log || *x > 0.0))
        .collect();
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !lo.is_finite() {
        return (0.1, 1.0);
    }
    if log {
        (lo / 1.5, hi * 1.5)
    } else {
        let pad = 0.06 * (hi - lo).max(1e-9);
        (
            (lo - pad).min(if lo >= 0.0 { 0.0 } else { lo - pad }),
            hi + pad,
        )
    }
}

/// The label of a tick at `v` on a log axis: `v` when it is 1, 2 or 5 times a power of ten
/// (written with no more digits than it needs), else nothing.
fn log_tick(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return String::new();
    }
    let e = v.log10().floor();
    let m = v / 10f64.powf(e);
    let nice = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .find(|n| (m / *n - 1.0).abs() < 1e-6);
    match nice {
        Some(n) => {
            let decimals = (-e).max(0.0) as usize;
            format!("{:.*}", decimals, n * 10f64.powf(e))
        }
        None => String::new(),
    }
}

/// The label of a tick on a linear axis, without float noise (0.30000000000000004 is 0.3).
fn linear_tick(v: f64) -> String {
    let r = (v * 1e6).round() / 1e6;
    format!("{r}")
}

/// The corner of the plot area holding the fewest points (in the axes' own scale), where
/// the legend covers the least.
fn legend_corner(fig: &Figure, x: (f64, f64), y: (f64, f64)) -> SeriesLabelPosition {
    let unit = |v: f64, (lo, hi): (f64, f64), log: bool| {
        if log {
            (v.ln() - lo.ln()) / (hi.ln() - lo.ln())
        } else {
            (v - lo) / (hi - lo)
        }
    };
    let mut counts = [0usize; 4];
    for p in fig.series.iter().flat_map(|s| s.points.iter()) {
        let (u, w) = (unit(p.0, x, fig.log_x), unit(p.1, y, fig.log_y));
        // The legend's box: about 45 % of the width and of the height from a corner.
        let (left, right, low, high) = (u < 0.45, u > 0.55, w < 0.45, w > 0.55);
        counts[0] += usize::from(left && high);
        counts[1] += usize::from(right && high);
        counts[2] += usize::from(left && low);
        counts[3] += usize::from(right && low);
    }
    let best = (0..4).min_by_key(|&k| counts[k]).unwrap_or(0);
    [
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::LowerLeft,
        SeriesLabelPosition::LowerRight,
    ][best]
        .clone()
}

impl Figure {
    /// Draws the figure into an SVG file at `path`.
    pub fn draw(&self, path: &Path) -> Result<()> {
        let err = |e: &dyn std::fmt::Display| anyhow!("{}: {e}", path.display());
        let pts = || self.series.iter().flat_map(|s| s.points.iter());
        let (x0, x1) = range(pts().map(|p| p.0), self.log_x);
        let (y0, y1) = range(
            pts().flat_map(|p| [p.1 - p.2.max(0.0), p.1 + p.2.max(0.0), p.1]),
            self.log_y,
        );
        let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut b = ChartBuilder::on(&root);
        b.caption(&self.title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(62);
        macro_rules! body {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc(&self.x_label)
                    .y_desc(&self.y_label)
                    .x_label_formatter(&|v| {
                        if self.log_x {
                            log_tick(*v)
                        } else {
                            linear_tick(*v)
                        }
                    })
                    .y_label_formatter(&|v| {
                        if self.log_y {
                            log_tick(*v)
                        } else {
                            linear_tick(*v)
                        }
                    })
                    .draw()
                    .map_err(|e| err(&e))?;
                for s in &self.series {
                    let c = PALETTE[s.color % PALETTE.len()];
                    let hollow = (s.color / PALETTE.len()) % 2 == 1;
                    let marker = if hollow {
                        c.stroke_width(2)
                    } else {
                        c.filled()
                    };
                    match s.style {
                        Style::Points => {
                            chart
                                .draw_series(s.points.iter().filter(|p| p.2 > 0.0).map(
                                    |&(x, y, e)| {
                                        let lo = if self.log_y {
                                            (y - e).max(y * 0.05)
                                        } else {
                                            y - e
                                        };
                                        ErrorBar::new_vertical(
                                            x,
                                            lo,
                                            y,
                                            y + e,
                                            c.stroke_width(1),
                                            6,
                                        )
                                    },
                                ))
                                .map_err(|e| err(&e))?;
                            chart
                                .draw_series(
                                    s.points
                                        .iter()
                                        .map(|&(x, y, _)| Circle::new((x, y), 4, marker)),
                                )
                                .map_err(|e| err(&e))?
                                .label(&s.name)
                                .legend(move |(x, y)| Circle::new((x + 10, y), 4, marker));
                        }
                        Style::Line => {
                            chart
                                .draw_series(LineSeries::new(
                                    s.points.iter().map(|p| (p.0, p.1)),
                                    c.stroke_width(2),
                                ))
                                .map_err(|e| err(&e))?
                                .label(&s.name)
                                .legend(move |(x, y)| {
                                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                                });
                        }
                        Style::Dashed => {
                            chart
                                .draw_series(DashedLineSeries::new(
                                    s.points.iter().map(|p| (p.0, p.1)),
                                    6,
                                    4,
                                    c.stroke_width(1),
                                ))
                                .map_err(|e| err(&e))?
                                .label(&s.name)
                                .legend(move |(x, y)| {
                                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1))
                                });
                        }
                    }
                }
                chart
                    .configure_series_labels()
                    .position(legend_corner(self, (x0, x1), (y0, y1)))
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK.mix(0.4))
                    .label_font(("sans-serif", 12))
                    .draw()
                    .map_err(|e| err(&e))?;
            }};
        }
        match (self.log_x, self.log_y) {
            (false, false) => body!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| err(&e))?),
            (true, false) => body!(b
                .build_cartesian_2d((x0..x1).log_scale(), y0..y1)
                .map_err(|e| err(&e))?),
            (false, true) => body!(b
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(|e| err(&e))?),
            (true, true) => body!(b
                .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
                .map_err(|e| err(&e))?),
        }
        root.present().map_err(|e| err(&e))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_axis_labels_one_two_and_five_only() {
        let labels: Vec<String> = [0.1, 0.2, 0.30000000000000004, 0.5, 1.0, 3.0, 200.0, 700.0]
            .iter()
            .map(|&v| log_tick(v))
            .collect();
        assert_eq!(labels, ["0.1", "0.2", "", "0.5", "1", "", "200", ""]);
        assert_eq!(linear_tick(0.30000000000000004), "0.3");
    }
}
