//! The dynamic uplift test: tag the plate in a settled packing, pull it up with the prescribed
//! velocity, and measure the drag F(t), its maximum F0, t_peak and F_post.

use std::ops::ControlFlow;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::analysis;
use crate::control::Control;
use crate::error::DemError;
use crate::grains::Grains;
use crate::health::LedgerReport;
use crate::neighbours::Domain;
use crate::packing::Packing;
use crate::plate::{self, PlateRule};
use crate::scene::Scene;
use crate::snapshot::Snapshot;
use crate::system::System;

pub use crate::motion::PlateMotion;
pub use crate::plate::PlateGeometry;

/// A sample of the time series.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time [t_g].
    pub t: f64,
    /// Plate displacement delta_y [d].
    pub delta_y: f64,
    /// Drag F, positive downward [mg].
    pub f: f64,
}

/// The series F(t), delta_y(t), stored as columns.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Times [t_g].
    pub t: Vec<f64>,
    /// Plate displacements [d].
    pub delta_y: Vec<f64>,
    /// Drag forces, positive downward [mg].
    pub f: Vec<f64>,
}

impl Series {
    fn push(&mut self, s: Sample) {
        self.t.push(s.t);
        self.delta_y.push(s.delta_y);
        self.f.push(s.f);
    }
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// Whether there is no sample.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// Everything one uplift test measures. Units: forces [mg], masses [m], times [t_g], lengths [d].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpliftResult {
    /// Maximum drag F0 over the test [mg].
    pub f0: f64,
    /// Time of the maximum t_peak [t_g].
    pub t_peak: f64,
    /// Plate displacement at the maximum [d].
    pub delta_y_peak: f64,
    /// F_post = (1/4d) integral of F d(delta_y) from 4 d to 8 d [mg]; null when the test
    /// stopped before delta_y = 8 d.
    pub f_post: Option<f64>,
    /// Quasi-static capacity F_s = N_gamma M_h g [mg].
    pub f_s: f64,
    /// Hydrostatic mass M_h = rho B H d, from the measured density and achieved B, H [m].
    pub m_h: f64,
    /// N_gamma = 1 + (H/B) tan 15 deg [-].
    pub n_gamma: f64,
    /// Elastic wave time t_w = (H/d) t_c [t_g], with the achieved H.
    pub t_w: f64,
    /// Bulk density of the packing [m/d^3].
    pub rho: f64,
    /// The plate as cut out of the packing.
    pub plate: PlateGeometry,
    /// Drag at t = 0, which balances the plate weight: about -M_plate g [mg].
    pub f_initial: f64,
    /// Time steps taken [-].
    pub steps: u64,
    /// Time step [t_g].
    pub dt: f64,
    /// Grains in the system, free and prescribed [-].
    pub grains: usize,
    /// Verlet list builds [-].
    pub list_builds: u64,
    /// Largest overlap over the test, as a fraction of the smaller diameter [-].
    pub max_overlap: f64,
    /// Energy ledger at the end.
    pub ledger: LedgerReport,
    /// Wall time of the test, packing excluded [s].
    pub wall_s: f64,
    /// Samples of F and delta_y.
    pub series: Series,
    /// Why the test ended (results stored before this field existed read as displacement).
    #[serde(default)]
    pub stop_reason: StopReason,
    /// Warnings about the trustworthiness of this result (a scene run beyond the safe limits
    /// with `allow_unsafe`, a poor energy ledger closure); empty when there is none.
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Grains and contact forces at t_peak, when the scene asked for them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub snapshot: Option<Snapshot>,
}

/// Why an uplift test ended.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The plate reached `stop_displacement`.
    #[default]
    Displacement,
    /// `stop_time` came first.
    Time,
    /// The early-stop rule `stop_after_peak` fired.
    AfterPeak,
}

/// Energy ledger closure above which a result carries a warning [-]. Sound runs close to
/// 1e-4-2e-4 at the default dt_fraction and to below 1e-2 up to the onset of instability,
/// where the closure jumps to 0.3-0.9 (example `stability_scan`).
pub const LEDGER_WARNING: f64 = 1e-2;

