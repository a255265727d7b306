//! A [`Snapshot`] as VTK XML PolyData (`.vtp`), and a `.pvd` collection of several, for
//! ParaView and OVITO. Written by hand as ASCII XML (VTK's `format="ascii"` data arrays):
//! the format is a few elements, and ASCII keeps the files readable and diffable.
//!
//! What a `.vtp` holds, in the snapshot's reduced units:
//! - one **point** per grain at its centre (x, y, 0) [d], with point data `radius` [d],
//!   `velocity` (vx, vy, 0) [sqrt(g d)], `angular_velocity` (counter-clockwise positive)
//!   [sqrt(g/d)], `grain_id` (the index into the snapshot's grain columns) and `kind`
//!   (0 free, 1 floor, 2 plate: [`crate::grains::Kind`]);
//! - one **line** cell (VTK_LINE) per loaded contact between the two grains' centres, with
//!   cell data `normal_force` (repulsive positive) [mg] and `tangential_force` (on the first
//!   grain along the tangent (-n_y, n_x), n from the first grain to the second) [mg];
//! - field data `time` [t_g], `delta_y` [d], `drag` [mg] and `domain_width` [d].
//!
//! A contact across the periodic boundary joins the two centres as they are stored (wrapped
//! into [0, L)): its line crosses the domain. Lines shorter than L / 2 are the others.
//!
//! This module does no I/O: it returns the text; the `dem` binary and the coordinator write
//! or serve it.

use std::fmt::Write;

use crate::snapshot::Snapshot;

/// VTK's cell type of a two-point line.
pub const VTK_LINE: u8 = 3;

/// Writes `values` as the body of an ASCII data array, `per_line` values a line. A float is
/// written in Rust's shortest round-trip form, so that a reader gets the very `f64`.
fn numbers<T: std::fmt::Display>(out: &mut String, values: impl Iterator<Item = T>) {
    let mut on_line = 0;
    for v in values {
        if on_line == 0 {
            out.push_str("          ");
        } else {
            out.push(' ');
        }
        let _ = write!(out, "{v}");
        on_line += 1;
        if on_line == 12 {
            out.push('\n');
            on_line = 0;
        }
    }
    if on_line != 0 {
        out.push('\n');
    }
}

/// One `<DataArray>` element with its values.
fn array<T: std::fmt::Display>(
    out: &mut String,
    kind: &str,
    name: Option<&str>,
    components: usize,
    values: impl Iterator<Item = T>,
) {
    out.push_str("        <DataArray type=\"");
    out.push_str(kind);
    out.push('"');
    if let Some(n) = name {
        let _ = write!(out, " Name=\"{n}\"");
    }
    if components > 1 {
        let _ = write!(out, " NumberOfComponents=\"{components}\"");
    }
    out.push_str(" format=\"ascii\">\n");
    numbers(out, values);
    out.push_str("        </DataArray>\n");
}

/// A float as VTK reads it: finite values as they are (shortest round trip), a NaN or an
/// infinity (which a run never records) as 0 so that the file stays readable.
fn finite(x: f64) -> f64 {
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

/// The `.vtp` text of one snapshot (see the module doc for what it holds).
pub fn polydata(snapshot: &Snapshot) -> String {
    let g = &snapshot.grains;
    let c = &snapshot.contacts;
    let n = g.x.len();
    let lines = c.i.len();
    // About 200 bytes a grain and 60 a contact.
    let mut out = String::with_capacity(256 + 200 * n + 60 * lines);
    out.push_str("<?xml version=\"1.0\"?>\n");
    out.push_str(
        "<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n",
    );
    out.push_str("  <PolyData>\n");
    out.push_str("    <FieldData>\n");
    for (name, value) in [
        ("time", snapshot.t),
        ("delta_y", snapshot.delta_y),
        ("drag", snapshot.f),
        ("domain_width", snapshot.width),
    ] {
        let _ = writeln!(
            out,
            "      <DataArray type=\"Float64\" Name=\"{name}\" NumberOfTuples=\"1\" format=\"ascii\">{}</DataArray>",
            finite(value)
        );
    }
    out.push_str("    </FieldData>\n");
    let _ = writeln!(
        out,
        "    <Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"0\" NumberOfLines=\"{lines}\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">"
    );
    out.push_str("      <PointData Scalars=\"radius\" Vectors=\"velocity\">\n");
    array(
        &mut out,
        "Float64",
        Some("radius"),
        1,
        g.radius.iter().map(|&r| finite(r)),
    );
    array(
        &mut out,
        "Float64",
        Some("velocity"),
        3,
        (0..n).flat_map(|k| [finite(g.vx[k]), finite(g.vy[k]), 0.0]),
    );
    array(
        &mut out,
        "Float64",
        Some("angular_velocity"),
        1,
        g.spin.iter().map(|&w| finite(w)),
    );
    array(&mut out, "Int64", Some("grain_id"), 1, 0..n as u64);
    array(&mut out, "UInt8", Some("kind"), 1, g.kind.iter());
    out.push_str("      </PointData>\n");
    out.push_str("      <CellData Scalars=\"normal_force\">\n");
    array(
        &mut out,
        "Float64",
        Some("normal_force"),
        1,
        c.f_n.iter().map(|&f| finite(f)),
    );
    array(
        &mut out,
        "Float64",
        Some("tangential_force"),
        1,
        c.f_t.iter().map(|&f| finite(f)),
    );
    out.push_str("      </CellData>\n");
    out.push_str("      <Points>\n");
    array(
        &mut out,
        "Float64",
        Some("Points"),
        3,
        (0..n).flat_map(|k| [finite(g.x[k]), finite(g.y[k]), 0.0]),
    );
    out.push_str("      </Points>\n");
    out.push_str("      <Lines>\n");
    array(
        &mut out,
        "Int64",
        Some("connectivity"),
        1,
        (0..lines).flat_map(|k| [c.i[k], c.j[k]]),
    );
    array(
        &mut out,
        "Int64",
        Some("offsets"),
        1,
        (1..=lines).map(|k| 2 * k as u64),
    );
    out.push_str("      </Lines>\n");
    out.push_str("    </Piece>\n");
    out.push_str("  </PolyData>\n");
    out.push_str("</VTKFile>\n");
    out
}

/// One entry of a `.pvd` collection: a `.vtp` file (relative to the `.pvd`) at its time.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame<'a> {
    /// Time of the frame [t_g].
    pub t: f64,
    /// The `.vtp` file's path, relative to the `.pvd` file.
    pub file: &'a str,
}

