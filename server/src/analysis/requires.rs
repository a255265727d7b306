//! What a sweep requires: the outputs of its uplift tests that the user needs ([`Output`]),
//! and the cheapest settings that deliver them ([`Plan`]), chosen from the measured study of
//! docs/accuracy.md. Every setting the plan touches is listed with why and what it saves
//! ([`Setting`]); the submit and estimate answers and the sweep's page show that list.
//!
//! Rules (docs/service.md, "Outputs and derived settings"):
//! - `f_post` not required (but `f0`, `t_peak` or `snapshot` are): stop 1 d after the peak
//!   (`stop_after_peak = 1`), guarded by `stop_after_peak_not_before` =
//!   max(2 (t_w + tau), t(delta_y = 2.5 d)) ([`dem::Scene::peak_guard_time`]) so that an early
//!   transient maximum (a fast start's impact, a slow test's local maximum before the failure
//!   mechanism has mobilised) does not end the test before the real peak. accuracy.md: F0 and alpha
//!   within realisation noise at 26 % of the cost of running to 8 d.
//! - `series` not required: `sample_interval = 0` (no F(t) series: the engine's time is the
//!   same, the saving is 12 bytes a sample of storage and transfer).
//! - `snapshot` required: `snapshot_at_peak = true` (a replay to the peak); not required: none
//!   (the default).
//! - `frames` required: `frame_interval` = the expected duration / 100, longer when the run's
//!   frames would pass the per-run cap ([`crate::analysis::frames::default_interval`]); not
//!   required: none. Their size is the estimate's `frames`, capped per run and per sweep.
//! - A field the user sets explicitly (in `scene` or `grid`) always wins: a stop rule set by
//!   the user (`stop_displacement`, `stop_time`, `stop_after_peak` or its guard) is kept as it
//!   is. With a `requires` of the user's, an explicit field that cannot deliver one of its
//!   outputs is refused (422 naming it); without, explicit fields win as before.
//! - `preset` (`paper`, `draft`: [`dem::Preset`]) sets its knobs on the fields not set
//!   explicitly; without `requires` a preset requires what it delivers (draft: no `f_post`).
//!
//! Default without `requires` and preset: `f0`, `t_peak`, `f_post` and `series`, every output
//! but the snapshot, which is what a sweep ran before `requires` existed: no setting changes.
//!
//! What each output gets ([`Plan::deliveries`], one [`Delivery`] per output): from the scenes
//! as they will run, the tests that deliver it and, for the first that does not, the field
//! and the reason ([`shortfall`], the rule [`Plan::check`] refuses an explicit field with).
//! A sweep without `requires` is never refused for it; its deliveries say what is missing.

use std::collections::{BTreeMap, BTreeSet};

use dem::{Preset, Scene};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use utoipa::ToSchema;

use crate::analysis::frames::{self, FramesEstimate};
use crate::definition::{Output, SweepDefinition, DEFAULT_REQUIRES};
use crate::error::join;
use crate::error::ApiError;

mod deliveries;

pub use deliveries::{shortfall, Delivery, Shortfall};

/// What a preset delivers (its default `requires`).
pub fn preset_outputs(preset: Preset) -> Vec<Output> {
    match preset {
        Preset::Paper => DEFAULT_REQUIRES.to_vec(),
        Preset::Draft => vec![Output::F0, Output::TPeak, Output::Series],
    }
}

/// The early stop the service derives when F_post is not required [d past the peak].
pub const DERIVED_STOP_AFTER_PEAK: f64 = 1.0;

/// Bytes a sample of the series takes in SQLite (t, delta_y, F as f32) [bytes].
pub const SERIES_BYTES_PER_SAMPLE: f64 = 12.0;

/// Fields that make up the stop rule: one set by the user keeps the rule the user's.
pub const STOP_FIELDS: [&str; 4] = [
    "stop_displacement",
    "stop_time",
    "stop_after_peak",
    "stop_after_peak_not_before",
];

/// Where a setting comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// Chosen by the service from `requires`.
    Derived,
    /// Set by the sweep's preset.
    Preset,
    /// Set by the user; the service left it as it is.
    Explicit,
}

