//! A system of grains and its time stepping: the force loop over the Verlet list and the
//! velocity-Verlet integrator (kick, drift, forces, kick).
//!
//! The force loop runs over fixed-size chunks of the pair list (in parallel with the
//! `parallel` feature): each pair's force is computed once and stored; each free grain then
//! gathers the forces of its pairs in pair order. Chunk sums (plate force, energies) are
//! combined in chunk order. Nothing depends on the thread count, so results are bit-identical
//! on any pool.

use glam::DVec2;

use crate::contact::{normal_force, tangential_force, ContactLaw};
use crate::error::DemError;
use crate::grains::{Grains, Kind};
use crate::health::{EnergyLedger, HealthLimits};
use crate::neighbours::{Domain, Pair, PairList};
use crate::par;

/// Verlet skin [d]: pairs closer than this gap are listed (the LAMMPS reference uses 0.3 d).
pub const DEFAULT_SKIN: f64 = 0.3;

/// Pairs per chunk of the force loop (fixed, so that chunk sums never depend on threads).
const PAIR_CHUNK: usize = 2048;
/// Grains per chunk of the gather.
const GRAIN_CHUNK: usize = 1024;

/// The force a pair exerts on its first grain, and the tangential component that makes the
/// torques.
#[derive(Clone, Copy, Debug, Default)]
struct PairForce {
    /// Force on grain i [mg] (grain j receives the opposite).
    on_i: DVec2,
    /// Tangential force f_t [mg]; the torque on each grain is R f_t.
    tangential: f64,
}

/// Sums over the pairs of one force evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepSums {
    /// F: vertical force of free grains on plate grains, positive downward [mg].
    pub plate_force: f64,
    /// Largest overlap divided by the smaller diameter of its pair [-].
    pub max_overlap: f64,
    /// Elastic energy stored in the contacts, 1/2 k_n delta^2 + 1/2 k_t xi^2 [m g d].
    pub elastic_energy: f64,
    /// Energy taken by the normal dashpots during this step [m g d].
    pub dissipated_normal: f64,
    /// Energy lost by sliding (stretch rescaled) or released when a contact opened [m g d].
    pub dissipated_tangential: f64,
    /// Number of pairs in contact [-].
    pub contacts: usize,
}

impl StepSums {
    fn combine(mut self, o: StepSums) -> StepSums {
        self.plate_force += o.plate_force;
        self.max_overlap = self.max_overlap.max(o.max_overlap);
        self.elastic_energy += o.elastic_energy;
        self.dissipated_normal += o.dissipated_normal;
        self.dissipated_tangential += o.dissipated_tangential;
        self.contacts += o.contacts;
        self
    }
}

/// Per-grain load from the gather: force [mg] and torque [mg d].
#[derive(Clone, Copy, Debug, Default)]
struct Load {
    force: DVec2,
    torque: f64,
}

/// The prescribed state of the plate at a given time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlateState {
    /// Plate displacement delta_y [d].
    pub displacement: f64,
    /// Plate velocity v [sqrt(g d)].
    pub velocity: f64,
}

/// Grains, box, contact law and the state of the time stepping.
#[derive(Clone, Debug)]
pub struct System {
    /// The grains.
    pub grains: Grains,
    /// The periodic box.
    pub domain: Domain,
    /// The contact law.
    pub law: ContactLaw,
    /// The Verlet list with its contact history.
    pub pairs: PairList,
    /// Gravitational acceleration along -y [g] (1 in scenes, 0 in some tests).
    pub gravity: f64,
    /// Background drag rate xi/m = g / v_max [1/t_g], on during preparation only.
    pub drag_rate: Option<f64>,
    /// Time step [t_g].
    pub dt: f64,
    /// Simulated time [t_g].
    pub time: f64,
    /// Steps taken [-].
    pub step: u64,
    /// Stability thresholds.
    pub health: HealthLimits,
    /// Energy bookkeeping since the ledger was last reset.
    pub ledger: EnergyLedger,
    /// Sums of the last force evaluation.
    pub sums: StepSums,
    /// Reference heights of the plate grains (index, y at zero displacement) [d].
    plate: Vec<(usize, f64)>,
    /// Current plate state.
    plate_state: PlateState,
    pair_forces: Vec<PairForce>,
    loads: Vec<Load>,
    /// Half-step velocities and spins of the free grains during a step.
    half: Vec<(DVec2, f64)>,
}

