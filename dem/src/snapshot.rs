//! Snapshots of a run at one instant: every grain's state and the contact force network, as
//! in the paper's Figs. 8 (velocity field at t_peak) and 11 (force chains at t_peak).
//!
//! Taken only when a scene asks for it (`Scene::snapshot_at_peak`); stored as columns so that
//! the JSON stays compact and plots read it directly.

use serde::{Deserialize, Serialize};

use crate::system::System;

/// The mechanism's thresholds (the paper's Fig. 8 read as numbers): a grain of the column
/// above the plate is mobilised when it moves upward faster than this fraction of the
/// plate's speed [-] ([`Snapshot::mobilised_fraction`]).
pub const MOBILISED_SPEED: f64 = 0.2;
/// "Most of the grains above the plate have not significantly moved" (its tau = 1e-3 t_g):
/// a mobilised fraction of at most this [-].
pub const PART_OF_COLUMN: f64 = 0.5;
/// "All the grains located in the column above the plate ... are mobilised" (its tau =
/// 2 t_g): a mobilised fraction of at least this [-].
pub const ALL_OF_COLUMN: f64 = 0.9;

/// The grains at the snapshot's instant, one entry per grain in each column.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GrainColumns {
    /// Centre x, wrapped into [0, L) [d].
    pub x: Vec<f64>,
    /// Centre y above the floor's centre line [d].
    pub y: Vec<f64>,
    /// Radius [d].
    pub radius: Vec<f64>,
    /// Velocity x [sqrt(g d)].
    pub vx: Vec<f64>,
    /// Velocity y [sqrt(g d)].
    pub vy: Vec<f64>,
    /// Angular velocity, counter-clockwise positive [sqrt(g/d)].
    pub spin: Vec<f64>,
    /// 0 free, 1 floor, 2 plate.
    pub kind: Vec<u8>,
}

/// The loaded contacts at the snapshot's instant, one entry per contact in each column.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactColumns {
    /// First grain (index into the grain columns).
    pub i: Vec<u32>,
    /// Second grain.
    pub j: Vec<u32>,
    /// Normal force, repulsive positive [mg].
    pub f_n: Vec<f64>,
    /// Tangential force on i along the tangent (-n_y, n_x), n from i to j [mg].
    pub f_t: Vec<f64>,
}

/// One instant of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Time [t_g].
    pub t: f64,
    /// Plate displacement [d].
    pub delta_y: f64,
    /// Drag F on the plate at that instant [mg].
    pub f: f64,
    /// Domain width L [d].
    pub width: f64,
    /// Every grain.
    pub grains: GrainColumns,
    /// Every loaded contact.
    pub contacts: ContactColumns,
}

impl Snapshot {
    /// Records the state of `sys` (after a completed step).
    pub fn of(sys: &System) -> Snapshot {
        let g = &sys.grains;
        let width = sys.domain.width;
        let mut grains = GrainColumns::default();
        for k in 0..g.len() {
            grains.x.push(g.pos[k].x.rem_euclid(width));
            grains.y.push(g.pos[k].y);
            grains.radius.push(g.radius[k]);
            grains.vx.push(g.vel[k].x);
            grains.vy.push(g.vel[k].y);
            grains.spin.push(g.spin[k]);
            grains.kind.push(g.kind[k] as u8);
        }
        let mut contacts = ContactColumns::default();
        for (i, j, on_i, branch) in sys.contact_forces() {
            let n = branch.normalize();
            contacts.i.push(i as u32);
            contacts.j.push(j as u32);
            // The force on i is -f_n n + f_t t.
            contacts.f_n.push(-on_i.dot(n));
            contacts.f_t.push(on_i.dot(glam::DVec2::new(-n.y, n.x)));
        }
        Snapshot {
            t: sys.time,
            delta_y: sys.plate_state().displacement,
            f: sys.sums.plate_force,
            width,
            grains,
            contacts,
        }
    }

    /// Number of grains recorded.
    pub fn len(&self) -> usize {
        self.grains.x.len()
    }

    /// Whether no grain is recorded.
    pub fn is_empty(&self) -> bool {
        self.grains.x.is_empty()
    }