/// Cuts the plate out of a packing: the free grains whose centres lie in the band one d thick
/// at depth H below the measured surface, with |x - L/2| <= B/2. Returns the grains reordered
/// (free first, then floor and plate), the index map old -> new, and the plate geometry.
pub fn tag_plate(
    packing: &Packing,
    scene: &Scene,
) -> Result<(Grains, Vec<u32>, PlateGeometry), DemError> {
    let cut = plate::cut(packing, scene, &PlateRule::default())?;
    // The band removes no grain: every old grain has a new index.
    let map = cut.map.iter().map(|m| m.unwrap_or(u32::MAX)).collect();
    Ok((cut.grains, map, cut.geometry))
}

/// How an uplift test is set up beyond its scene: the modelling choices the paper leaves
/// open, measured against each other in docs/validation.md. The default is what
/// [`run`] does (physics.md's choices).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Options {
    /// Which grains become the plate.
    pub plate: PlateRule,
}

/// Checks that a packing was prepared for this scene's geometry, material and seed: every
/// field of [`crate::PackingParams`] (the scene fields declared `packing`) equal.
pub(crate) fn check_packing(packing: &Packing, scene: &Scene) -> Result<(), DemError> {
    let want = serde_json::to_value(scene.packing_params()).unwrap_or_default();
    let have = serde_json::to_value(&packing.params).unwrap_or_default();
    for f in crate::fields::SCENE_FIELDS.iter().filter(|f| f.packing) {
        let (a, b) = (&have[f.name], &want[f.name]);
        if a != b {
            return Err(DemError::PackingMismatch {
                field: f.name,
                packing: a.to_string(),
                scene: b.to_string(),
            });
        }
    }
    Ok(())
}

/// The system of an uplift test at t = 0 and its plate: the plate made by `options.plate`,
/// the contact history carried over from the packing, the escape ceiling set. A plate rule
/// that disturbs the packing ([`PlateRule::resettles`]) settles it again around the plate held
/// still (drag quench, then 1 t_g without drag) and measures the free surface anew; the clock
/// and the energy ledger then start from that state.
pub fn initial_system(
    scene: &Scene,
    packing: &Packing,
    options: &Options,
    ctl: &Control,
) -> Result<(System, PlateGeometry), DemError> {
    let cut = plate::cut(packing, scene, &options.plate)?;
    let map = &cut.map;
    let history: Vec<(u32, u32, f64)> = packing
        .history
        .iter()
        .filter_map(|&(i, j, s)| {
            let (a, b) = (map[i as usize]?, map[j as usize]?);
            // Swapping a pair flips both its normal and its tangent, so the slip rate, and
            // with it the stored stretch, is the same for (i, j) and (j, i).
            Some((a.min(b), a.max(b), s))
        })
        .collect();
    let domain = Domain {
        width: packing.width,
        height: None,
    };
    let params = scene.packing_params();
    let mut plate = cut.geometry;
    let mut surface = packing.stats.surface_height;
    let built = packing.grains.kind.contains(&crate::grains::Kind::Plate);
    let mut sys = if options.plate.resettles() && !built {
        let mut sys = System::with_history(
            cut.grains,
            domain,
            params.contact_law(),
            params.preparation_time_step(),
            1.0,
            &history,
        );
        crate::packing::resettle(&mut sys, ctl)?;
        surface = crate::packing::surface_height(&sys.grains, sys.domain.width);
        plate = plate::geometry_of(&sys.grains, surface).unwrap_or(plate);
        sys.dt = scene.time_step();
        sys.time = 0.0;
        sys.step = 0;
        let e = sys.total_energy();
        sys.ledger.reset(e);
        sys
    } else {
        System::with_history(
            cut.grains,
            domain,
            params.contact_law(),
            scene.time_step(),
            1.0,
            &history,
        )
    };
    // Escapes: nothing should fly higher than a ballistic grain launched at twice the plate's
    // speed from the surface, plus the plate's travel and a generous margin.
    sys.health.ceiling =
        surface + scene.stop_displacement + 2.0 * (2.0 * scene.v_inf).powi(2) + 50.0;
    Ok((sys, plate))
}

