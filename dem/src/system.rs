//! A system of grains and its time stepping: the force loop over the Verlet list and the
//! velocity-Verlet integrator (kick, drift, forces, kick).
//!
//! The force loop runs over fixed blocks of free grains and the pairs whose first grain they
//! hold (see [`System::forces`]). Each touching pair adds its force to its two grains in pair
//! order; forces on grains of later blocks are listed and summed block by block. Threads run
//! contiguous chunks of blocks and kick a block's grains right after it. The order of every
//! sum depends only on the pair list, and block sums (plate force, energies) are combined in
//! block order, so results are bit-identical on any pool.

use glam::DVec2;

use crate::contact::{normal_force, tangential_force, ContactLaw};
use crate::error::DemError;
use crate::grains::{Grains, Kind};
use crate::health::{EnergyLedger, HealthLimits};
use crate::neighbours::{Domain, Pair, PairList};
use crate::par;

/// Verlet skin [d]: pairs closer than this gap are listed (the LAMMPS reference uses 0.3 d).
pub const DEFAULT_SKIN: f64 = 0.3;

/// Force evaluations between two cuts of the blocks into chunks from measured times.
const REBALANCE_EVERY: usize = 50;

/// Free grains per block of the force loop. The block decomposition is fixed (it never
/// depends on the number of threads), so neither do the sums.
const BLOCK: usize = 1024;

