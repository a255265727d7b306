//! Neighbour search: a cell list that builds a Verlet pair list with a skin, and the contact
//! history (tangential stretch) carried by that list across rebuilds.
//!
//! A pair (i, j), i < j, enters the list when the gap between the two disks is below the skin.
//! The list is rebuilt when some grain has moved more than half the skin since the last build,
//! so no contact can form between two rebuilds without its pair being listed. Building is
//! linear in N: grains are counting-sorted into square cells no smaller than the largest
//! cut-off, and each grain scans its 3 x 3 block of cells.

use glam::DVec2;

use crate::grains::Grains;
use crate::par;

/// The simulation box: periodic in x with width L, optionally periodic in y (test boxes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Domain {
    /// Period in x, L [d].
    pub width: f64,
    /// Period in y [d], or `None` for an open top (the uplift scene: floor below, gravity).
    pub height: Option<f64>,
}

impl Domain {
    /// Periodic image (in periods) that brings b nearest to a.
    #[inline]
    pub fn image(&self, a: DVec2, b: DVec2) -> (i8, i8) {
        let d = b - a;
        let sx = -(d.x / self.width).round();
        let sy = match self.height {
            Some(h) => -(d.y / h).round(),
            None => 0.0,
        };
        (sx as i8, sy as i8)
    }

    /// Minimum-image separation b - a [d].
    #[inline(always)]
    pub fn separation(&self, a: DVec2, b: DVec2) -> DVec2 {
        let mut d = b - a;
        d.x -= self.width * (d.x / self.width).round();
        if let Some(h) = self.height {
            d.y -= h * (d.y / h).round();
        }
        d
    }

    /// Wraps a position back into the periodic box.
    #[inline(always)]
    pub fn wrap(&self, p: DVec2) -> DVec2 {
        let mut q = p;
        q.x = q.x.rem_euclid(self.width);
        if let Some(h) = self.height {
            q.y = q.y.rem_euclid(h);
        }
        q
    }
}

/// One listed pair, the constants of its contact law, and its contact history.
///
/// What is fixed between two rebuilds and costly to recompute (periodic image, squared
/// contact distance, damping) is computed once at the rebuild, so that the force loop's test
/// of a pair that does not touch reads only `i`, `j`, `offset`, `reach2` and `stretch`, and
/// neither grain's radius. 48 bytes: at large N the force loop streams the list from memory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pair {
    /// Second grain.
    pub j: u32,
    /// First grain (the smaller index; always a free grain).
    pub i: u32,
    /// Offset of the periodic image of j seen from i [d]: the separation is
    /// pos[j] - pos[i] + offset. Fixed between rebuilds, because positions are wrapped back
    /// into the box only at rebuilds.
    pub offset: DVec2,
    /// Squared contact distance (R_i + R_j)^2 [d^2]: the grains overlap when their squared
    /// distance is below it.
    pub reach2: f64,
    /// Stored tangential stretch xi [d]; zero when the grains are not in contact.
    pub stretch: f64,
    /// Normal damping gamma_n = 2 zeta sqrt(k_n m*) of this pair [m sqrt(g/d)].
    pub gamma_n: f64,
}

// The force loop streams the pair list; keep a pair at 48 bytes.
const _: () = assert!(std::mem::size_of::<Pair>() == 48);

impl Pair {
    /// Separation pos[j] - pos[i] across the periodic image of this pair [d].
    #[inline(always)]
    pub fn separation(&self, pi: DVec2, pj: DVec2) -> DVec2 {
        (pj - pi) + self.offset
    }
}

/// The Verlet list, the per-grain incidence of its pairs, and the positions at the last build.
#[derive(Clone, Debug, Default)]
pub struct PairList {
    /// Listed pairs sorted by (i, j).
    pub pairs: Vec<Pair>,
    /// Pairs `first[g]..first[g+1]` have g as their first grain i (pairs are sorted by i).
    pub first: Vec<u32>,
    /// Skin: extra gap within which a pair is listed [d].
    pub skin: f64,
    /// Positions at the last build [d].
    built_at: Vec<DVec2>,
    /// Number of builds so far [-].
    pub builds: u64,
}

