//! The first half kick and the drift of one chunk of free grains, with the largest squared
//! displacement since the last list build: an AVX2 path (two grains per register for the
//! vectors, four for the spins) and a scalar one, which give the same bits (every value is the
//! same IEEE operations on the same operands; the maximum of a set does not depend on the
//! order it is taken in).

use glam::DVec2;

use super::force_loop::Motion;

/// What the drift of a chunk reads: grains g0.. as slices of one length.
pub(super) struct DriftIn<'a> {
    /// dt / 2 [t_g].
    pub(super) h: f64,
    /// Time step [t_g].
    pub(super) dt: f64,
    /// Accelerations a_n [g].
    pub(super) accel: &'a [DVec2],
    /// Angular accelerations alpha_n [g/d].
    pub(super) angular: &'a [f64],
    /// Velocities v_n [sqrt(g d)].
    pub(super) vel: &'a [DVec2],
    /// Spins omega_n [sqrt(g/d)].
    pub(super) spin: &'a [f64],
    /// Positions at the last list build [d], or `None` for no displacement check.
    pub(super) built: Option<&'a [DVec2]>,
}

/// v_{n+1/2} = v_n + (dt/2) a_n, x_{n+1} = x_n + dt v_{n+1/2}, and into the motion records
/// v_{n+1/2}, omega_{n+1/2} and the predicted v~_{n+1} = v_{n+1/2} + (dt/2) a_n (spins alike),
/// for the grains of `pos` and `motion`; returns the largest squared displacement since the
/// last build [d^2] (0 without `built`; a NaN is ignored, as by `f64::max`).
pub(super) fn drift(input: &DriftIn, pos: &mut [DVec2], motion: &mut [Motion]) -> f64 {
    let n = pos.len();
    assert!(
        motion.len() == n
            && input.accel.len() == n
            && input.angular.len() == n
            && input.vel.len() == n
            && input.spin.len() == n
            && input.built.is_none_or(|b| b.len() == n),
        "drift slices out of step"
    );
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        let full = n - n % 4;
        let moved = match input.built {
            // SAFETY: every slice has n >= full entries (asserted above); AVX2 is enabled at
            // compile time (the cfg gate).
            Some(built) => unsafe { drift4::<true>(input, built, pos, motion, full) },
            None => unsafe { drift4::<false>(input, &[], pos, motion, full) },
        };
        moved.max(drift_scalar(input, pos, motion, full))
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    drift_scalar(input, pos, motion, 0)
}

/// [`drift`] for grains `from..`, one at a time.
fn drift_scalar(input: &DriftIn, pos: &mut [DVec2], motion: &mut [Motion], from: usize) -> f64 {
    let (h, dt) = (input.h, input.dt);
    let mut moved = 0.0f64;
    for g in from..pos.len() {
        let (a, alpha) = (input.accel[g], input.angular[g]);
        let v_half = input.vel[g] + a * h;
        let w_half = input.spin[g] + alpha * h;
        pos[g] += v_half * dt;
        // The grain's velocities stay v_n until the second half kick writes v_{n+1}; the
        // force loop reads the predicted ones here.
        let m = &mut motion[g];
        m.half_v = v_half;
        m.half_w = w_half;
        m.vel = v_half + a * h;
        m.spin = w_half + alpha * h;
        if let Some(built) = input.built {
            let d2 = (pos[g] - built[g]).length_squared();
            if d2 > moved {
                moved = d2;
            }
        }
    }
    moved
}

