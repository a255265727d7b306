//! A prepared packing as LAMMPS input, so that LAMMPS runs the *identical* initial state with
//! the identical contact law (`bench/lammps/in.uplift-same`, issue "a second opinion").
//!
//! [`export`] cuts the scene's plate out of the packing (the default band rule, as
//! [`crate::uplift::run`] does) and writes
//! - a LAMMPS data file (`atom_style sphere`, 2D): every grain's id, type (1 free, 2 floor,
//!   3 plate), diameter, position and velocity (translation and spin);
//! - its companion include file (`DATA.in`): the contact law and time-step parameters as LAMMPS
//!   variables, and each free grain's mass m (D/d)^2 as a `set atom` line (the density column
//!   of a data file is turned into a mass with a volume formula that differs between LAMMPS
//!   versions and between 2D and 3D; an explicit mass does not).
//!
//! The contact law in LAMMPS' `pair_style granular` terms: `hooke` with k_n = E d, `damping
//! tsuji`, whose damping coefficient is eta_n = alpha(e) sqrt(m* k_n) with Tsuji's polynomial
//! alpha(e), given the `e` for which alpha(e) = 2 zeta, our gamma_n / sqrt(m* k_n)
//! ([`tsuji_coefficient`]), so every pair gets our e_r; `limit_damping` is our no-pull clip;
//! `tangential linear_history` with our k_t = k_n / 2, no tangential damping and our mu.
//!
//! LAMMPS cannot read a contact's tangential history, so both codes start from the packing
//! without it: [`export`] also returns that packing, for `dem run --packing`.

use std::fmt::Write;

use glam::DVec2;

use crate::contact::ContactLaw;
use crate::error::DemError;
use crate::grains::Kind;
use crate::neighbours::Domain;
use crate::packing::Packing;
use crate::plate::{self, PlateGeometry, PlateRule};
use crate::scene::Scene;
use crate::system::{System, DEFAULT_SKIN};

/// Tsuji's fit of the damping coefficient alpha against the restitution e, as LAMMPS'
/// `damping tsuji` evaluates it (pair_granular.cpp):
/// alpha(e) = 1.2728 - 4.2783 e + 11.087 e^2 - 22.348 e^3 + 27.467 e^4 - 18.022 e^5 + 4.8218 e^6.
pub fn tsuji_alpha(e: f64) -> f64 {
    let c = [1.2728, -4.2783, 11.087, -22.348, 27.467, -18.022, 4.8218];
    c.iter().rev().fold(0.0, |acc, &k| acc * e + k)
}

