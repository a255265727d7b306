//! Typed errors of the engine: bad scenes, unreadable packings, and runs that go unstable.

use thiserror::Error;

/// A scene field outside what the engine accepts. `field` is the JSON name of the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SceneError {
    /// NaN or an infinity.
    #[error("{field}: must be a finite number, got {value}")]
    NotFinite {
        /// The field's JSON name.
        field: &'static str,
        /// The value given.
        value: f64,
    },
    /// A finite value outside the allowed range.
    #[error("{field}: {value} is outside the allowed range {allowed}")]
    OutOfRange {
        /// The field's JSON name.
        field: &'static str,
        /// The value given.
        value: f64,
        /// The allowed range, in words (with its unit or the rule it breaks).
        allowed: String,
    },
    /// A field that this combination of other fields requires.
    #[error("{field}: required because {why}")]
    Missing {
        /// The missing field's JSON name.
        field: &'static str,
        /// Which other fields require it.
        why: &'static str,
    },
    /// The scene would need more work than the configured limits allow.
    #[error("{field}: the scene needs {needed:.3e} {what}, more than the limit {limit:.3e}")]
    TooLarge {
        /// The field that drives the cost (plate_width for grains, the stop rule for steps).
        field: &'static str,
        /// What is counted ("grains", "time steps").
        what: &'static str,
        /// How many the scene needs [-].
        needed: f64,
        /// The limit ([`crate::Limits`]) [-].
        limit: f64,
    },
}

impl SceneError {
    /// The JSON name of the offending field.
    pub fn field(&self) -> &'static str {
        match self {
            SceneError::NotFinite { field, .. }
            | SceneError::OutOfRange { field, .. }
            | SceneError::Missing { field, .. }
            | SceneError::TooLarge { field, .. } => field,
        }
    }
}

/// A packing file or buffer that cannot be read back.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PackingFormatError {
    /// The bytes do not start with a packing's magic bytes.
    #[error("not a dem packing (bad magic bytes)")]
    BadMagic,
    /// A format version this build cannot read.
    #[error("packing format version {found} is not supported (this build reads {supported})")]
    UnsupportedVersion {
        /// The version in the bytes.
        found: u32,
        /// The version this build reads and writes.
        supported: u32,
    },
    /// Too few bytes, or bytes that do not decode (what is wrong, in words).
    #[error("packing data is truncated or corrupt: {0}")]
    Corrupt(String),
    /// The checksum in the bytes is not that of their contents.
    #[error("packing checksum mismatch: stored {stored:016x}, computed {computed:016x}")]
    Checksum {
        /// The checksum stored in the bytes.
        stored: u64,
        /// The checksum of the contents read.
        computed: u64,
    },
}

/// A run that cannot go on. Every variant of an unstable run names the quantity, the step and
/// the simulated time at which it was detected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DemError {
    /// The scene is refused (see [`SceneError`]).
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// A packing's bytes cannot be read (see [`PackingFormatError`]).
    #[error(transparent)]
    PackingFormat(#[from] PackingFormatError),
    /// A position, velocity or force became NaN or infinite.
    #[error("unstable: non-finite {quantity} of grain {grain} at step {step} (t = {time:.6} t_g)")]
    NonFinite {
        /// Which quantity ("position", "velocity", "plate force").
        quantity: &'static str,
        /// The grain's index [-].
        grain: usize,
        /// The time step [-].
        step: u64,
        /// The simulated time [t_g].
        time: f64,
    },
    /// Two grains overlap by more than the allowed fraction of their smaller diameter.
    #[error(
        "unstable: overlap {overlap:.4} of the smaller diameter exceeds {limit} at step {step} (t = {time:.6} t_g); lower dt_fraction or raise youngs_modulus"
    )]
    Overlap {
        /// The overlap, as a fraction of the smaller diameter [-].
        overlap: f64,
        /// The largest overlap allowed, same unit [-].
        limit: f64,
        /// The time step [-].
        step: u64,
        /// The simulated time [t_g].
        time: f64,
    },
    /// A grain left the domain (fell through the floor or flew beyond the ceiling).
    #[error("unstable: grain {grain} escaped the domain at y = {y:.3} d at step {step} (t = {time:.6} t_g)")]
    Escaped {
        /// The grain's index [-].
        grain: usize,
        /// Its height [d].
        y: f64,
        /// The time step [-].
        step: u64,
        /// The simulated time [t_g].
        time: f64,
    },
    /// The packing did not come to rest within the allowed settling time.
    #[error("packing did not settle: kinetic energy per grain {ke_per_grain:.3e} m g d after {time:.1} t_g (threshold {threshold:.1e})")]
    NotSettled {
        /// Kinetic energy per free grain at the end [m g d].
        ke_per_grain: f64,
        /// Settling time spent [t_g].
        time: f64,
        /// The kinetic energy per grain that counts as settled [m g d].
        threshold: f64,
    },
    /// The plate band of the packing holds no grain.
    #[error("no grain lies in the plate band (B = {plate_width} d at depth H = {depth} d)")]
    EmptyPlate {
        /// Plate width B [d].
        plate_width: f64,
        /// Plate depth H [d].
        depth: f64,
    },
    /// The packing given does not belong to the scene.
    #[error("packing mismatch: the packing was prepared for {field} = {packing}, the scene asks {scene}")]
    PackingMismatch {
        /// The packing parameter that differs.
        field: &'static str,
        /// Its value in the packing.
        packing: String,
        /// Its value in the scene.
        scene: String,
    },
    /// The scene cannot be handed to another code (LAMMPS) with the same contact law.
    #[error("cannot write the scene for LAMMPS: {why}")]
    NotExportable {
        /// Why, in words.
        why: String,
    },
    /// The caller raised the cancellation flag.
    #[error("cancelled at step {step} (t = {time:.6} t_g)")]
    Cancelled {
        /// The time step [-].
        step: u64,
        /// The simulated time [t_g].
        time: f64,
    },
}

impl DemError {
    /// True when the error follows from the scene and packing alone: the engine is
    /// deterministic, so running the same job again (on any machine or thread count) fails
    /// the same way. False for a cancellation and for unreadable packing bytes (a transfer
    /// can corrupt them).
    pub fn is_deterministic(&self) -> bool {
        !matches!(
            self,
            DemError::Cancelled { .. } | DemError::PackingFormat(_)
        )
    }
}
