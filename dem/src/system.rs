//! A system of grains and its time stepping: the force loop over the Verlet list and the
//! velocity-Verlet integrator (kick, drift, forces, kick).
//!
//! The force loop runs over fixed blocks of free grains and the pairs whose first grain they
//! hold (see [`System::forces`]). Each touching pair adds its force to its two grains in pair
//! order; forces on grains of later blocks are listed and summed block by block. Threads run
//! contiguous chunks of blocks and kick a block's grains right after it. The order of every
//! sum depends only on the pair list, and block sums (plate force, energies) are combined in
//! block order, so results are bit-identical on any pool.
//!
//! The force loop's inner machinery is in `force_loop`, the drift's in `drift`, the cut of
//! the blocks into chunks in `chunks`, the health checks in `check`, what one reads of a
//! system between steps in `observe`.

use glam::DVec2;

use crate::contact::ContactLaw;
use crate::error::DemError;
use crate::grains::{Grains, Kind};
use crate::health::{EnergyLedger, HealthLimits};
use crate::neighbours::{Domain, Pair, PairList};
use crate::par;

mod check;
mod chunks;
mod drift;
mod force_loop;
mod observe;
use chunks::chunk_count;
use drift::DriftIn;
use force_loop::{take, total, Batch, ChunkTask, ForceSum, Kernel, Kick, Listed, Motion};

/// Verlet skin [d]: pairs closer than this gap are listed (the LAMMPS reference uses 0.3 d).
pub const DEFAULT_SKIN: f64 = 0.3;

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
    firsts: Vec<ForceSum>,
    /// Force and tangential force received as the second grain of pairs of the grain's own
    /// block [mg]; zero outside [`System::forces`], as `firsts`.
    second: Vec<ForceSum>,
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
            firsts: vec![ForceSum::default(); n_free],
            second: vec![ForceSum::default(); n_free],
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
        if moved.is_none_or(|d2| d2 > reach * reach) || plate_moved > reach {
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

    /// The first half kick and the drift of the free grains, v_{n+1/2} = v_n + (dt/2) a_n and
    /// x_{n+1} = x_n + dt v_{n+1/2}, with the predicted velocities v~_{n+1} = v_{n+1/2} +
    /// (dt/2) a_n for the force loop; returns the largest squared displacement since the last
    /// list build [d^2], or `None` when there is no list yet.
    pub(crate) fn drift(&mut self) -> Option<f64> {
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
        let (n_blocks, chunks) = (n.div_ceil(BLOCK), chunk_count(n));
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
        let moved = par::on_each(
            tasks,
            n,
            move |(g0, pos, motion): (usize, &mut [DVec2], &mut [Motion])| {
                let g1 = g0 + pos.len();
                let input = DriftIn {
                    h,
                    dt,
                    accel: &accel[g0..g1],
                    angular: &angular[g0..g1],
                    vel: &vel[g0..g1],
                    spin: &spin[g0..g1],
                    built: fresh_list.then(|| &built[g0..g1]),
                };
                drift::drift(&input, pos, motion)
            },
        )
        .into_iter()
        .fold(0.0f64, f64::max);
        fresh_list.then_some(moved)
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
    pub(crate) fn forces(&mut self) {
        let n_free = self.grains.n_free;
        let chunks = chunk_count(n_free);
        self.cut_chunks(chunks);
        let bounds = &self.bounds;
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
        let mut sums = [&mut self.firsts[..n_free], &mut self.second[..n_free]];
        let mut parts = [&mut self.listed[..n_free], &mut self.partial[..n_free]];
        let mut vel: &mut [DVec2] = &mut vel_all[..n_free];
        let mut spin: &mut [f64] = &mut spin_all[..n_free];
        let mut accel: &mut [DVec2] = &mut self.accel[..n_free];
        let mut angular: &mut [f64] = &mut self.angular[..n_free];
        for c in 0..chunks {
            let (b0, b1) = (bounds[c], bounds[c + 1]);
            let (g0, g1) = (b0 * BLOCK, (b1 * BLOCK).min(n_free));
            let [f, sc] = sums.each_mut().map(|s| take(s, g1 - g0));
            let [l, pt] = parts.each_mut().map(|s| take(s, g1 - g0));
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
            let force = total(first.take(), second.take(), listed);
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
}

#[cfg(test)]
mod tests;