impl System {
    /// Builds a system at rest and evaluates its initial forces.
    pub fn new(grains: Grains, domain: Domain, law: ContactLaw, dt: f64, gravity: f64) -> Self {
        let n = grains.len();
        let plate = (0..n)
            .filter(|&g| grains.kind[g] == Kind::Plate)
            .map(|g| (g, grains.pos[g].y))
            .collect();
        let mut s = System {
            grains,
            domain,
            law,
            pairs: PairList::new(DEFAULT_SKIN),
            gravity,
            drag_rate: None,
            dt,
            time: 0.0,
            step: 0,
            health: HealthLimits::default(),
            ledger: EnergyLedger::default(),
            sums: StepSums::default(),
            plate,
            plate_state: PlateState {
                displacement: 0.0,
                velocity: 0.0,
            },
            pair_forces: Vec::new(),
            loads: vec![Load::default(); n],
            half: vec![(DVec2::ZERO, 0.0); n],
        };
        s.rebuild_pairs();
        s.evaluate_forces();
        s.ledger.reset(s.total_energy());
        s
    }

    /// Like [`System::new`], but restores a saved contact history instead of building a list.
    pub fn with_history(
        grains: Grains,
        domain: Domain,
        law: ContactLaw,
        dt: f64,
        gravity: f64,
        history: &[(u32, u32, f64)],
    ) -> Self {
        let mut s = System::new(grains, domain, law, dt, gravity);
        // Rebuild with the saved stretches carried: restore them onto a fresh list.
        let mut saved: Vec<Pair> = history
            .iter()
            .map(|&(i, j, stretch)| Pair {
                i,
                j,
                gamma_n: 0.0,
                stretch,
            })
            .collect();
        saved.sort_by_key(|p| (p.i, p.j));
        let fresh = std::mem::take(&mut s.pairs.pairs);
        let mut k = 0;
        let merged: Vec<Pair> = fresh
            .into_iter()
            .map(|mut p| {
                while k < saved.len() && (saved[k].i, saved[k].j) < (p.i, p.j) {
                    k += 1;
                }
                if k < saved.len() && (saved[k].i, saved[k].j) == (p.i, p.j) {
                    p.stretch = saved[k].stretch;
                }
                p
            })
            .collect();
        s.pairs.restore(&s.grains, merged);
        s.evaluate_forces();
        s.ledger.reset(s.total_energy());
        s
    }

    /// Effective mass of a pair: m_i m_j / (m_i + m_j), or the free grain's mass when the
    /// partner is prescribed [m].
    pub fn effective_mass(grains: &Grains, i: usize, j: usize) -> f64 {
        match (
            grains.kind[i].is_prescribed(),
            grains.kind[j].is_prescribed(),
        ) {
            (false, false) => grains.mass[i] * grains.mass[j] / (grains.mass[i] + grains.mass[j]),
            (false, true) => grains.mass[i],
            (true, false) => grains.mass[j],
            (true, true) => f64::INFINITY,
        }
    }

    fn rebuild_pairs(&mut self) {
        let grains = &self.grains;
        let law = self.law;
        self.pairs.rebuild(grains, &self.domain, |i, j| {
            law.gamma_n(Self::effective_mass(grains, i, j))
        });
    }

    /// The saved contact history: (i, j, stretch) for every pair with a non-zero stretch.
    pub fn history(&self) -> Vec<(u32, u32, f64)> {
        self.pairs
            .pairs
            .iter()
            .filter(|p| p.stretch != 0.0)
            .map(|p| (p.i, p.j, p.stretch))
            .collect()
    }

    /// The contacts of the last force evaluation: (i, j, force on i [mg], branch vector from i
    /// to j [d]), for stress measurements and force-network snapshots.
    pub fn contact_forces(&self) -> Vec<(usize, usize, DVec2, DVec2)> {
        self.pairs
            .pairs
            .iter()
            .zip(&self.pair_forces)
            .filter(|(_, f)| f.on_i != DVec2::ZERO)
            .map(|(p, f)| {
                let (i, j) = (p.i as usize, p.j as usize);
                let branch = self
                    .domain
                    .separation(self.grains.pos[i], self.grains.pos[j]);
                (i, j, f.on_i, branch)
            })
            .collect()
    }

    /// Kinetic + gravitational + elastic energy [m g d].
    pub fn total_energy(&self) -> f64 {
        self.grains.kinetic_energy()
            + self.grains.potential_energy(self.gravity)
            + self.sums.elastic_energy
    }

    /// Current plate state.
    pub fn plate_state(&self) -> PlateState {
        self.plate_state
    }

    /// Number of plate grains.
    pub fn plate_grains(&self) -> usize {
        self.plate.len()
    }