/// Runs the uplift test of `scene` on its settled `packing`.
///
/// The test ends at `stop_displacement`, at `stop_time`, or, when `stop_after_peak` is set,
/// once the plate has risen that far past the largest drag so far (and not before
/// `stop_after_peak_not_before`). With `snapshot_at_peak`
/// the test is replayed (bit-identically) up to the peak step to record the snapshot.
/// The scene must be valid ([`Scene::validate`]) and the packing prepared for it.
pub fn run(scene: &Scene, packing: &Packing, ctl: &Control) -> Result<UpliftResult, DemError> {
    run_with(scene, packing, &Options::default(), ctl)
}

/// [`run`] with the set-up `options` (the modelling choices of [`Options`]).
pub fn run_with(
    scene: &Scene,
    packing: &Packing,
    options: &Options,
    ctl: &Control,
) -> Result<UpliftResult, DemError> {
    run_inner(scene, packing, options, ctl, None)
}

/// What a run records of its frames and who gets them: every `interval` [t_g].
struct Frames<'a> {
    interval: f64,
    on_frame: &'a mut dyn FnMut(Snapshot) -> ControlFlow<()>,
}

/// [`run_with`] that also hands `on_frame` the grains and contact forces (a [`Snapshot`])
/// at t = 0, then every `interval` [t_g] (rounded to whole steps, at least one) and at the
/// last step: the steps at which a series of the same `sample_interval` samples, so frame k
/// is at the time, displacement and drag of sample k. The run keeps no frame: `on_frame`
/// writes or drops each one as it comes (the `dem` binary's `--vtk` writes `.vtp` files);
/// its `Break` stops the run with [`DemError::Cancelled`]. Only `interval > 0` is
/// meaningful; anything else records the first and last frames.
pub fn run_with_frames(
    scene: &Scene,
    packing: &Packing,
    options: &Options,
    ctl: &Control,
    interval: f64,
    on_frame: &mut dyn FnMut(Snapshot) -> ControlFlow<()>,
) -> Result<UpliftResult, DemError> {
    run_inner(
        scene,
        packing,
        options,
        ctl,
        Some(Frames { interval, on_frame }),
    )
}

