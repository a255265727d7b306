//! The force loop's machinery: the chunks of blocks a thread runs, a block's pass over its
//! pairs, the batched (AVX2) and the scalar contact law, the force sums and the kick.
//!
//! [`super::System::forces`] cuts the work into [`ChunkTask`]s; everything here runs inside
//! one chunk. The order of every sum depends only on the pair list (see the parent module).
//!
//! The batched (AVX2) law is [`batched`]'s; the scalar law it must match bit for bit is
//! [`Kernel::contact`], here.

use glam::DVec2;

use super::{StepSums, BLOCK};
use crate::contact::{normal_force, tangential_force, ContactLaw};
use crate::grains::Kind;
use crate::neighbours::Pair;

mod batched;

pub(super) use batched::Batch;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
use batched::{run_batched, PREFETCH_ABOVE};

/// A force a block lists on a grain of a later block: (j, force on the pair's first grain
/// [mg], tangential force [mg]).
pub(super) type Listed = (u32, DVec2, f64);

/// A force sum on a free grain: force F [mg] and sum of the tangential forces [mg] (the torque
/// is R times it), padded to 32 bytes so that the batched law adds a contact's (F_x, F_y, f_t)
/// with one 4-wide add (the pad receives zeros).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub(super) struct ForceSum {
    /// Force [mg].
    pub(super) f: DVec2,
    /// Sum of the tangential forces [mg].
    pub(super) t: f64,
    /// Always zero.
    pad: f64,
}

impl ForceSum {
    /// The force and tangential sum, leaving the sum zero.
    #[inline(always)]
    pub(super) fn take(&mut self) -> (DVec2, f64) {
        let ForceSum { f, t, .. } = std::mem::take(self);
        (f, t)
    }
}

/// The first `n` items of `s`, which keeps the rest.
pub(super) fn take<'a, T>(s: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let (a, rest) = std::mem::take(s).split_at_mut(n);
    *s = rest;
    a
}

/// The force on a grain from its parts: firsts + (own block's seconds + listed) [mg], and
/// the tangential forces alike.
#[inline(always)]
pub(super) fn total(
    first: (DVec2, f64),
    second: (DVec2, f64),
    listed: (DVec2, f64),
) -> (DVec2, f64) {
    let (sf, st) = (second.0 + listed.0, second.1 + listed.1);
    // IEEE addition commutes exactly.
    (first.0 + sf, first.1 + st)
}

/// What turns a free grain's force into its accelerations and second half kick.
pub(super) struct Kick<'a> {
    /// dt / 2 [t_g].
    pub(super) h: f64,
    /// Whether stepping has begun (the initial evaluation sets accelerations only).
    pub(super) kick: bool,
    /// (0, g) [g].
    pub(super) gravity: DVec2,
    /// Linear drag rate [1/t_g].
    pub(super) drag: f64,
    /// Spin drag rate [1/t_g].
    pub(super) spin_drag: f64,
    pub(super) inv_mass: &'a [f64],
    pub(super) inv_inertia: &'a [f64],
    pub(super) radius: &'a [f64],
    pub(super) motion: &'a [Motion],
}

impl Kick<'_> {
    /// a = F/m - drag v~ - g y, alpha = R sum f_t / I - spin_drag omega~, and, once stepping
    /// has begun, v_{n+1} = v_{n+1/2} + (dt/2) a and omega_{n+1} = omega_{n+1/2} + (dt/2)
    /// alpha, for free grain g with force and tangential force `force` [mg].
    #[inline(always)]
    pub(super) fn apply(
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
        force: (DVec2, f64),
        props: (f64, f64, f64),
        m: &Motion,
        out: (&mut DVec2, &mut f64, &mut DVec2, &mut f64),
    ) {
        if self.kick {
            self.grain_as::<true>(force, props, m, out);
        } else {
            self.grain_as::<false>(force, props, m, out);
        }
    }

    /// [`Kick::grain`] with `self.kick` known at compile time.
    #[inline(always)]
    fn grain_as<const KICK: bool>(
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
        if KICK {
            *v = m.half_v + a * self.h;
            *w = m.half_w + alpha * self.h;
        }
    }

    /// [`Kick::apply`] for grains g0.. of a block, whose forces are firsts + seconds (their
    /// listed forces already added to the seconds), which it leaves zero; with `CHECK`, not
    /// for those `skip` marks.
    ///
    /// Not inlined: on its own the loop keeps its slices and constants in registers (inlined
    /// into the chunk's loop it reloaded them from the stack for every grain); it runs once
    /// per block.
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    fn block<const CHECK: bool>(
        &self,
        g0: usize,
        firsts: &mut [ForceSum],
        second: &mut [ForceSum],
        skip: &[bool],
        vel: &mut [DVec2],
        spin: &mut [f64],
        accel: &mut [DVec2],
        angular: &mut [f64],
    ) {
        if self.kick {
            self.block_as::<CHECK, true>(g0, firsts, second, skip, vel, spin, accel, angular);
        } else {
            self.block_as::<CHECK, false>(g0, firsts, second, skip, vel, spin, accel, angular);
        }
    }

    /// [`Kick::block`] with `self.kick` known at compile time.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn block_as<const CHECK: bool, const KICK: bool>(
        &self,
        g0: usize,
        firsts: &mut [ForceSum],
        second: &mut [ForceSum],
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
            let (f, t) = firsts[k].take();
            let (sf, st) = second[k].take();
            self.grain_as::<KICK>(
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
pub(super) struct ChunkTask<'a> {
    pub(super) b0: usize,
    pub(super) g0: usize,
    pub(super) pairs: &'a mut [Pair],
    pub(super) batches: &'a mut [Batch],
    pub(super) foreign: &'a mut [Vec<Listed>],
    /// Per block: the grains of it on which earlier blocks of the chunk listed forces.
    pub(super) pending: &'a mut [Vec<u32>],
    /// The forces its blocks list on deferred grains, with the source block, in block and
    /// pair order (empty on entry).
    pub(super) deferred_out: &'a mut Vec<(u32, Listed)>,
    pub(super) firsts: &'a mut [ForceSum],
    pub(super) second: &'a mut [ForceSum],
    pub(super) listed: &'a mut [(DVec2, f64)],
    pub(super) partial: &'a mut [(DVec2, f64)],
    pub(super) vel: &'a mut [DVec2],
    pub(super) spin: &'a mut [f64],
    pub(super) accel: &'a mut [DVec2],
    pub(super) angular: &'a mut [f64],
}