/// Sums over the pairs of one force evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepSums {
    /// F: vertical force of free grains on plate grains, positive downward [mg].
    pub plate_force: f64,
    /// Largest overlap divided by the smaller diameter of its pair [-].
    pub max_overlap: f64,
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
    /// Rotational drag rate [1/t_g] (alpha -= rate * omega), on during preparation only.
    pub spin_drag_rate: Option<f64>,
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
    /// Contact force and sum of the tangential forces on each free grain as the first grain
    /// of its pairs [mg]; the torque is R times the tangential sum. Zero outside
    /// [`System::forces`], whose kick leaves it so.
    firsts: Vec<(DVec2, f64)>,
    /// Force and tangential force received as the second grain of pairs of the grain's own
    /// block [mg]; zero outside [`System::forces`], as `firsts`.
    second: Vec<(DVec2, f64)>,
    /// Force and tangential force received from the pairs of one earlier block [mg]; zero
    /// outside [`System::forces`].
    partial: Vec<(DVec2, f64)>,
    /// Force and tangential force received from pairs of earlier blocks [mg]; zero outside
    /// [`System::forces`], which adds it to `second`.
    listed: Vec<(DVec2, f64)>,
    /// Acceleration of each free grain from the last force evaluation [g].
    accel: Vec<DVec2>,
    /// Angular acceleration of each free grain [g/d].
    angular: Vec<f64>,
    /// What the force loop reads of every grain besides its position.
    motion: Vec<Motion>,
    /// One buffer per block for the batched contact law (kept between steps, so that no
    /// step zeroes them).
    batches: Vec<Batch>,
    /// Per block: the forces it lists on grains of later blocks (kept to reuse the memory).
    foreign: Vec<Vec<Listed>>,
    /// Per free grain: whether a block of another chunk lists a force on it.
    is_deferred: Vec<bool>,
    /// The free grains so marked, ascending.
    deferred: Vec<u32>,
    /// Per block: whether it holds such grains.
    block_deferred: Vec<bool>,
    /// Per block: scratch list of its grains with listed forces (kept to reuse the memory).
    pending: Vec<Vec<u32>>,
    /// Per chunk: the forces its blocks listed on deferred grains, with the source block.
    deferred_listed: Vec<Vec<(u32, Listed)>>,
    /// Block starts of the chunks (chunks + 1 entries).
    bounds: Vec<usize>,
    /// (list builds, chunks, whether contact counts were known) that `is_deferred` and
    /// `bounds` were found for.
    deferred_for: Option<(u64, usize, bool)>,
    /// Contacts per block at the last force evaluation.
    block_contacts: Vec<usize>,
    /// Time each chunk's thread spent on its blocks since the last cut [s].
    chunk_time: Vec<f64>,
    /// Evaluations since the last cut.
    chunk_steps: usize,
    /// Runs the contact law one pair at a time even where the batched (AVX2) law exists;
    /// both give bit-identical results, which a test checks.
    pub(crate) scalar_law: bool,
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
            spin_drag_rate: None,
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
            firsts: vec![(DVec2::ZERO, 0.0); n_free],
            second: vec![(DVec2::ZERO, 0.0); n_free],
            listed: vec![(DVec2::ZERO, 0.0); n_free],
            partial: vec![(DVec2::ZERO, 0.0); n_free],
            accel: vec![DVec2::ZERO; n_free],
            angular: vec![0.0; n_free],
            motion: Vec::new(),
            batches: vec![Batch::default(); n_free.div_ceil(BLOCK)],
            foreign: vec![Vec::new(); n_free.div_ceil(BLOCK)],
            is_deferred: Vec::new(),
            deferred: Vec::new(),
            block_deferred: Vec::new(),
            pending: vec![Vec::new(); n_free.div_ceil(BLOCK)],
            deferred_listed: Vec::new(),
            bounds: Vec::new(),
            deferred_for: None,
            block_contacts: Vec::new(),
            chunk_time: Vec::new(),
            chunk_steps: 0,
            scalar_law: false,
        };
        s.motion = (0..n)
            .map(|g| Motion {
                vel: s.grains.vel[g],
                half_v: DVec2::ZERO,
                half_w: 0.0,
                spin: s.grains.spin[g],
                radius: s.grains.radius[g],
            })
            .collect();
        s.wrap_positions();
        s.rebuild_pairs();
        s.forces();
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
        s.forces();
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
        // Radii enter the pair constants, so a rebuild is where a change of radius takes
        // effect; the force loop's copy follows here too.
        for (m, &r) in self.motion.iter_mut().zip(&self.grains.radius) {
            m.radius = r;
        }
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
        let fresh_list = self.pairs.built_at().len() == self.grains.len();
        let moved = self.drift();
        let gr = &mut self.grains;
        // The plate moves exactly as prescribed; its half-step velocity is its mean velocity
        // over the step, so that stretches accumulate its true displacement.
        let plate_half = (plate.displacement - self.plate_state.displacement) / dt;
        for &(k, y0) in &self.plate {
            gr.pos[k].y = y0 + plate.displacement;
            gr.vel[k] = DVec2::new(0.0, plate.velocity);
            let m = &mut self.motion[k];
            m.vel = gr.vel[k];
            m.half_v = DVec2::new(0.0, plate_half);
            m.half_w = 0.0;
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
        self.forces();
        // Work done by the plate over this step, trapezoidal in its displacement (consistent
        // with velocity Verlet): (F_n + F_{n+1}) / 2 * (delta_{n+1} - delta_n). F on the plate is
        // downward, so the plate pushes the grains up with F.
        self.ledger.work_plate +=
            0.5 * (previous_plate_force + self.sums.plate_force) * (plate_half * dt);
        self.ledger.dissipated_normal += self.sums.dissipated_normal;
        self.ledger.dissipated_tangential += self.sums.dissipated_tangential;
        self.check()
    }

    /// Runs [`System::forces`] on the current state again, for benchmarks of the force loop
    /// (it loads the tangential springs once more, so it is not a physical step).
    pub(crate) fn evaluate(&mut self) {
        self.forces();
    }

    /// The first half kick and the drift of the free grains, v_{n+1/2} = v_n + (dt/2) a_n and
    /// x_{n+1} = x_n + dt v_{n+1/2}, with the predicted velocities v~_{n+1} = v_{n+1/2} +
    /// (dt/2) a_n for the force loop; returns the largest squared displacement since the last
    /// list build [d^2] (0 before the first build).
    pub(crate) fn drift(&mut self) -> f64 {
        let dt = self.dt;
        let h = 0.5 * dt;
        let gr = &mut self.grains;
        let n = gr.n_free;
        let built = self.pairs.built_at();
        let fresh_list = built.len() == gr.len();
        let (accel, angular) = (&self.accel[..n], &self.angular[..n]);
        let (vel, spin) = (&gr.vel[..n], &gr.spin[..n]);
        // The force loop's chunks (as of the last evaluation), each on the thread that runs
        // its forces.
        let n_blocks = n.div_ceil(BLOCK);
        let chunks = par::tasks(n).clamp(1, n_blocks.max(1));
        let mut tasks = Vec::with_capacity(chunks);
        {
            let (mut pos, mut motion) = (&mut gr.pos[..n], &mut self.motion[..n]);
            for c in 0..chunks {
                let (b0, b1) = match self.bounds.len() == chunks + 1 {
                    true => (self.bounds[c], self.bounds[c + 1]),
                    false => (c * n_blocks / chunks, (c + 1) * n_blocks / chunks),
                };
                let (g0, g1) = (b0 * BLOCK, (b1 * BLOCK).min(n));
                tasks.push((g0, take(&mut pos, g1 - g0), take(&mut motion, g1 - g0)));
            }
        }
        par::on_each(
            tasks,
            n,
            move |(g0, pos, motion): (usize, &mut [DVec2], &mut [Motion])| {
                let g1 = g0 + pos.len();
                let rows = pos.iter_mut().zip(motion.iter_mut());
                let kicks = accel[g0..g1].iter().zip(&angular[g0..g1]);
                let state = vel[g0..g1].iter().zip(&spin[g0..g1]);
                let mut moved = 0.0f64;
                for ((p, m), ((&a, &alpha), (&v, &w))) in rows.zip(kicks.zip(state)) {
                    let v_half = v + a * h;
                    let w_half = w + alpha * h;
                    *p += v_half * dt;
                    // The grain's velocities stay v_n until the second half kick writes
                    // v_{n+1}; the force loop reads the predicted ones here.
                    m.half_v = v_half;
                    m.half_w = w_half;
                    m.vel = v_half + a * h;
                    m.spin = w_half + alpha * h;
                }
                if fresh_list {
                    for (p, b) in pos.iter().zip(&built[g0..g1]) {
                        // As f64::max, which ignores a NaN.
                        let d2 = (*p - *b).length_squared();
                        if d2 > moved {
                            moved = d2;
                        }
                    }
                }
                moved
            },
        )
        .into_iter()
        .fold(0.0f64, f64::max)
    }

    /// Evaluates every pair force, sums the force and tangential force on each free grain and
    /// turns them into accelerations: a = F/m - (xi/m) v - g y and alpha = R sum f_t / I -
    /// rate omega, with the (predicted) velocities of the force evaluation; then, once
    /// stepping has begun, the second half kick v_{n+1} = v_{n+1/2} + (dt/2) a_{n+1}.
    ///
    /// Free grains are cut into fixed blocks of [`BLOCK`] grains, and a block owns the pairs
    /// whose first grain it holds (pairs are sorted by first grain). Each block adds the force
    /// on its first grains to `firsts` and on second grains of its own block to `second`, both
    /// in pair order, and lists the forces on grains of later blocks; those are summed per
    /// grain, source block by source block, each in pair order, into `listed`. A grain's
    /// force is then its firsts + (its own block's seconds + listed). The order depends only
    /// on the pair list, so results are bit-identical on any number of threads.
    ///
    /// The blocks are dealt out to threads as contiguous chunks, each run in block order. A
    /// grain's forces are complete once its own block and every block that lists a force on
    /// it have run, so a chunk finishes the grains of a block right after the block, while
    /// they are still in cache, unless a block of another chunk lists a force on them: those
    /// (`deferred`) are finished after every chunk has run. Either way a grain's sums and its
    /// kick are the same operations in the same order.
    fn forces(&mut self) {
        let n_free = self.grains.n_free;
        let n_blocks = n_free.div_ceil(BLOCK);
        let chunks = par::tasks(n_free).clamp(1, n_blocks.max(1));
        self.find_deferred(chunks);
        let bounds = self.bounds.clone();
        let Grains {
            pos,
            vel: vel_all,
            spin: spin_all,
            radius,
            inv_mass,
            inv_inertia,
            kind,
            ..
        } = &mut self.grains;
        let kick = Kick {
            h: 0.5 * self.dt,
            kick: self.step > 0,
            gravity: DVec2::new(0.0, self.gravity),
            drag: self.drag_rate.unwrap_or(0.0),
            spin_drag: self.spin_drag_rate.unwrap_or(0.0),
            inv_mass,
            inv_inertia,
            radius,
            motion: &self.motion,
        };
        assert!(self.motion.len() == pos.len(), "grain arrays out of step");
        let kernel = Kernel {
            pos,
            kind,
            motion: &self.motion,
            law: self.law,
            dt: self.dt,
            scalar: self.scalar_law,
        };
        let first = &self.pairs.first;
        let (deferred, has_deferred) = (&self.is_deferred[..], &self.block_deferred[..]);
        // Cut pairs and per-grain arrays into the chunks' disjoint slices.
        let mut tasks = Vec::with_capacity(chunks);
        let mut pairs: &mut [Pair] = &mut self.pairs.pairs;
        let mut batches: &mut [Batch] = &mut self.batches;
        let mut foreign: &mut [Vec<Listed>] = &mut self.foreign;
        let mut pending: &mut [Vec<u32>] = &mut self.pending;
        self.deferred_listed
            .resize(chunks.max(self.deferred_listed.len()), Vec::new());
        self.deferred_listed.iter_mut().for_each(Vec::clear);
        let mut deferred_listed: &mut [Vec<(u32, Listed)>] = &mut self.deferred_listed;
        let mut parts = [
            &mut self.firsts[..n_free],
            &mut self.second[..n_free],
            &mut self.listed[..n_free],
            &mut self.partial[..n_free],
        ];
        let mut vel: &mut [DVec2] = &mut vel_all[..n_free];
        let mut spin: &mut [f64] = &mut spin_all[..n_free];
        let mut accel: &mut [DVec2] = &mut self.accel[..n_free];
        let mut angular: &mut [f64] = &mut self.angular[..n_free];
        for c in 0..chunks {
            let (b0, b1) = (bounds[c], bounds[c + 1]);
            let (g0, g1) = (b0 * BLOCK, (b1 * BLOCK).min(n_free));
            let [f, sc, l, pt] = parts.each_mut().map(|s| take(s, g1 - g0));
            tasks.push(ChunkTask {
                b0,
                g0,
                pairs: take(&mut pairs, (first[g1] - first[g0]) as usize),
                batches: take(&mut batches, b1 - b0),
                foreign: take(&mut foreign, b1 - b0),
                pending: take(&mut pending, b1 - b0),
                deferred_out: &mut take(&mut deferred_listed, 1)[0],
                firsts: f,
                second: sc,
                listed: l,
                partial: pt,
                vel: take(&mut vel, g1 - g0),
                spin: take(&mut spin, g1 - g0),
                accel: take(&mut accel, g1 - g0),
                angular: take(&mut angular, g1 - g0),
            });
        }
        let timed = par::on_each(tasks, n_free, |task| {
            let start = std::time::Instant::now();
            let sums = task.run(&kernel, &kick, first, (deferred, has_deferred), n_free);
            (sums, start.elapsed().as_secs_f64())
        });
        if chunks > 1 {
            self.chunk_time.resize(chunks, 0.0);
            for (t, (_, dt)) in self.chunk_time.iter_mut().zip(&timed) {
                *t += dt;
            }
            self.chunk_steps += 1;
        }
        let sums = timed.iter().flat_map(|(s, _)| s);
        self.sums = sums.clone().fold(StepSums::default(), |a, &o| a.combine(o));
        self.block_contacts.clear();
        self.block_contacts.extend(sums.map(|s| s.contacts));
        // The deferred grains: their listed forces, from every source block in block order,
        // then their kicks.
        if self.deferred.is_empty() {
            return;
        }
        // The chunks kept them in block order, each block's in pair order.
        for list in &self.deferred_listed[..chunks] {
            let mut k = 0;
            while k < list.len() {
                let block = list[k].0;
                let end = k + list[k..].iter().take_while(|e| e.0 == block).count();
                for &(_, (j, on_i, f_t)) in &list[k..end] {
                    let e = &mut self.partial[j as usize];
                    e.0 -= on_i;
                    e.1 += f_t;
                }
                for &(_, (j, _, _)) in &list[k..end] {
                    let (pf, pt) = std::mem::take(&mut self.partial[j as usize]);
                    let e = &mut self.listed[j as usize];
                    e.0 += pf;
                    e.1 += pt;
                }
                k = end;
            }
        }
        for &g in &self.deferred {
            let g = g as usize;
            let listed = std::mem::take(&mut self.listed[g]);
            let (first, second) = (&mut self.firsts[g], &mut self.second[g]);
            let force = total(std::mem::take(first), std::mem::take(second), listed);
            kick.apply(
                g,
                force,
                &mut vel_all[g],
                &mut spin_all[g],
                &mut self.accel[g],
                &mut self.angular[g],
            );
        }
    }

    /// Cuts the blocks into `chunks` chunks and marks the free grains on which a block of
    /// another chunk lists a force; kept until the list is rebuilt or the number of chunks
    /// changes, and recut every [`REBALANCE_EVERY`] evaluations from the chunks' measured
    /// times. The cut changes which thread does what, never a result.
    fn find_deferred(&mut self, chunks: usize) {
        let n_free = self.grains.n_free;
        let n_blocks = n_free.div_ceil(BLOCK);
        let weighted = self.block_contacts.len() == n_blocks;
        let key = (self.pairs.builds, chunks, weighted);
        let timed = chunks > 1
            && self.chunk_steps >= REBALANCE_EVERY
            && self.chunk_time.len() == chunks
            && self.bounds.len() == chunks + 1;
        if self.deferred_for == Some(key) && !timed {
            return;
        }
        // A block costs about one unit per listed pair and one more per contact (at the last
        // evaluation, when known).
        let first = &self.pairs.first;
        let mut cost = Vec::with_capacity(n_blocks + 1);
        cost.push(0.0f64);
        for b in 0..n_blocks {
            let pairs = (first[((b + 1) * BLOCK).min(n_free)] - first[b * BLOCK]) as f64;
            let contacts = if weighted {
                self.block_contacts[b] as f64
            } else {
                0.0
            };
            cost.push(cost[b] + pairs + contacts);
        }
        // Each chunk gets work in proportion to its thread's measured speed (work per second
        // over the last evaluations): cores of a shared machine do not run equally fast.
        let mut speed = vec![1.0f64; chunks];
        if timed {
            for (c, v) in speed.iter_mut().enumerate() {
                let work = cost[self.bounds[c + 1]] - cost[self.bounds[c]];
                let t = self.chunk_time[c];
                if work > 0.0 && t > 0.0 {
                    *v = work / t;
                }
            }
            let mean = speed.iter().sum::<f64>() / chunks as f64;
            speed.iter_mut().for_each(|v| *v /= mean);
        }
        self.chunk_time.iter_mut().for_each(|t| *t = 0.0);
        self.chunk_steps = 0;
        let total_speed: f64 = speed.iter().sum();
        let mut bounds = vec![0];
        let mut share = 0.0;
        for c in 1..chunks {
            share += speed[c - 1] / total_speed;
            let target = share * cost[n_blocks];
            let mut b = *bounds.last().unwrap_or(&0) + 1;
            // The first block past the target, or the one before it when that is nearer.
            while b < n_blocks - (chunks - c) && cost[b] < target {
                b += 1;
            }
            if b > bounds[c - 1] + 1 && target - cost[b - 1] < cost[b] - target {
                b -= 1;
            }
            bounds.push(b);
        }
        bounds.push(n_blocks);
        if self.deferred_for == Some(key) && bounds == self.bounds {
            return;
        }
        let mut chunk_of = Vec::with_capacity(n_free.div_ceil(BLOCK));
        for c in 0..chunks {
            chunk_of.extend(std::iter::repeat_n(c, bounds[c + 1] - bounds[c]));
        }
        self.is_deferred.clear();
        self.is_deferred.resize(n_free, false);
        for p in &self.pairs.pairs {
            let (i, j) = (p.i as usize, p.j as usize);
            if j < n_free && chunk_of[i / BLOCK] != chunk_of[j / BLOCK] {
                self.is_deferred[j] = true;
            }
        }
        self.deferred.clear();
        self.deferred
            .extend((0..n_free as u32).filter(|&g| self.is_deferred[g as usize]));
        self.block_deferred.clear();
        self.block_deferred.resize(n_free.div_ceil(BLOCK), false);
        for &g in &self.deferred {
            self.block_deferred[g as usize / BLOCK] = true;
        }
        self.bounds = bounds;
        self.deferred_for = Some(key);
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

/// A force a block lists on a grain of a later block: (j, force on the pair's first grain
/// [mg], tangential force [mg]).
type Listed = (u32, DVec2, f64);

/// The first `n` items of `s`, which keeps the rest.
fn take<'a, T>(s: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let (a, rest) = std::mem::take(s).split_at_mut(n);
    *s = rest;
    a
}

