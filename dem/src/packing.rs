//! Preparing the settled packing, as the paper does: grains placed at random without contact
//! in a loose configuration, settled under gravity with a background drag -xi v (terminal
//! velocity v_max = m g / xi) until the kinetic energy is virtually zero, then the drag is
//! switched off and the packing relaxes briefly.
//!
//! The packing is a pure function of its [`PackingParams`]: the same parameters give the same
//! bytes ([`Packing::to_bytes`]), on any number of threads.

use glam::DVec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::control::Control;
use crate::error::{DemError, PackingFormatError};
use crate::grains::{Grains, Kind};
use crate::neighbours::Domain;
use crate::scene::PackingParams;
use crate::system::{PlateState, System};

/// Time step of the preparation's final relaxation as a fraction of t_c (the paper's 1/20,
/// that of the uplift tests) [-].
pub const PREPARATION_DT_FRACTION: f64 = 0.05;

/// Time step of the fall and the quench as a fraction of t_c [-], at most the contact law's
/// safe limit (`Scene::safe_dt_fraction`). While the drag brings the grains to rest only the
/// end state matters, and that is a static balance of forces that does not depend on dt; the
/// relaxation at [`PREPARATION_DT_FRACTION`] then settles the contacts at the uplift's dt.
pub const FALL_DT_FRACTION: f64 = 0.125;

/// How grains are first placed, loose and without contact.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placement {
    /// A square lattice of pitch 1.05 D_max, each grain jittered in its cell (packing fraction
    /// about 0.4): the straightforward start, kept for comparison.
    Lattice,
    /// Rows filled left to right with the grains' own diameters and random gaps of 0.02-0.12 d
    /// (packing fraction about 0.55): less height to fall, same random, contact-free start.
    Rows,
}

/// How the packing is settled. Defaults are the documented protocol; its name and version,
/// [`PREPARATION_PROTOCOL`], are part of a packing's identity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Protocol {
    /// Initial placement.
    pub placement: Placement,
    /// Terminal velocity of the background drag while the grains fall, v_max = m g / xi
    /// [sqrt(g d)].
    pub terminal_velocity: f64,
    /// Kinetic energy per free grain below which the fall counts as over and the quench
    /// starts [m g d].
    pub quench_below: f64,
    /// Drag rate of the quench on velocities and spins [1/t_g]; the paper's drag is the
    /// translational part, a stronger one once the grains are in place.
    pub quench_rate: f64,
    /// Drag rate of the quench on spins [1/t_g]. Surface grains that roll on the free
    /// surface are what the settling waits for (nothing else stops a rolling disk); a spin
    /// drag of the order of their rocking frequency stops them soonest, a much stronger one
    /// only freezes them until the drag is released.
    pub quench_spin_rate: f64,
    /// Kinetic energy per free grain below which the packing counts as settled [m g d].
    pub ke_threshold: f64,
    /// Longest settling allowed before giving up [t_g].
    pub max_time: f64,
    /// Relaxation without drag after settling [t_g].
    pub relax_time: f64,
    /// Time step of the fall and quench as a fraction of t_c, capped by the contact law's safe
    /// limit [-]; the relaxation runs at [`PREPARATION_DT_FRACTION`].
    pub fall_dt_fraction: f64,
}

/// Name and version of the settling protocol, part of a packing's identity.
pub const PREPARATION_PROTOCOL: &str = "rows-fall-quench-v3";

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            placement: Placement::Rows,
            terminal_velocity: 1.5,
            quench_below: 1e-3,
            quench_rate: 1.5,
            quench_spin_rate: 1.5,
            ke_threshold: 1e-7,
            max_time: 600.0,
            relax_time: 1.0,
            fall_dt_fraction: FALL_DT_FRACTION,
        }
    }
}

impl Protocol {
    /// The straightforward protocol: lattice start, fall at v_max = 1 with the same drag until
    /// the kinetic energy is below the threshold.
    pub fn straightforward() -> Self {
        Protocol {
            placement: Placement::Lattice,
            terminal_velocity: 1.0,
            quench_below: 0.0,
            quench_rate: 1.0,
            quench_spin_rate: 0.0,
            fall_dt_fraction: PREPARATION_DT_FRACTION,
            ..Protocol::default()
        }
    }
}

