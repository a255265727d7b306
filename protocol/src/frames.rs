//! [`PackedFrame`]: one recorded frame of an uplift test (the `frames` output) in the form
//! the worker sends it and the coordinator stores it, and [`FramesUpload`], the body of
//! `PUT /api/jobs/{id}/frames` that carries a run's frames.
//!
//! Why its own form: a frame of 15,000 grains is ~1.5 MB of decimal JSON but 0.5 MB of
//! binary columns. Each frame is its own zlib stream ([`compress`]), so the coordinator
//! stores the streams as they come (one row each) and opens only the frame asked for.
//!
//! The bytes of one frame before compression (little-endian): the header t [t_g],
//! delta_y [d], F [mg], L [d] as f64, then the grain count n and the contact count m as
//! u32; then the grain columns x, y, radius [d], vx, vy [sqrt(g d)], spin [sqrt(g/d)] as
//! f32 and kind as u8 (0 free, 1 floor, 2 plate); then the contact columns i, j as u32 and
//! f_n, f_t [mg] as f32. Every 4-byte column is stored byte-plane by byte-plane (the first
//! bytes of all its values, then the second bytes...): the exponent bytes of neighbouring
//! grains are alike, which lets deflate find them ([`FRAME_HEADER_BYTES`],
//! [`GRAIN_BYTES`], [`CONTACT_BYTES`]).

use std::io::{Read, Write};

use dem::snapshot::{ContactColumns, GrainColumns, Snapshot};
use flate2::read::ZlibDecoder;
use flate2::write::ZlibEncoder;
use flate2::Compression;

/// Bytes of a frame's header: four f64 and two u32.
pub const FRAME_HEADER_BYTES: usize = 40;
/// Bytes of one grain in a frame before compression: six f32 and a u8.
pub const GRAIN_BYTES: usize = 25;
/// Bytes of one contact in a frame before compression: two u32 and two f32.
pub const CONTACT_BYTES: usize = 16;
/// Most grains (and most contacts) one frame may hold: what keeps a hostile stream from
/// claiming more memory than a frame of the largest scene would take.
pub const MAX_FRAME_ITEMS: usize = 4_000_000;
/// Most frames one run's upload may carry [-].
pub const MAX_FRAMES: usize = 10_000;
/// The magic of an upload body.
const UPLOAD_MAGIC: &[u8; 8] = b"DEMFRM1\n";

/// Why bytes are not a frame or an upload.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FramesError {
    /// The upload does not start with its magic.
    #[error("not a frames upload (no DEMFRM1 header)")]
    Magic,
    /// A record's length runs past the end of the body.
    #[error("frame {0}: the record runs past the end of the body")]
    Truncated(usize),
    /// A frame's zlib stream does not decompress.
    #[error("frame {frame}: {message}")]
    Inflate {
        /// Frame index.
        frame: usize,
        /// The decoder's words.
        message: String,
    },
    /// A frame's bytes do not have the length its counts say.
    #[error("frame {frame}: {actual} bytes, its counts say {expected}")]
    Length {
        /// Frame index.
        frame: usize,
        /// Bytes found.
        actual: usize,
        /// Bytes its header implies.
        expected: usize,
    },
    /// A value is NaN or infinite, or a contact names a grain beyond the count.
    #[error("frame {frame}: {what}")]
    Value {
        /// Frame index.
        frame: usize,
        /// Which value.
        what: String,
    },
}

/// One frame: the snapshot's columns at f32 (what a picture or ParaView needs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PackedFrame {
    /// Time [t_g].
    pub t: f64,
    /// Plate displacement [d].
    pub delta_y: f64,
    /// Drag on the plate [mg].
    pub f: f64,
    /// Domain width L [d].
    pub width: f64,
    /// Grain centres x, wrapped into [0, L) [d].
    pub x: Vec<f32>,
    /// Grain centres y above the floor's centre line [d].
    pub y: Vec<f32>,
    /// Radii [d].
    pub radius: Vec<f32>,
    /// Velocities x [sqrt(g d)].
    pub vx: Vec<f32>,
    /// Velocities y [sqrt(g d)].
    pub vy: Vec<f32>,
    /// Angular velocities, counter-clockwise positive [sqrt(g/d)].
    pub spin: Vec<f32>,
    /// 0 free, 1 floor, 2 plate.
    pub kind: Vec<u8>,
    /// First grain of each loaded contact.
    pub i: Vec<u32>,
    /// Second grain.
    pub j: Vec<u32>,
    /// Normal force, repulsive positive [mg].
    pub f_n: Vec<f32>,
    /// Tangential force on i [mg].
    pub f_t: Vec<f32>,
}

