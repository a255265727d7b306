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