/// Grain count below which pairs are found by brute force (also the reference in tests).
const BRUTE_FORCE_BELOW: usize = 48;

impl PairList {
    /// An empty list with the given skin [d].
    pub fn new(skin: f64) -> Self {
        PairList {
            skin,
            ..Default::default()
        }
    }

    /// Whether some grain moved more than half the skin since the last build.
    pub fn needs_rebuild(&self, grains: &Grains, domain: &Domain) -> bool {
        if self.built_at.len() != grains.len() {
            return true;
        }
        let limit = 0.25 * self.skin * self.skin;
        grains
            .pos
            .iter()
            .zip(&self.built_at)
            .any(|(&p, &q)| domain.separation(q, p).length_squared() > limit)
    }

    /// Rebuilds the list, carrying the stretch of pairs present before and after.
    ///
    /// `gamma` gives gamma_n for a pair (i, j). Deterministic: the result depends only on the
    /// positions, never on the thread count.
    pub fn rebuild(
        &mut self,
        grains: &Grains,
        domain: &Domain,
        gamma: impl Fn(usize, usize) -> f64,
    ) {
        let candidates = if grains.len() < BRUTE_FORCE_BELOW {
            brute_force_pairs(grains, domain, self.skin)
        } else {
            match CellGrid::new(grains, domain, self.skin) {
                Some(grid) => grid.pairs(grains, domain, self.skin),
                None => brute_force_pairs(grains, domain, self.skin),
            }
        };
        let old = std::mem::take(&mut self.pairs);
        let mut new = Vec::with_capacity(candidates.len());
        let mut k = 0;
        for (i, j) in candidates {
            while k < old.len() && (old[k].i, old[k].j) < (i, j) {
                k += 1;
            }
            let stretch = if k < old.len() && (old[k].i, old[k].j) == (i, j) {
                old[k].stretch
            } else {
                0.0
            };
            let (iu, ju) = (i as usize, j as usize);
            let shift = domain.image(grains.pos[iu], grains.pos[ju]);
            let (ri, rj) = (grains.radius[iu], grains.radius[ju]);
            let rsum = ri + rj;
            new.push(Pair {
                j,
                i,
                offset: DVec2::new(
                    shift.0 as f64 * domain.width,
                    shift.1 as f64 * domain.height.unwrap_or(0.0),
                ),
                reach2: rsum * rsum,
                stretch,
                gamma_n: gamma(iu, ju),
            });
        }
        self.pairs = new;
        self.index(grains.n_free);
        self.built_at.clone_from(&grains.pos);
        self.builds += 1;
    }

    /// Positions at the last build [d].
    pub fn built_at(&self) -> &[DVec2] {
        &self.built_at
    }

    /// Indexes the pairs by first grain.
    fn index(&mut self, n_free: usize) {
        let mut first = vec![0u32; n_free + 1];
        for p in &self.pairs {
            first[p.i as usize + 1] += 1;
        }
        for g in 0..n_free {
            first[g + 1] += first[g];
        }
        self.first = first;
    }
}

/// Whether a pair belongs in the list: the gap between the disks is below the skin, and at
/// least one grain is free (prescribed grains do not interact with each other).
#[inline]
fn listed(grains: &Grains, domain: &Domain, skin: f64, i: usize, j: usize) -> bool {
    if grains.kind[i].is_prescribed() && grains.kind[j].is_prescribed() {
        return false;
    }
    let reach = grains.radius[i] + grains.radius[j] + skin;
    domain
        .separation(grains.pos[i], grains.pos[j])
        .length_squared()
        < reach * reach
}

/// All pairs (i < j) whose gap is below `skin`, by checking every pair: O(N^2).
pub fn brute_force_pairs(grains: &Grains, domain: &Domain, skin: f64) -> Vec<(u32, u32)> {
    let n = grains.len();
    let mut out = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            if listed(grains, domain, skin, i, j) {
                out.push((i as u32, j as u32));
            }
        }
    }
    out
}