/// Bytes of a frame of `grains` grains and `contacts` contacts before compression.
pub fn raw_frame_bytes(grains: usize, contacts: usize) -> usize {
    FRAME_HEADER_BYTES + GRAIN_BYTES * grains + CONTACT_BYTES * contacts
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// Appends a column of 4-byte values byte-plane by byte-plane.
fn put_planes(out: &mut Vec<u8>, words: impl Iterator<Item = [u8; 4]> + Clone) {
    for plane in 0..4 {
        out.extend(words.clone().map(|w| w[plane]));
    }
}

/// Reads a column of `n` 4-byte values stored byte-plane by byte-plane.
fn take_planes(bytes: &[u8], n: usize) -> Vec<[u8; 4]> {
    (0..n)
        .map(|k| [bytes[k], bytes[n + k], bytes[2 * n + k], bytes[3 * n + k]])
        .collect()
}

impl PackedFrame {
    /// The frame of a snapshot, each value rounded to the nearest f32.
    pub fn of(s: &Snapshot) -> PackedFrame {
        let g = &s.grains;
        let c = &s.contacts;
        PackedFrame {
            t: s.t,
            delta_y: s.delta_y,
            f: s.f,
            width: s.width,
            x: f32s(&g.x),
            y: f32s(&g.y),
            radius: f32s(&g.radius),
            vx: f32s(&g.vx),
            vy: f32s(&g.vy),
            spin: f32s(&g.spin),
            kind: g.kind.clone(),
            i: c.i.clone(),
            j: c.j.clone(),
            f_n: f32s(&c.f_n),
            f_t: f32s(&c.f_t),
        }
    }

    /// The frame as a snapshot (what `dem::vtk::polydata` writes).
    pub fn to_snapshot(&self) -> Snapshot {
        Snapshot {
            t: self.t,
            delta_y: self.delta_y,
            f: self.f,
            width: self.width,
            grains: GrainColumns {
                x: f64s(&self.x),
                y: f64s(&self.y),
                radius: f64s(&self.radius),
                vx: f64s(&self.vx),
                vy: f64s(&self.vy),
                spin: f64s(&self.spin),
                kind: self.kind.clone(),
            },
            contacts: ContactColumns {
                i: self.i.clone(),
                j: self.j.clone(),
                f_n: f64s(&self.f_n),
                f_t: f64s(&self.f_t),
            },
        }
    }

    /// Grains in the frame.
    pub fn grains(&self) -> usize {
        self.x.len()
    }

    /// Loaded contacts in the frame.
    pub fn contacts(&self) -> usize {
        self.i.len()
    }

    /// The frame's bytes before compression (the module's layout).
    pub fn to_bytes(&self) -> Vec<u8> {
        let (n, m) = (self.grains(), self.contacts());
        let mut out = Vec::with_capacity(raw_frame_bytes(n, m));
        for v in [self.t, self.delta_y, self.f, self.width] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&(n as u32).to_le_bytes());
        out.extend_from_slice(&(m as u32).to_le_bytes());
        for col in [
            &self.x,
            &self.y,
            &self.radius,
            &self.vx,
            &self.vy,
            &self.spin,
        ] {
            put_planes(&mut out, col.iter().take(n).map(|v| v.to_le_bytes()));
        }
        out.extend(self.kind.iter().take(n));
        put_planes(&mut out, self.i.iter().take(m).map(|v| v.to_le_bytes()));
        put_planes(&mut out, self.j.iter().take(m).map(|v| v.to_le_bytes()));
        put_planes(&mut out, self.f_n.iter().take(m).map(|v| v.to_le_bytes()));
        put_planes(&mut out, self.f_t.iter().take(m).map(|v| v.to_le_bytes()));
        out
    }

    /// A frame from its bytes before compression, checked: the length its counts say,
    /// finite values, contacts between grains of the frame. `frame` names it in errors.
    pub fn from_bytes(bytes: &[u8], frame: usize) -> Result<PackedFrame, FramesError> {
        let short = FramesError::Length {
            frame,
            actual: bytes.len(),
            expected: FRAME_HEADER_BYTES,
        };
        if bytes.len() < FRAME_HEADER_BYTES {
            return Err(short);
        }
        let f64_at = |k: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[8 * k..8 * k + 8]);
            f64::from_le_bytes(b)
        };
        let u32_at = |at: usize| {
            let mut b = [0u8; 4];
            b.copy_from_slice(&bytes[at..at + 4]);
            u32::from_le_bytes(b) as usize
        };
        let (n, m) = (u32_at(32), u32_at(36));
        if n > MAX_FRAME_ITEMS || m > MAX_FRAME_ITEMS {
            return Err(FramesError::Value {
                frame,
                what: format!("{n} grains and {m} contacts, more than {MAX_FRAME_ITEMS}"),
            });
        }
        let expected = raw_frame_bytes(n, m);
        if bytes.len() != expected {
            return Err(FramesError::Length {
                frame,
                actual: bytes.len(),
                expected,
            });
        }
        let mut at = FRAME_HEADER_BYTES;
        let mut column = |count: usize| {
            let words = take_planes(&bytes[at..at + 4 * count], count);
            at += 4 * count;
            words
        };
        let floats =
            |w: Vec<[u8; 4]>| -> Vec<f32> { w.into_iter().map(f32::from_le_bytes).collect() };
        let x = floats(column(n));
        let y = floats(column(n));
        let radius = floats(column(n));
        let vx = floats(column(n));
        let vy = floats(column(n));
        let spin = floats(column(n));
        let kind_at = FRAME_HEADER_BYTES + 24 * n;
        let kind = bytes[kind_at..kind_at + n].to_vec();
        at = kind_at + n;
        let mut column = |count: usize| {
            let words = take_planes(&bytes[at..at + 4 * count], count);
            at += 4 * count;
            words
        };
        let i: Vec<u32> = column(m).into_iter().map(u32::from_le_bytes).collect();
        let j: Vec<u32> = column(m).into_iter().map(u32::from_le_bytes).collect();
        let f_n = floats(column(m));
        let f_t = floats(column(m));
        let out = PackedFrame {
            t: f64_at(0),
            delta_y: f64_at(1),
            f: f64_at(2),
            width: f64_at(3),
            x,
            y,
            radius,
            vx,
            vy,
            spin,
            kind,
            i,
            j,
            f_n,
            f_t,
        };
        out.check(frame)?;
        Ok(out)
    }

    fn check(&self, frame: usize) -> Result<(), FramesError> {
        let bad = |what: &str| {
            Err(FramesError::Value {
                frame,
                what: what.to_string(),
            })
        };
        if ![self.t, self.delta_y, self.f, self.width]
            .iter()
            .all(|v| v.is_finite())
        {
            return bad("a header value is not finite");
        }
        let cols = [
            &self.x,
            &self.y,
            &self.radius,
            &self.vx,
            &self.vy,
            &self.spin,
            &self.f_n,
            &self.f_t,
        ];
        if !cols.iter().all(|c| c.iter().all(|v| v.is_finite())) {
            return bad("a grain or contact value is not finite");
        }
        let n = self.grains() as u32;
        if self.i.iter().chain(&self.j).any(|&k| k >= n) {
            return bad("a contact names a grain beyond the frame's count");
        }
        if self.kind.iter().any(|&k| k > 2) {
            return bad("a grain kind is not 0, 1 or 2");
        }
        Ok(())
    }
}

