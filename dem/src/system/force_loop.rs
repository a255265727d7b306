//! The force loop's machinery: the chunks of blocks a thread runs, a block's pass over its
//! pairs, the batched (AVX2) and the scalar contact law, the force sums and the kick.
//!
//! [`super::System::forces`] cuts the work into [`ChunkTask`]s; everything here runs inside
//! one chunk. The order of every sum depends only on the pair list (see the parent module).
//!
//! One idea, hence the length: the inner loop of a step, kept together so that its batched
//! and scalar paths (which must give the same bits) sit side by side.

use glam::DVec2;

use super::{StepSums, BLOCK};
use crate::contact::{normal_force, tangential_force, ContactLaw};
use crate::grains::Kind;
use crate::neighbours::Pair;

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

/// Grains above which the pair loop prefetches each listed partner's [`Motion`] row [-]:
/// 4,096 rows are 256 kB, which stay in the L2 cache beside the pair list.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
const PREFETCH_ABOVE: usize = 4096;

/// Touching pairs gathered before the batched law runs over them [-].
const BATCH: usize = 64;
// `run_batched` masks batch positions with BATCH - 1.
const _: () = assert!(BATCH.is_power_of_two() && BATCH.is_multiple_of(4));

/// One block's buffer for the batched law: the touching pairs in pair order, with what the
/// squared-distance test already read or computed for them, as columns (the pair loop appends
/// the touching ones of four pairs with one store per column, the law loads a group's with
/// one load per column).
#[derive(Clone, Debug)]
#[repr(C, align(32))]
pub(super) struct Batch {
    /// Separation pos[j] - pos[i] + offset, x [d].
    dx: [f64; BATCH],
    /// Separation, y [d].
    dy: [f64; BATCH],
    /// Index of the pair in the block's pairs.
    idx: [u32; BATCH],
}

