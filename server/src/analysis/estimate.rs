//! What a sweep will cost before anything is stored: the new work of an expansion (the jobs
//! not already done by earlier sweeps, [`dry_run`]), priced per job at the rate of its kind
//! and grain count ([`NewWork::price`], [`crate::analysis::rates`]), and the [`Estimate`] that the
//! submit and estimate answers carry with the settings derived from what the sweep requires.

use std::collections::HashMap;
use std::sync::Arc;

use protocol::JobKind;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::analysis::frames::FramesEstimate;
use crate::analysis::precision::{self, PrecisionEstimate};
use crate::analysis::rates::{Rate, RateSource, Rates};
use crate::analysis::requires::{Delivery, Setting};
use crate::definition::{Output, SweepDefinition};
use crate::error::{ApiError, ApiResult};
use crate::jobs::expansion::{self, Expansion};
use crate::store::Db;
use crate::AppState;

/// Result of a submission.
#[derive(Clone, Debug)]
pub struct Submitted {
    /// Uplift tests already finished before this sweep (their job ids).
    pub reused: Vec<i64>,
    /// Uplift tests that will run.
    pub new_uplift_tests: usize,
    /// Packings that will be prepared.
    pub new_packings: usize,
    /// Estimated grain-steps of the new work.
    pub grain_steps: f64,
    /// The new work by kind and grain count, for pricing.
    pub work: NewWork,
}

/// The new work of a submission: grain-steps by kind and grain count.
#[derive(Clone, Debug, Default)]
pub struct NewWork {
    /// Packings to prepare.
    pub packings: usize,
    /// Their grain-steps.
    pub packing_grain_steps: f64,
    /// Grain-steps of the uplift tests to run.
    pub uplift_grain_steps: f64,
    /// (kind, grains, grain-steps) of every new job.
    jobs: Vec<(JobKind, usize, f64)>,
}

impl NewWork {
    /// Grain-steps of the new packings and uplift tests together [-].
    pub fn grain_steps(&self) -> f64 {
        self.packing_grain_steps + self.uplift_grain_steps
    }
    /// Adds a packing to prepare.
    pub(crate) fn packing(&mut self, p: &expansion::PackingSpec) {
        self.packings += 1;
        self.packing_grain_steps += p.grain_steps;
        self.jobs.push((JobKind::Packing, p.grains, p.grain_steps));
    }
    /// Adds the work of another chunk of the same submission.
    pub(crate) fn absorb(&mut self, other: NewWork) {
        self.packings += other.packings;
        self.packing_grain_steps += other.packing_grain_steps;
        self.uplift_grain_steps += other.uplift_grain_steps;
        self.jobs.extend(other.jobs);
    }
    /// Adds an uplift test to run.
    pub(crate) fn uplift(&mut self, u: &expansion::UpliftSpec) {
        self.uplift_grain_steps += u.grain_steps;
        self.jobs.push((JobKind::Uplift, u.grains, u.grain_steps));
    }

    /// Core-seconds of the packings and of the uplift tests at `rates`, and the rates used
    /// (one per kind and band met, with the grain-steps priced at it).
    pub fn price(&self, rates: &Rates) -> (f64, f64, Vec<RateUsed>) {
        let (mut packing, mut uplift) = (0.0, 0.0);
        let mut used: Vec<RateUsed> = Vec::new();
        for &(kind, grains, gs) in &self.jobs {
            let rate = rates.rate(kind.as_str(), grains);
            let cs = gs / rate.grain_steps_per_core_second;
            match kind {
                JobKind::Packing => packing += cs,
                JobKind::Uplift => uplift += cs,
            }
            match used.iter_mut().find(|u| u.rate == rate) {
                Some(u) => {
                    u.jobs += 1;
                    u.grain_steps += gs;
                    u.core_seconds += cs;
                }
                None => used.push(RateUsed {
                    rate,
                    jobs: 1,
                    grain_steps: gs,
                    core_seconds: cs,
                }),
            }
        }
        used.sort_by(|a, b| (&a.rate.kind, &a.rate.band).cmp(&(&b.rate.kind, &b.rate.band)));
        (packing, uplift, used)
    }
}

/// A rate an estimate used, with the work it priced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RateUsed {
    /// The rate and where it comes from.
    #[serde(flatten)]
    pub rate: Rate,
    /// Jobs of this estimate priced at it (not the measured jobs behind it: `rate.jobs`).
    #[serde(rename = "priced_jobs")]
    pub jobs: usize,
    /// Their grain-steps [-].
    pub grain_steps: f64,
    /// Their core-seconds [core s].
    pub core_seconds: f64,
}

