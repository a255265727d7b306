//! The contact-phase benchmark: a dense settled packing stepped without a plate, as the LAMMPS
//! reference does (`../shared/lammps-reference/in.run`).

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::control::Control;
use crate::error::DemError;
use crate::neighbours::Domain;
use crate::packing::{self, Packing};
use crate::scene::PackingParams;
use crate::system::{PlateState, System};

/// Result line of `dem bench`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchResult {
    /// Free grains stepped [-].
    pub grains: usize,
    /// Timed steps [-].
    pub steps: u64,
    /// Rayon threads [-].
    pub threads: usize,
    /// Wall time of the timed steps [s].
    pub wall_s: f64,
    /// Free grains x steps / wall time [1/s].
    pub grain_steps_per_s: f64,
    /// Contacts per free grain at the start [-].
    pub contacts_per_grain: f64,
    /// Verlet list builds during the timed steps [-].
    pub list_builds: u64,
    /// Time step [t_g].
    pub dt: f64,
}

/// Packing parameters giving about `grains` free grains in a box of aspect like the LAMMPS
/// reference (80 d wide for 2,800 grains): E = 1e4, e_r = 0.5, mu = 0.5.
pub fn bench_params(grains: usize, seed: u64) -> PackingParams {
    // Height ~ 0.45 width for the reference boxes; area = grains * 0.809 / 0.82.
    let area = grains as f64 * (std::f64::consts::FRAC_PI_4 * 1.03) / 0.82;
    let width = (area / 0.45).sqrt();
    let plate_width = width / 8.0;
    let height = area / width;
    // Surface height = clearance B + H + 1.5; put the (unused) plate halfway.
    let depth_ratio = (0.5 * (height - 1.0)) / plate_width;
    // The paper's material and size range (the scene's defaults), this geometry and seed.
    crate::Scene {
        plate_width,
        depth_ratio,
        width_ratio: 8.0,
        clearance_ratio: depth_ratio,
        seed,
        ..crate::Scene::default()
    }
    .packing_params()
}

/// Settles a bench packing of about `grains` grains.
pub fn bench_packing(grains: usize) -> Result<Packing, DemError> {
    packing::prepare(&bench_params(grains, 4711), &Control::none())
}

/// `copies` side-by-side copies of a settled packing, as one packing `copies` times wider.
///
/// The packing is periodic in x, so the copies join without a seam: a grain near the right
/// edge of copy c touches the grains near the left edge of copy c + 1 exactly as it touched
/// those of its own copy across the periodic boundary. Contact history follows (a pair that
/// straddled the boundary joins neighbouring copies). This builds the large systems of the
/// cost-against-N measurements without settling them (170,000 grains would take hours).
pub fn tiled(packing: &Packing, copies: usize) -> Packing {
    let copies = copies.max(1);
    let g = &packing.grains;
    let w = packing.width;
    let n_free = g.n_free;
    let n_fixed = g.len() - n_free;
    let mut free = Vec::with_capacity(n_free * copies);
    let mut fixed = Vec::with_capacity(n_fixed * copies);
    for c in 0..copies {
        let shift = glam::DVec2::new(c as f64 * w, 0.0);
        for k in 0..n_free {
            free.push((g.pos[k] + shift, g.radius[k]));
        }
        for k in n_free..g.len() {
            fixed.push((g.pos[k] + shift, g.radius[k], g.kind[k]));
        }
    }
    let mut grains = crate::grains::Grains::new(&free, &fixed);
    for c in 0..copies {
        for k in 0..n_free {
            grains.vel[c * n_free + k] = g.vel[k];
            grains.spin[c * n_free + k] = g.spin[k];
        }
    }
    let index = |k: usize, c: usize| -> u32 {
        let c = c % copies;
        if k < n_free {
            (c * n_free + k) as u32
        } else {
            (copies * n_free + c * n_fixed + (k - n_free)) as u32
        }
    };
    let mut history = Vec::with_capacity(packing.history.len() * copies);
    for c in 0..copies {
        for &(i, j, s) in &packing.history {
            let (i, j) = (i as usize, j as usize);
            let dx = g.pos[j].x - g.pos[i].x;
            // j across the boundary to the right is, from copy c, in copy c - 1 (wrapped).
            let cj = if dx > 0.5 * w {
                c + copies - 1
            } else if dx < -0.5 * w {
                c + 1
            } else {
                c
            };
            let (a, b) = (index(i, c), index(j, cj));
            history.push((a.min(b), a.max(b), s));
        }
    }
    history.sort_by_key(|&(a, b, _)| (a, b));
    let mut params = packing.params.clone();
    params.plate_width *= copies as f64;
    Packing {
        params,
        width: w * copies as f64,
        grains,
        history,
        stats: packing.stats,
    }
}

/// One evaluation of the force loop at the current state (pair forces, their sums,
/// accelerations and the second half kick), for the micro-benchmarks: repeated, it loads the
/// tangential springs again each time, so it is not a physical step.
pub fn force_loop(sys: &mut System) {
    sys.forces();
}