/// Statistics measured on the settled packing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PackingStats {
    /// Area fraction of grains in the bulk (2 d above the floor to 2 d below the surface) [-].
    pub packing_fraction: f64,
    /// Bulk density rho: grain mass per unit area in the same band [m/d^2, i.e. m/d^3 per unit
    /// depth d].
    pub bulk_density: f64,
    /// Height of the free surface above the floor's centre line: mean over columns one d wide
    /// of the top of the highest grain [d].
    pub surface_height: f64,
    /// Simulated settling time, relaxation included [t_g].
    pub settle_time: f64,
    /// Time steps of the preparation [-].
    pub settle_steps: u64,
    /// Kinetic energy per free grain at the end [m g d].
    pub ke_per_grain: f64,
}

/// A settled packing: free grains and the fixed floor, with the contact history.
#[derive(Clone, Debug, PartialEq)]
pub struct Packing {
    /// What it was prepared for.
    pub params: PackingParams,
    /// Domain width L [d].
    pub width: f64,
    /// Free grains then floor grains.
    pub grains: Grains,
    /// Tangential stretch of the contacts: (i, j, xi [d]).
    pub history: Vec<(u32, u32, f64)>,
    /// Measured statistics.
    pub stats: PackingStats,
}

/// Places the floor and the loose grains, settles them and measures the result.
pub fn prepare(params: &PackingParams, ctl: &Control) -> Result<Packing, DemError> {
    prepare_with(params, &Protocol::default(), ctl)
}

/// [`prepare`] with an explicit protocol.
pub fn prepare_with(
    params: &PackingParams,
    protocol: &Protocol,
    ctl: &Control,
) -> Result<Packing, DemError> {
    let width = params.domain_width();
    let grains = loose_configuration(params, protocol.placement);
    let domain = Domain {
        width,
        height: None,
    };
    let law = params.contact_law();
    let dt = params.fall_time_step(protocol.fall_dt_fraction);
    let mut sys = System::new(grains, domain, law, dt, 1.0);
    sys.drag_rate = Some(1.0 / protocol.terminal_velocity);
    let at_rest = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    let n_free = sys.grains.n_free as f64;
    let check = ((0.25 / dt) as u64).max(1); // every 0.25 t_g
    let log_span = (1.0 / protocol.ke_threshold).ln();
    let mut quenching = false;
    loop {
        sys.advance(at_rest)?;
        if sys.step.is_multiple_of(check) {
            if ctl.cancelled() {
                return Err(DemError::Cancelled {
                    step: sys.step,
                    time: sys.time,
                });
            }
            let ke = sys.grains.kinetic_energy() / n_free;
            // Progress: the kinetic energy falls exponentially; report its log-distance.
            ctl.report(0.95 * ((1.0 / ke.max(1e-300)).ln() / log_span).clamp(0.0, 1.0));
            if sys.time > 1.0 && ke < protocol.ke_threshold {
                break;
            }
            if !quenching && sys.time > 1.0 && ke < protocol.quench_below {
                quenching = true;
                sys.drag_rate = Some(protocol.quench_rate);
                sys.spin_drag_rate = Some(protocol.quench_spin_rate);
            }
            if sys.time > protocol.max_time {
                return Err(DemError::NotSettled {
                    ke_per_grain: ke,
                    time: sys.time,
                    threshold: protocol.ke_threshold,
                });
            }
        }
    }
    sys.drag_rate = None;
    sys.spin_drag_rate = None;
    let dt = params.preparation_time_step();
    sys.dt = dt;
    let relax_steps = (protocol.relax_time / dt).ceil() as u64;
    for _ in 0..relax_steps {
        sys.advance(at_rest)?;
    }
    ctl.report(1.0);
    let stats = measure(&sys, sys.step);
    Ok(Packing {
        params: params.clone(),
        width,
        history: sys.history(),
        grains: sys.grains,
        stats,
    })
}