/// Escapes the five XML special characters of an attribute value.
fn attribute(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for ch in text.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}

/// The `.pvd` text of a series of frames: ParaView's collection, one `DataSet` per frame
/// with its time [t_g], which ParaView and OVITO play as an animation.
pub fn collection(frames: &[Frame<'_>]) -> String {
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\"?>\n");
    out.push_str("<VTKFile type=\"Collection\" version=\"1.0\" byte_order=\"LittleEndian\">\n");
    out.push_str("  <Collection>\n");
    for f in frames {
        let _ = writeln!(
            out,
            "    <DataSet timestep=\"{}\" group=\"\" part=\"0\" file=\"{}\"/>",
            finite(f.t),
            attribute(f.file)
        );
    }
    out.push_str("  </Collection>\n");
    out.push_str("</VTKFile>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snapshot::{ContactColumns, GrainColumns};

    fn two_grains() -> Snapshot {
        Snapshot {
            t: 1.5,
            delta_y: 0.25,
            f: 12.0,
            width: 30.0,
            grains: GrainColumns {
                x: vec![1.0, 1.9],
                y: vec![2.0, 2.0],
                radius: vec![0.5, 0.45],
                vx: vec![0.1, -0.2],
                vy: vec![0.3, 0.0],
                spin: vec![0.0, 1.25],
                kind: vec![0, 2],
            },
            contacts: ContactColumns {
                i: vec![0],
                j: vec![1],
                f_n: vec![3.5],
                f_t: vec![-0.75],
            },
        }
    }

    #[test]
    fn polydata_counts_and_arrays() {
        let text = polydata(&two_grains());
        assert!(text.contains("NumberOfPoints=\"2\" NumberOfVerts=\"0\" NumberOfLines=\"1\""));
        assert!(text.contains("Name=\"velocity\" NumberOfComponents=\"3\""));
        // The points, each with z = 0, and the one line 0-1 ending at offset 2.
        assert!(text.contains("          1 2 0 1.9 2 0\n"), "{text}");
        assert!(text.contains("Name=\"connectivity\" format=\"ascii\">\n          0 1\n"));
        assert!(text.contains("Name=\"offsets\" format=\"ascii\">\n          2\n"));
        assert!(text.contains("Name=\"kind\" format=\"ascii\">\n          0 2\n"));
        assert!(text.contains("Name=\"normal_force\" format=\"ascii\">\n          3.5\n"));
        assert!(text.ends_with("</VTKFile>\n"));
    }

    #[test]
    fn long_arrays_wrap_and_keep_every_value() {
        let mut s = two_grains();
        s.grains.radius = (0..30).map(|k| 0.5 + f64::from(k) * 1e-3).collect();
        let mut text = String::new();
        numbers(&mut text, s.grains.radius.iter());
        assert_eq!(text.lines().count(), 3, "12 a line: {text}");
        let back: Vec<f64> = text
            .split_whitespace()
            .map(|t| t.parse().expect("a number"))
            .collect();
        assert_eq!(back, s.grains.radius, "shortest round trip");
    }

    #[test]
    fn collection_lists_every_frame_with_its_time() {
        let text = collection(&[
            Frame {
                t: 0.0,
                file: "frame-0000.vtp",
            },
            Frame {
                t: 0.5,
                file: "a&b.vtp",
            },
        ]);
        assert!(text.contains("timestep=\"0\" group=\"\" part=\"0\" file=\"frame-0000.vtp\""));
        assert!(text.contains("timestep=\"0.5\" group=\"\" part=\"0\" file=\"a&amp;b.vtp\""));
        assert_eq!(text.matches("<DataSet").count(), 2);
    }
}