/// The first half kick and the drift of the free grains (with the displacement check of the
/// Verlet list), for the micro-benchmarks; returns the largest squared displacement since the
/// last list build [d^2] (`None` before the first).
pub fn drift(sys: &mut System) -> Option<f64> {
    sys.drift()
}

/// The order a benchmark numbers the free grains in (`dem bench --order`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GrainOrder {
    /// As the packing holds them: row by row, as its grains were placed, which a settled
    /// packing keeps (grains move a few diameters at most while it settles).
    Packing,
    /// A random permutation (seeded): no spatial order at all.
    Shuffled,
    /// Sorted along a Z-order (Morton) curve over square cells of 1 d.
    Morton,
}

impl std::str::FromStr for GrainOrder {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "packing" => Ok(GrainOrder::Packing),
            "shuffled" => Ok(GrainOrder::Shuffled),
            "morton" => Ok(GrainOrder::Morton),
            other => Err(format!(
                "unknown grain order '{other}' (packing, shuffled or morton)"
            )),
        }
    }
}

/// Interleaves the bits of x and y (x in the even bits): the Z-order index of cell (x, y).
fn morton(x: u32, y: u32) -> u64 {
    let spread = |v: u32| {
        let mut v = v as u64;
        v = (v | (v << 16)) & 0x0000_ffff_0000_ffff;
        v = (v | (v << 8)) & 0x00ff_00ff_00ff_00ff;
        v = (v | (v << 4)) & 0x0f0f_0f0f_0f0f_0f0f;
        v = (v | (v << 2)) & 0x3333_3333_3333_3333;
        (v | (v << 1)) & 0x5555_5555_5555_5555
    };
    spread(x) | (spread(y) << 1)
}

/// The packing with its free grains renumbered in `order` (prescribed grains keep theirs);
/// velocities, spins and the contact history follow. The physics is the same; only the
/// memory layout, and with it the order of floating-point sums, changes.
pub fn reordered(packing: &Packing, order: GrainOrder) -> Packing {
    let g = &packing.grains;
    let n_free = g.n_free;
    // new index -> old index
    let mut perm: Vec<usize> = (0..n_free).collect();
    match order {
        GrainOrder::Packing => return packing.clone(),
        GrainOrder::Shuffled => {
            use rand::seq::SliceRandom;
            use rand::SeedableRng;
            perm.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(4711));
        }
        GrainOrder::Morton => {
            let cell = |k: usize| {
                let p = g.pos[k];
                morton(p.x.max(0.0) as u32, p.y.max(0.0) as u32)
            };
            perm.sort_by_key(|&k| (cell(k), k));
        }
    }
    let mut old_to_new = vec![0u32; n_free];
    for (new, &old) in perm.iter().enumerate() {
        old_to_new[old] = new as u32;
    }
    let free: Vec<_> = perm.iter().map(|&k| (g.pos[k], g.radius[k])).collect();
    let fixed: Vec<_> = (n_free..g.len())
        .map(|k| (g.pos[k], g.radius[k], g.kind[k]))
        .collect();
    let mut grains = crate::grains::Grains::new(&free, &fixed);
    for (new, &old) in perm.iter().enumerate() {
        grains.vel[new] = g.vel[old];
        grains.spin[new] = g.spin[old];
    }
    let map = |k: u32| {
        if (k as usize) < n_free {
            old_to_new[k as usize]
        } else {
            k
        }
    };
    let mut history: Vec<(u32, u32, f64)> = packing
        .history
        .iter()
        .map(|&(i, j, s)| {
            let (a, b) = (map(i), map(j));
            (a.min(b), a.max(b), s)
        })
        .collect();
    history.sort_by_key(|&(a, b, _)| (a, b));
    Packing {
        params: packing.params.clone(),
        width: packing.width,
        grains,
        history,
        stats: packing.stats,
    }
}

/// Steps the settled packing `steps` times at dt = t_c / 20 and times it.
pub fn run(packing: &Packing, steps: u64, threads: usize) -> Result<BenchResult, DemError> {
    let domain = Domain {
        width: packing.width,
        height: None,
    };
    let law = packing.params.contact_law();
    let dt = 0.05 * (1.0 / packing.params.youngs_modulus).sqrt();
    let mut sys = System::with_history(
        packing.grains.clone(),
        domain,
        law,
        dt,
        1.0,
        &packing.history,
    );
    let contacts = sys.sums.contacts as f64 / sys.grains.n_free as f64;
    let rest = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    let builds = sys.pairs.builds;
    let start = Instant::now();
    for _ in 0..steps {
        sys.advance(rest)?;
    }
    let wall = start.elapsed().as_secs_f64();
    Ok(BenchResult {
        grains: sys.grains.n_free,
        steps,
        threads,
        wall_s: wall,
        grain_steps_per_s: sys.grains.n_free as f64 * steps as f64 / wall,
        contacts_per_grain: contacts,
        list_builds: sys.pairs.builds - builds,
        dt,
    })
}