/// What [`crate::jobs::submission::submit`] would find, without storing anything: the uplift tests and packings
/// already done (reused) and the grain-steps of the rest. `reused` holds the job ids.
pub async fn dry_run(db: &Db, expansion: &Expansion) -> ApiResult<Submitted> {
    let packing_hashes: Vec<&str> = expansion.packings.iter().map(|p| p.hash.as_str()).collect();
    let uplift_hashes: Vec<&str> = expansion.uplifts.iter().map(|u| u.hash.as_str()).collect();
    let done_packings = done_jobs(db, JobKind::Packing, &packing_hashes).await?;
    let done_uplifts = done_jobs(db, JobKind::Uplift, &uplift_hashes).await?;
    let mut new = NewWork::default();
    for p in &expansion.packings {
        if !done_packings.contains_key(p.hash.as_str()) {
            new.packing(p);
        }
    }
    let mut reused = Vec::new();
    for u in &expansion.uplifts {
        match done_uplifts.get(u.hash.as_str()) {
            Some(&id) => reused.push(id),
            None => new.uplift(u),
        }
    }
    Ok(Submitted {
        new_uplift_tests: expansion.uplifts.len() - reused.len(),
        reused,
        new_packings: new.packings,
        grain_steps: new.grain_steps(),
        work: new,
    })
}

/// Ids of the done jobs of one kind among `hashes`, by hash (queried in chunks so the
/// statement stays under SQLite's parameter limit).
async fn done_jobs(db: &Db, kind: JobKind, hashes: &[&str]) -> ApiResult<HashMap<String, i64>> {
    let mut done = HashMap::new();
    for chunk in hashes.chunks(500) {
        let marks = vec!["?"; chunk.len()].join(",");
        let sql = format!(
            "SELECT hash, id FROM jobs WHERE kind = ? AND state = 'done' AND hash IN ({marks})"
        );
        let mut q = sqlx::query_as::<_, (String, i64)>(&sql).bind(kind.as_str());
        for h in chunk {
            q = q.bind(*h);
        }
        done.extend(q.fetch_all(&db.reader).await?);
    }
    Ok(done)
}

/// What a sweep will cost, and the settings chosen for what it requires.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct Estimate {
    /// Uplift tests of the sweep (grid product x realizations).
    pub uplift_tests: usize,
    /// Of those, already finished by earlier sweeps and reused.
    pub reused_uplift_tests: usize,
    /// Uplift tests that will run.
    pub new_uplift_tests: usize,
    /// Packings the sweep uses, and how many must be prepared.
    pub packings: usize,
    pub new_packings: usize,
    /// Estimated grain-steps of the new work (packings and uplift tests).
    pub grain_steps: f64,
    /// Of those, the packings' preparation.
    pub packing_grain_steps: f64,
    /// Estimated core-seconds of the new work: each job's grain-steps at the rate of its
    /// kind and grain count (`rates`) [core s].
    pub core_seconds: f64,
    /// Of those, the packings' preparation [core s].
    pub packing_core_seconds: f64,
    /// Of those, the uplift tests [core s].
    pub uplift_core_seconds: f64,
    /// The overall rate: grain_steps / core_seconds [grain-steps per core-second].
    pub grain_steps_per_core_second: f64,
    /// Where the rates come from: `prior` (no job has reported yet), `measured` (every
    /// job priced at a rate learnt from finished jobs) or `mixed`.
    pub rate_source: String,
    /// The rates used, per kind and grain-count band, with their source and the work each
    /// priced.
    pub rates: Vec<RateUsed>,
    /// The outputs the sweep requires (resolved: the definition's, the preset's or the
    /// default).
    pub requires: Vec<Output>,
    /// Each setting derived from `requires` (or set by the preset, or left to the user),
    /// with why and what it saves on this sweep.
    pub settings: Vec<Setting>,
    /// A precision sweep's expected seeds and cost (the figures above are its first seeds').
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub precision: Option<PrecisionEstimate>,
    /// What the tests deliver of each output, required or not, and why a test does not
    /// (the scene as it will run, settings applied).
    #[serde(default)]
    pub delivers: Vec<Delivery>,
    /// Compressed bytes of the frames the sweep's tests record (the estimate's model,
    /// `frames`); 0 when none does [bytes].
    #[serde(default)]
    pub frames_bytes: f64,
    /// The frames in detail, with the caps per run and per sweep that the submission checks
    /// enforce; absent when no test records frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<FramesEstimate>,
}

impl Estimate {
    /// The estimate of an expansion whose new work is `submitted`, priced at `rates`.
    pub fn new(expansion: &Expansion, submitted: &Submitted, rates: &Rates) -> Estimate {
        let (packing, uplift, used) = submitted.work.price(rates);
        let core_seconds = packing + uplift;
        let measured = used
            .iter()
            .filter(|u| u.rate.source != RateSource::Prior)
            .count();
        let rate_source = if measured == used.len() && !used.is_empty() {
            "measured"
        } else if measured == 0 {
            "prior"
        } else {
            "mixed"
        };
        Estimate {
            uplift_tests: expansion.uplifts.len(),
            reused_uplift_tests: submitted.reused.len(),
            new_uplift_tests: submitted.new_uplift_tests,
            packings: expansion.packings.len(),
            new_packings: submitted.new_packings,
            grain_steps: submitted.grain_steps,
            packing_grain_steps: submitted.work.packing_grain_steps,
            core_seconds,
            packing_core_seconds: packing,
            uplift_core_seconds: uplift,
            grain_steps_per_core_second: if core_seconds > 0.0 {
                submitted.grain_steps / core_seconds
            } else {
                rates.uplift_overall()
            },
            rate_source: rate_source.into(),
            rates: used,
            requires: expansion.requires.clone(),
            settings: expansion.settings.clone(),
            precision: None,
            delivers: expansion.delivers.clone(),
            frames_bytes: expansion.frames.bytes,
            frames: (expansion.frames.runs > 0).then(|| expansion.frames.clone()),
        }
    }

