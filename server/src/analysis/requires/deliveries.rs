//! What a sweep's tests deliver of each output ([`Plan::deliveries`], one [`Delivery`] per
//! output) and why one scene does not deliver one ([`shortfall`], the rule that
//! [`Plan::check`] refuses an explicit field with).

use dem::Scene;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{time_to_8d, Plan, Tally};
use crate::definition::Output;
use crate::error::join;

/// Why one uplift test does not deliver an output: the scene field that prevents it.
#[derive(Clone, Debug, PartialEq)]
pub struct Shortfall {
    /// The scene field.
    pub field: &'static str,
    /// Why, in words ("stop_displacement = 2 d ends the test before delta_y = 8 d").
    pub why: String,
}

/// Why `scene` does not deliver `output`, or `None` when it does. F0 and t_peak come from
/// every test; F_post needs the test to reach delta_y = 8 d (an early stop after the peak
/// may end it before); the series needs a sample interval other than 0; the snapshot needs
/// `snapshot_at_peak`; the frames need `frame_interval`.
pub fn shortfall(scene: &Scene, output: Output) -> Option<Shortfall> {
    let short = |field: &'static str, why: String| Some(Shortfall { field, why });
    match output {
        Output::F0 | Output::TPeak => None,
        Output::FPost => {
            if scene.stop_displacement < 8.0 {
                short(
                    "stop_displacement",
                    format!(
                        "stop_displacement = {} d ends the test before delta_y = 8 d (F_post is the mean drag from 4 d to 8 d)",
                        scene.stop_displacement
                    ),
                )
            } else if let Some(after) = scene.stop_after_peak {
                short(
                    "stop_after_peak",
                    format!(
                        "the early stop stop_after_peak = {after} d may end the test before delta_y = 8 d"
                    ),
                )
            } else if let Some(t) = scene
                .stop_time
                .filter(|_| scene.duration() < time_to_8d(scene))
            {
                short(
                    "stop_time",
                    format!("stop_time = {t} t_g ends the test before delta_y = 8 d"),
                )
            } else {
                None
            }
        }
        Output::Series => (scene.sample_interval == Some(0.0)).then(|| Shortfall {
            field: "sample_interval",
            why: "sample_interval = 0 records no series".into(),
        }),
        Output::Snapshot => (!scene.snapshot_at_peak).then(|| Shortfall {
            field: "snapshot_at_peak",
            why: "snapshot_at_peak is false".into(),
        }),
        Output::Frames => scene.frame_interval.is_none().then(|| Shortfall {
            field: "frame_interval",
            why: "frame_interval is unset: no frames recorded".into(),
        }),
    }
}

/// What a sweep's uplift tests deliver of one output, from its plan: the scenes as they
/// will run, not the runs (a test that ends in failure delivers nothing).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Delivery {
    /// The output.
    pub output: Output,
    /// Whether the sweep requires it (its `requires`, else its preset's or the default).
    pub required: bool,
    /// Uplift tests whose scene delivers it [-].
    pub tests: usize,
    /// Uplift tests of the sweep [-].
    pub of: usize,
    /// The field that keeps a test from delivering it (of the first such test): `scene.` or
    /// `grid.` and its name where the user set it, the bare name where the service did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// Why, in words (of the first such test).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
    /// The line the page shows: "f_post: required, but delivered by none of the 16 tests: ...".
    pub summary: String,
}

impl Plan {
    /// What the sweep's tests deliver of each output, required or not, from the tally of
    /// its expansion (the scenes as they will run).
    pub fn deliveries(&self, tally: &Tally) -> Vec<Delivery> {
        Output::ALL
            .iter()
            .map(|&output| {
                let required = self.requires.contains(&output);
                let (missing, first) = tally
                    .shortfalls
                    .get(&output)
                    .map_or((0, None), |(n, s)| (*n, Some(s)));
                let tests = tally.tests - missing;
                let field = first.map(|s| {
                    if self.explicit.contains(s.field) {
                        join(self.prefix(s.field), s.field)
                    } else {
                        s.field.to_string()
                    }
                });
                let why = first.map(|s| s.why.clone());
                let name = output.as_str();
                let of = tally.tests;
                let summary = match (required, tests, &why) {
                    (true, t, _) if t == of => format!("{name}: delivered by every test ({of})"),
                    (true, 0, Some(w)) => {
                        format!("{name}: required, but delivered by none of the {of} tests: {w}")
                    }
                    (true, t, Some(w)) => format!(
                        "{name}: required, but delivered by {t} of the {of} tests; not by the others: {w}"
                    ),
                    (false, 0, _) => format!("{name}: not required, not delivered"),
                    (false, t, _) => {
                        format!("{name}: not required, delivered by {t} of the {of} tests")
                    }
                    (true, _, None) => format!("{name}: delivered by {tests} of the {of} tests"),
                };
                Delivery {
                    output,
                    required,
                    tests,
                    of,
                    field,
                    why,
                    summary,
                }
            })
            .collect()
    }
}