/// Floor grains (diameter d, touching, centres on y = 0) and the free grains, placed without
/// contact as `placement` says, each with a small random velocity (|v_x|, |v_y| < 0.1).
fn loose_configuration(params: &PackingParams, placement: Placement) -> Grains {
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let width = params.domain_width();
    let p = params.polydispersity;
    let n_free = params.free_grain_count();
    let radii: Vec<f64> = (0..n_free)
        .map(|_| 0.5 * (1.0 + p * (2.0 * rng.gen::<f64>() - 1.0)))
        .collect();
    let r_max = 0.5 * (1.0 + p);
    let mut free = Vec::with_capacity(n_free);
    match placement {
        Placement::Lattice => {
            let pitch = 2.0 * r_max * 1.05 + 0.02;
            let per_row = (width / pitch).floor().max(1.0) as usize;
            let pitch_x = width / per_row as f64;
            for (k, &r) in radii.iter().enumerate() {
                let (row, col) = (k / per_row, k % per_row);
                let room_x = (0.5 * pitch_x - r - 0.005).max(0.0);
                let room_y = (0.5 * pitch - r - 0.005).max(0.0);
                let x = (col as f64 + 0.5) * pitch_x + room_x * (2.0 * rng.gen::<f64>() - 1.0);
                let y = 0.55 + (row as f64 + 0.5) * pitch + room_y * (2.0 * rng.gen::<f64>() - 1.0);
                free.push((DVec2::new(x, y), r));
            }
        }
        Placement::Rows => {
            // Each row is a band of height 2 R_max + 0.05; grains sit side by side along x
            // with random gaps, each at a random height inside the band.
            let band = 2.0 * r_max + 0.05;
            let mut row_base = 0.55;
            let mut k = 0;
            while k < n_free {
                let mut x = 0.0;
                while k < n_free {
                    let r = radii[k];
                    let centre = x + 0.02 + 0.1 * rng.gen::<f64>() + r;
                    // The row's last grain keeps a gap to the first one's periodic image.
                    if centre + r + 0.02 > width {
                        break;
                    }
                    let y = row_base + r + (band - 2.0 * r) * rng.gen::<f64>();
                    free.push((DVec2::new(centre, y), r));
                    x = centre + r;
                    k += 1;
                }
                row_base += band;
            }
        }
    }
    let n_floor = width.ceil() as usize;
    let floor_pitch = width / n_floor as f64;
    let floor: Vec<(DVec2, f64, Kind)> = (0..n_floor)
        .map(|k| {
            (
                DVec2::new((k as f64 + 0.5) * floor_pitch, 0.0),
                0.5,
                Kind::Floor,
            )
        })
        .collect();
    let mut grains = Grains::new(&free, &floor);
    for v in grains.vel.iter_mut().take(n_free) {
        *v = 0.1 * DVec2::new(2.0 * rng.gen::<f64>() - 1.0, 2.0 * rng.gen::<f64>() - 1.0);
    }
    grains
}

/// Surface height, bulk density and packing fraction of a settled system.
fn measure(sys: &System, steps: u64) -> PackingStats {
    let g = &sys.grains;
    let surface = surface_height(g, sys.domain.width);
    let (lo, hi) = (2.0, surface - 2.0);
    let mut mass = 0.0;
    let mut area = 0.0;
    for k in 0..g.n_free {
        let y = g.pos[k].y;
        if y >= lo && y < hi {
            mass += g.mass[k];
            area += std::f64::consts::PI * g.radius[k] * g.radius[k];
        }
    }
    let band = sys.domain.width * (hi - lo).max(1e-9);
    PackingStats {
        packing_fraction: area / band,
        bulk_density: mass / band,
        surface_height: surface,
        settle_time: sys.time,
        settle_steps: steps,
        ke_per_grain: g.kinetic_energy() / g.n_free.max(1) as f64,
    }
}

/// Free surface: the mean, over columns about one d wide, of the top y + R of the highest free
/// grain whose centre lies in the column [d].
pub fn surface_height(g: &Grains, width: f64) -> f64 {
    let bins = width.floor().max(1.0) as usize;
    let bin_w = width / bins as f64;
    let mut top = vec![f64::NEG_INFINITY; bins];
    for k in 0..g.n_free {
        let b = ((g.pos[k].x / bin_w) as usize).min(bins - 1);
        top[b] = top[b].max(g.pos[k].y + g.radius[k]);
    }
    let filled: Vec<f64> = top.into_iter().filter(|t| t.is_finite()).collect();
    filled.iter().sum::<f64>() / filled.len().max(1) as f64
}

const MAGIC: &[u8; 8] = b"DEMPACK\0";
/// Version of the byte format written by [`Packing::to_bytes`].
pub const FORMAT_VERSION: u32 = 1;

