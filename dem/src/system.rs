//! A system of grains and its time stepping: the force loop over the Verlet list and the
//! velocity-Verlet integrator (kick, drift, forces, kick).
//!
//! The force loop runs over fixed-size chunks of the pair list. On one thread each pair's force
//! is added straight to its two grains; on several threads each chunk stores its pair forces
//! (in parallel) and each free grain then gathers them. Either way a grain sums its pair
//! forces in pair order, and chunk sums (plate force, energies) are combined in chunk order,
//! so results are bit-identical on any pool.

use glam::DVec2;

use crate::contact::{normal_force, tangential_force, ContactLaw};
use crate::error::DemError;
use crate::grains::{Grains, Kind};
use crate::health::{EnergyLedger, HealthLimits};
use crate::neighbours::{Domain, Pair, PairList, SECOND};
use crate::par;

/// Verlet skin [d]: pairs closer than this gap are listed (the LAMMPS reference uses 0.3 d).
pub const DEFAULT_SKIN: f64 = 0.3;

/// Pairs per chunk of the force loop (fixed, so that chunk sums never depend on threads).
const PAIR_CHUNK: usize = 2048;
/// Grains per chunk of the gather.
const GRAIN_CHUNK: usize = 1024;

/// The force a pair exerts on its first grain, kept for the gather of the parallel path.
#[derive(Clone, Copy, Debug, Default)]
struct PairForce {
    /// Force on grain i [mg] (grain j receives the opposite).
    on_i: DVec2,
    /// Tangential force f_t [mg]; the torque on each grain is R f_t.
    tangential: f64,
    /// Whether the grains overlap (only overlapping pairs are summed).
    touching: bool,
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
    /// Number of pairs that overlap [-].
    pub contacts: usize,
    /// Number of pairs whose (clipped) normal force is non-zero [-].
    pub loaded: usize,
}

impl StepSums {
    fn combine(mut self, o: StepSums) -> StepSums {
        self.plate_force += o.plate_force;
        self.max_overlap = self.max_overlap.max(o.max_overlap);
        self.elastic_energy += o.elastic_energy;
        self.dissipated_normal += o.dissipated_normal;
        self.dissipated_tangential += o.dissipated_tangential;
        self.contacts += o.contacts;
        self.loaded += o.loaded;
        self
    }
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
    /// The grains. Between list rebuilds free grains may drift out of [0, L) by less than
    /// the skin; [`System::wrap_positions`] brings them back.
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
    /// Plate displacement at the last list build [d].
    plate_at_build: f64,
    /// Per-pair forces (parallel path only).
    pair_forces: Vec<PairForce>,
    /// Contact force on each free grain [mg].
    force: Vec<DVec2>,
    /// Sum of the tangential forces on each free grain [mg]; the torque is R times it.
    tangential: Vec<f64>,
    /// Acceleration of each free grain from the last force evaluation [g].
    accel: Vec<DVec2>,
    /// Angular acceleration of each free grain [g/d].
    angular: Vec<f64>,
    /// Half-step velocities and spins of every grain during a step.
    half: Vec<(DVec2, f64)>,
}

