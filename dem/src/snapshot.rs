//! Snapshots of a run at one instant: every grain's state and the contact force network, as
//! in the paper's Figs. 8 (velocity field at t_peak) and 11 (force chains at t_peak).
//!
//! Taken only when a scene asks for it (`Scene::snapshot_at_peak`); stored as columns so that
//! the JSON stays compact and plots read it directly.

use serde::{Deserialize, Serialize};

use crate::system::System;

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
}