impl Default for Batch {
    fn default() -> Self {
        Batch {
            dx: [0.0; BATCH],
            dy: [0.0; BATCH],
            idx: [0; BATCH],
        }
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
impl Batch {
    /// Writes separation `d` [d] and pair index `k` at slot `e` (< BATCH).
    #[inline(always)]
    fn set(&mut self, e: usize, d: DVec2, k: u32) {
        (self.dx[e], self.dy[e], self.idx[e]) = (d.x, d.y, k);
    }
}

/// For the batch appends of [`run_batched`], per mask m of 4 lanes: the 32-bit lanes that move
/// the f64 lanes set in m to the front, in order (`_mm256_permutevar8x32_ps`), and the lanes
/// set in m, in order; the rest 0.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[repr(C, align(32))]
struct Pack {
    f64_lanes: [[i32; 8]; 16],
    lanes: [[i32; 4]; 16],
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
static PACK: Pack = {
    let mut t = Pack {
        f64_lanes: [[0; 8]; 16],
        lanes: [[0; 4]; 16],
    };
    let mut m = 0;
    while m < 16 {
        let mut n = 0;
        let mut l: i32 = 0;
        while l < 4 {
            if m >> l & 1 == 1 {
                t.f64_lanes[m][2 * n] = 2 * l;
                t.f64_lanes[m][2 * n + 1] = 2 * l + 1;
                t.lanes[m][n] = l;
                n += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// The block's pairs in list order with the law batched: the squared-distance test four pairs
/// at a time, touching pairs collected into `batch`, and [`flush`] whenever it is full, before
/// an opened contact adds its released energy (so that `dissipated_tangential` keeps pair
/// order), and at the end.
///
/// Four pairs share the squared distances as columns (each x*x + y*y as `length_squared`
/// adds them) and two packed compares, of the squared distances against the reach2 and of 0
/// against the |xi|, so that the loop, its bounds and its rare-event test are paid once per
/// four listed pairs; the touching ones are packed to the front of the four (a permute from a
/// table indexed by the touching mask) and appended with one store per batch column. When
/// one of the four opened (apart, with a stretch left), all four run through [`one_pair`],
/// the sequential path, in order.
///
/// With `PREFETCH` (more than [`PREFETCH_ABOVE`] grains) each listed partner's [`Motion`]
/// row is prefetched, so that the law, up to [`BATCH`] contacts later, finds it in L1; below,
/// the rows stay in L2 and the prefetch bought no time, only instructions.
///
/// Not inlined: on its own the loop keeps its pointers in registers (inlined into the chunk's
/// loop it reloaded them from the stack every iteration); it runs once per block.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(never)]
fn run_batched<const PREFETCH: bool>(
    kernel: &Kernel,
    pairs: &mut [Pair],
    batch: &mut Batch,
    acc: &mut Sums,
) {
    use std::arch::x86_64::*;
    // The distance test loads (reach2, stretch) with one load.
    const _: () =
        assert!(std::mem::offset_of!(Pair, stretch) == std::mem::offset_of!(Pair, reach2) + 8);
    let mut n = 0;
    let np = pairs.len();
    // Invariant at the top of the loop: n <= BATCH - 4, room for all four pairs.
    for k in (0..np - np % 4).step_by(4) {
        // SAFETY: k + 3 < np = pairs.len().
        let p = unsafe {
            [
                pairs.get_unchecked(k),
                pairs.get_unchecked(k + 1),
                pairs.get_unchecked(k + 2),
                pairs.get_unchecked(k + 3),
            ]
        };
        debug_assert!(p.iter().all(|q| (q.i.max(q.j) as usize) < kernel.pos.len()));
        // SAFETY: a PairList only holds indices of existing grains (i, j < grains.len(), as
        // built from the grains), and `Kernel::new` asserts that `pos` and `motion` have
        // grains.len() entries; `_mm_loadu_pd` reads reach2 and stretch of a pair (adjacent,
        // asserted above); AVX2 is enabled at compile time (cfg above); a prefetch never
        // faults and changes nothing but the cache.
        let (dx, dy, tests) = unsafe {
            let pos = kernel.pos.as_ptr();
            let motion = kernel.motion.as_ptr();
            let d = p.map(|q| {
                let d = q.separation(*pos.add(q.i as usize), *pos.add(q.j as usize));
                std::mem::transmute::<DVec2, __m128d>(d)
            });
            // As columns: (x_0..x_3) and (y_0..y_3).
            let lo = _mm256_set_m128d(d[2], d[0]);
            let hi = _mm256_set_m128d(d[3], d[1]);
            let (dx, dy) = (_mm256_unpacklo_pd(lo, hi), _mm256_unpackhi_pd(lo, hi));
            // Each lane x*x + y*y, as `length_squared` adds them.
            let d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
            // (reach2, stretch) of each pair, adjacent in the record, as columns.
            let h = p.map(|q| _mm_loadu_pd(&q.reach2));
            let lo = _mm256_set_m128d(h[2], h[0]);
            let hi = _mm256_set_m128d(h[3], h[1]);
            let reach = _mm256_unpacklo_pd(lo, hi);
            let xi = _mm256_unpackhi_pd(lo, hi);
            // NGE_UQ(a, b) is !(a >= b): bits 0-3 are !(d2 >= reach2), touching, as the
            // scalar law tests it (a NaN distance goes to the law); NEQ_UQ is !(a == b):
            // bits 4-7 are xi != 0 (true for a NaN, false for -0, as `xi != 0.0`).
            let touching = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NGE_UQ>(d2, reach));
            let stretched =
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NEQ_UQ>(xi, _mm256_setzero_pd()));
            if PREFETCH {
                for q in p {
                    _mm_prefetch::<_MM_HINT_T0>(motion.add(q.j as usize) as *const i8);
                }
            }
            (dx, dy, touching | stretched << 4)
        };
        // A contact that opened: bit 4 + l set (stretch left) and bit l clear (apart).
        if (tests >> 4) & !tests & 0xf != 0 {
            for l in 0..4 {
                n = one_pair(kernel, pairs, batch, k + l, n, acc);
            }
        } else {
            // The touching ones of the four, moved to the front in order, are written at
            // slots n..: no branch on the distance test, which a flowing packing makes hard
            // to predict; n advances by their number.
            let m = (tests & 0xf) as usize;
            debug_assert!(n + 4 <= BATCH);
            // SAFETY: n + 4 <= BATCH (the loop's invariant), so the 4 stores of each column
            // stay in the batch; m < 16 indexes the tables (32-byte aligned rows of 8 and
            // 16-byte aligned rows of 4 i32); AVX2 is enabled at compile time.
            unsafe {
                let f = _mm256_load_si256(PACK.f64_lanes[m].as_ptr() as *const __m256i);
                let pack =
                    |v: __m256d| _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(v), f));
                _mm256_storeu_pd(batch.dx.as_mut_ptr().add(n), pack(dx));
                _mm256_storeu_pd(batch.dy.as_mut_ptr().add(n), pack(dy));
                let lanes = _mm_load_si128(PACK.lanes[m].as_ptr() as *const __m128i);
                let idx = _mm_add_epi32(_mm_set1_epi32(k as i32), lanes);
                _mm_storeu_si128(batch.idx.as_mut_ptr().add(n) as *mut __m128i, idx);
            }
            n += m.count_ones() as usize;
        }
        if n > BATCH - 4 {
            n = flush_groups(kernel, pairs, batch, n, acc);
        }
    }
    for k in np - np % 4..np {
        n = one_pair(kernel, pairs, batch, k, n, acc);
    }
    flush(kernel, pairs, batch, n, acc);
}

/// Pair k of the block on its own, as [`run_batched`] does four: appended to `batch` at slot
/// `n` (n < BATCH) when touching, or, when its contact opened, the batch flushed and the
/// released spring energy added. Returns the new slot count, flushed when the batch is full.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(never)]
fn one_pair(
    kernel: &Kernel,
    pairs: &mut [Pair],
    batch: &mut Batch,
    k: usize,
    mut n: usize,
    acc: &mut Sums,
) -> usize {
    let pair = &pairs[k];
    let (i, j) = (pair.i as usize, pair.j as usize);
    debug_assert!(i < kernel.pos.len() && j < kernel.pos.len());
    // SAFETY: as in `run_batched`.
    let (pi, pj) = unsafe { (*kernel.pos.get_unchecked(i), *kernel.pos.get_unchecked(j)) };
    let d = pair.separation(pi, pj);
    let xi = pair.stretch;
    if d.length_squared() >= pair.reach2 {
        if xi != 0.0 {
            flush(kernel, pairs, batch, n, acc);
            n = 0;
            // The contact opened: its tangential spring energy is released (lost).
            acc.s.dissipated_tangential += 0.5 * kernel.law.k_t * xi * xi;
            pairs[k].stretch = 0.0;
        }
        return n;
    }
    batch.set(n & (BATCH - 1), d, k as u32);
    n += 1;
    if n == BATCH {
        flush(kernel, pairs, batch, n, acc);
        n = 0;
    }
    n
}

/// [`flush`] of the full groups of 4 among the first `n` pairs of `batch`: the last n % 4
/// pairs move to the front of the batch, to run with the next flush (they come after every
/// pair flushed here and before every pair appended later, so every sum keeps pair order);
/// returns their number. A padded group costs as much as a full one, and a batch that
/// filled up would otherwise end with one 3 times in 4.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(never)]
fn flush_groups(
    kernel: &Kernel,
    pairs: &mut [Pair],
    batch: &mut Batch,
    n: usize,
    acc: &mut Sums,
) -> usize {
    let full = n - n % 4;
    flush(kernel, pairs, batch, full, acc);
    for e in full..n {
        let d = DVec2::new(batch.dx[e], batch.dy[e]);
        batch.set(e - full, d, batch.idx[e]);
    }
    n - full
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
        let d = DVec2::new(batch.dx[last], batch.dy[last]);
        batch.set(e, d, batch.idx[last]);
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
    let (dx, dy) = unsafe {
        (
            _mm256_loadu_pd(batch.dx.as_ptr().add(g)),
            _mm256_loadu_pd(batch.dy.as_ptr().add(g)),
        )
    };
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
    // SAFETY (here and for the stores below): f64 from and to arrays of as many.
    let mut sums = _mm_loadu_pd(dd.as_ptr());
    let energy = rows2(damped, slid);
    // Lane l's (F_x, F_y, f_t, 0).
    let force = columns4([on_x, on_y, f_t, zero]);
    let mut stretched = [0.0; 4];
    _mm256_storeu_pd(stretched.as_mut_ptr(), stretch);
    for l in 0..4 {
        if l >= valid {
            break;
        }
        sums = _mm_add_pd(sums, energy[l]);
        let (i, j) = ij[l];
        // SAFETY: pair[l] points to a pair of `pairs` (the function's contract).
        unsafe {
            (*pair[l]).stretch = stretched[l];
            acc.add4(i, j, force[l], kernel);
        }
    }
    _mm_storeu_pd(dd.as_mut_ptr(), sums);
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
