//! Grain state as struct-of-arrays: positions, velocities, spins, sizes and kinds.
//!
//! Free grains come first (indices `0..n_free`), prescribed grains (floor, plate) after them,
//! so that a pair (i, j) with i < j has a prescribed partner only as j.

use glam::DVec2;
use serde::{Deserialize, Serialize};

/// What drives a grain's motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Kind {
    /// Moves under contact forces and gravity.
    Free = 0,
    /// Fixed floor grain at y = 0: never moves.
    Floor = 1,
    /// Plate grain: moves vertically with the prescribed velocity, never rotates.
    Plate = 2,
}

impl Kind {
    /// Whether the grain's motion is prescribed rather than integrated.
    #[inline]
    pub fn is_prescribed(self) -> bool {
        self != Kind::Free
    }
}

/// Mass of a disk of diameter D [d]: m (D/d)^2 [m] (mass proportional to area; a grain of the
/// mean diameter d has mass m).
#[inline]
pub fn disk_mass(radius: f64) -> f64 {
    4.0 * radius * radius
}

/// Moment of inertia of a solid disk I = M D^2 / 8 = M R^2 / 2 [m d^2].
#[inline]
pub fn disk_inertia(mass: f64, radius: f64) -> f64 {
    0.5 * mass * radius * radius
}

/// The grains of a system.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Grains {
    /// Centre positions [d]; x is wrapped into [0, L) at every list rebuild.
    pub pos: Vec<DVec2>,
    /// Translational velocities [sqrt(g d)].
    pub vel: Vec<DVec2>,
    /// Angular velocities, counter-clockwise positive [sqrt(g/d)].
    pub spin: Vec<f64>,
    /// Radii [d].
    pub radius: Vec<f64>,
    /// Masses [m].
    pub mass: Vec<f64>,
    /// 1 / mass [1/m] (0 for prescribed grains).
    pub inv_mass: Vec<f64>,
    /// 1 / moment of inertia [1/(m d^2)] (0 for prescribed grains).
    pub inv_inertia: Vec<f64>,
    /// What drives each grain.
    pub kind: Vec<Kind>,
    /// Number of free grains; they occupy indices 0..n_free.
    pub n_free: usize,
}

impl Grains {
    /// Builds grains from free grains then prescribed ones; masses follow from the radii.
    pub fn new(free: &[(DVec2, f64)], prescribed: &[(DVec2, f64, Kind)]) -> Self {
        let mut g = Grains::default();
        for &(p, r) in free {
            g.push(p, r, Kind::Free);
        }
        for &(p, r, k) in prescribed {
            debug_assert!(k.is_prescribed());
            g.push(p, r, k);
        }
        g.n_free = free.len();
        g
    }

    fn push(&mut self, p: DVec2, r: f64, kind: Kind) {
        let m = disk_mass(r);
        self.pos.push(p);
        self.vel.push(DVec2::ZERO);
        self.spin.push(0.0);
        self.radius.push(r);
        self.mass.push(m);
        if kind.is_prescribed() {
            self.inv_mass.push(0.0);
            self.inv_inertia.push(0.0);
        } else {
            self.inv_mass.push(1.0 / m);
            self.inv_inertia.push(1.0 / disk_inertia(m, r));
        }
        self.kind.push(kind);
    }

    /// Total number of grains, free and prescribed.
    #[inline]
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether there are no grains.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Largest radius [d].
    pub fn max_radius(&self) -> f64 {
        self.radius.iter().copied().fold(0.0, f64::max)
    }

    /// Translational plus rotational kinetic energy of the free grains [m g d].
    pub fn kinetic_energy(&self) -> f64 {
        (0..self.n_free)
            .map(|i| {
                let inertia = disk_inertia(self.mass[i], self.radius[i]);
                0.5 * self.mass[i] * self.vel[i].length_squared()
                    + 0.5 * inertia * self.spin[i] * self.spin[i]
            })
            .sum()
    }

    /// Gravitational potential energy sum m g y of the free grains [m g d].
    pub fn potential_energy(&self, gravity: f64) -> f64 {
        (0..self.n_free)
            .map(|i| self.mass[i] * gravity * self.pos[i].y)
            .sum()
    }

    /// Total x momentum of the free grains [m sqrt(g d)].
    pub fn momentum(&self) -> DVec2 {
        (0..self.n_free).map(|i| self.mass[i] * self.vel[i]).sum()
    }
}