/// The force on a grain from its parts: firsts + (own block's seconds + listed) [mg], and
/// the tangential forces alike.
#[inline(always)]
fn total(first: (DVec2, f64), second: (DVec2, f64), listed: (DVec2, f64)) -> (DVec2, f64) {
    let (sf, st) = (second.0 + listed.0, second.1 + listed.1);
    // IEEE addition commutes exactly.
    (first.0 + sf, first.1 + st)
}

/// What turns a free grain's force into its accelerations and second half kick.
struct Kick<'a> {
    /// dt / 2 [t_g].
    h: f64,
    /// Whether stepping has begun (the initial evaluation sets accelerations only).
    kick: bool,
    /// (0, g) [g].
    gravity: DVec2,
    /// Linear drag rate [1/t_g].
    drag: f64,
    /// Spin drag rate [1/t_g].
    spin_drag: f64,
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    radius: &'a [f64],
    motion: &'a [Motion],
}

impl Kick<'_> {
    /// a = F/m - drag v~ - g y, alpha = R sum f_t / I - spin_drag omega~, and, once stepping
    /// has begun, v_{n+1} = v_{n+1/2} + (dt/2) a and omega_{n+1} = omega_{n+1/2} + (dt/2)
    /// alpha, for free grain g with force and tangential force `force` [mg].
    #[inline(always)]
    fn apply(
        &self,
        g: usize,
        force: (DVec2, f64),
        v: &mut DVec2,
        w: &mut f64,
        acc: &mut DVec2,
        ang: &mut f64,
    ) {
        let props = (self.inv_mass[g], self.inv_inertia[g], self.radius[g]);
        self.grain(force, props, &self.motion[g], (v, w, acc, ang));
    }

    /// [`Kick::apply`] for one grain with its (1/m, 1/I, R) and its motion record.
    #[inline(always)]
    fn grain(
        &self,
        (f, t): (DVec2, f64),
        (im, ii, r): (f64, f64, f64),
        m: &Motion,
        (v, w, acc, ang): (&mut DVec2, &mut f64, &mut DVec2, &mut f64),
    ) {
        // Drag acts on the velocities of the force evaluation.
        let a = f * im - self.drag * m.vel - self.gravity;
        let alpha = t * r * ii - self.spin_drag * m.spin;
        *acc = a;
        *ang = alpha;
        if self.kick {
            *v = m.half_v + a * self.h;
            *w = m.half_w + alpha * self.h;
        }
    }

    /// [`Kick::apply`] for grains g0.. of a block, whose forces are firsts + seconds (their
    /// listed forces already added to the seconds), which it leaves zero; with `CHECK`, not
    /// for those `skip` marks.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn block<const CHECK: bool>(
        &self,
        g0: usize,
        firsts: &mut [(DVec2, f64)],
        second: &mut [(DVec2, f64)],
        skip: &[bool],
        vel: &mut [DVec2],
        spin: &mut [f64],
        accel: &mut [DVec2],
        angular: &mut [f64],
    ) {
        // Every slice cut to the same length, so that the loop needs no bounds checks.
        let n = firsts.len();
        let (second, skip) = (&mut second[..n], &skip[g0..g0 + n]);
        let (vel, spin, accel, angular) = (
            &mut vel[..n],
            &mut spin[..n],
            &mut accel[..n],
            &mut angular[..n],
        );
        let (im, ii) = (&self.inv_mass[g0..g0 + n], &self.inv_inertia[g0..g0 + n]);
        let (r, motion) = (&self.radius[g0..g0 + n], &self.motion[g0..g0 + n]);
        for k in 0..n {
            if CHECK && skip[k] {
                continue;
            }
            // Left zero for the next evaluation.
            let (f, t) = std::mem::take(&mut firsts[k]);
            let (sf, st) = std::mem::take(&mut second[k]);
            self.grain(
                (f + sf, t + st),
                (im[k], ii[k], r[k]),
                &motion[k],
                (&mut vel[k], &mut spin[k], &mut accel[k], &mut angular[k]),
            );
        }
    }
}