    /// Adds a precision sweep's expectation ([`precision::estimate`]) to the estimate of its
    /// first seeds.
    pub async fn with_precision(
        mut self,
        db: &Db,
        def: &SweepDefinition,
        expansion: &Expansion,
    ) -> ApiResult<Estimate> {
        if let Some(plan) = &expansion.precision {
            self.precision = Some(
                precision::estimate(db, def, plan, self.uplift_tests, self.core_seconds).await?,
            );
        }
        Ok(self)
    }
}

/// Uplift tests that the expansions in flight (estimates and submissions together) may
/// hold at once. An expansion costs about 750 bytes an uplift test (75 MB for 100,000), so
/// the budget bounds their memory to about 150 MB whatever the number of callers.
pub const EXPANSION_BUDGET_JOBS: u64 = 200_000;

/// Uplift tests one permit of the [`ExpansionBudget`] stands for.
const JOBS_PER_PERMIT: u64 = 1_000;

/// The memory bound of sweep expansions: a weighted semaphore of
/// [`EXPANSION_BUDGET_JOBS`] / [`JOBS_PER_PERMIT`] permits; an expansion takes one permit
/// per [`JOBS_PER_PERMIT`] uplift tests it will make (at least one, at most all).
#[derive(Debug)]
pub struct ExpansionBudget(Arc<tokio::sync::Semaphore>);

impl Default for ExpansionBudget {
    fn default() -> Self {
        ExpansionBudget(Arc::new(tokio::sync::Semaphore::new(
            (EXPANSION_BUDGET_JOBS / JOBS_PER_PERMIT) as usize,
        )))
    }
}

/// The permits of one expansion, given back when dropped.
pub type ExpansionPermit = tokio::sync::OwnedSemaphorePermit;

impl ExpansionBudget {
    /// The permits `def` needs: its uplift tests (grid product x realizations, counted
    /// before anything is expanded) in units of [`JOBS_PER_PERMIT`].
    fn weight(def: &SweepDefinition) -> u32 {
        let jobs = def.uplift_test_count();
        let all = EXPANSION_BUDGET_JOBS / JOBS_PER_PERMIT;
        jobs.div_ceil(JOBS_PER_PERMIT).clamp(1, all) as u32
    }

    /// The permits of an estimate, now or never: 429 with `Retry-After` when the budget is
    /// taken (an estimate needs no token, so it must not wait in an unbounded queue).
    pub fn try_take(&self, def: &SweepDefinition) -> ApiResult<ExpansionPermit> {
        self.0
            .clone()
            .try_acquire_many_owned(Self::weight(def))
            .map_err(|_| ApiError::TooBusy {
                message: format!(
                    "estimates and submissions in flight hold the expansion budget of \
                     {EXPANSION_BUDGET_JOBS} uplift tests; retry shortly"
                ),
                retry_after_s: 2,
            })
    }

    /// The permits of a submission (authenticated): waits for them.
    pub async fn take(&self, def: &SweepDefinition) -> ApiResult<ExpansionPermit> {
        self.0
            .clone()
            .acquire_many_owned(Self::weight(def))
            .await
            .map_err(|_| ApiError::Internal("the expansion budget is closed".into()))
    }
}

/// Validates and expands a definition off the async threads.
pub(crate) async fn expand(state: &AppState, def: &SweepDefinition) -> ApiResult<Arc<Expansion>> {
    let def = def.clone();
    let max_jobs = state.config.max_jobs;
    tokio::task::spawn_blocking(move || expansion::expand(&def, &dem::Limits::default(), max_jobs))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
        .map(Arc::new)
}

/// The rates of the moment: the configured priors and the measured jobs.
pub async fn rates(state: &AppState) -> ApiResult<Rates> {
    Rates::load(
        &state.db,
        state.config.grain_steps_per_core_second,
        state.config.packing_grain_steps_per_core_second,
    )
    .await
}

/// The estimate a submission of `definition` would answer, with the same validation, but
/// nothing stored (`POST /api/sweeps/estimate`).
pub async fn estimate(state: &AppState, definition: &SweepDefinition) -> ApiResult<Estimate> {
    let _permit = state.expansions.try_take(definition)?;
    let expansion = expand(state, definition).await?;
    let submitted = dry_run(&state.db, &expansion).await?;
    Estimate::new(&expansion, &submitted, &rates(state).await?)
        .with_precision(&state.db, definition, &expansion)
        .await
}
