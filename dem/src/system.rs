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
//! One idea, hence the length: one time step of the system (about 760 lines; the rest is
//! its tests); the force loop's inner machinery is in [`force_loop`], the drift's in [`drift`].

use glam::DVec2;

use crate::contact::{normal_force, ContactLaw};
use crate::error::DemError;
use crate::grains::{Grains, Kind};
use crate::health::{EnergyLedger, HealthLimits};
use crate::neighbours::{Domain, Pair, PairList};
use crate::par;

mod drift;
mod force_loop;
use drift::DriftIn;
use force_loop::{take, total, Batch, ChunkTask, ForceSum, Kernel, Kick, Listed, Motion};

/// Verlet skin [d]: pairs closer than this gap are listed (the LAMMPS reference uses 0.3 d).
pub const DEFAULT_SKIN: f64 = 0.3;

/// Chunks of blocks the per-step loops over `n_free` free grains are cut into: one per thread
/// when they run in parallel, at most one per block.
fn chunk_count(n_free: usize) -> usize {
    par::tasks(n_free).clamp(1, n_free.div_ceil(BLOCK).max(1))
}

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

    /// Cuts the blocks into `chunks` chunks and marks the free grains on which a block of
    /// another chunk lists a force; kept until the list is rebuilt or the number of chunks
    /// changes, and recut every [`REBALANCE_EVERY`] evaluations from the chunks' measured
    /// times. The cut changes which thread does what, never a result.
    fn cut_chunks(&mut self, chunks: usize) {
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