    /// Advances one step of velocity Verlet; the plate takes `plate` at the new time.
    ///
    /// Kick-drift-kick with a velocity predictor for the velocity-dependent forces:
    ///   v_{n+1/2} = v_n + (dt/2) a_n,   x_{n+1} = x_n + dt v_{n+1/2},
    ///   v~_{n+1}  = v_{n+1/2} + (dt/2) a_n        (predicted, used by dashpots and slip),
    ///   a_{n+1}   = a(x_{n+1}, v~_{n+1}),          v_{n+1} = v_{n+1/2} + (dt/2) a_{n+1}.
    /// Using v~_{n+1} rather than v_{n+1/2} in the dashpot removes the half-step lag that
    /// otherwise biases the restitution by a few per cent at dt = t_c/20.
    pub fn advance(&mut self, plate: PlateState) -> Result<(), DemError> {
        let dt = self.dt;
        let h = 0.5 * dt;
        let g = self.gravity;
        let domain = self.domain;
        let gr = &mut self.grains;
        for k in 0..gr.n_free {
            let load = self.loads[k];
            let a = load.force * gr.inv_mass[k] - DVec2::new(0.0, g);
            let alpha = load.torque * gr.inv_inertia[k];
            let v_half = gr.vel[k] + a * h;
            let w_half = gr.spin[k] + alpha * h;
            self.half[k] = (v_half, w_half);
            gr.pos[k] = domain.wrap(gr.pos[k] + v_half * dt);
            gr.vel[k] = v_half + a * h;
            gr.spin[k] = w_half + alpha * h;
        }
        // The plate moves exactly as prescribed; its half-step velocity is its mean velocity
        // over the step, so that stretches accumulate its true displacement.
        let plate_half = (plate.displacement - self.plate_state.displacement) / dt;
        for &(k, y0) in &self.plate {
            gr.pos[k].y = y0 + plate.displacement;
            gr.vel[k] = DVec2::new(0.0, plate.velocity);
            self.half[k] = (DVec2::new(0.0, plate_half), 0.0);
        }
        self.plate_state = plate;
        self.time += dt;
        self.step += 1;
        if self.pairs.needs_rebuild(&self.grains, &self.domain) {
            self.rebuild_pairs();
        }
        let previous_plate_force = self.sums.plate_force;
        self.evaluate_forces();
        let gr = &mut self.grains;
        for k in 0..gr.n_free {
            let load = self.loads[k];
            let a = load.force * gr.inv_mass[k] - DVec2::new(0.0, g);
            let (v_half, w_half) = self.half[k];
            gr.vel[k] = v_half + a * h;
            gr.spin[k] = w_half + load.torque * gr.inv_inertia[k] * h;
        }
        // Work done by the plate over this step, trapezoidal in its displacement (consistent
        // with velocity Verlet): (F_n + F_{n+1}) / 2 * (delta_{n+1} - delta_n). F on the plate is
        // downward, so the plate pushes the grains up with F.
        self.ledger.work_plate +=
            0.5 * (previous_plate_force + self.sums.plate_force) * (plate_half * dt);
        self.ledger.dissipated_normal += self.sums.dissipated_normal;
        self.ledger.dissipated_tangential += self.sums.dissipated_tangential;
        self.check()
    }

    /// Evaluates every pair force and gathers the load of each free grain.
    fn evaluate_forces(&mut self) {
        let npairs = self.pairs.pairs.len();
        self.pair_forces.resize(npairs, PairForce::default());
        let grains = &self.grains;
        let domain = self.domain;
        let law = self.law;
        let dt = self.dt;
        let half = &self.half;
        let chunk_sums = par::map_chunks2(
            &mut self.pairs.pairs,
            &mut self.pair_forces,
            PAIR_CHUNK,
            |_, pairs, out| pair_chunk(grains, half, &domain, &law, dt, pairs, out),
        );
        self.sums = chunk_sums
            .into_iter()
            .fold(StepSums::default(), StepSums::combine);

        let pairs = &self.pairs;
        let forces = &self.pair_forces;
        let drag = self.drag_rate;
        let n_free = grains.n_free;
        par::for_chunks(&mut self.loads[..n_free], GRAIN_CHUNK, |c, loads| {
            for (k, load) in loads.iter_mut().enumerate() {
                let g = c * GRAIN_CHUNK + k;
                let mut f = DVec2::ZERO;
                let mut t = 0.0;
                let (a, b) = (pairs.offsets[g] as usize, pairs.offsets[g + 1] as usize);
                for &p in &pairs.incident[a..b] {
                    let pf = forces[p as usize];
                    if pairs.pairs[p as usize].i as usize == g {
                        f += pf.on_i;
                    } else {
                        f -= pf.on_i;
                    }
                    t += pf.tangential;
                }
                t *= grains.radius[g];
                if let Some(rate) = drag {
                    f -= grains.mass[g] * rate * grains.vel[g];
                }
                *load = Load {
                    force: f,
                    torque: t,
                };
            }
        });
    }