/// One setting of a sweep with its reason: what the service derived (or left to the user),
/// why, and what it saves on this sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Setting {
    /// Scene field (or `realizations`).
    pub field: String,
    /// Its value: a number, a bool, or a text where it varies per test.
    #[schema(value_type = Object)]
    pub value: Value,
    /// derived, preset or explicit.
    pub source: Source,
    /// Why, in words.
    pub why: String,
    /// What it saves (or costs) on this sweep, in words; absent when nothing measurable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saves: Option<String>,
    /// Relative change of the sweep's uplift grain-steps that this setting makes, against
    /// the settings before it in this list (-0.74: 74 % fewer) [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grain_steps_change: Option<f64>,
    /// The line the answers and the page show: "field = value: why; saves".
    pub summary: String,
}

/// How the stop rule is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stop {
    /// As the scene (and the user) has it.
    Leave,
    /// Early stop with its guard; from the preset or derived.
    Early(Source),
}

/// The settings a definition's `requires` and `preset` choose, applied per expanded scene.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The outputs required, sorted.
    pub requires: Vec<Output>,
    /// Whether the user named them (else they are the default or the preset's).
    pub requires_given: bool,
    preset: Option<Preset>,
    explicit: BTreeSet<String>,
    grid: BTreeSet<String>,
    preset_dt: bool,
    stop: Stop,
    no_series: bool,
    snapshot: bool,
    frames: bool,
    /// Settings left to the user or not applied, with why.
    notes: Vec<Setting>,
}

/// Sums over a sweep's uplift tests of what each step of the plan changes.
#[derive(Clone, Debug, Default)]
pub struct Tally {
    tests: usize,
    /// Grain-steps: the user's scene, after the preset's dt_fraction, after the stop rule
    /// without its guard, with its guard, after the snapshot.
    user: f64,
    after_dt: f64,
    unguarded: f64,
    after_stop: f64,
    after_snapshot: f64,
    /// Series samples the derived sample_interval = 0 leaves out.
    samples_dropped: f64,
    /// Grains of the snapshots added.
    snapshot_grains: f64,
    /// The frames of the sweep's tests (derived or set by the user) and the range of the
    /// derived intervals.
    pub frames: FramesEstimate,
    frame_interval_min: f64,
    frame_interval_max: f64,
    guard_min: f64,
    guard_max: f64,
    /// Per output, the tests that do not deliver it and why the first one does not.
    shortfalls: BTreeMap<Output, (usize, Shortfall)>,
}

fn num(x: f64) -> Value {
    json!(x)
}

/// Grain-steps of one uplift test as planned: grains x expected steps
/// ([`Scene::expected_steps`]), plus the replay to the peak when it takes a snapshot.
pub fn uplift_grain_steps(scene: &Scene) -> f64 {
    let grains = scene.estimate().grains as f64;
    let mut steps = scene.expected_steps() as f64;
    if scene.snapshot_at_peak {
        steps +=
            (scene.expected_peak_time().min(scene.expected_duration()) / scene.time_step()).ceil();
    }
    grains * steps
}

/// Samples of the series a scene records [-].
fn samples(scene: &Scene) -> f64 {
    let interval = match scene.sample_interval {
        Some(s) => s,
        None => scene.duration() / 1000.0,
    };
    if interval > 0.0 {
        (scene.expected_duration() / interval).floor() + 1.0
    } else {
        0.0
    }
}

fn pct(change: f64) -> String {
    format!("{:+.0} % grain-steps", 100.0 * change)
}

fn bytes(b: f64) -> String {
    if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else {
        format!("{:.0} kB", b / 1e3)
    }
}