fn run_inner(
    scene: &Scene,
    packing: &Packing,
    options: &Options,
    ctl: &Control,
    mut frames: Option<Frames<'_>>,
) -> Result<UpliftResult, DemError> {
    let started = Instant::now();
    check_packing(packing, scene)?;
    let (mut sys, plate) = initial_system(scene, packing, options, &Control::none())?;
    let motion = PlateMotion::new(scene.v_inf, scene.tau);
    let dt = sys.dt;
    let duration = scene.duration();
    let steps = (duration / dt).ceil() as u64;
    let by_time = scene
        .stop_time
        .is_some_and(|t| t < motion.time_at(scene.stop_displacement));

    let interval = match scene.sample_interval {
        Some(s) => s,
        None => duration / 1000.0,
    };
    let sample_every = if interval > 0.0 {
        ((interval / dt).round() as u64).max(1)
    } else {
        u64::MAX
    };
    let mut series = Series::default();
    let f_initial = sys.sums.plate_force;
    let mut peak = Sample {
        t: 0.0,
        delta_y: 0.0,
        f: f_initial,
    };
    let mut peak_step = 0u64;
    if interval > 0.0 {
        series.push(peak);
    }
    let mut post = analysis::WindowIntegral::new(4.0, 8.0);
    let mut prev = peak;
    let mut max_overlap = sys.sums.max_overlap;
    let report_every = (steps / 100).max(1);
    let mut stop_reason = if by_time {
        StopReason::Time
    } else {
        StopReason::Displacement
    };
    let frame_every = match &frames {
        Some(f) if f.interval > 0.0 => ((f.interval / dt).round() as u64).max(1),
        _ => u64::MAX,
    };
    // A frame at step n, its time n dt as the series has it.
    let frame = |sys: &System, n: u64, frames: &mut Option<Frames<'_>>| -> Result<(), DemError> {
        if let Some(f) = frames {
            let mut snap = Snapshot::of(sys);
            snap.t = n as f64 * dt;
            if (f.on_frame)(snap).is_break() {
                return Err(DemError::Cancelled {
                    step: n,
                    time: n as f64 * dt,
                });
            }
        }
        Ok(())
    };
    frame(&sys, 0, &mut frames)?;
    let mut taken = 0u64;
    for n in 1..=steps {
        let t = n as f64 * dt;
        sys.advance(motion.state(t))?;
        taken = n;
        let s = Sample {
            t,
            delta_y: sys.plate_state().displacement,
            f: sys.sums.plate_force,
        };
        if s.f > peak.f {
            peak = s;
            peak_step = n;
        }
        post.add(prev.delta_y, prev.f, s.delta_y, s.f);
        prev = s;
        max_overlap = max_overlap.max(sys.sums.max_overlap);
        let early = scene
            .stop_after_peak
            .is_some_and(|a| s.delta_y - peak.delta_y >= a)
            && scene.stop_after_peak_not_before.is_none_or(|t0| t >= t0);
        if n % sample_every == 0 || ((n == steps || early) && interval > 0.0) {
            series.push(s);
        }
        if n % frame_every == 0 || n == steps || early {
            frame(&sys, n, &mut frames)?;
        }
        if early {
            stop_reason = StopReason::AfterPeak;
            break;
        }
        if n % report_every == 0 {
            if ctl.cancelled() {
                return Err(DemError::Cancelled { step: n, time: t });
            }
            ctl.report(n as f64 / steps as f64);
        }
    }
    let snapshot = if scene.snapshot_at_peak {
        Some(replay_to(scene, packing, options, &motion, peak_step, ctl)?)
    } else {
        None
    };
    ctl.report(1.0);
    let rho = packing.stats.bulk_density;
    let m_h = analysis::hydrostatic_mass(rho, plate.width, plate.depth);
    let n_gamma = analysis::n_gamma(plate.depth / plate.width);
    let ledger = sys.ledger.report(sys.total_energy());
    let mut warnings = scene.warnings();
    if ledger.closure > LEDGER_WARNING {
        warnings.push(format!(
            "energy ledger closure {:.1e} exceeds {LEDGER_WARNING:.0e}: the time step is too coarse for this scene (lower dt_fraction)",
            ledger.closure
        ));
    }
    Ok(UpliftResult {
        f0: peak.f,
        t_peak: peak.t,
        delta_y_peak: peak.delta_y,
        f_post: if scene.stop_displacement >= 8.0 && prev.delta_y >= 8.0 - 1e-9 {
            Some(post.mean())
        } else {
            None
        },
        f_s: n_gamma * m_h,
        m_h,
        n_gamma,
        t_w: plate.depth * scene.collision_time(),
        rho,
        plate,
        f_initial,
        steps: taken,
        dt,
        grains: sys.grains.len(),
        list_builds: sys.pairs.builds,
        max_overlap,
        ledger,
        wall_s: started.elapsed().as_secs_f64(),
        series,
        stop_reason,
        warnings,
        snapshot,
    })
}

/// Replays the test from t = 0 for `steps` steps and records the snapshot there. The engine is
/// deterministic, so this is the state the first run had at that step.
fn replay_to(
    scene: &Scene,
    packing: &Packing,
    options: &Options,
    motion: &PlateMotion,
    steps: u64,
    ctl: &Control,
) -> Result<Snapshot, DemError> {
    let (mut sys, _) = initial_system(scene, packing, options, &Control::none())?;
    let dt = sys.dt;
    for n in 1..=steps {
        let t = n as f64 * dt;
        sys.advance(motion.state(t))?;
        if n % 1000 == 0 && ctl.cancelled() {
            return Err(DemError::Cancelled { step: n, time: t });
        }
    }
    let mut snap = Snapshot::of(&sys);
    // The run's times are n dt (not a running sum of dt): t_peak is that of step `steps`.
    snap.t = steps as f64 * dt;
    Ok(snap)
}
