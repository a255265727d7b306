//! How the plate is made out of a settled packing: a modelling choice the paper leaves open.
//!
//! The paper: "The plate is created within the static dense packing by selecting free grains
//! at a desired location and tagging them as plate-grains ... The plate thus formed is not
//! smooth: it features asperities of the order of the grain size." Which grains are selected
//! is not said. physics.md names the band one grain thick ([`PlateRule::Band`] with half
//! thickness 0.5 d, the default); the other rules exist to measure what the choice is worth
//! (docs/validation.md, "Modelling choices"). Every rule keeps |x - L/2| <= B/2 for the
//! selected centres and puts the plate's line H below the measured free surface.

use glam::DVec2;
use serde::{Deserialize, Serialize};

use crate::error::DemError;
use crate::grains::{Grains, Kind};
use crate::packing::Packing;
use crate::scene::Scene;

/// The plate cut out of a packing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlateGeometry {
    /// Number of plate grains [-].
    pub grains: usize,
    /// Achieved width B: from the leftmost to the rightmost edge of the plate grains [d].
    pub width: f64,
    /// Achieved depth H: free surface minus the mean height of the plate grain centres [d].
    pub depth: f64,
    /// Height of the plate centre line above the floor's centre line [d].
    pub height: f64,
    /// Total mass of the plate grains [m] (its weight is this times g).
    pub mass: f64,
}

/// Which grains become the plate.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule")]
pub enum PlateRule {
    /// The free grains whose centres lie within `half_thickness` [d] of the plate's line.
    /// physics.md's plate is `half_thickness` = 0.5 (a band one grain thick): at B = 10 d it
    /// holds 7-12 grains with gaps between them.
    Band {
        /// Half the band's thickness [d].
        half_thickness: f64,
    },
    /// Every free grain whose disk crosses the plate's line (|y - y_line| <= R): one layer,
    /// as dense along the line as the packing is.
    Crossing,
    /// A row of round(B/d) touching disks of diameter d centred on the line replaces the free
    /// grains it overlaps; the packing then settles again around the plate held still (drag
    /// quench as in the preparation, then 1 t_g without drag). A plate without gaps, at the
    /// price of the disturbance the paper's tagging avoids.
    Row,
}

impl Default for PlateRule {
    fn default() -> Self {
        PlateRule::Band {
            half_thickness: 0.5,
        }
    }
}

impl PlateRule {
    /// A short name for tables ("band 1 d", "band 2 d", "crossing", "row").
    pub fn label(&self) -> String {
        match self {
            PlateRule::Band { half_thickness } => format!("band {} d", 2.0 * half_thickness),
            PlateRule::Crossing => "crossing".into(),
            PlateRule::Row => "row".into(),
        }
    }

    /// Whether the packing must settle again around the plate before the test.
    pub fn resettles(&self) -> bool {
        matches!(self, PlateRule::Row)
    }
}

/// The geometry of the plate grains of `g` under a free surface at `surface` [d]; None when
/// there is no plate grain.
pub fn geometry_of(g: &Grains, surface: f64) -> Option<PlateGeometry> {
    let plate: Vec<usize> = (0..g.len()).filter(|&k| g.kind[k] == Kind::Plate).collect();
    if plate.is_empty() {
        return None;
    }
    let left = plate
        .iter()
        .map(|&k| g.pos[k].x - g.radius[k])
        .fold(f64::INFINITY, f64::min);
    let right = plate
        .iter()
        .map(|&k| g.pos[k].x + g.radius[k])
        .fold(f64::NEG_INFINITY, f64::max);
    let mean_y = plate.iter().map(|&k| g.pos[k].y).sum::<f64>() / plate.len() as f64;
    Some(PlateGeometry {
        grains: plate.len(),
        width: right - left,
        depth: surface - mean_y,
        height: mean_y,
        mass: plate.iter().map(|&k| g.mass[k]).sum(),
    })
}

/// A packing with its plate made: the grains reordered (free first, then floor and plate),
/// where each old grain went (None: removed to make room for a [`PlateRule::Row`]), and the
/// plate's geometry.
pub struct Cut {
    /// The grains of the test.
    pub grains: Grains,
    /// Old index -> new index; None for a grain removed.
    pub map: Vec<Option<u32>>,
    /// The plate.
    pub geometry: PlateGeometry,
}