fn setting(
    field: &str,
    value: Value,
    source: Source,
    why: String,
    saves: Option<String>,
    change: Option<f64>,
) -> Setting {
    let unit = match field {
        "stop_after_peak" => " d",
        "sample_interval" => " t_g",
        _ => "",
    };
    let shown = match &value {
        Value::String(s) => s.clone(),
        Value::Number(n) => match n.as_f64() {
            Some(x) if x.fract() == 0.0 && x.abs() < 1e15 => format!("{}{unit}", x as i64),
            Some(x) => format!("{x}{unit}"),
            None => n.to_string(),
        },
        v => v.to_string(),
    };
    let summary = match &saves {
        Some(s) => format!("{field} = {shown}: {why}; {s}"),
        None => format!("{field} = {shown}: {why}"),
    };
    Setting {
        field: field.to_string(),
        value,
        source,
        why,
        saves,
        grain_steps_change: change,
        summary,
    }
}

impl Plan {
    /// The plan of a definition; 422 naming `requires` when it is empty.
    pub fn new(def: &SweepDefinition) -> Result<Plan, ApiError> {
        let requires_given = def.requires.is_some();
        let mut requires: Vec<Output> = match (&def.requires, def.preset) {
            (Some(r), _) => r.clone(),
            (None, Some(p)) => preset_outputs(p),
            (None, None) => DEFAULT_REQUIRES.to_vec(),
        };
        if requires.is_empty() {
            return Err(ApiError::invalid(
                "requires",
                "name at least one output: f0, t_peak, f_post, series, snapshot, frames",
            ));
        }
        requires.sort();
        requires.dedup();
        let explicit: BTreeSet<String> = def.scene.keys().chain(def.grid.keys()).cloned().collect();
        let grid: BTreeSet<String> = def.grid.keys().cloned().collect();
        let has = |o: Output| requires.contains(&o);
        let needs_post = has(Output::FPost);
        let needs_peak = has(Output::F0) || has(Output::TPeak) || has(Output::Snapshot);
        let stop_explicit: Vec<&str> = STOP_FIELDS
            .iter()
            .copied()
            .filter(|f| explicit.contains(*f))
            .collect();
        let preset_stops = def
            .preset
            .is_some_and(|p| preset_scene(p).stop_after_peak.is_some());
        let mut notes = Vec::new();
        let stop = if needs_post {
            if preset_stops && stop_explicit.is_empty() {
                notes.push(setting(
                    "stop_after_peak",
                    Value::Null,
                    Source::Derived,
                    "the preset's early stop is not applied: f_post required (the test runs to 8 d)"
                        .into(),
                    None,
                    None,
                ));
            }
            Stop::Leave
        } else if !needs_peak {
            Stop::Leave
        } else if !stop_explicit.is_empty() {
            notes.push(setting(
                stop_explicit[0],
                Value::String("as set".into()),
                Source::Explicit,
                format!(
                    "the stop rule is set by the user ({}): no early stop derived although f_post is not required",
                    stop_explicit.join(", ")
                ),
                None,
                None,
            ));
            Stop::Leave
        } else if requires_given {
            Stop::Early(Source::Derived)
        } else {
            Stop::Early(Source::Preset)
        };
        let preset_dt = def.preset.is_some() && !explicit.contains("dt_fraction");
        let no_series = !has(Output::Series) && !explicit.contains("sample_interval");
        let snapshot = has(Output::Snapshot) && !explicit.contains("snapshot_at_peak");
        let frames = has(Output::Frames) && !explicit.contains("frame_interval");
        if !has(Output::Snapshot) && explicit.contains("snapshot_at_peak") {
            notes.push(setting(
                "snapshot_at_peak",
                Value::String("as set".into()),
                Source::Explicit,
                "set by the user: kept although snapshot is not required".into(),
                None,
                None,
            ));
        }
        Ok(Plan {
            requires,
            requires_given,
            preset: def.preset,
            explicit,
            grid,
            preset_dt,
            stop,
            no_series,
            snapshot,
            frames,
            notes,
        })
    }

    /// Realisations of the sweep: the definition's, else the preset's, else 1.
    pub fn realizations(&self, def: &SweepDefinition) -> u32 {
        def.realization_count()
    }