    /// Health checks after a step: finite state, overlap, escapes.
    fn check(&self) -> Result<(), DemError> {
        let (step, time) = (self.step, self.time);
        if self.sums.max_overlap > self.health.max_overlap || !self.sums.max_overlap.is_finite() {
            return Err(DemError::Overlap {
                overlap: self.sums.max_overlap,
                limit: self.health.max_overlap,
                step,
                time,
            });
        }
        if step % self.health.check_every == 0 {
            let gr = &self.grains;
            for g in 0..gr.n_free {
                let (p, v, w) = (gr.pos[g], gr.vel[g], gr.spin[g]);
                if !(p.is_finite()) {
                    return Err(DemError::NonFinite {
                        quantity: "position",
                        grain: g,
                        step,
                        time,
                    });
                }
                if !(v.is_finite() && w.is_finite()) {
                    return Err(DemError::NonFinite {
                        quantity: "velocity",
                        grain: g,
                        step,
                        time,
                    });
                }
                if self.domain.height.is_none()
                    && (p.y < self.health.floor || p.y > self.health.ceiling)
                {
                    return Err(DemError::Escaped {
                        grain: g,
                        y: p.y,
                        step,
                        time,
                    });
                }
            }
            if !self.sums.plate_force.is_finite() {
                return Err(DemError::NonFinite {
                    quantity: "plate force",
                    grain: 0,
                    step,
                    time,
                });
            }
        }
        Ok(())
    }
}

/// The force loop over one chunk of pairs: contact detection, the contact law, history update.
///
/// The dashpot uses the predicted velocities at the new time (`grains.vel`); the tangential
/// stretch accumulates the relative tangential displacement over the step, i.e. the half-step
/// velocities (`half`) times dt, as positions do.
fn pair_chunk(
    grains: &Grains,
    half: &[(DVec2, f64)],
    domain: &Domain,
    law: &ContactLaw,
    dt: f64,
    pairs: &mut [Pair],
    out: &mut [PairForce],
) -> StepSums {
    let mut s = StepSums::default();
    for (pair, o) in pairs.iter_mut().zip(out.iter_mut()) {
        let (i, j) = (pair.i as usize, pair.j as usize);
        let (ri, rj) = (grains.radius[i], grains.radius[j]);
        let d = domain.separation(grains.pos[i], grains.pos[j]);
        let dist2 = d.length_squared();
        let rsum = ri + rj;
        if dist2 >= rsum * rsum {
            if pair.stretch != 0.0 {
                // The contact opened: its tangential spring energy is released (lost).
                s.dissipated_tangential += 0.5 * law.k_t * pair.stretch * pair.stretch;
                pair.stretch = 0.0;
            }
            *o = PairForce::default();
            continue;
        }
        let dist = dist2.sqrt();
        let n = d / dist;
        let overlap = rsum - dist;
        let t = DVec2::new(-n.y, n.x);
        let approach = (grains.vel[i] - grains.vel[j]).dot(n);
        let ((vi, wi), (vj, wj)) = (half[i], half[j]);
        let slip = (vi - vj).dot(t) + wi * ri + wj * rj;
        let f_n = normal_force(law.k_n, pair.gamma_n, overlap, approach);
        let (f_t, stretch, slid) = tangential_force(law.k_t, law.mu, f_n, pair.stretch, slip, dt);
        pair.stretch = stretch;
        let on_i = -f_n * n + f_t * t;
        *o = PairForce {
            on_i,
            tangential: f_t,
        };
        if grains.kind[j] == Kind::Plate {
            s.plate_force += on_i.y;
        }
        s.contacts += 1;
        s.elastic_energy += 0.5 * law.k_n * overlap * overlap + 0.5 * law.k_t * stretch * stretch;
        // Dashpot power (f_n - k delta) delta_dot: gamma delta_dot^2 unclipped, and the spring
        // energy dropped by the clip otherwise; both are >= 0.
        s.dissipated_normal += (f_n - law.k_n * overlap) * approach * dt;
        s.dissipated_tangential += slid;
        s.max_overlap = s.max_overlap.max(overlap / (2.0 * ri.min(rj)));
    }
    s
}