/// The frame as one zlib stream (level 6: within a few per cent of the best ratio at a
/// fifth of level 9's time on these columns).
pub fn compress(frame: &PackedFrame) -> Vec<u8> {
    let raw = frame.to_bytes();
    let mut enc = ZlibEncoder::new(Vec::with_capacity(raw.len() / 2), Compression::new(6));
    // Writing into a Vec cannot fail.
    let _ = enc.write_all(&raw);
    enc.finish().unwrap_or_default()
}

/// A frame from its zlib stream, checked ([`PackedFrame::from_bytes`]); at most
/// `max_raw` bytes are inflated (a stream that claims more is refused).
pub fn decompress(stream: &[u8], frame: usize, max_raw: usize) -> Result<PackedFrame, FramesError> {
    let mut raw = Vec::new();
    ZlibDecoder::new(stream)
        .take(max_raw as u64 + 1)
        .read_to_end(&mut raw)
        .map_err(|e| FramesError::Inflate {
            frame,
            message: e.to_string(),
        })?;
    if raw.len() > max_raw {
        return Err(FramesError::Inflate {
            frame,
            message: format!("inflates to more than {max_raw} bytes"),
        });
    }
    PackedFrame::from_bytes(&raw, frame)
}

/// The body of `PUT /api/jobs/{id}/frames`: the magic `DEMFRM1\n`, then per frame its zlib
/// stream's length as a little-endian u32 and the stream ([`compress`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FramesUpload {
    body: Vec<u8>,
    frames: usize,
}