    fn prefix(&self, field: &str) -> &'static str {
        if self.grid.contains(field) {
            "grid"
        } else {
            "scene"
        }
    }

    /// Applies the plan to one expanded scene (fields set explicitly stay) and adds what
    /// each step changed to `tally`.
    pub fn apply(&self, mut scene: Scene, tally: &mut Tally) -> Scene {
        tally.tests += 1;
        tally.user += uplift_grain_steps(&scene);
        if let (true, Some(p)) = (self.preset_dt, self.preset) {
            scene.dt_fraction = preset_scene(p).dt_fraction;
        }
        tally.after_dt += uplift_grain_steps(&scene);
        match self.stop {
            Stop::Leave => {
                tally.unguarded += uplift_grain_steps(&scene);
            }
            Stop::Early(_) => {
                scene.stop_after_peak = Some(DERIVED_STOP_AFTER_PEAK);
                tally.unguarded += uplift_grain_steps(&scene);
                let guard = scene.peak_guard_time();
                scene.stop_after_peak_not_before = Some(guard);
                if tally.tests == 1 || guard < tally.guard_min {
                    tally.guard_min = guard;
                }
                tally.guard_max = tally.guard_max.max(guard);
            }
        }
        tally.after_stop += uplift_grain_steps(&scene);
        if self.no_series {
            tally.samples_dropped += samples(&scene);
            scene.sample_interval = Some(0.0);
        }
        if self.snapshot {
            scene.snapshot_at_peak = true;
            tally.snapshot_grains += scene.estimate().grains as f64;
        }
        tally.after_snapshot += uplift_grain_steps(&scene);
        if self.frames {
            let dt = frames::default_interval(&scene);
            if tally.frames.runs == 0 || dt < tally.frame_interval_min {
                tally.frame_interval_min = dt;
            }
            tally.frame_interval_max = tally.frame_interval_max.max(dt);
            scene.frame_interval = Some(dt);
        }
        tally.frames.add(&scene);
        for output in Output::ALL {
            if let Some(s) = shortfall(&scene, output) {
                let entry = tally.shortfalls.entry(output).or_insert((0, s));
                entry.0 += 1;
            }
        }
        scene
    }

    /// The field a frames error names: `scene.frame_interval` (or `grid.`) where the user
    /// set it, else `requires` (the service derived it from there).
    pub fn frames_field(&self) -> String {
        if self.explicit.contains("frame_interval") {
            join(self.prefix("frame_interval"), "frame_interval")
        } else {
            "requires".to_string()
        }
    }

    /// Checks that an expanded scene delivers every required output and that its frames fit
    /// the per-run cap; 422 naming the field that prevents it.
    pub fn check(&self, scene: &Scene) -> Result<(), ApiError> {
        frames::check_run(scene, &self.frames_field())?;
        // Without a `requires` of the user's, explicit fields simply win (a convergence
        // study of stop_after_peak has no F_post where it stops early, as before).
        if !self.requires_given {
            return Ok(());
        }
        for &output in &self.requires {
            if let Some(s) = shortfall(scene, output) {
                return Err(ApiError::invalid(
                    join(self.prefix(s.field), s.field),
                    format!("requires {}, but {}", output.as_str(), s.why),
                ));
            }
        }
        Ok(())
    }

    /// The settings with why and what each saves on this sweep, from the tally of its
    /// expansion.
    pub fn settings(&self, tally: &Tally) -> Vec<Setting> {
        let mut out = Vec::new();
        let change = |after: f64, before: f64| {
            if before > 0.0 {
                after / before - 1.0
            } else {
                0.0
            }
        };
        if let (true, Some(p)) = (self.preset_dt, self.preset) {
            let dt = preset_scene(p).dt_fraction;
            let c = change(tally.after_dt, tally.user);
            out.push(setting(
                "dt_fraction",
                num(dt),
                Source::Preset,
                format!(
                    "preset {}: F0, F_post and alpha within realisation noise from 1/80 to 1/5 (docs/accuracy.md)",
                    preset_name(p)
                ),
                Some(pct(c)),
                Some(c),
            ));
        }
        if let Stop::Early(source) = self.stop {
            let why = match source {
                Source::Preset => format!(
                    "preset {} (no f_post): F0 within realisation noise (-1.1 % ± 3.5 % on H/B = 1, -0.1 % ± 4.5 % on H/B = 2) at 26 % of the cost of running to 8 d (docs/accuracy.md)",
                    self.preset.map_or("", preset_name)
                ),
                _ => "f_post not required: F0 and t_peak within realisation noise (-1.1 % ± 3.5 % on H/B = 1, -0.1 % ± 4.5 % on H/B = 2) at 26 % of the cost of running to 8 d (docs/accuracy.md)".to_string(),
            };
            let c = change(tally.after_stop, tally.after_dt);
            out.push(setting(
                "stop_after_peak",
                num(DERIVED_STOP_AFTER_PEAK),
                source,
                why,
                Some(pct(c)),
                Some(c),
            ));
            let g = change(tally.after_stop, tally.unguarded);
            out.push(setting(
                "stop_after_peak_not_before",
                Value::String(format!(
                    "max({} (t_w + tau), the time to rise {} d) per test: {:.2} to {:.2} t_g",
                    dem::scene::PEAK_GUARD_FACTOR,
                    dem::scene::PEAK_GUARD_DISPLACEMENT,
                    tally.guard_min,
                    tally.guard_max
                )),
                Source::Derived,
                "the early stop's guard: an early transient maximum (a fast start's impact, the wave's first pass, a slow test's local maximum before the failure mechanism has mobilised) must not end the test before the real peak".into(),
                Some(format!("{} against the unguarded stop", pct(g))),
                Some(g),
            ));
        }
        if self.no_series {
            out.push(setting(
                "sample_interval",
                num(0.0),
                Source::Derived,
                "series not required: no F(t) series recorded (the engine's time is the same)"
                    .into(),
                Some(format!(
                    "-{} of series storage ({:.0} samples at {SERIES_BYTES_PER_SAMPLE} bytes)",
                    bytes(tally.samples_dropped * SERIES_BYTES_PER_SAMPLE),
                    tally.samples_dropped
                )),
                None,
            ));
        }
        if self.snapshot {
            let c = change(tally.after_snapshot, tally.after_stop);
            out.push(setting(
                "snapshot_at_peak",
                json!(true),
                Source::Derived,
                "snapshot required: grains and contact forces at t_peak (the test is replayed to the peak)".into(),
                Some(format!(
                    "costs {} and about {} of snapshots",
                    pct(c),
                    bytes(tally.snapshot_grains * 200.0)
                )),
                Some(c),
            ));
        }
        if self.frames {
            out.push(setting(
                "frame_interval",
                Value::String(format!(
                    "expected duration / {:.0} per test (longer where the run's cap needs it): {:.4} to {:.4} t_g",
                    frames::DEFAULT_FRAMES,
                    tally.frame_interval_min,
                    tally.frame_interval_max
                )),
                Source::Derived,
                "frames required: grains and contact forces recorded every frame_interval".into(),
                Some(format!(
                    "costs about {} of frames (compressed estimate, {:.0} frames)",
                    bytes(tally.frames.bytes),
                    tally.frames.frames
                )),
                None,
            ));
        }
        if let Some(p) = self.preset {
            if !self.explicit.contains("realizations") {
                out.push(setting(
                    "realizations",
                    json!(p.realisations()),
                    Source::Preset,
                    format!("preset {}'s realisations per setting", preset_name(p)),
                    None,
                    None,
                ));
            }
        }
        out.extend(self.notes.iter().cloned());
        out
    }

    /// Marks `realizations` as set by the user (it lives outside the scene).
    pub fn realizations_explicit(mut self, given: bool) -> Plan {
        if given {
            self.explicit.insert("realizations".into());
        }
        self
    }
}

/// The default scene with a preset's knobs.
fn preset_scene(p: Preset) -> Scene {
    let mut s = Scene::default();
    p.apply(&mut s);
    s
}

/// Time at which the plate of `scene` reaches delta_y = 8 d [t_g].
fn time_to_8d(scene: &Scene) -> f64 {
    dem::uplift::PlateMotion::new(scene.v_inf, scene.tau).time_at(8.0) - 1e-9
}

fn preset_name(p: Preset) -> &'static str {
    match p {
        Preset::Paper => "paper",
        Preset::Draft => "draft",
    }
}
