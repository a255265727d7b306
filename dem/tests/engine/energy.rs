//! Elastic frictionless grains in a doubly periodic box conserve energy and momentum.

use dem::contact::ContactLaw;
use dem::grains::Grains;
use dem::neighbours::Domain;
use dem::system::{PlateState, System};
use glam::DVec2;
use rand::{Rng, SeedableRng};

#[test]
fn elastic_frictionless_gas_conserves_energy_and_momentum() {
    let law = ContactLaw::new(1e4, 1.0, 0.0);
    let (w, h) = (30.0, 30.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // 20 x 20 jittered lattice at pitch 1.5: area fraction ~ 0.36, many collisions.
    let mut free = Vec::new();
    for i in 0..20 {
        for j in 0..20 {
            let r = 0.35 + 0.3 * rng.gen::<f64>() * 0.5;
            let p = DVec2::new(0.75 + 1.5 * i as f64, 0.75 + 1.5 * j as f64)
                + 0.1 * DVec2::new(rng.gen::<f64>() - 0.5, rng.gen::<f64>() - 0.5);
            free.push((p, r));
        }
    }
    let mut grains = Grains::new(&free, &[]);
    for v in grains.vel.iter_mut() {
        *v = DVec2::new(rng.gen::<f64>() - 0.5, rng.gen::<f64>() - 0.5) * 2.0;
    }
    let domain = Domain {
        width: w,
        height: Some(h),
    };
    let dt = 0.01 / 20.0;
    let mut sys = System::new(grains, domain, law, dt, 0.0);
    let p0 = sys.grains.momentum();
    let e0 = sys.total_energy();
    let mut collisions = 0usize;
    let still = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    for _ in 0..10_000 {
        sys.advance(still).expect("stable gas");
        collisions += sys.sums.contacts;
    }
    let e1 = sys.total_energy();
    let drift = (e1 - e0).abs() / e0;
    assert!(
        collisions > 10_000,
        "too few contacts ({collisions}) to test anything"
    );
    assert!(
        drift < 1e-4,
        "relative energy drift {drift:.3e} over 1e4 steps"
    );
    let p1 = sys.grains.momentum();
    // Round-off: each step adds pair forces of size ~ k_n * overlap in both orders.
    let scale = sys.grains.mass.iter().sum::<f64>();
    assert!(
        (p1.x - p0.x).abs() < 1e-10 * scale,
        "x momentum changed from {} to {}",
        p0.x,
        p1.x
    );
}