/// A contiguous chunk of blocks, run in block order on one thread, with its grains' slices
/// (grains g0.. of blocks b0..).
struct ChunkTask<'a> {
    b0: usize,
    g0: usize,
    pairs: &'a mut [Pair],
    batches: &'a mut [Batch],
    foreign: &'a mut [Vec<Listed>],
    /// Per block: the grains of it on which earlier blocks of the chunk listed forces.
    pending: &'a mut [Vec<u32>],
    /// The forces its blocks list on deferred grains, with the source block, in block and
    /// pair order (empty on entry).
    deferred_out: &'a mut Vec<(u32, Listed)>,
    firsts: &'a mut [(DVec2, f64)],
    second: &'a mut [(DVec2, f64)],
    listed: &'a mut [(DVec2, f64)],
    partial: &'a mut [(DVec2, f64)],
    vel: &'a mut [DVec2],
    spin: &'a mut [f64],
    accel: &'a mut [DVec2],
    angular: &'a mut [f64],
}

impl ChunkTask<'_> {
    /// Runs the chunk's blocks in order; after each, sums the forces it lists on grains of
    /// this chunk that no other chunk lists forces on, and finishes its own such grains.
    /// Returns the blocks' sums in block order.
    fn run(
        self,
        kernel: &Kernel,
        kick: &Kick,
        first: &[u32],
        (deferred, has_deferred): (&[bool], &[bool]),
        n_free: usize,
    ) -> Vec<StepSums> {
        let g0 = self.g0;
        let mut pairs = self.pairs;
        let mut out = Vec::with_capacity(self.batches.len());
        for (k, (batch, foreign)) in self
            .batches
            .iter_mut()
            .zip(self.foreign.iter_mut())
            .enumerate()
        {
            let bg0 = (self.b0 + k) * BLOCK;
            let bg1 = (bg0 + BLOCK).min(n_free);
            let np = (first[bg1] - first[bg0]) as usize;
            let (p, rest) = std::mem::take(&mut pairs).split_at_mut(np);
            pairs = rest;
            let (l0, l1) = (bg0 - g0, bg1 - g0);
            foreign.clear();
            let sums = BlockTask {
                g0: bg0,
                pairs: p,
                batch,
                firsts: &mut self.firsts[l0..l1],
                second: &mut self.second[l0..l1],
                foreign,
            }
            .run(kernel, n_free);
            out.push(sums);
            // Its listed forces on this chunk's own (not deferred) grains, as the deferred
            // ones are summed at the end: per grain in pair order, then into `listed`.
            for &(j, on_i, f_t) in foreign.iter() {
                let g = j as usize;
                if !deferred[g] {
                    let e = &mut self.partial[g - g0];
                    e.0 -= on_i;
                    e.1 += f_t;
                } else {
                    self.deferred_out
                        .push(((self.b0 + k) as u32, (j, on_i, f_t)));
                }
            }
            for &(j, _, _) in foreign.iter() {
                let g = j as usize;
                if !deferred[g] {
                    let (pf, pt) = std::mem::take(&mut self.partial[g - g0]);
                    let e = &mut self.listed[g - g0];
                    e.0 += pf;
                    e.1 += pt;
                    self.pending[g / BLOCK - self.b0].push(j);
                }
            }
            // Every block that lists a force on this block's own grains has run: their
            // listed forces join their seconds (a grain listed twice adds a zero the second
            // time), and they are finished.
            for j in self.pending[k].drain(..) {
                let l = j as usize - g0;
                let (lf, lt) = std::mem::take(&mut self.listed[l]);
                let e = &mut self.second[l];
                e.0 += lf;
                e.1 += lt;
            }
            let (f, sc) = (&mut self.firsts[l0..l1], &mut self.second[l0..l1]);
            let (v, w) = (&mut self.vel[l0..l1], &mut self.spin[l0..l1]);
            let (a, al) = (&mut self.accel[l0..l1], &mut self.angular[l0..l1]);
            if has_deferred[self.b0 + k] {
                kick.block::<true>(bg0, f, sc, deferred, v, w, a, al);
            } else {
                kick.block::<false>(bg0, f, sc, deferred, v, w, a, al);
            }
        }
        out
    }
}

