//! How a caller watches and stops a long computation: a progress callback and a cancel flag.

use std::sync::atomic::{AtomicBool, Ordering};

/// Hooks that a caller (the worker, the CLI) passes to long computations.
#[derive(Clone, Copy, Default)]
pub struct Control<'a> {
    /// Called with the fraction done, in [0, 1], about a hundred times per computation.
    pub progress: Option<&'a (dyn Fn(f64) + Sync)>,
    /// When set to true, the computation stops at the next check with `DemError::Cancelled`.
    pub cancel: Option<&'a AtomicBool>,
}

impl<'a> Control<'a> {
    /// No progress reports, no cancellation.
    pub fn none() -> Self {
        Control::default()
    }

    /// Reports `fraction` done.
    pub fn report(&self, fraction: f64) {
        if let Some(f) = self.progress {
            f(fraction.clamp(0.0, 1.0));
        }
    }

    /// Whether the caller asked to stop.
    pub fn cancelled(&self) -> bool {
        self.cancel.is_some_and(|c| c.load(Ordering::Relaxed))
    }
}