impl FramesUpload {
    /// An upload of no frame yet.
    pub fn new() -> FramesUpload {
        FramesUpload {
            body: UPLOAD_MAGIC.to_vec(),
            frames: 0,
        }
    }

    /// Adds one compressed frame.
    pub fn push(&mut self, stream: &[u8]) {
        self.body
            .extend_from_slice(&(stream.len() as u32).to_le_bytes());
        self.body.extend_from_slice(stream);
        self.frames += 1;
    }

    /// Frames added.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Bytes of the body so far.
    pub fn len(&self) -> usize {
        self.body.len()
    }

    /// Whether no frame was added.
    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// The body to send.
    pub fn into_body(self) -> Vec<u8> {
        self.body
    }

    /// The compressed frames of a body, in order (not inflated: [`decompress`] each).
    pub fn streams(body: &[u8]) -> Result<Vec<&[u8]>, FramesError> {
        let rest = body.strip_prefix(UPLOAD_MAGIC).ok_or(FramesError::Magic)?;
        let mut out = Vec::new();
        let mut at = 0usize;
        while at < rest.len() {
            let k = out.len();
            let len_bytes = rest.get(at..at + 4).ok_or(FramesError::Truncated(k))?;
            let len = u32::from_le_bytes([len_bytes[0], len_bytes[1], len_bytes[2], len_bytes[3]])
                as usize;
            let stream = rest
                .get(at + 4..at + 4 + len)
                .ok_or(FramesError::Truncated(k))?;
            out.push(stream);
            at += 4 + len;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: usize) -> PackedFrame {
        let v = |k: usize, s: f32| {
            (0..n)
                .map(|q| s * (q + k) as f32 * 0.37)
                .collect::<Vec<_>>()
        };
        PackedFrame {
            t: 1.25,
            delta_y: 0.5,
            f: 12.0,
            width: 32.0,
            x: v(0, 1.0),
            y: v(1, 0.5),
            radius: vec![0.5; n],
            vx: v(2, -0.01),
            vy: v(3, 0.02),
            spin: v(4, 0.1),
            kind: (0..n).map(|q| (q % 3) as u8).collect(),
            i: (0..n as u32).collect(),
            j: (0..n as u32).map(|q| (q + 1) % n as u32).collect(),
            f_n: v(5, 3.0),
            f_t: v(6, -1.0),
        }
    }

    #[test]
    fn a_frame_round_trips_through_its_compressed_upload() {
        let a = frame(300);
        let b = frame(7);
        let mut up = FramesUpload::new();
        up.push(&compress(&a));
        up.push(&compress(&b));
        assert_eq!(up.frames(), 2);
        let body = up.into_body();
        let streams = FramesUpload::streams(&body).expect("parses");
        assert_eq!(streams.len(), 2);
        let max = raw_frame_bytes(300, 300);
        assert_eq!(decompress(streams[0], 0, max).expect("inflates"), a);
        assert_eq!(decompress(streams[1], 1, max).expect("inflates"), b);
        assert_eq!(a.to_bytes().len(), raw_frame_bytes(300, 300));
    }

    #[test]
    fn bad_bodies_are_refused_with_the_frame_named() {
        assert_eq!(FramesUpload::streams(b"nope"), Err(FramesError::Magic));
        let mut body = UPLOAD_MAGIC.to_vec();
        body.extend_from_slice(&100u32.to_le_bytes());
        body.extend_from_slice(&[1, 2, 3]);
        assert_eq!(FramesUpload::streams(&body), Err(FramesError::Truncated(0)));
        let mut bad = frame(4);
        bad.j[0] = 9;
        let e = decompress(&compress(&bad), 3, 1 << 20).expect_err("contact out of range");
        assert!(matches!(e, FramesError::Value { frame: 3, .. }), "{e}");
        let big = compress(&frame(1000));
        let e = decompress(&big, 0, 1000).expect_err("past the inflate bound");
        assert!(matches!(e, FramesError::Inflate { .. }), "{e}");
    }
}