impl ChunkTask<'_> {
    /// Runs the chunk's blocks in order; after each, sums the forces it lists on grains of
    /// this chunk that no other chunk lists forces on, and finishes its own such grains.
    /// Returns the blocks' sums in block order.
    pub(super) fn run(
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
                e.f += lf;
                e.t += lt;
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
    firsts: &'a mut [ForceSum],
    /// Force and tangential force on the block's grains as second grains of its own pairs
    /// (zero on entry).
    second: &'a mut [ForceSum],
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
            if kernel.motion.len() > PREFETCH_ABOVE {
                run_batched::<true>(kernel, self.pairs, self.batch, &mut acc);
            } else {
                run_batched::<false>(kernel, self.pairs, self.batch, &mut acc);
            }
        } else {
            run_scalar(kernel, self.pairs, &mut acc);
        }
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        {
            // Without AVX2 the law always runs one pair at a time.
            let _ = (self.batch, kernel.scalar);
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
    firsts: &'a mut [ForceSum],
    second: &'a mut [ForceSum],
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
        e.f += on_i;
        e.t += f_t;
        let j = j as usize;
        // j > i >= g0, so the wrapped difference is below the block's length exactly when j
        // is in this block.
        if let Some(e) = self.second.get_mut(j.wrapping_sub(g0)) {
            e.f -= on_i;
            e.t += f_t;
        } else if j < self.n_free {
            self.foreign.push((j as u32, on_i, f_t));
        } else if kernel.kind[j] == Kind::Plate {
            // The plate force F sums the plate pairs in pair order.
            self.s.plate_force += on_i.y;
        }
    }

    /// [`Sums::add`] with the force and tangential force as one vector (F_x, F_y, f_t, 0)
    /// [mg]: one 4-wide add into i's firsts and one into j's seconds, of (-F_x, -F_y, f_t, 0)
    /// (x - y and x + (-y) are the same IEEE operation, so every sum is the scalar one's).
    ///
    /// # Safety
    /// Needs AVX, enabled at compile time (the cfg gate).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    unsafe fn add4(&mut self, i: u32, j: u32, v: std::arch::x86_64::__m256d, kernel: &Kernel) {
        use std::arch::x86_64::*;
        let g0 = self.g0;
        // SAFETY: a ForceSum is 4 f64, 32-byte aligned (repr(C, align(32))).
        let e = &mut self.firsts[i as usize - g0] as *mut ForceSum as *mut f64;
        unsafe { _mm256_store_pd(e, _mm256_add_pd(_mm256_load_pd(e), v)) };
        let j = j as usize;
        // As in `add`: j is in this block exactly when the wrapped difference is below its
        // length.
        if let Some(e) = self.second.get_mut(j.wrapping_sub(g0)) {
            let e = e as *mut ForceSum as *mut f64;
            let flip = _mm256_set_pd(0.0, 0.0, -0.0, -0.0);
            // SAFETY: as above.
            unsafe { _mm256_store_pd(e, _mm256_add_pd(_mm256_load_pd(e), _mm256_xor_pd(v, flip))) };
        } else {
            let mut x = [0.0; 4];
            // SAFETY: 4 f64 into an array of 4.
            unsafe { _mm256_storeu_pd(x.as_mut_ptr(), v) };
            if j < self.n_free {
                self.foreign.push((j as u32, DVec2::new(x[0], x[1]), x[2]));
            } else if kernel.kind[j] == Kind::Plate {
                // The plate force F sums the plate pairs in pair order.
                self.s.plate_force += x[1];
            }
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

/// What the force loop reads of a grain besides its position, in one cache line: the
/// velocities of the force evaluation and the radius. The batched law loads `vel` and
/// `half_v` as four consecutive f64 and `half_w` with `radius` as two.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub(super) struct Motion {
    /// Predicted velocity v~_{n+1} [sqrt(g d)] (dashpots and drag).
    pub(super) vel: DVec2,
    /// Half-step velocity v_{n+1/2} [sqrt(g d)] (tangential stretch, second half kick).
    pub(super) half_v: DVec2,
    /// Half-step spin omega_{n+1/2} [sqrt(g/d)].
    pub(super) half_w: f64,
    /// Radius [d]; next to `half_w`, so that the batched law loads both with one load.
    pub(super) radius: f64,
    /// Predicted spin omega~_{n+1} [sqrt(g/d)] (spin drag).
    pub(super) spin: f64,
}

/// What the contact law reads: grain state, law and step.
pub(super) struct Kernel<'a> {
    pub(super) pos: &'a [DVec2],
    pub(super) kind: &'a [Kind],
    pub(super) motion: &'a [Motion],
    pub(super) law: ContactLaw,
    pub(super) dt: f64,
    /// Run the law one pair at a time even where the batched law exists.
    pub(super) scalar: bool,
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