/// [`drift`] for grains 0..full (a multiple of 4), four at a time: the vectors of two grains
/// per register, the spins of four; with `CHECK`, the squared displacements from `built`.
///
/// # Safety
/// Every slice of `input`, `built` (with `CHECK`), `pos` and `motion` has at least `full`
/// entries; needs AVX2, enabled at compile time (the caller's cfg gate).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
unsafe fn drift4<const CHECK: bool>(
    input: &DriftIn,
    built: &[DVec2],
    pos: &mut [DVec2],
    motion: &mut [Motion],
    full: usize,
) -> f64 {
    use std::arch::x86_64::*;
    use std::mem::offset_of;
    const VEL: usize = offset_of!(Motion, vel) / 8;
    const HALF_V: usize = offset_of!(Motion, half_v) / 8;
    const HALF_W: usize = offset_of!(Motion, half_w) / 8;
    const SPIN: usize = offset_of!(Motion, spin) / 8;
    const ROW: usize = std::mem::size_of::<Motion>() / 8;
    let (h, dt) = (_mm256_set1_pd(input.h), _mm256_set1_pd(input.dt));
    let accel = input.accel.as_ptr() as *const f64;
    let vel = input.vel.as_ptr() as *const f64;
    let (angular, spin) = (input.angular.as_ptr(), input.spin.as_ptr());
    let built = built.as_ptr() as *const f64;
    let p = pos.as_mut_ptr() as *mut f64;
    let m = motion.as_mut_ptr() as *mut f64;
    let mut moved = _mm256_setzero_pd();
    let mut g = 0;
    while g < full {
        // SAFETY (the function's contract): g + 4 <= full, so grains g..g + 4 exist in every
        // slice; a DVec2 is 2 f64 and a Motion row ROW f64 with the fields at the offsets
        // above.
        unsafe {
            // Grains (g, g + 1), then (g + 2, g + 3): (x, y, x, y).
            let mut d2 = [_mm256_setzero_pd(); 2];
            for (k, d2) in d2.iter_mut().enumerate() {
                let e = 2 * g + 4 * k;
                let ah = _mm256_mul_pd(_mm256_loadu_pd(accel.add(e)), h);
                let v_half = _mm256_add_pd(_mm256_loadu_pd(vel.add(e)), ah);
                let x = _mm256_add_pd(_mm256_loadu_pd(p.add(e)), _mm256_mul_pd(v_half, dt));
                _mm256_storeu_pd(p.add(e), x);
                let v_pred = _mm256_add_pd(v_half, ah);
                let (m0, m1) = (m.add(ROW * (g + 2 * k)), m.add(ROW * (g + 2 * k + 1)));
                _mm_storeu_pd(m0.add(HALF_V), _mm256_castpd256_pd128(v_half));
                _mm_storeu_pd(m1.add(HALF_V), _mm256_extractf128_pd(v_half, 1));
                _mm_storeu_pd(m0.add(VEL), _mm256_castpd256_pd128(v_pred));
                _mm_storeu_pd(m1.add(VEL), _mm256_extractf128_pd(v_pred, 1));
                if CHECK {
                    let d = _mm256_sub_pd(x, _mm256_loadu_pd(built.add(e)));
                    *d2 = _mm256_mul_pd(d, d);
                }
            }
            let ah = _mm256_mul_pd(_mm256_loadu_pd(angular.add(g)), h);
            let w_half = _mm256_add_pd(_mm256_loadu_pd(spin.add(g)), ah);
            let w_pred = _mm256_add_pd(w_half, ah);
            let (w_lo, w_hi) = (
                _mm256_castpd256_pd128(w_half),
                _mm256_extractf128_pd(w_half, 1),
            );
            let (p_lo, p_hi) = (
                _mm256_castpd256_pd128(w_pred),
                _mm256_extractf128_pd(w_pred, 1),
            );
            let row = |l: usize| m.add(ROW * (g + l));
            _mm_storel_pd(row(0).add(HALF_W), w_lo);
            _mm_storeh_pd(row(1).add(HALF_W), w_lo);
            _mm_storel_pd(row(2).add(HALF_W), w_hi);
            _mm_storeh_pd(row(3).add(HALF_W), w_hi);
            _mm_storel_pd(row(0).add(SPIN), p_lo);
            _mm_storeh_pd(row(1).add(SPIN), p_lo);
            _mm_storel_pd(row(2).add(SPIN), p_hi);
            _mm_storeh_pd(row(3).add(SPIN), p_hi);
            if CHECK {
                // Lanes (g, g + 2, g + 1, g + 3), each x*x + y*y as `length_squared` adds
                // them; MAXPD(d2, max) = d2 > max ? d2 : max, the scalar test (a NaN kept
                // out).
                let d2 = _mm256_hadd_pd(d2[0], d2[1]);
                moved = _mm256_max_pd(d2, moved);
            }
        }
        g += 4;
    }
    let mut lanes = [0.0; 4];
    // SAFETY: 4 f64 into an array of 4.
    unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), moved) };
    lanes
        .into_iter()
        .fold(0.0f64, |a, d2| if d2 > a { d2 } else { a })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drift of 103 grains with random state, four at a time where it can, and one at a
    /// time: the same positions, motion records and largest displacement, bit for bit.
    #[test]
    fn batched_drift_matches_scalar_drift_bit_for_bit() {
        let mut seed = 7u64;
        let mut rand = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let n = 103;
        let mut vec2 = |s: f64| (0..n).map(|_| DVec2::new(rand(), rand()) * s).collect();
        let (accel, vel, pos, built): (Vec<DVec2>, Vec<DVec2>, Vec<DVec2>, Vec<DVec2>) =
            (vec2(10.0), vec2(2.0), vec2(50.0), vec2(50.0));
        let angular: Vec<f64> = accel.iter().map(|a| a.x * 3.0).collect();
        let spin: Vec<f64> = vel.iter().map(|v| v.y * 3.0).collect();
        for check in [false, true] {
            let input = DriftIn {
                h: 2.5e-4,
                dt: 5e-4,
                accel: &accel,
                angular: &angular,
                vel: &vel,
                spin: &spin,
                built: check.then_some(&built[..]),
            };
            let run = |scalar: bool| {
                let (mut p, mut m) = (pos.clone(), vec![Motion::default(); n]);
                let moved = match scalar {
                    true => drift_scalar(&input, &mut p, &mut m, 0),
                    false => drift(&input, &mut p, &mut m),
                };
                let mut bits = vec![moved.to_bits()];
                bits.extend(p.iter().flat_map(|q| [q.x, q.y]).map(f64::to_bits));
                for r in &m {
                    let f = [r.vel.x, r.vel.y, r.half_v.x, r.half_v.y, r.half_w, r.spin];
                    bits.extend(f.map(f64::to_bits));
                }
                bits
            };
            let (batched, scalar) = (run(false), run(true));
            assert!(
                check == (scalar[0] != 0),
                "moved: {}",
                f64::from_bits(scalar[0])
            );
            assert!(batched == scalar, "check {check}: states differ");
        }
    }
}