/// One block of the force loop: its first grains g0.., their pairs, and its output slices.
struct BlockTask<'a> {
    g0: usize,
    pairs: &'a mut [Pair],
    /// The block's buffer for the batched law.
    batch: &'a mut Batch,
    /// Force and tangential force on the block's grains as first grains [mg] (zero on entry).
    firsts: &'a mut [(DVec2, f64)],
    /// Force and tangential force on the block's grains as second grains of its own pairs
    /// (zero on entry).
    second: &'a mut [(DVec2, f64)],
    /// The forces it lists on grains of later blocks, in pair order (empty on entry).
    foreign: &'a mut Vec<Listed>,
}

impl BlockTask<'_> {
    /// Runs the block's pairs in list order. Each touching pair adds its force to its first
    /// grain's entry in `firsts`, which starts at zero, so a grain's firsts are summed in
    /// pair order as a register sum over its pairs would be, without a loop per grain.
    ///
    /// With AVX2 the touching pairs are gathered into a [`Batch`] and the law runs over 4 of
    /// them at a time ([`law4`]); the forces are then added pair by pair in pair order, so
    /// every sum is the scalar loop's, bit for bit.
    fn run(self, kernel: &Kernel, n_free: usize) -> StepSums {
        // `firsts` and `second` are zero on entry: the kick that read them left them so.
        let mut s = StepSums::default();
        let mut acc = Sums {
            g0: self.g0,
            n_free,
            firsts: self.firsts,
            second: self.second,
            foreign: self.foreign,
            s: &mut s,
        };
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        if !kernel.scalar {
            run_batched(kernel, self.pairs, self.batch, &mut acc);
        } else {
            run_scalar(kernel, self.pairs, &mut acc);
        }
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        {
            let _ = self.batch;
            run_scalar(kernel, self.pairs, &mut acc);
        }
        // The law counted the unloaded contacts in `loaded`.
        s.loaded = s.contacts - s.loaded;
        s
    }
}

/// The running sums of one block: its force slices, its listed forces and its [`StepSums`].
struct Sums<'a> {
    g0: usize,
    n_free: usize,
    firsts: &'a mut [(DVec2, f64)],
    second: &'a mut [(DVec2, f64)],
    foreign: &'a mut Vec<Listed>,
    s: &'a mut StepSums,
}

impl Sums<'_> {
    /// Adds the force on i [mg] and the tangential force [mg] of touching pair (i, j) to
    /// i's firsts and to j's seconds, foreign list or the plate force.
    #[inline(always)]
    fn add(&mut self, i: u32, j: u32, on_i: DVec2, f_t: f64, kernel: &Kernel) {
        let g0 = self.g0;
        let e = &mut self.firsts[i as usize - g0];
        e.0 += on_i;
        e.1 += f_t;
        let j = j as usize;
        // j > i >= g0, so the wrapped difference is below the block's length exactly when j
        // is in this block.
        if let Some(e) = self.second.get_mut(j.wrapping_sub(g0)) {
            e.0 -= on_i;
            e.1 += f_t;
        } else if j < self.n_free {
            self.foreign.push((j as u32, on_i, f_t));
        } else if kernel.kind[j] == Kind::Plate {
            // The plate force F sums the plate pairs in pair order.
            self.s.plate_force += on_i.y;
        }
    }
}

/// The block's pairs in list order, the law one pair at a time ([`Kernel::contact`]).
fn run_scalar(kernel: &Kernel, pairs: &mut [Pair], acc: &mut Sums) {
    for pair in pairs.iter_mut() {
        if let Some((on_i, f_t)) = kernel.contact(pair, acc.s) {
            acc.add(pair.i, pair.j, on_i, f_t, kernel);
        }
    }
}

/// Touching pairs gathered before the batched law runs over them [-].
const BATCH: usize = 64;
// `run_batched` masks batch positions with BATCH - 1.
const _: () = assert!(BATCH.is_power_of_two() && BATCH.is_multiple_of(4));

/// One block's buffer for the batched law: the touching pairs in pair order, with what the
/// squared-distance test already read or computed for them.
#[derive(Clone, Debug)]
struct Batch {
    /// Separation pos[j] - pos[i] + offset [d].
    d: [DVec2; BATCH],
    /// Index of the pair in the block's pairs.
    idx: [u32; BATCH],
}

impl Default for Batch {
    fn default() -> Self {
        Batch {
            d: [DVec2::ZERO; BATCH],
            idx: [0; BATCH],
        }
    }
}

/// The block's pairs in list order with the law batched: the squared-distance test per pair,
/// touching pairs collected into `batch`, and [`flush`] whenever it is full, before an opened
/// contact adds its released energy (so that `dissipated_tangential` keeps pair order), and
/// at the end.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
fn run_batched(kernel: &Kernel, pairs: &mut [Pair], batch: &mut Batch, acc: &mut Sums) {
    let law = &kernel.law;
    let mut n = 0;
    for k in 0..pairs.len() {
        let pair = &pairs[k];
        let (i, j) = (pair.i as usize, pair.j as usize);
        debug_assert!(i < kernel.pos.len() && j < kernel.pos.len());
        // SAFETY: a PairList only holds indices of existing grains (i, j < grains.len(), as
        // built from the grains), and `Kernel::new` asserts that `pos` has grains.len()
        // entries.
        let (pi, pj) = unsafe { (*kernel.pos.get_unchecked(i), *kernel.pos.get_unchecked(j)) };
        let d = pair.separation(pi, pj);
        let xi = pair.stretch;
        // Both tests in one compare, so that the compiler cannot split the rare branch below
        // into two data-dependent ones. NGE_UQ(a, b) is !(a >= b): bit 0 is
        // !(d2 >= reach2), touching, as the scalar law tests it (a NaN distance goes to the
        // law); bit 1 is !(0 >= |xi|), xi != 0 (true for a NaN, as `xi != 0.0`).
        // SAFETY: SSE2 is part of x86_64.
        let tests = unsafe {
            use std::arch::x86_64::*;
            _mm_movemask_pd(_mm_cmp_pd::<_CMP_NGE_UQ>(
                _mm_set_pd(0.0, d.length_squared()),
                _mm_set_pd(xi.abs(), pair.reach2),
            ))
        };
        // Every pair is written to slot n and only a touching one advances n: no branch on
        // the distance test, which a flowing packing makes hard to predict. n < BATCH here;
        // the mask only spares the bounds checks.
        let e = n & (BATCH - 1);
        batch.d[e] = d;
        batch.idx[e] = k as u32;
        // SAFETY: j < motion.len() (as for `pos` above); a prefetch never faults and
        // changes nothing but the cache; SSE is part of x86_64.
        unsafe {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            _mm_prefetch::<_MM_HINT_T0>(kernel.motion.as_ptr().add(j) as *const i8);
        }
        n += (tests & 1) as usize;
        // One rarely taken branch for the rare event: a contact that opened (apart, with a
        // stretch left from the last step).
        if tests == 2 {
            flush(kernel, pairs, batch, n, acc);
            n = 0;
            // The contact opened: its tangential spring energy is released (lost).
            acc.s.dissipated_tangential += 0.5 * law.k_t * xi * xi;
            pairs[k].stretch = 0.0;
        }
        if n == BATCH {
            flush(kernel, pairs, batch, n, acc);
            n = 0;
        }
    }
    flush(kernel, pairs, batch, n, acc);
}

