//! The batched (AVX2) contact law of a block: the squared-distance test four pairs at a
//! time, the touching pairs gathered into a [`Batch`], and the law run four contacts at a
//! time ([`law4`]), giving the same bits as the scalar law of the parent module
//! ([`super::Kernel::contact`]) in the same pair order. Without AVX2 only [`Batch`] (unused
//! storage) is compiled.

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
use glam::DVec2;

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
use super::{Kernel, Motion, Sums};
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
use crate::neighbours::Pair;

/// Grains above which the pair loop prefetches each listed partner's [`Motion`] row [-]:
/// 4,096 rows are 256 kB, which stay in the L2 cache beside the pair list.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
pub(super) const PREFETCH_ABOVE: usize = 4096;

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
pub(in crate::system) struct Batch {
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
pub(super) fn run_batched<const PREFETCH: bool>(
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
