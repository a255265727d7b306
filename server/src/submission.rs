//! Submitting a sweep: validation and expansion off the async threads ([`submit_sweep`],
//! [`estimate`]), then storing it: its row, its packings and jobs (shared with earlier sweeps when their
//! content hashes agree), and which jobs serve it. The writes run on the job writer thread
//! ([`Db::write`]), in one call, so the sweep appears whole or not at all and the job
//! writer stays the only writer of `jobs` and `job_events`; [`dry_run`] only reads.
//!
//! Jobs that exist already are reused: finished uplift tests as they are, failed or
//! cancelled ones requeued (event `resubmitted`), a leased one kept running.

use std::collections::HashMap;
use std::sync::Arc;

use protocol::JobKind;
use rusqlite::{params, Connection, OptionalExtension};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::error::{ApiError, ApiResult};
use crate::rates::{Rate, RateSource, Rates};
use crate::requires::{Output, Setting};
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};
use crate::sweep::{self, Expansion, SweepDefinition};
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
    fn packing(&mut self, p: &sweep::PackingSpec) {
        self.packings += 1;
        self.packing_grain_steps += p.grain_steps;
        self.jobs.push((JobKind::Packing, p.grains, p.grain_steps));
    }
    fn uplift(&mut self, u: &sweep::UpliftSpec) {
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

/// What [`submit`] would find, without storing anything: the uplift tests and packings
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
        grain_steps: new.packing_grain_steps + new.uplift_grain_steps,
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

/// A job as a submission asks for it.
struct NewJob<'a> {
    kind: JobKind,
    hash: &'a str,
    packing_hash: &'a str,
    /// `PackingParams` or `Scene` as canonical JSON.
    payload: &'a str,
    /// `waiting` (for its packing) or `queued`.
    initial_state: &'a str,
    grain_steps: f64,
    grains: usize,
}

/// Claim order of a kind: lower first (packings before the uplift tests that wait for them).
fn priority(kind: JobKind) -> i64 {
    match kind {
        JobKind::Packing => 0,
        JobKind::Uplift => 1,
    }
}

/// Inserts the job if new; requeues it if an earlier sweep left it failed or cancelled.
/// Returns (job id, state before this submission or None when new).
fn upsert_job(
    conn: &Connection,
    job: &NewJob<'_>,
    max_attempts: i64,
) -> rusqlite::Result<(i64, Option<String>)> {
    let inserted: Option<i64> = conn
        .prepare_cached(
            "INSERT INTO jobs (kind, hash, packing_hash, payload, priority, state, max_attempts,
                               est_grain_steps, grains, created_ms)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)
             ON CONFLICT (kind, hash) DO NOTHING
             RETURNING id",
        )?
        .query_row(
            params![
                job.kind.as_str(),
                job.hash,
                job.packing_hash,
                job.payload,
                priority(job.kind),
                job.initial_state,
                max_attempts,
                job.grain_steps,
                job.grains as i64,
                now_ms()
            ],
            |r| r.get(0),
        )
        .optional()?;
    if let Some(id) = inserted {
        return Ok((id, None));
    }
    let (id, state): (i64, String) = conn
        .prepare_cached("SELECT id, state FROM jobs WHERE kind = ? AND hash = ?")?
        .query_row(params![job.kind.as_str(), job.hash], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })?;
    match state.as_str() {
        "failed" | "cancelled" => {
            conn.prepare_cached(
                "UPDATE jobs SET state = ?, attempts = 0, error = NULL, cancel_requested = 0,
                        finished_ms = NULL, max_attempts = ? WHERE id = ?",
            )?
            .execute(params![job.initial_state, max_attempts, id])?;
            events::record(conn, id, JobEvent::Resubmitted, Lease::default(), None)?;
        }
        "leased" => {
            conn.prepare_cached("UPDATE jobs SET cancel_requested = 0 WHERE id = ?")?
                .execute([id])?;
        }
        _ => {}
    }
    Ok((id, Some(state)))
}

/// What [`submit`] stores besides the expansion.
pub struct NewSweep {
    /// Sweep id (UUID, hyphenated).
    pub id: String,
    /// The definition as submitted.
    pub definition: SweepDefinition,
    /// Claims after which a failure or expiry is final.
    pub max_attempts: i64,
    /// The rates of the core-second estimate.
    pub rates: Rates,
}

/// Stores a validated sweep and its jobs in one call of the job writer. Jobs that exist
/// already (same content hash) are shared, not duplicated: finished uplift tests are reused
/// as they are.
pub async fn submit(
    db: &Db,
    sweep: NewSweep,
    expansion: Arc<Expansion>,
) -> ApiResult<(Submitted, Estimate)> {
    let definition =
        serde_json::to_string(&sweep.definition).map_err(|e| ApiError::Internal(e.to_string()))?;
    let requires = serde_json::to_string(&expansion.requires)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let settings = serde_json::to_string(&expansion.settings)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    db.write(move |conn| {
        store(conn, &sweep, &definition, &expansion).and_then(|submitted| {
            let estimate = Estimate::new(&expansion, &submitted, &sweep.rates);
            conn.prepare_cached(
                "UPDATE sweeps SET requires = ?, settings = ?, estimate = ?, core_seconds = ?
                 WHERE id = ?",
            )?
            .execute(params![
                requires,
                settings,
                serde_json::to_string(&estimate).unwrap_or_default(),
                estimate.core_seconds,
                sweep.id
            ])?;
            Ok(Ok((submitted, estimate)))
        })
    })
    .await
}