    /// The plate's extent: its grains' leftmost and rightmost edges x0, x1 [d], its top
    /// (highest edge) [d] and its mean upward velocity [sqrt(g d)]; None without plate grains.
    pub fn plate_extent(&self) -> Option<PlateExtent> {
        let g = &self.grains;
        let plate: Vec<usize> = (0..g.x.len()).filter(|&k| g.kind[k] == 2).collect();
        if plate.is_empty() {
            return None;
        }
        let fold = |f: &dyn Fn(usize) -> f64, init: f64, pick: fn(f64, f64) -> f64| {
            plate.iter().map(|&k| f(k)).fold(init, pick)
        };
        Some(PlateExtent {
            x0: fold(&|k| g.x[k] - g.radius[k], f64::INFINITY, f64::min),
            x1: fold(&|k| g.x[k] + g.radius[k], f64::NEG_INFINITY, f64::max),
            top: fold(&|k| g.y[k] + g.radius[k], f64::NEG_INFINITY, f64::max),
            v_plate: plate.iter().map(|&k| g.vy[k]).sum::<f64>() / plate.len() as f64,
        })
    }

    /// The mobilised fraction of the column above the plate (the paper's mechanism, its
    /// Fig. 8): of the free grains whose centres lie within the plate's x-range and above its
    /// top, the mass (m (D/d)^2 in 2D) of those moving upward faster than `fraction` of the
    /// plate's speed, over the column's mass [-]; with the plate's speed [sqrt(g d)]. None
    /// without a plate or an empty column.
    pub fn mobilised_fraction(&self, fraction: f64) -> Option<(f64, f64)> {
        let p = self.plate_extent()?;
        let g = &self.grains;
        let (mut all, mut moving) = (0.0, 0.0);
        for k in 0..g.x.len() {
            if g.kind[k] != 0 || g.x[k] < p.x0 || g.x[k] > p.x1 || g.y[k] < p.top {
                continue;
            }
            let m = (2.0 * g.radius[k]).powi(2);
            all += m;
            if g.vy[k] > fraction * p.v_plate {
                moving += m;
            }
        }
        (all > 0.0).then_some((moving / all, p.v_plate))
    }
}

/// Where the plate is in a snapshot (lengths [d], velocity [sqrt(g d)]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlateExtent {
    /// Left edge [d].
    pub x0: f64,
    /// Right edge [d].
    pub x1: f64,
    /// Top edge [d].
    pub top: f64,
    /// Mean upward velocity of the plate's grains [sqrt(g d)].
    pub v_plate: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plate of 4 grains (radius 0.5, x 0.5..3.5, y 1, moving up at 2) under a column of
    /// grains: `column` (x, y, radius, vy) free grains.
    fn scene(column: &[(f64, f64, f64, f64)]) -> Snapshot {
        let mut g = GrainColumns::default();
        let mut push = |x: f64, y: f64, r: f64, vy: f64, kind: u8| {
            g.x.push(x);
            g.y.push(y);
            g.radius.push(r);
            g.vx.push(0.0);
            g.vy.push(vy);
            g.spin.push(0.0);
            g.kind.push(kind);
        };
        for k in 0..4 {
            push(0.5 + k as f64, 1.0, 0.5, 2.0, 2);
        }
        for &(x, y, r, vy) in column {
            push(x, y, r, vy, 0);
        }
        Snapshot {
            width: 10.0,
            grains: g,
            ..Snapshot::default()
        }
    }

    #[test]
    fn the_mobilised_fraction_is_the_moving_mass_of_the_column_only() {
        // In the column: a big grain (D = 1.2) moving at 1.0 (> 0.2 x 2), a small one
        // (D = 0.8) at 0.3 (< 0.4). Outside: beside the plate (x = 6) and below its top.
        let s = scene(&[
            (1.0, 3.0, 0.6, 1.0),
            (2.0, 3.0, 0.4, 0.3),
            (6.0, 3.0, 0.5, 5.0),
            (2.0, 1.2, 0.5, 5.0),
        ]);
        let p = s.plate_extent().unwrap();
        assert_eq!((p.x0, p.x1, p.top, p.v_plate), (0.0, 4.0, 1.5, 2.0));
        let (f, v) = s.mobilised_fraction(0.2).unwrap();
        assert_eq!(v, 2.0);
        // 1.44 / (1.44 + 0.64)
        assert!((f - 1.44 / 2.08).abs() < 1e-12, "{f}");
        // At a threshold of 0.1 x 2 = 0.2 both move.
        assert!((s.mobilised_fraction(0.1).unwrap().0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn no_plate_or_no_column_gives_none() {
        assert_eq!(scene(&[]).mobilised_fraction(0.2), None);
        assert_eq!(Snapshot::default().plate_extent(), None);
    }
}