/// Runs the law over the first `n` pairs of `batch` 4 at a time, the last group padded with
/// copies of the last pair (whose results are dropped), and adds the results in batch order.
///
/// Not inlined: it runs once per [`BATCH`] contacts, and inlined at its three call sites it
/// would crowd the registers of the pair loop.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(never)]
fn flush(kernel: &Kernel, pairs: &mut [Pair], batch: &mut Batch, n: usize, acc: &mut Sums) {
    if n == 0 {
        return;
    }
    let padded = n.next_multiple_of(4);
    let last = n - 1;
    for e in n..padded {
        (batch.d[e], batch.idx[e]) = (batch.d[last], batch.idx[last]);
    }
    acc.s.contacts += n;
    // Dissipation sums, (normal, tangential) side by side; each lane adds its pair's terms.
    let mut dd = [acc.s.dissipated_normal, acc.s.dissipated_tangential];
    // A local copy of the references, which the compiler keeps in registers (through `acc`
    // they would be reloaded after every store of a force).
    let mut local = Sums {
        g0: acc.g0,
        n_free: acc.n_free,
        firsts: &mut *acc.firsts,
        second: &mut *acc.second,
        foreign: &mut *acc.foreign,
        s: &mut *acc.s,
    };
    // Full groups first (all 4 lanes used, which the compiler then knows), the padded one
    // last.
    let full = n - n % 4;
    for g in (0..full).step_by(4) {
        // SAFETY: g + 4 <= full <= BATCH; every batch entry below n was pushed by
        // `run_batched` for a pair of `pairs`, with that pair's grains; AVX2 is enabled at
        // compile time (this function only exists under cfg(target_feature = "avx2")).
        unsafe { law4(kernel, pairs, batch, g, 4, &mut local, &mut dd) };
    }
    if full < n {
        // SAFETY: as above, with full + 4 = padded <= BATCH and the entries from n to padded
        // copies of entry n - 1.
        unsafe { law4(kernel, pairs, batch, full, n - full, &mut local, &mut dd) };
    }
    [acc.s.dissipated_normal, acc.s.dissipated_tangential] = dd;
}