impl System {
    /// Builds a system at rest and evaluates its initial forces.
    pub fn new(grains: Grains, domain: Domain, law: ContactLaw, dt: f64, gravity: f64) -> Self {
        let n = grains.len();
        let n_free = grains.n_free;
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
            plate_at_build: 0.0,
            pair_forces: Vec::new(),
            force: vec![DVec2::ZERO; n_free],
            tangential: vec![0.0; n_free],
            accel: vec![DVec2::ZERO; n_free],
            angular: vec![0.0; n_free],
            half: vec![(DVec2::ZERO, 0.0); n],
        };
        s.wrap_positions();
        s.rebuild_pairs();
        s.evaluate_forces();
        s.update_accelerations();
        s.ledger.reset(s.total_energy());
        s
    }

    /// Like [`System::new`], but restores a saved contact history (i, j, stretch [d]).
    pub fn with_history(
        grains: Grains,
        domain: Domain,
        law: ContactLaw,
        dt: f64,
        gravity: f64,
        history: &[(u32, u32, f64)],
    ) -> Self {
        let mut s = System::new(grains, domain, law, dt, gravity);
        let mut saved = history.to_vec();
        saved.sort_by_key(|&(i, j, _)| (i, j));
        let mut k = 0;
        for p in s.pairs.pairs.iter_mut() {
            while k < saved.len() && (saved[k].0, saved[k].1) < (p.i, p.j) {
                k += 1;
            }
            if k < saved.len() && (saved[k].0, saved[k].1) == (p.i, p.j) {
                p.stretch = saved[k].2;
            }
        }
        s.evaluate_forces();
        s.update_accelerations();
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

    /// Brings free grains back into the periodic box.
    pub fn wrap_positions(&mut self) {
        let domain = self.domain;
        for p in self.grains.pos.iter_mut().take(self.grains.n_free) {
            *p = domain.wrap(*p);
        }
    }

    fn rebuild_pairs(&mut self) {
        self.wrap_positions();
        let grains = &self.grains;
        let law = self.law;
        self.pairs.rebuild(grains, &self.domain, |i, j| {
            law.gamma_n(Self::effective_mass(grains, i, j))
        });
        self.plate_at_build = self.plate_state.displacement;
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
                let d = g.pos[j] - g.pos[i] + self.domain.offset(p.shift);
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
    ///   v~_{n+1}  = v_{n+1/2} + (dt/2) a_n        (predicted, used by dashpots and drag),
    ///   a_{n+1}   = a(x_{n+1}, v~_{n+1}),          v_{n+1} = v_{n+1/2} + (dt/2) a_{n+1}.
    /// Using v~_{n+1} rather than v_{n+1/2} in the dashpot removes the half-step lag that
    /// otherwise biases the restitution by a few per cent at dt = t_c/20.
    pub fn advance(&mut self, plate: PlateState) -> Result<(), DemError> {
        let dt = self.dt;
        let h = 0.5 * dt;
        let gr = &mut self.grains;
        let built = self.pairs.built_at();
        let fresh_list = built.len() == gr.len();
        let mut moved = 0.0f64;
        for k in 0..gr.n_free {
            let (a, alpha) = (self.accel[k], self.angular[k]);
            let v_half = gr.vel[k] + a * h;
            let w_half = gr.spin[k] + alpha * h;
            self.half[k] = (v_half, w_half);
            let p = gr.pos[k] + v_half * dt;
            gr.pos[k] = p;
            gr.vel[k] = v_half + a * h;
            gr.spin[k] = w_half + alpha * h;
            if fresh_list {
                moved = moved.max((p - built[k]).length_squared());
            }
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
        let reach = 0.5 * self.pairs.skin;
        let plate_moved = (plate.displacement - self.plate_at_build).abs();
        if !fresh_list || moved > reach * reach || plate_moved > reach {
            self.rebuild_pairs();
        }
        let previous_plate_force = self.sums.plate_force;
        self.evaluate_forces();
        self.update_accelerations();
        let gr = &mut self.grains;
        for k in 0..gr.n_free {
            let (v_half, w_half) = self.half[k];
            gr.vel[k] = v_half + self.accel[k] * h;
            gr.spin[k] = w_half + self.angular[k] * h;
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

    /// a = F/m - (xi/m) v - g y and alpha = R sum f_t / I for the free grains, with the
    /// (predicted) velocities of the force evaluation.
    fn update_accelerations(&mut self) {
        let gr = &self.grains;
        let gravity = DVec2::new(0.0, self.gravity);
        let drag = self.drag_rate.unwrap_or(0.0);
        for k in 0..gr.n_free {
            self.accel[k] = self.force[k] * gr.inv_mass[k] - drag * gr.vel[k] - gravity;
            self.angular[k] = self.tangential[k] * gr.radius[k] * gr.inv_inertia[k];
        }
    }

    /// Evaluates every pair force and sums the force and tangential force on each free grain.
    fn evaluate_forces(&mut self) {
        #[cfg(feature = "parallel")]
        let serial = rayon::current_num_threads() == 1;
        #[cfg(not(feature = "parallel"))]
        let serial = true;
        if serial {
            self.evaluate_forces_serial();
        } else {
            self.evaluate_forces_parallel();
        }
    }

    /// One pass: each pair's force goes straight to its grains.
    fn evaluate_forces_serial(&mut self) {
        let n_free = self.grains.n_free;
        self.force.fill(DVec2::ZERO);
        self.tangential.fill(0.0);
        let (grains, half, domain, law, dt) =
            (&self.grains, &self.half, &self.domain, &self.law, self.dt);
        let mut total = StepSums::default();
        for chunk in self.pairs.pairs.chunks_mut(PAIR_CHUNK) {
            let mut s = StepSums::default();
            for pair in chunk {
                if let Some((on_i, f_t)) = contact(pair, grains, half, domain, law, dt, &mut s) {
                    let (i, j) = (pair.i as usize, pair.j as usize);
                    self.force[i] += on_i;
                    self.tangential[i] += f_t;
                    if j < n_free {
                        self.force[j] -= on_i;
                        self.tangential[j] += f_t;
                    }
                }
            }
            total = total.combine(s);
        }
        self.sums = total;
    }

    /// Pair forces per chunk in parallel, then a parallel gather per grain in pair order.
    fn evaluate_forces_parallel(&mut self) {
        let npairs = self.pairs.pairs.len();
        self.pair_forces.resize(npairs, PairForce::default());
        let (grains, half, domain, law, dt) =
            (&self.grains, &self.half, &self.domain, &self.law, self.dt);
        let chunk_sums = par::map_chunks2(
            &mut self.pairs.pairs,
            &mut self.pair_forces,
            PAIR_CHUNK,
            |_, pairs, out| {
                let mut s = StepSums::default();
                for (pair, o) in pairs.iter_mut().zip(out.iter_mut()) {
                    *o = match contact(pair, grains, half, domain, law, dt, &mut s) {
                        Some((on_i, tangential)) => PairForce {
                            on_i,
                            tangential,
                            touching: true,
                        },
                        None => PairForce::default(),
                    };
                }
                s
            },
        );
        self.sums = chunk_sums
            .into_iter()
            .fold(StepSums::default(), StepSums::combine);
        let pairs = &self.pairs;
        let forces = &self.pair_forces;
        let n_free = self.grains.n_free;
        let tangential = &mut self.tangential;
        par::map_chunks2(
            &mut self.force[..n_free],
            &mut tangential[..n_free],
            GRAIN_CHUNK,
            |c, fs, ts| {
                for (k, (f_out, t_out)) in fs.iter_mut().zip(ts.iter_mut()).enumerate() {
                    let g = c * GRAIN_CHUNK + k;
                    let mut f = DVec2::ZERO;
                    let mut t = 0.0;
                    let (a, b) = (pairs.offsets[g] as usize, pairs.offsets[g + 1] as usize);
                    for &e in &pairs.incident[a..b] {
                        let pf = forces[(e & !SECOND) as usize];
                        if !pf.touching {
                            continue;
                        }
                        if e & SECOND == 0 {
                            f += pf.on_i;
                        } else {
                            f -= pf.on_i;
                        }
                        t += pf.tangential;
                    }
                    *f_out = f;
                    *t_out = t;
                }
            },
        );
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
        if step.is_multiple_of(self.health.check_every) {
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

/// The contact law on one listed pair: detection, normal and tangential forces, history.
///
/// Returns the force on grain i and the tangential force when the grains overlap. The dashpot
/// uses the predicted velocities at the new time (`grains.vel`); the tangential stretch
/// accumulates the relative tangential displacement over the step, i.e. the half-step
/// velocities (`half`) times dt, as positions do.
#[inline(always)]
fn contact(
    pair: &mut Pair,
    grains: &Grains,
    half: &[(DVec2, f64)],
    domain: &Domain,
    law: &ContactLaw,
    dt: f64,
    s: &mut StepSums,
) -> Option<(DVec2, f64)> {
    let (i, j) = (pair.i as usize, pair.j as usize);
    let (ri, rj) = (grains.radius[i], grains.radius[j]);
    let d = grains.pos[j] - grains.pos[i] + domain.offset(pair.shift);
    let dist2 = d.length_squared();
    let rsum = ri + rj;
    if dist2 >= rsum * rsum {
        if pair.stretch != 0.0 {
            // The contact opened: its tangential spring energy is released (lost).
            s.dissipated_tangential += 0.5 * law.k_t * pair.stretch * pair.stretch;
            pair.stretch = 0.0;
        }
        return None;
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
    if pair.plate {
        s.plate_force += on_i.y;
    }
    s.contacts += 1;
    s.loaded += (f_n > 0.0) as usize;
    s.elastic_energy += 0.5 * law.k_n * overlap * overlap + 0.5 * law.k_t * stretch * stretch;
    // Dashpot power (f_n - k delta) delta_dot: gamma delta_dot^2 unclipped, and the spring
    // energy dropped by the clip otherwise; both are >= 0.
    s.dissipated_normal += (f_n - law.k_n * overlap) * approach * dt;
    s.dissipated_tangential += slid;
    s.max_overlap = s.max_overlap.max(overlap / (2.0 * ri.min(rj)));
    Some((on_i, f_t))
}