/// The `e` to give LAMMPS' `damping tsuji` so that its damping coefficient alpha(e) sqrt(m* k_n)
/// is ours, 2 zeta sqrt(m* k_n) ([`ContactLaw::gamma_n`]) [-]: the root in [0, 1] of
/// alpha(e) = 2 zeta, by bisection (alpha falls monotonically from 1.2728 at e = 0 to 0 at
/// e = 1). `None` where 2 zeta is out of alpha's range.
pub fn tsuji_coefficient(zeta: f64) -> Option<f64> {
    let target = 2.0 * zeta;
    if !(tsuji_alpha(1.0)..=tsuji_alpha(0.0)).contains(&target) {
        return None;
    }
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if tsuji_alpha(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// LAMMPS' atom type of a grain kind: 1 free, 2 floor, 3 plate.
pub fn atom_type(kind: Kind) -> u8 {
    match kind {
        Kind::Free => 1,
        Kind::Floor => 2,
        Kind::Plate => 3,
    }
}

/// The include file's LAMMPS variables of `scene`'s contact law and time step, and the free
/// surface height `surface` [d]: what contact-same.in and the decks read.
pub fn law_include(scene: &Scene, surface: f64) -> Result<String, DemError> {
    let law: ContactLaw = scene.packing_params().contact_law();
    let e_tsuji = tsuji_coefficient(law.zeta).ok_or_else(|| DemError::NotExportable {
        why: format!(
            "restitution {} needs the damping coefficient 2 zeta = {:.3e}, outside the range of LAMMPS' tsuji fit [{:.1e}, {}]",
            scene.restitution,
            2.0 * law.zeta,
            tsuji_alpha(1.0),
            tsuji_alpha(0.0)
        ),
    })?;
    let mut include = String::new();
    let _ = writeln!(
        include,
        "# The contact law and time step of the dem scene (dem lammps-data); read by in.uplift-same."
    );
    let vars: [(&str, f64, &str); 10] = [
        ("KN", law.k_n, "normal stiffness k_n = E d [mg/d]"),
        ("KT", law.k_t, "tangential stiffness k_t = k_n / 2 [mg/d]"),
        ("MU", law.mu, "Coulomb friction mu [-]"),
        ("ZETA", law.zeta, "our damping ratio, clipped law [-]"),
        ("ETSUJI", e_tsuji, "tsuji's e with alpha(e) = 2 zeta [-]"),
        ("E_R", scene.restitution, "restitution e_r [-]"),
        ("DTF", scene.dt_fraction, "dt / min(t_c, tau, t_p) [-]"),
        ("TC", scene.collision_time(), "t_c = sqrt(m / k_n) [t_g]"),
        ("SKIN", DEFAULT_SKIN, "neighbour skin [d]"),
        ("SURF", surface, "free surface [d]"),
    ];
    for (name, value, doc) in vars {
        let _ = writeln!(include, "variable {name:<7} equal {value:.17e}  # {doc}");
    }
    Ok(include)
}

/// What [`export`] makes.
pub struct Export {
    /// The LAMMPS data file.
    pub data: String,
    /// The include file the deck reads beside it (`DATA.in`).
    pub include: String,
    /// The contact force on every grain at t = 0 [mg], by atom id - 1, from our engine on
    /// the same state (no tangential history): what LAMMPS must compute in its setup.
    pub forces: Vec<DVec2>,
    /// The plate cut out of the packing.
    pub plate: PlateGeometry,
    /// Mean number of loaded contacts per free grain at t = 0, floor and plate contacts
    /// included (the coordination number z) [-].
    pub contacts_per_grain: f64,
    /// The packing without its tangential history, which LAMMPS gets too: the one our side
    /// of a paired run starts from.
    pub packing: Packing,
}

/// The LAMMPS input of `scene` on `packing` (see the module doc).
pub fn export(scene: &Scene, packing: &Packing) -> Result<Export, DemError> {
    let law: ContactLaw = scene.packing_params().contact_law();
    crate::uplift::check_packing(packing, scene)?;
    let mut bare = packing.clone();
    bare.history.clear();
    let cut = plate::cut(&bare, scene, &PlateRule::default())?;
    let g = &cut.grains;
    let width = packing.width;
    let sys = System::with_history(
        g.clone(),
        Domain {
            width,
            height: None,
        },
        law,
        scene.time_step(),
        1.0,
        &[],
    );
    let mut forces = vec![DVec2::ZERO; g.len()];
    let mut ends = 0usize;
    for (i, j, on_i, _) in sys.contact_forces() {
        forces[i] += on_i;
        forces[j] -= on_i;
        ends += usize::from(g.kind[i] == Kind::Free) + usize::from(g.kind[j] == Kind::Free);
    }
    let free = g.kind.iter().filter(|k| **k == Kind::Free).count();
    let (mut ylo, mut yhi) = (f64::INFINITY, f64::NEG_INFINITY);
    for k in 0..g.len() {
        ylo = ylo.min(g.pos[k].y - g.radius[k]);
        yhi = yhi.max(g.pos[k].y + g.radius[k]);
    }
    let mut data = String::new();
    let _ = writeln!(
        data,
        "LAMMPS data file of a dem packing: {} grains, plate of {} grains (dem lammps-data)\n",
        g.len(),
        cut.geometry.grains
    );
    let _ = writeln!(data, "{} atoms\n3 atom types\n", g.len());
    let _ = writeln!(data, "0 {width:.17e} xlo xhi");
    let _ = writeln!(data, "{:.17e} {:.17e} ylo yhi", ylo - 1.0, yhi + 5.0);
    let _ = writeln!(data, "-0.5 0.5 zlo zhi\n\nAtoms # sphere\n");
    for k in 0..g.len() {
        let x = g.pos[k].x.rem_euclid(width);
        let _ = writeln!(
            data,
            "{} {} {:.17e} 1 {x:.17e} {:.17e} 0",
            k + 1,
            atom_type(g.kind[k]),
            2.0 * g.radius[k],
            g.pos[k].y
        );
    }
    let _ = writeln!(data, "\nVelocities\n");
    for k in 0..g.len() {
        let _ = writeln!(
            data,
            "{} {:.17e} {:.17e} 0 0 0 {:.17e}",
            k + 1,
            g.vel[k].x,
            g.vel[k].y,
            g.spin[k]
        );
    }
    let mut include = law_include(scene, packing.stats.surface_height)?;
    let _ = writeln!(include, "# Each free grain's mass m (D/d)^2 [m].");
    for k in 0..g.len() {
        if g.kind[k] == Kind::Free {
            let _ = writeln!(include, "set atom {} mass {:.17e}", k + 1, g.mass[k]);
        }
    }
    Ok(Export {
        data,
        include,
        forces,
        plate: cut.geometry,
        contacts_per_grain: ends as f64 / free.max(1) as f64,
        packing: bare,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::damping_ratio_for_restitution;

    #[test]
    fn the_tsuji_coefficient_gives_our_damping_where_the_fit_reaches() {
        // Tsuji's alpha spans [alpha(1), alpha(0)] = [3e-4, 1.2728]: 2 zeta = 1.2728 is our
        // clipped law's e_r = 0.234, so e_r from 0.25 to 0.95 is within reach.
        for k in 0..=14 {
            let e_r = 0.25 + 0.05 * k as f64;
            let zeta = damping_ratio_for_restitution(e_r);
            let e = tsuji_coefficient(zeta).expect("in range");
            assert!((tsuji_alpha(e) - 2.0 * zeta).abs() < 1e-12, "e_r {e_r}");
        }
        // Below 0.234 the damping is beyond the fit: refused, not clipped.
        assert!(tsuji_coefficient(damping_ratio_for_restitution(0.2)).is_none());
        assert!(tsuji_coefficient(damping_ratio_for_restitution(0.24)).is_some());
    }
}