/// FNV-1a 64-bit hash, the checksum of the byte format.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl Packing {
    /// Serialises the packing: magic, format version, parameters (JSON), grains (x, y, vx, vy,
    /// spin, radius as little-endian f64, kind as u8), contact history, statistics, checksum.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(64 + self.grains.len() * 49 + self.history.len() * 16);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let params = serde_json::to_vec(&self.params).unwrap_or_default();
        b.extend_from_slice(&(params.len() as u32).to_le_bytes());
        b.extend_from_slice(&params);
        b.extend_from_slice(&self.width.to_le_bytes());
        let g = &self.grains;
        b.extend_from_slice(&(g.len() as u32).to_le_bytes());
        b.extend_from_slice(&(g.n_free as u32).to_le_bytes());
        for k in 0..g.len() {
            for v in [
                g.pos[k].x,
                g.pos[k].y,
                g.vel[k].x,
                g.vel[k].y,
                g.spin[k],
                g.radius[k],
            ] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.push(g.kind[k] as u8);
        }
        b.extend_from_slice(&(self.history.len() as u32).to_le_bytes());
        for &(i, j, s) in &self.history {
            b.extend_from_slice(&i.to_le_bytes());
            b.extend_from_slice(&j.to_le_bytes());
            b.extend_from_slice(&s.to_le_bytes());
        }
        let st = &self.stats;
        for v in [
            st.packing_fraction,
            st.bulk_density,
            st.surface_height,
            st.settle_time,
            st.ke_per_grain,
        ] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&st.settle_steps.to_le_bytes());
        let sum = fnv1a(&b);
        b.extend_from_slice(&sum.to_le_bytes());
        b
    }

    /// Reads bytes written by [`Packing::to_bytes`], checking magic, version and checksum.
    pub fn from_bytes(bytes: &[u8]) -> Result<Packing, PackingFormatError> {
        use PackingFormatError as E;
        if bytes.len() < 8 + 4 + 8 || &bytes[..8] != MAGIC {
            return Err(E::BadMagic);
        }
        let body = &bytes[..bytes.len() - 8];
        let stored = u64::from_le_bytes(
            bytes[bytes.len() - 8..]
                .try_into()
                .map_err(|_| E::BadMagic)?,
        );
        let mut r = Reader { b: body, at: 8 };
        let version = r.u32()?;
        if version != FORMAT_VERSION {
            return Err(E::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let computed = fnv1a(body);
        if computed != stored {
            return Err(E::Checksum { stored, computed });
        }
        let plen = r.u32()? as usize;
        let params: PackingParams = serde_json::from_slice(r.take(plen)?)
            .map_err(|e| E::Corrupt(format!("parameters: {e}")))?;
        let width = r.f64()?;
        let n = r.u32()? as usize;
        let n_free = r.u32()? as usize;
        if n_free > n || n > body.len() / 49 {
            return Err(E::Corrupt(format!("grain counts {n_free} / {n}")));
        }
        let mut free = Vec::with_capacity(n_free);
        let mut fixed = Vec::new();
        let mut kin = Vec::with_capacity(n);
        for k in 0..n {
            let (x, y, vx, vy, w, rad) =
                (r.f64()?, r.f64()?, r.f64()?, r.f64()?, r.f64()?, r.f64()?);
            let kind = match r.u8()? {
                0 => Kind::Free,
                1 => Kind::Floor,
                2 => Kind::Plate,
                other => return Err(E::Corrupt(format!("grain {k} has kind {other}"))),
            };
            if (kind == Kind::Free) != (k < n_free) {
                return Err(E::Corrupt(format!("grain {k} out of order")));
            }
            if !(rad > 0.0 && x.is_finite() && y.is_finite()) {
                return Err(E::Corrupt(format!("grain {k} has bad geometry")));
            }
            if kind == Kind::Free {
                free.push((DVec2::new(x, y), rad));
            } else {
                fixed.push((DVec2::new(x, y), rad, kind));
            }
            kin.push((DVec2::new(vx, vy), w));
        }
        let mut grains = Grains::new(&free, &fixed);
        for (k, (v, w)) in kin.into_iter().enumerate() {
            grains.vel[k] = v;
            grains.spin[k] = w;
        }
        let nh = r.u32()? as usize;
        if nh > body.len() / 16 {
            return Err(E::Corrupt(format!("history length {nh}")));
        }
        let mut history = Vec::with_capacity(nh);
        for _ in 0..nh {
            let (i, j, s) = (r.u32()?, r.u32()?, r.f64()?);
            if i as usize >= n || j as usize >= n || i >= j {
                return Err(E::Corrupt(format!("history pair ({i}, {j})")));
            }
            history.push((i, j, s));
        }
        let stats = PackingStats {
            packing_fraction: r.f64()?,
            bulk_density: r.f64()?,
            surface_height: r.f64()?,
            settle_time: r.f64()?,
            ke_per_grain: r.f64()?,
            settle_steps: r.u64()?,
        };
        if r.at != body.len() {
            return Err(E::Corrupt("trailing bytes".into()));
        }
        Ok(Packing {
            params,
            width,
            grains,
            history,
            stats,
        })
    }
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], PackingFormatError> {
        if self.at + n > self.b.len() {
            return Err(PackingFormatError::Corrupt("unexpected end".into()));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, PackingFormatError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, PackingFormatError> {
        let mut a = [0u8; 4];
        a.copy_from_slice(self.take(4)?);
        Ok(u32::from_le_bytes(a))
    }
    fn u64(&mut self) -> Result<u64, PackingFormatError> {
        let mut a = [0u8; 8];
        a.copy_from_slice(self.take(8)?);
        Ok(u64::from_le_bytes(a))
    }
    fn f64(&mut self) -> Result<f64, PackingFormatError> {
        Ok(f64::from_bits(self.u64()?))
    }
}

/// Settles a disturbed packing around a plate held still: the preparation's quench drag
/// ([`crate::packing::Protocol`]'s rates) until the kinetic energy per free grain is below its
/// threshold (at least 0.5 t_g, at most the protocol's longest settling), then its relaxation
/// without drag.
pub(crate) fn resettle(sys: &mut System, ctl: &Control) -> Result<(), DemError> {
    let protocol = crate::packing::Protocol::default();
    let still = PlateState {
        displacement: 0.0,
        velocity: 0.0,
    };
    sys.drag_rate = Some(protocol.quench_rate);
    sys.spin_drag_rate = Some(protocol.quench_spin_rate);
    let check = ((0.25 / sys.dt) as u64).max(1);
    let n_free = sys.grains.n_free.max(1) as f64;
    loop {
        sys.advance(still)?;
        if sys.step.is_multiple_of(check) {
            if ctl.cancelled() {
                return Err(DemError::Cancelled {
                    step: sys.step,
                    time: sys.time,
                });
            }
            let ke = sys.grains.kinetic_energy() / n_free;
            if sys.time > 0.5 && ke < protocol.ke_threshold {
                break;
            }
            if sys.time > protocol.max_time {
                return Err(DemError::NotSettled {
                    ke_per_grain: ke,
                    time: sys.time,
                    threshold: protocol.ke_threshold,
                });
            }
        }
    }
    sys.drag_rate = None;
    sys.spin_drag_rate = None;
    let steps = (protocol.relax_time / sys.dt).ceil() as u64;
    for _ in 0..steps {
        sys.advance(still)?;
    }
    Ok(())
}

/// The preparation's time steps and cost, with the protocol's constants (here, so that the
/// scene depends on nothing of the preparation).
impl PackingParams {
    /// Time step of the preparation's relaxation, 1/20 of t_c [t_g].
    pub fn preparation_time_step(&self) -> f64 {
        PREPARATION_DT_FRACTION * (1.0 / self.youngs_modulus).sqrt()
    }

    /// Time step of the fall and quench: `fraction` of t_c, at most the contact law's safe
    /// fraction ([`Scene::safe_dt_fraction`]) [t_g].
    pub fn fall_time_step(&self, fraction: f64) -> f64 {
        let safe = crate::scene::safe_dt_fraction(self.restitution, self.polydispersity);
        fraction.min(safe) * (1.0 / self.youngs_modulus).sqrt()
    }

    /// Expected grain-steps of preparing this packing with the default protocol [-]: the
    /// settling at the fall time step, then 1 t_g of relaxation at the preparation step.
    pub fn estimated_grain_steps(&self) -> f64 {
        let grains = self.free_grain_count() as f64 + self.domain_width().ceil();
        let fall = self.fall_time_step(FALL_DT_FRACTION);
        grains * (self.estimated_settle_time() / fall + 1.0 / self.preparation_time_step())
    }
}