/// The contact law of [`Kernel::contact`] on the 4 touching pairs at batch slots g..g + 4,
/// one per AVX2 lane, with the scalar code's operations in its order (no fused multiply-add;
/// min, max and the clamps as the compare-and-selects the scalar code means), so that each
/// lane's results are the scalar law's bit for bit; then, lane by lane for the first `valid`
/// lanes (pair order), the new stretch and every sum as [`Kernel::contact`] and
/// [`Sums::add`] make them.
///
/// # Safety
/// g + 4 <= BATCH, and the batch slots g..g + 4 hold a pair index of `pairs` with that pair's
/// grains i, j, which are below the length of `kernel.pos` and `kernel.motion` (as for
/// [`Kernel::contact`]). The AVX/AVX2 intrinsics called here without a block of their own
/// need only the target feature, which the cfg gate guarantees at compile time.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
unsafe fn law4(
    kernel: &Kernel,
    pairs: &mut [Pair],
    batch: &Batch,
    g: usize,
    valid: usize,
    acc: &mut Sums,
    dd: &mut [f64; 2],
) {
    use std::arch::x86_64::*;
    use std::mem::offset_of;

    /// (a_l, b_l) for lanes l = 0..4 -> (a_0..a_3, b_0..b_3).
    ///
    /// # Safety
    /// Needs AVX, enabled at compile time (see `law4`).
    #[inline(always)]
    unsafe fn columns2(x: [__m128d; 4]) -> (__m256d, __m256d) {
        let lo = _mm256_set_m128d(x[2], x[0]);
        let hi = _mm256_set_m128d(x[3], x[1]);
        (_mm256_unpacklo_pd(lo, hi), _mm256_unpackhi_pd(lo, hi))
    }
    /// (a_0..a_3, b_0..b_3) -> (a_l, b_l) for lanes l = 0..4 (the inverse of `columns2`).
    ///
    /// # Safety
    /// Needs AVX, enabled at compile time (see `law4`).
    #[inline(always)]
    unsafe fn rows2(a: __m256d, b: __m256d) -> [__m128d; 4] {
        let (lo, hi) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
        [
            _mm256_castpd256_pd128(lo),
            _mm256_castpd256_pd128(hi),
            _mm256_extractf128_pd(lo, 1),
            _mm256_extractf128_pd(hi, 1),
        ]
    }
    /// (a_l, b_l, c_l, d_l) for lanes l = 0..4 -> the four columns.
    ///
    /// # Safety
    /// Needs AVX, enabled at compile time (see `law4`).
    #[inline(always)]
    unsafe fn columns4(r: [__m256d; 4]) -> [__m256d; 4] {
        let t0 = _mm256_unpacklo_pd(r[0], r[1]);
        let t1 = _mm256_unpackhi_pd(r[0], r[1]);
        let t2 = _mm256_unpacklo_pd(r[2], r[3]);
        let t3 = _mm256_unpackhi_pd(r[2], r[3]);
        [
            _mm256_permute2f128_pd(t0, t2, 0x20),
            _mm256_permute2f128_pd(t1, t3, 0x20),
            _mm256_permute2f128_pd(t0, t2, 0x31),
            _mm256_permute2f128_pd(t1, t3, 0x31),
        ]
    }

    const HALF_W: usize = offset_of!(Motion, half_w) / 8;
    const STRETCH: usize = offset_of!(Pair, stretch);
    const MOTION: usize = std::mem::size_of::<Motion>() / 8;
    const _: () = assert!(offset_of!(Motion, radius) == offset_of!(Motion, half_w) + 8);
    const _: () = assert!(offset_of!(Motion, half_v) == offset_of!(Motion, vel) + 16);
    const _: () = assert!(offset_of!(Motion, vel) == 0);
    const _: () = assert!(offset_of!(Pair, gamma_n) == offset_of!(Pair, stretch) + 8);
    let motion = kernel.motion.as_ptr() as *const f64;
    let base = pairs.as_mut_ptr();
    let mut rel = [_mm256_setzero_pd(); 4];
    let mut own = [_mm_setzero_pd(); 4];
    let mut other = [_mm_setzero_pd(); 4];
    let mut hist = [_mm_setzero_pd(); 4];
    let mut sep = [_mm_setzero_pd(); 4];
    let mut pair = [base; 4];
    let mut ij = [(0u32, 0u32); 4];
    for l in 0..4 {
        let e = g + l;
        // SAFETY (the function's contract): slot e exists, its pair index is in `pairs` and
        // its i, j index `motion`; Motion is repr(C) with vel, half_v (4 f64) at offset 0
        // and half_w, radius adjacent, and Pair has gamma_n right after stretch (asserted
        // above); the pointers derive from the slices' own pointers.
        unsafe {
            pair[l] = base.add(*batch.idx.get_unchecked(e) as usize);
            let (i, j) = ((*pair[l]).i, (*pair[l]).j);
            ij[l] = (i, j);
            sep[l] = _mm_loadu_pd(batch.d.as_ptr().add(e) as *const f64);
            // (vel, half_v) of i minus those of j.
            let mi = motion.add(MOTION * i as usize);
            let mj = motion.add(MOTION * j as usize);
            rel[l] = _mm256_sub_pd(_mm256_loadu_pd(mi), _mm256_loadu_pd(mj));
            own[l] = _mm_loadu_pd(mi.add(HALF_W));
            other[l] = _mm_loadu_pd(mj.add(HALF_W));
            hist[l] = _mm_loadu_pd((pair[l] as *const u8).add(STRETCH) as *const f64);
        }
    }
    // SAFETY: g + 4 <= BATCH (the function's contract).
    let (dx, dy) = columns2(sep);
    let [dvx, dvy, dhx, dhy] = columns4(rel);
    let (hwi, ri) = columns2(own);
    let (hwj, rj) = columns2(other);
    let (xi, gamma) = columns2(hist);

    let law = &kernel.law;
    let sign = _mm256_set1_pd(-0.0);
    let zero = _mm256_setzero_pd();
    let k_n = _mm256_set1_pd(law.k_n);
    let dt = _mm256_set1_pd(kernel.dt);
    let dist2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
    let dist = _mm256_sqrt_pd(dist2);
    let inv = _mm256_div_pd(_mm256_set1_pd(1.0), dist);
    let (nx, ny) = (_mm256_mul_pd(dx, inv), _mm256_mul_pd(dy, inv));
    let overlap = _mm256_sub_pd(_mm256_add_pd(ri, rj), dist);
    // t = (-n.y, n.x)
    let (tx, ty) = (_mm256_xor_pd(ny, sign), nx);
    let approach = _mm256_add_pd(_mm256_mul_pd(dvx, nx), _mm256_mul_pd(dvy, ny));
    let slip = _mm256_add_pd(_mm256_mul_pd(dhx, tx), _mm256_mul_pd(dhy, ty));
    let slip = _mm256_add_pd(slip, _mm256_mul_pd(hwi, ri));
    let slip = _mm256_add_pd(slip, _mm256_mul_pd(hwj, rj));
    // normal_force: max(k_n delta + gamma_n delta_dot, 0); MAXPD(x, 0) = x > 0 ? x : 0 (0 for
    // a NaN, as f64::max).
    let spring = _mm256_mul_pd(k_n, overlap);
    let f_n = _mm256_max_pd(_mm256_add_pd(spring, _mm256_mul_pd(gamma, approach)), zero);
    // tangential_force. MAXPD(a, b) = a > b ? a : b is `if s < -cap { s = -cap }`, and
    // MINPD(a, b) = a < b ? a : b is `if s > cap { s = cap }`, exact for signed zeros and NaN.
    let trial = _mm256_add_pd(xi, _mm256_mul_pd(slip, dt));
    let cap = _mm256_mul_pd(_mm256_set1_pd(law.mu_over_k_t), f_n);
    let stretch = _mm256_max_pd(_mm256_xor_pd(cap, sign), trial);
    let stretch = _mm256_min_pd(cap, stretch);
    let slid = _mm256_mul_pd(
        _mm256_mul_pd(_mm256_set1_pd(0.5 * law.k_t), _mm256_add_pd(xi, stretch)),
        _mm256_sub_pd(trial, stretch),
    );
    let f_t = _mm256_mul_pd(_mm256_set1_pd(-law.k_t), stretch);
    // on_i = -f_n n + f_t t
    let neg_fn = _mm256_xor_pd(f_n, sign);
    let on_x = _mm256_add_pd(_mm256_mul_pd(neg_fn, nx), _mm256_mul_pd(f_t, tx));
    let on_y = _mm256_add_pd(_mm256_mul_pd(neg_fn, ny), _mm256_mul_pd(f_t, ty));
    let damped = _mm256_mul_pd(_mm256_mul_pd(_mm256_sub_pd(f_n, spring), approach), dt);

    let lanes = if valid >= 4 { 0xf } else { (1i32 << valid) - 1 };
    let s = &mut acc.s;
    let unloaded = _mm256_movemask_pd(_mm256_cmp_pd(f_n, zero, _CMP_LE_OQ)) & lanes;
    s.loaded += unloaded.count_ones() as usize;
    // Largest overlap over the smaller diameter 2 min(R_i, R_j) (as `if rj < ri { rj } else
    // { ri }`): while no lane passes the scalar test against the running maximum, the
    // sequential updates would change nothing; otherwise they run lane by lane.
    let d_min = _mm256_mul_pd(_mm256_set1_pd(2.0), _mm256_min_pd(rj, ri));
    let above = _mm256_cmp_pd(
        overlap,
        _mm256_mul_pd(_mm256_set1_pd(s.max_overlap), d_min),
        _CMP_GT_OQ,
    );
    if _mm256_movemask_pd(above) & lanes != 0 {
        let (mut ov, mut dm) = ([0.0; 4], [0.0; 4]);
        // SAFETY: 4 f64 each, into arrays of 4.
        unsafe {
            _mm256_storeu_pd(ov.as_mut_ptr(), overlap);
            _mm256_storeu_pd(dm.as_mut_ptr(), d_min);
        }
        for l in 0..valid.min(4) {
            if ov[l] > s.max_overlap * dm[l] {
                s.max_overlap = ov[l] / dm[l];
            }
        }
    }
    // SAFETY (here and for the store at the end): two f64 from and to an array of two.
    let mut sums = _mm_loadu_pd(dd.as_ptr());
    let energy = rows2(damped, slid);
    let force = rows2(on_x, on_y);
    let tangential = rows2(f_t, stretch);
    for l in 0..4 {
        if l >= valid {
            break;
        }
        sums = _mm_add_pd(sums, energy[l]);
        let (i, j) = ij[l];
        // SAFETY: pair[l] points to a pair of `pairs` (the function's contract); a DVec2 is
        // two f64 (repr(C)).
        let on_i = unsafe {
            _mm_storeh_pd(&mut (*pair[l]).stretch, tangential[l]);
            std::mem::transmute::<__m128d, DVec2>(force[l])
        };
        acc.add(i, j, on_i, _mm_cvtsd_f64(tangential[l]), kernel);
    }
    _mm_storeu_pd(dd.as_mut_ptr(), sums);
}

/// What the force loop reads of a grain besides its position, in one cache line: the
/// velocities of the force evaluation and the radius. The batched law loads `vel` and
/// `half_v` as four consecutive f64 and `half_w` with `radius` as two.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct Motion {
    /// Predicted velocity v~_{n+1} [sqrt(g d)] (dashpots and drag).
    vel: DVec2,
    /// Half-step velocity v_{n+1/2} [sqrt(g d)] (tangential stretch, second half kick).
    half_v: DVec2,
    /// Half-step spin omega_{n+1/2} [sqrt(g/d)].
    half_w: f64,
    /// Radius [d]; next to `half_w`, so that the batched law loads both with one load.
    radius: f64,
    /// Predicted spin omega~_{n+1} [sqrt(g/d)] (spin drag).
    spin: f64,
}

/// What the contact law reads: grain state, law and step.
struct Kernel<'a> {
    pos: &'a [DVec2],
    kind: &'a [Kind],
    motion: &'a [Motion],
    law: ContactLaw,
    dt: f64,
    /// Run the law one pair at a time even where the batched law exists.
    scalar: bool,
}