fn store(
    conn: &Connection,
    sweep: &NewSweep,
    definition: &str,
    expansion: &Expansion,
) -> rusqlite::Result<Submitted> {
    let id = sweep.id.as_str();
    let now = now_ms();
    conn.prepare_cached(
        "INSERT INTO sweeps (id, name, definition, state, uplift_tests, reused, grain_steps,
                             core_seconds, created_ms)
         VALUES (?, ?, ?, 'active', ?, 0, 0, 0, ?)",
    )?
    .execute(params![
        id,
        sweep.definition.name,
        definition,
        expansion.uplifts.len() as i64,
        now
    ])?;
    let mut member = conn.prepare_cached(
        "INSERT INTO sweep_jobs (sweep_id, job_id, point, realization, reused)
         VALUES (?, ?, ?, ?, ?)",
    )?;
    let mut new = NewWork::default();
    let mut packing_ready = HashMap::new();
    for p in &expansion.packings {
        conn.prepare_cached(
            "INSERT INTO packings (hash, params, dem_version, created_ms) VALUES (?, ?, ?, ?)
             ON CONFLICT (hash) DO NOTHING",
        )?
        .execute(params![p.hash, p.params_json, dem::VERSION, now])?;
        let job = NewJob {
            kind: JobKind::Packing,
            hash: &p.hash,
            packing_hash: &p.hash,
            payload: &p.params_json,
            initial_state: "queued",
            grain_steps: p.grain_steps,
            grains: p.grains,
        };
        let (job_id, before) = upsert_job(conn, &job, sweep.max_attempts)?;
        let done = before.as_deref() == Some("done");
        if !done {
            new.packing(p);
        }
        packing_ready.insert(p.hash.as_str(), done);
        member.execute(params![id, job_id, None::<i64>, p.realization, done])?;
    }
    let mut reused = Vec::new();
    for u in &expansion.uplifts {
        let ready = packing_ready
            .get(u.packing_hash.as_str())
            .copied()
            .unwrap_or(false);
        let job = NewJob {
            kind: JobKind::Uplift,
            hash: &u.hash,
            packing_hash: &u.packing_hash,
            payload: &u.scene_json,
            initial_state: if ready { "queued" } else { "waiting" },
            grain_steps: u.grain_steps,
            grains: u.grains,
        };
        let (job_id, before) = upsert_job(conn, &job, sweep.max_attempts)?;
        let done = before.as_deref() == Some("done");
        if done {
            reused.push(job_id);
        } else {
            new.uplift(u);
        }
        member.execute(params![id, job_id, u.point, u.realization, done])?;
    }
    let grain_steps = new.packing_grain_steps + new.uplift_grain_steps;
    conn.prepare_cached("UPDATE sweeps SET reused = ?, grain_steps = ? WHERE id = ?")?
        .execute(params![reused.len() as i64, grain_steps, id])?;
    Ok(Submitted {
        new_uplift_tests: expansion.uplifts.len() - reused.len(),
        reused,
        new_packings: new.packings,
        grain_steps,
        work: new,
    })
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
        }
    }
}

/// Answer to a submission.
#[derive(Debug, Serialize, ToSchema)]
pub struct Created {
    /// Sweep id.
    pub id: String,
    /// Uplift tests of the sweep (grid product x realizations).
    pub jobs: usize,
    /// Packing jobs it needs (shared with other sweeps where they agree).
    pub packing_jobs: usize,
    /// Job ids of the uplift tests reused from earlier sweeps (finished, not run again).
    pub reused: Vec<i64>,
    pub estimate: Estimate,
}

/// Validates and expands a definition off the async threads.
async fn expand(state: &AppState, def: &SweepDefinition) -> ApiResult<Arc<Expansion>> {
    let def = def.clone();
    let max_jobs = state.config.max_jobs;
    tokio::task::spawn_blocking(move || sweep::expand(&def, &dem::Limits::default(), max_jobs))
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

/// Validates, expands and stores a sweep, and wakes the waiting claims (`POST /api/sweeps`
/// and `server --submit`).
pub async fn submit_sweep(state: &AppState, mut definition: SweepDefinition) -> ApiResult<Created> {
    let config = &state.config;
    let expansion = expand(state, &definition).await?;
    // Stored with the realisations it ran (the preset's when it named none).
    let realizations = definition.realization_count();
    definition.realizations = Some(realizations);
    let id = uuid::Uuid::new_v4().hyphenated().to_string();
    let sweep = NewSweep {
        id: id.clone(),
        definition,
        max_attempts: config.max_attempts,
        rates: rates(state).await?,
    };
    let (submitted, estimate) = submit(&state.db, sweep, expansion.clone()).await?;
    state.work.notify_waiters();
    tracing::info!(sweep = %id, uplift_tests = expansion.uplifts.len(),
                   reused = submitted.reused.len(), "sweep submitted");
    Ok(Created {
        id,
        jobs: expansion.uplifts.len(),
        packing_jobs: expansion.packings.len(),
        reused: submitted.reused,
        estimate,
    })
}

/// The estimate a submission of `definition` would answer, with the same validation, but
/// nothing stored (`POST /api/sweeps/estimate`).
pub async fn estimate(state: &AppState, definition: &SweepDefinition) -> ApiResult<Estimate> {
    let expansion = expand(state, definition).await?;
    let submitted = dry_run(&state.db, &expansion).await?;
    Ok(Estimate::new(&expansion, &submitted, &rates(state).await?))
}