/// Grains binned into square cells of side at least the largest cut-off.
pub struct CellGrid {
    nx: usize,
    ny: usize,
    side_x: f64,
    side_y: f64,
    y0: f64,
    periodic_y: bool,
    /// `grains_in[start[c]..start[c+1]]` are the grains of cell c, ascending.
    start: Vec<u32>,
    grains_in: Vec<u32>,
    cell_of: Vec<u32>,
}

impl CellGrid {
    /// Bins the grains; `None` when the box is too small for a 3 x 3 stencil without repeats.
    pub fn new(grains: &Grains, domain: &Domain, skin: f64) -> Option<Self> {
        let cutoff = 2.0 * grains.max_radius() + skin;
        let nx = (domain.width / cutoff).floor() as usize;
        if nx < 3 {
            return None;
        }
        let (y0, span, periodic_y) = match domain.height {
            Some(h) => (0.0, h, true),
            None => {
                let (lo, hi) = grains
                    .pos
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                        (lo.min(p.y), hi.max(p.y))
                    });
                (lo, (hi - lo).max(cutoff), false)
            }
        };
        let ny = if periodic_y {
            let n = (span / cutoff).floor() as usize;
            if n < 3 {
                return None;
            }
            n
        } else {
            (span / cutoff).floor() as usize + 1
        };
        let side_x = domain.width / nx as f64;
        let side_y = if periodic_y { span / ny as f64 } else { cutoff };
        let mut cell_of = Vec::with_capacity(grains.len());
        let mut counts = vec![0u32; nx * ny + 1];
        for p in &grains.pos {
            let cx = ((p.x / side_x) as usize).min(nx - 1);
            let cy = (((p.y - y0) / side_y).max(0.0) as usize).min(ny - 1);
            let c = cy * nx + cx;
            counts[c] += 1;
            cell_of.push(c as u32);
        }
        let mut start = Vec::with_capacity(nx * ny + 1);
        let mut acc = 0u32;
        for c in counts.iter().take(nx * ny) {
            start.push(acc);
            acc += c;
        }
        start.push(acc);
        let mut fill = start.clone();
        let mut grains_in = vec![0u32; grains.len()];
        for (g, &c) in cell_of.iter().enumerate() {
            grains_in[fill[c as usize] as usize] = g as u32;
            fill[c as usize] += 1;
        }
        Some(CellGrid {
            nx,
            ny,
            side_x,
            side_y,
            y0,
            periodic_y,
            start,
            grains_in,
            cell_of,
        })
    }

    /// Neighbouring cells of cell c (3 x 3 block, wrapped where periodic).
    fn block(&self, c: usize) -> impl Iterator<Item = usize> + '_ {
        let cx = (c % self.nx) as isize;
        let cy = (c / self.nx) as isize;
        let (nx, ny) = (self.nx as isize, self.ny as isize);
        (-1..=1).flat_map(move |dy| {
            (-1..=1).filter_map(move |dx| {
                let x = (cx + dx).rem_euclid(nx);
                let mut y = cy + dy;
                if self.periodic_y {
                    y = y.rem_euclid(ny);
                } else if y < 0 || y >= ny {
                    return None;
                }
                Some((y * nx + x) as usize)
            })
        })
    }

    /// All pairs (i < j) whose gap is below `skin`, sorted by (i, j).
    pub fn pairs(&self, grains: &Grains, domain: &Domain, skin: f64) -> Vec<(u32, u32)> {
        let _ = (self.side_x, self.side_y, self.y0);
        let per_grain = |i: usize| -> Vec<(u32, u32)> {
            let mut js: Vec<u32> = Vec::new();
            for c in self.block(self.cell_of[i] as usize) {
                let cell = &self.grains_in[self.start[c] as usize..self.start[c + 1] as usize];
                for &j in cell {
                    if j as usize > i && listed(grains, domain, skin, i, j as usize) {
                        js.push(j);
                    }
                }
            }
            js.sort_unstable();
            js.into_iter().map(|j| (i as u32, j)).collect()
        };
        par::flat_map_range(grains.len(), 256, per_grain)
    }
}
