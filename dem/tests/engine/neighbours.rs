//! The cell list finds exactly the pairs that brute force finds.

use dem::grains::{Grains, Kind};
use dem::neighbours::{brute_force_pairs, CellGrid, Domain};
use glam::DVec2;
use rand::{Rng, SeedableRng};

fn random_grains(n: usize, w: f64, h: f64, seed: u64) -> Grains {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let free: Vec<_> = (0..n)
        .map(|_| {
            (
                DVec2::new(rng.gen::<f64>() * w, rng.gen::<f64>() * h),
                0.35 + 0.3 * rng.gen::<f64>(),
            )
        })
        .collect();
    // A few prescribed grains too: pairs among them must be left out by both.
    let fixed: Vec<_> = (0..(n / 20))
        .map(|k| {
            (
                DVec2::new((k as f64 + 0.5) * w / (n / 20) as f64, 0.0),
                0.5,
                Kind::Floor,
            )
        })
        .collect();
    Grains::new(&free, &fixed)
}

#[test]
fn cell_list_matches_brute_force() {
    for (seed, n, w, h, periodic_y) in [
        (1, 500, 20.0, 20.0, false),
        (2, 2000, 40.0, 30.0, false),
        (3, 1500, 25.0, 40.0, true),
        (4, 800, 12.0, 60.0, false),
    ] {
        let grains = random_grains(n, w, h, seed);
        let domain = Domain {
            width: w,
            height: periodic_y.then_some(h),
        };
        let skin = 0.3;
        let grid = CellGrid::new(&grains, &domain, skin).expect("box large enough for cells");
        let mut from_cells = grid.pairs(&grains, &domain, skin);
        let mut brute = brute_force_pairs(&grains, &domain, skin);
        from_cells.sort_unstable();
        brute.sort_unstable();
        assert!(
            brute.len() > n,
            "seed {seed}: only {} pairs, test too sparse",
            brute.len()
        );
        assert_eq!(
            from_cells.len(),
            brute.len(),
            "seed {seed}: {} pairs from cells, {} by brute force",
            from_cells.len(),
            brute.len()
        );
        assert_eq!(from_cells, brute, "seed {seed}: pair sets differ");
    }
}
