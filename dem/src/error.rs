//! Typed errors of the engine: bad scenes, unreadable packings, and runs that go unstable.

use thiserror::Error;

/// A scene field outside what the engine accepts. `field` is the JSON name of the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SceneError {
    /// NaN or an infinity.
    #[error("{field}: must be a finite number, got {value}")]
    NotFinite { field: &'static str, value: f64 },
    /// A finite value outside the allowed range.
    #[error("{field}: {value} is outside the allowed range {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: String,
    },
    /// A field that this combination of other fields requires.
    #[error("{field}: required because {why}")]
    Missing {
        field: &'static str,
        why: &'static str,
    },
    /// The scene would need more work than the configured limits allow.
    #[error("{field}: the scene needs {needed:.3e} {what}, more than the limit {limit:.3e}")]
    TooLarge {
        field: &'static str,
        what: &'static str,
        needed: f64,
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
    #[error("not a dem packing (bad magic bytes)")]
    BadMagic,
    #[error("packing format version {found} is not supported (this build reads {supported})")]
    UnsupportedVersion { found: u32, supported: u32 },
    #[error("packing data is truncated or corrupt: {0}")]
    Corrupt(String),
    #[error("packing checksum mismatch: stored {stored:016x}, computed {computed:016x}")]
    Checksum { stored: u64, computed: u64 },
}

/// A run that cannot go on. Every variant of an unstable run names the quantity, the step and
/// the simulated time at which it was detected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DemError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    PackingFormat(#[from] PackingFormatError),
    /// A position, velocity or force became NaN or infinite.
    #[error("unstable: non-finite {quantity} of grain {grain} at step {step} (t = {time:.6} t_g)")]
    NonFinite {
        quantity: &'static str,
        grain: usize,
        step: u64,
        time: f64,
    },
    /// Two grains overlap by more than the allowed fraction of their smaller diameter.
    #[error(
        "unstable: overlap {overlap:.4} of the smaller diameter exceeds {limit} at step {step} (t = {time:.6} t_g); lower dt_fraction or raise youngs_modulus"
    )]
    Overlap {
        overlap: f64,
        limit: f64,
        step: u64,
        time: f64,
    },
    /// A grain left the domain (fell through the floor or flew beyond the ceiling).
    #[error("unstable: grain {grain} escaped the domain at y = {y:.3} d at step {step} (t = {time:.6} t_g)")]
    Escaped {
        grain: usize,
        y: f64,
        step: u64,
        time: f64,
    },
    /// The packing did not come to rest within the allowed settling time.
    #[error("packing did not settle: kinetic energy per grain {ke_per_grain:.3e} m g d after {time:.1} t_g (threshold {threshold:.1e})")]
    NotSettled {
        ke_per_grain: f64,
        time: f64,
        threshold: f64,
    },
    /// The plate band of the packing holds no grain.
    #[error("no grain lies in the plate band (B = {plate_width} d at depth H = {depth} d)")]
    EmptyPlate { plate_width: f64, depth: f64 },
    /// The packing given does not belong to the scene.
    #[error("packing mismatch: the packing was prepared for {field} = {packing}, the scene asks {scene}")]
    PackingMismatch {
        field: &'static str,
        packing: String,
        scene: String,
    },
    /// The caller raised the cancellation flag.
    #[error("cancelled at step {step} (t = {time:.6} t_g)")]
    Cancelled { step: u64, time: f64 },
}