impl Kernel<'_> {
    /// The contact law on one listed pair: detection, normal and tangential forces, history.
    ///
    /// Returns the force on grain i and the tangential force when the grains overlap. The
    /// dashpot uses the predicted velocities at the new time (`vel`); the tangential stretch
    /// accumulates the relative tangential displacement over the step, i.e. the half-step
    /// velocities (`half_v`, `half_w`) times dt, as positions do.
    ///
    /// A pair that does not touch costs a squared distance against the pair's stored
    /// (R_i + R_j)^2 and a look at its stretch; only touching pairs read j's velocities.
    #[inline(always)]
    fn contact(&self, pair: &mut Pair, s: &mut StepSums) -> Option<(DVec2, f64)> {
        let (i, j) = (pair.i as usize, pair.j as usize);
        debug_assert!(i < self.pos.len() && j < self.pos.len());
        // SAFETY: a PairList only holds indices of existing grains (i, j < grains.len(), as
        // built from the grains), and `Kernel::new` asserts that every array read here has
        // grains.len() entries.
        let (pi, pj) = unsafe { (*self.pos.get_unchecked(i), *self.pos.get_unchecked(j)) };
        let d = pair.separation(pi, pj);
        let dist2 = d.length_squared();
        let law = &self.law;
        if dist2 >= pair.reach2 {
            if pair.stretch != 0.0 {
                // The contact opened: its tangential spring energy is released (lost).
                s.dissipated_tangential += 0.5 * law.k_t * pair.stretch * pair.stretch;
                pair.stretch = 0.0;
            }
            return None;
        }
        // SAFETY: as above.
        let (a, b) = unsafe { (self.motion.get_unchecked(i), self.motion.get_unchecked(j)) };
        let (vj, hvj, hwj, rj) = (b.vel, b.half_v, b.half_w, b.radius);
        let dist = dist2.sqrt();
        let n = d * (1.0 / dist);
        let overlap = (a.radius + rj) - dist;
        let t = DVec2::new(-n.y, n.x);
        let approach = (a.vel - vj).dot(n);
        let slip = (a.half_v - hvj).dot(t) + a.half_w * a.radius + hwj * rj;
        let f_n = normal_force(law.k_n, pair.gamma_n, overlap, approach);
        let (f_t, stretch, slid) =
            tangential_force(law.k_t, law.mu_over_k_t, f_n, pair.stretch, slip, self.dt);
        pair.stretch = stretch;
        let on_i = -f_n * n + f_t * t;
        s.contacts += 1;
        if f_n <= 0.0 {
            // Counted the other way round (loaded = contacts - unloaded at the block's end):
            // one increment per contact instead of two.
            s.loaded += 1;
        }
        // Dashpot power (f_n - k delta) delta_dot: gamma delta_dot^2 unclipped, and the spring
        // energy dropped by the clip otherwise; both are >= 0.
        s.dissipated_normal += (f_n - law.k_n * overlap) * approach * self.dt;
        s.dissipated_tangential += slid;
        // Overlap relative to the smaller diameter; the division only when it is a new maximum.
        // 2 min(R_i, R_j), as f64::min but for its NaN handling.
        let d_min = 2.0 * if rj < a.radius { rj } else { a.radius };
        if overlap > s.max_overlap * d_min {
            s.max_overlap = overlap / d_min;
        }
        Some((on_i, f_t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 3,000 free grains (3 blocks), jittered lattice, slightly overlapping, over a floor and
    /// a plate row, with random velocities of up to 2 sqrt(g d): contacts open, close, slide
    /// and cross the periodic boundaries.
    fn jostled_system() -> System {
        let mut seed = 12345u64;
        let mut rand = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (nx, ny) = (60, 50);
        let mut free = Vec::new();
        for y in 0..ny {
            for x in 0..nx {
                let p = DVec2::new(x as f64 + 0.1 * rand(), 1.0 + y as f64 + 0.1 * rand());
                free.push((p, 0.45 + 0.1 * rand()));
            }
        }
        let mut fixed = Vec::new();
        for x in 0..nx {
            fixed.push((DVec2::new(x as f64, 0.0), 0.5, Kind::Floor));
            fixed.push((DVec2::new(x as f64, ny as f64 + 0.9), 0.5, Kind::Plate));
        }
        let mut grains = Grains::new(&free, &fixed);
        for v in grains.vel.iter_mut().take(grains.n_free) {
            *v = DVec2::new(rand() - 0.5, rand() - 0.5) * 4.0;
        }
        let domain = Domain {
            width: nx as f64,
            height: None,
        };
        let law = ContactLaw::new(2.0e4, 0.5, 0.5);
        let dt = 0.05 * (1.0 / law.k_n).sqrt();
        System::new(grains, domain, law, dt, 1.0)
    }

    /// Plate state of step `step` of the jostling tests: rising at 1e-4 d per step.
    fn rising(step: usize, dt: f64) -> PlateState {
        PlateState {
            displacement: 1e-4 * step as f64,
            velocity: 1e-4 / dt,
        }
    }

    /// Every bit of the state: positions, velocities, spins, stretches and the ledger.
    fn bits(s: &System) -> Vec<u64> {
        let g = &s.grains;
        let mut b: Vec<u64> = Vec::new();
        for k in 0..g.len() {
            b.extend([g.pos[k].x, g.pos[k].y, g.vel[k].x, g.vel[k].y, g.spin[k]].map(f64::to_bits));
        }
        b.extend(s.pairs.pairs.iter().map(|p| p.stretch.to_bits()));
        b.extend(
            [
                s.ledger.dissipated_normal,
                s.ledger.dissipated_tangential,
                s.ledger.work_plate,
            ]
            .map(f64::to_bits),
        );
        b
    }

    /// The batched law and the one-pair-at-a-time law give bit-identical states and sums.
    #[test]
    fn batched_law_matches_scalar_law_bit_for_bit() {
        let mut batched = jostled_system();
        let dt = batched.dt;
        let mut scalar = batched.clone();
        scalar.scalar_law = true;
        scalar.forces();
        batched.forces();
        let mut contacts = 0;
        for step in 0..300 {
            batched.advance(rising(step, dt)).unwrap();
            scalar.advance(rising(step, dt)).unwrap();
            assert_eq!(batched.sums, scalar.sums, "step {step}");
            contacts += batched.sums.contacts;
        }
        assert!(contacts > 300 * 3000, "too few contacts: {contacts}");
        assert!(bits(&batched) == bits(&scalar), "states differ");
    }

    /// Cut into 1, 2 or 3 chunks of blocks (1, 2 or 3 threads), with grains finished inside
    /// their chunk or after every chunk has run, the force loop gives bit-identical states.
    #[test]
    fn chunked_force_loop_is_bit_identical_on_any_number_of_threads() {
        // Use the pool for this 3,000-grain system; results never depend on it.
        par::set_min_parallel_items(0);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let mut s = jostled_system();
                let dt = s.dt;
                let mut sums = Vec::new();
                for step in 0..200 {
                    s.advance(rising(step, dt)).unwrap();
                    sums.push(s.sums);
                }
                (bits(&s), sums, s.deferred.len())
            })
        };
        let (one, sums1, deferred1) = run(1);
        assert_eq!(deferred1, 0, "one chunk defers no grain");
        for threads in [2, 3] {
            let (b, sums, deferred) = run(threads);
            if cfg!(feature = "parallel") {
                // Grains near the chunk boundaries (a row of the lattice, 60 grains each)
                // are finished after the chunks.
                assert!(
                    deferred >= 60,
                    "{threads} threads: {deferred} deferred grains"
                );
            }
            assert_eq!(sums, sums1, "{threads} threads: step sums differ");
            assert!(b == one, "{threads} threads: states differ");
        }
    }
}