/// Makes the plate of `scene` in `packing` by `rule`.
pub fn cut(packing: &Packing, scene: &Scene, rule: &PlateRule) -> Result<Cut, DemError> {
    let g = &packing.grains;
    let surface = packing.stats.surface_height;
    let depth = scene.depth_ratio * scene.plate_width;
    let y_line = surface - depth;
    let centre = 0.5 * packing.width;
    let half = 0.5 * scene.plate_width;
    let in_x = |k: usize| (g.pos[k].x - centre).abs() <= half;
    // The row's disks: round(B) of diameter 1, touching, centred on the line.
    let already = g.kind.contains(&Kind::Plate);
    let row: Vec<DVec2> = match rule {
        PlateRule::Row if !already => {
            let n = scene.plate_width.round().max(1.0) as usize;
            (0..n)
                .map(|k| DVec2::new(centre + k as f64 - 0.5 * (n as f64 - 1.0), y_line))
                .collect()
        }
        _ => Vec::new(),
    };
    let width = packing.width;
    let overlaps_row = |k: usize| {
        row.iter().any(|&c| {
            let mut dx = (g.pos[k].x - c.x).abs() % width;
            dx = dx.min(width - dx);
            let dy = g.pos[k].y - c.y;
            (dx * dx + dy * dy).sqrt() < g.radius[k] + 0.5
        })
    };
    #[derive(PartialEq)]
    enum Fate {
        Free,
        Fixed,
        Plate,
        Removed,
    }
    // A packing that already holds its plate ([`with_row_plate`]) keeps it.
    let fate = |k: usize| -> Fate {
        if g.kind[k] != Kind::Free {
            return Fate::Fixed;
        }
        if already {
            return Fate::Free;
        }
        let dy = (g.pos[k].y - y_line).abs();
        match rule {
            PlateRule::Band { half_thickness } if dy <= *half_thickness && in_x(k) => Fate::Plate,
            PlateRule::Crossing if dy <= g.radius[k] && in_x(k) => Fate::Plate,
            PlateRule::Row if overlaps_row(k) => Fate::Removed,
            _ => Fate::Free,
        }
    };
    let mut free = Vec::new();
    let mut fixed = Vec::new();
    let mut order_free = Vec::new();
    let mut order_fixed = Vec::new();
    for k in 0..g.len() {
        match fate(k) {
            Fate::Free => {
                free.push((g.pos[k], g.radius[k]));
                order_free.push(k);
            }
            Fate::Plate => {
                fixed.push((g.pos[k], g.radius[k], Kind::Plate));
                order_fixed.push(k);
            }
            Fate::Fixed => {
                fixed.push((g.pos[k], g.radius[k], g.kind[k]));
                order_fixed.push(k);
            }
            Fate::Removed => {}
        }
    }
    for &c in &row {
        fixed.push((c, 0.5, Kind::Plate));
    }
    let mut grains = Grains::new(&free, &fixed);
    let mut map = vec![None; g.len()];
    for (new, &old) in order_free.iter().chain(order_fixed.iter()).enumerate() {
        map[old] = Some(new as u32);
        if new < grains.n_free {
            grains.vel[new] = g.vel[old];
            grains.spin[new] = g.spin[old];
        }
    }
    let geometry = geometry_of(&grains, surface).ok_or(DemError::EmptyPlate {
        plate_width: scene.plate_width,
        depth,
    })?;
    Ok(Cut {
        grains,
        map,
        geometry,
    })
}

/// The packing with a [`PlateRule::Row`] plate built in and settled around it: the row
/// replaces the free grains it overlaps, then the packing settles again around the plate held
/// still (the preparation's quench drag until the kinetic energy per free grain is below its
/// threshold, then 1 t_g without drag) and its free surface is measured anew. The costly part
/// of a row plate, done once per packing: [`cut`] keeps the plate of such a packing, and
/// [`crate::uplift::initial_system`] does not settle it again.
pub fn with_row_plate(
    packing: &Packing,
    scene: &Scene,
    ctl: &crate::control::Control,
) -> Result<Packing, DemError> {
    let c = cut(packing, scene, &PlateRule::Row)?;
    let history: Vec<(u32, u32, f64)> = packing
        .history
        .iter()
        .filter_map(|&(i, j, s)| {
            let (a, b) = (c.map[i as usize]?, c.map[j as usize]?);
            Some((a.min(b), a.max(b), s))
        })
        .collect();
    let params = scene.packing_params();
    let mut sys = crate::system::System::with_history(
        c.grains,
        crate::neighbours::Domain {
            width: packing.width,
            height: None,
        },
        params.contact_law(),
        params.preparation_time_step(),
        1.0,
        &history,
    );
    crate::packing::resettle(&mut sys, ctl)?;
    let mut stats = packing.stats;
    stats.surface_height = crate::packing::surface_height(&sys.grains, sys.domain.width);
    stats.settle_time += sys.time;
    stats.settle_steps += sys.step;
    stats.ke_per_grain = sys.grains.kinetic_energy() / sys.grains.n_free.max(1) as f64;
    Ok(Packing {
        params: packing.params.clone(),
        width: packing.width,
        history: sys.history(),
        grains: sys.grains,
        stats,
    })
}
