//! What one reads of a [`System`] between steps: its contact history, its loaded contacts
//! recomputed from the state, and its energies.

use glam::DVec2;

use super::System;
use crate::contact::normal_force;

impl System {
    /// The saved contact history: (i, j, stretch) for every pair with a non-zero stretch.
    pub fn history(&self) -> Vec<(u32, u32, f64)> {
        self.pairs
            .pairs
            .iter()
            .filter(|p| p.stretch != 0.0)
            .map(|p| (p.i, p.j, p.stretch))
            .collect()
    }

    /// The loaded contacts, recomputed from the current state: (i, j, force on i [mg], branch
    /// vector from i to j [d]), for stress measurements and force-network snapshots.
    pub fn contact_forces(&self) -> Vec<(usize, usize, DVec2, DVec2)> {
        let g = &self.grains;
        let law = &self.law;
        self.pairs
            .pairs
            .iter()
            .filter_map(|p| {
                let (i, j) = (p.i as usize, p.j as usize);
                let d = p.separation(g.pos[i], g.pos[j]);
                let dist = d.length();
                let overlap = g.radius[i] + g.radius[j] - dist;
                if overlap <= 0.0 {
                    return None;
                }
                let n = d / dist;
                let approach = (g.vel[i] - g.vel[j]).dot(n);
                let f_n = normal_force(law.k_n, p.gamma_n, overlap, approach);
                let f_t = -law.k_t * p.stretch;
                let on_i = -f_n * n + f_t * DVec2::new(-n.y, n.x);
                (f_n > 0.0 || f_t != 0.0).then_some((i, j, on_i, d))
            })
            .collect()
    }

    /// Elastic energy stored in the contacts, sum of 1/2 k_n delta^2 + 1/2 k_t xi^2 [m g d].
    pub fn elastic_energy(&self) -> f64 {
        let g = &self.grains;
        self.pairs
            .pairs
            .iter()
            .map(|p| {
                let (i, j) = (p.i as usize, p.j as usize);
                let d = p.separation(g.pos[i], g.pos[j]);
                let overlap = (g.radius[i] + g.radius[j] - d.length()).max(0.0);
                0.5 * (self.law.k_n * overlap * overlap + self.law.k_t * p.stretch * p.stretch)
            })
            .sum()
    }

    /// Kinetic + gravitational + elastic energy [m g d].
    pub fn total_energy(&self) -> f64 {
        self.grains.kinetic_energy()
            + self.grains.potential_energy(self.gravity)
            + self.elastic_energy()
    }
}
