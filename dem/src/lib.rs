//! `dem`: a 2D discrete-element engine for the dynamic uplift test of Athani & Rognon,
//! "Inertial drag in granular media".
//!
//! # Units
//! Everything public is in the paper's reduced units: mass in m (a grain of the mean diameter),
//! length in d (the mean diameter), force in mg, time in t_g = sqrt(d/g), velocity in
//! sqrt(g d), stiffness in mg/d, energy in m g d. Conversions happen at the edges only.
//!
//! # Main types
//! - [`Scene`]: the parameters of one test, with validation ([`Scene::validate`]).
//! - [`packing::prepare`] builds a settled [`Packing`] for a scene's [`PackingParams`];
//!   packings serialise to versioned bytes ([`Packing::to_bytes`]).
//! - [`uplift::run`] runs the test on a packing and returns an [`UpliftResult`].
//! - [`System`] is the time stepper underneath (grains, Verlet list, contact law).
//! - [`vtk`] writes a [`snapshot::Snapshot`] as VTK XML PolyData for ParaView and OVITO.
//! - [`convergence`] compares finished runs across a numerical knob (dt, stiffness, ...) or
//!   the number of realisations: deviation, noise and cost against the finest value.
//!
//! The crate does no I/O, no async and no logging: long computations take a [`Control`]
//! with a progress callback and a cancel flag.

#![warn(missing_docs)]

pub mod analysis;
pub mod bench;
pub mod contact;
pub mod control;
pub mod convergence;
pub mod error;
pub mod fields;
pub mod grains;
pub mod group_fit;
pub mod health;
pub mod lammps;
pub mod motion;
pub mod neighbours;
pub mod packing;
pub mod par;
pub mod plate;
pub mod precision;
pub mod scene;
pub mod snapshot;
pub mod system;
#[cfg(feature = "parallel")]
mod team;
pub mod uplift;
pub mod vtk;
pub mod wave;

pub use control::Control;
pub use error::{DemError, PackingFormatError, SceneError};
pub use packing::Packing;
pub use scene::{Limits, PackingParams, Preset, Scene};
pub use system::System;
pub use uplift::UpliftResult;

/// Version of this engine; part of the identity of every packing and result it produces.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Prepares the scene's packing, then runs its uplift test. Validates the scene first.
pub fn run_scene(scene: &Scene, ctl: &Control) -> Result<(Packing, UpliftResult), DemError> {
    scene.validate(&Limits::default())?;
    let packing = packing::prepare(
        &scene.packing_params(),
        &Control {
            progress: None,
            ..*ctl
        },
    )?;
    let result = uplift::run(scene, &packing, ctl)?;
    Ok((packing, result))
}
