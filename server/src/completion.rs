//! Completions: a worker's result is checked against the job's lease and against the job
//! itself (the content hash the worker names, and the time step, which the job's scene
//! fixes), and stored at most once; a finished packing releases the uplift tests waiting
//! for it. A completion with `next` claims the next job under the request id
//! `next:<job id>:<token>`, so that its repeats answer the same next job. The result is encoded
//! and its scene read (the job's payload never changes) before the job writer thread runs
//! the guarded insert, so the writer only writes.

use dem::{Scene, UpliftResult};
use protocol::{ClaimedJob, Completion, Measured, PackedSeries};
use std::sync::{Arc, OnceLock};

use dem::fields::{RESULT_COLUMNS, SCENE_FIELDS};
use rusqlite::{params, params_from_iter, Connection, OptionalExtension};
use serde_json::Value;

use crate::columns::to_sql;
use crate::error::{ApiError, ApiResult};
use crate::leased::{Leased, LeasedJob};
use crate::leases::{claim_on, claimed_before, claimed_job, lease_row, no_job, revivable, revive};
use crate::results::PreparedResult;
use crate::store::counts;
use crate::store::events::{self, JobEvent, Lease};
use crate::store::{now_ms, Db};

/// Relative tolerance of the time-step check: the same formula on the same scene gives the
/// same bits; this allows for a worker built with other float contraction.
const DT_TOLERANCE: f64 = 1e-9;

/// Refuses a result that was not computed for the job's scene: its time step is the
/// scene's `time_step()` (dt_fraction, E, tau, v_inf and e_r set it), and its steps are
/// ceil(duration / dt) (v_inf, tau, stop_displacement and stop_time set the duration), or
/// fewer when the early stop after the peak fired. One step of slack allows for a worker
/// whose floats round differently.
///
/// Before that, the shape of the result itself: its series' three arrays of one length, and
/// every count within SQLite's signed 64-bit integers (a larger one would be stored
/// negative).
fn check_result(id: i64, scene: &Scene, result: &UpliftResult) -> ApiResult<()> {
    check_shape(result)?;
    let dt = scene.time_step();
    let close = (result.dt - dt).abs() <= DT_TOLERANCE * dt.abs();
    if !close {
        return Err(ApiError::invalid(
            "result.dt",
            format!(
                "job {id}: the result's time step {} is not its scene's {dt}: a result of another scene",
                result.dt
            ),
        ));
    }
    let steps = (scene.duration() / dt).ceil();
    let taken = result.steps as f64;
    let fits = match result.stop_reason {
        dem::uplift::StopReason::AfterPeak => taken <= steps + 1.0,
        _ => (taken - steps).abs() <= 1.0,
    };
    if !fits {
        return Err(ApiError::invalid(
            "result.steps",
            format!(
                "job {id}: the result took {} steps, its scene takes {steps}: a result of another scene",
                result.steps
            ),
        ));
    }
    Ok(())
}

/// The result's series arrays agree in length, and its counts fit SQLite's integers; the
/// error (400: the body is of the wrong shape, a count beyond i64 as for every integer of the
/// API) names the field that does not.
fn check_shape(result: &UpliftResult) -> ApiResult<()> {
    let s = &result.series;
    if s.delta_y.len() != s.t.len() || s.f.len() != s.t.len() {
        return Err(ApiError::bad_request(
            "result.series",
            format!(
                "t, delta_y and f must have one length, not {}, {} and {}",
                s.t.len(),
                s.delta_y.len(),
                s.f.len()
            ),
        ));
    }
    let counts = [
        ("result.steps", result.steps),
        ("result.grains", result.grains as u64),
        ("result.list_builds", result.list_builds),
        ("result.plate.grains", result.plate.grains as u64),
    ];
    for (field, v) in counts {
        if i64::try_from(v).is_err() {
            return Err(ApiError::bad_request(
                field,
                format!("{v} is above {} (a signed 64-bit integer)", i64::MAX),
            ));
        }
    }
    Ok(())
}

/// An uplift job's result with what its row needs from the job: its fit group and the
/// values of the scene fields and measurements, in the order of [`insert_sql`].
struct UpliftRow {
    group_key: String,
    columns: Vec<rusqlite::types::Value>,
    prepared: PreparedResult,
}

/// A worker's result as it came: the result, and its series packed apart when the worker
/// sent it so (`series_f32`; the result's own series is then empty).
pub struct Delivered {
    /// The result.
    pub result: UpliftResult,
    /// The series packed by the worker, if it was.
    pub packed: Option<PackedSeries>,
}

impl Delivered {
    /// The result of a completion body: its `result` and `series_f32`; 400 for a packed
    /// series beside a result that has its own, or without a result.
    pub fn of(
        result: Option<UpliftResult>,
        packed: Option<PackedSeries>,
    ) -> ApiResult<Option<Delivered>> {
        match (result, packed) {
            (None, None) => Ok(None),
            (None, Some(_)) => Err(ApiError::bad_request(
                "series_f32",
                "a packed series comes with the result it belongs to",
            )),
            (Some(r), Some(_)) if !r.series.is_empty() => Err(ApiError::bad_request(
                "series_f32",
                "the series is sent once: with series_f32, result.series is empty",
            )),
            (Some(result), packed) => Ok(Some(Delivered { result, packed })),
        }
    }
}

/// Prepares the result of job `id` for the writer; None when the job is not an uplift test
/// (a packing job's completion carries no result) or does not exist (the writer answers 404).
/// The job's hash and scene come from `leased` when its claim was answered by this process,
/// else from its row.
async fn prepare(
    db: &Db,
    leased: &Leased,
    id: i64,
    result: Option<Delivered>,
    job_hash: Option<String>,
) -> ApiResult<Option<UpliftRow>> {
    let job = match leased.get(id) {
        Some(job) => job,
        None => match read_job(db, id, result.is_some()).await? {
            Some(job) => Arc::new(job),
            None => return Ok(None),
        },
    };
    if let Some(claimed) = &job_hash {
        if *claimed != job.hash {
            return Err(ApiError::invalid(
                "job_hash",
                format!(
                    "job {id} has hash {}, not {claimed}: a result of another job",
                    job.hash
                ),
            ));
        }
    }
    let Some(Delivered { result, packed }) = result else {
        return Ok(None);
    };
    let large = result_is_large(&job);
    let row = move || match job.scene.as_ref() {
        Some(scene) => uplift_row(id, scene, result, packed).map(Some),
        None => Ok(None),
    };
    if large {
        tokio::task::spawn_blocking(row)
            .await
            .map_err(|e| ApiError::Internal(e.to_string()))?
    } else {
        // A few tens of microseconds: less than a hand-off to the blocking pool.
        row()
    }
}

/// Checks the result of job `id` against its scene ([`check_result`]) and encodes its row.
fn uplift_row(
    id: i64,
    scene: &Scene,
    result: UpliftResult,
    packed: Option<PackedSeries>,
) -> ApiResult<UpliftRow> {
    check_result(id, scene, &result)?;
    let prepared = PreparedResult::new(result, packed);
    Ok(UpliftRow {
        group_key: dem::fields::group_key(scene, None),
        columns: stored_values(scene, &prepared.result),
        prepared,
    })
}

/// Whether the result's encoding takes long enough to run off the async runtime: the
/// snapshot at t_peak (hundreds of KB of JSON) when the scene asks for one.
fn result_is_large(job: &LeasedJob) -> bool {
    job.scene.as_ref().is_some_and(|s| s.snapshot_at_peak)
}

/// Job `id`'s hash and, for an uplift job when `with_scene`, its scene, from its row; None
/// when there is no such job.
async fn read_job(db: &Db, id: i64, with_scene: bool) -> ApiResult<Option<LeasedJob>> {
    let job: Option<(String, String, String)> =
        sqlx::query_as("SELECT kind, hash, payload FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&db.reader)
            .await?;
    let Some((kind, hash, payload)) = job else {
        return Ok(None);
    };
    let scene = if kind == "uplift" && with_scene {
        let scene: Scene = serde_json::from_str(&payload)
            .map_err(|e| ApiError::Internal(format!("job {id} scene: {e}")))?;
        Some(scene)
    } else {
        None
    };
    Ok(Some(LeasedJob { hash, scene }))
}

/// A worker's report that job `id` finished: what `POST /api/jobs/{id}/complete` carries
/// besides `next`.
pub struct Report {
    /// Job id.
    pub id: i64,
    /// Fencing token of the lease.
    pub token: i64,
    /// The result: required for uplift jobs; a packing job's data is uploaded first.
    pub result: Option<Delivered>,
    /// The content hash of the job the worker computed the result for, when it names it.
    pub job_hash: Option<String>,
    /// What the job took, when the worker measured it.
    pub measured: Option<Measured>,
}

/// Completes a job (`result` is required for uplift jobs; a packing job's data must have been
/// uploaded first), checked against the content hash the worker names when it does; then, when `next`
/// names a worker (with its lease length [ms]): for an accepted completion a claim of the
/// next queued job for it (never waiting), in the same transaction; for a duplicate the job
/// the first completion claimed, if that worker still holds it.
/// An accepted completion stores what the worker `measured` on the job (`jobs.grain_steps`,
/// `core_seconds`, ...: the rates' data).
pub async fn complete_and_claim(
    db: &Db,
    leased: &Leased,
    report: Report,
    next: Option<(String, i64)>,
) -> ApiResult<(Completion, Option<ClaimedJob>)> {
    let Report {
        id,
        token,
        result,
        job_hash,
        measured,
    } = report;
    let prepared = if result.is_some() || job_hash.is_some() {
        prepare(db, leased, id, result, job_hash).await?
    } else {
        None
    };
    let lease_ms = next.as_ref().map_or(0, |n| n.1);
    let (completion, row) = db
        .write(move |conn| {
            let completion =
                match complete_on(conn, id, token, prepared.as_ref(), measured.as_ref())? {
                    Ok(c) => c,
                    Err(e) => return Ok(Err(e)),
                };
            let request = format!("next:{id}:{token}");
            let row = match (&next, completion) {
                (Some((worker, lease_ms)), Completion::Accepted) => {
                    claim_on(conn, worker, *lease_ms, None, Some(&request))?
                }
                (Some((worker, lease_ms)), Completion::Duplicate) => {
                    claimed_before(conn, worker, &request, *lease_ms)?
                }
                (None, _) => None,
            };
            Ok(Ok((completion, row)))
        })
        .await?;
    let next = row.map(|row| claimed_job(row, lease_ms)).transpose()?;
    Ok((completion, next))
}

/// 409 naming `token`, and its `stale` event.
fn stale(
    conn: &Connection,
    id: i64,
    attempts: i64,
    token: i64,
    message: String,
) -> rusqlite::Result<ApiResult<Completion>> {
    let lease = Lease {
        attempt: Some(attempts),
        token: Some(token),
        worker: None,
    };
    events::record(conn, id, JobEvent::Stale, lease, None)?;
    Ok(Err(ApiError::conflict("token", message)))
}

/// The SET of what a worker measured, in an UPDATE of `jobs` whose parameters ?3 to ?7 are
/// [`measured_values`]: a column stays as it is when the worker did not report.
macro_rules! set_measured {
    () => {
        "grain_steps = COALESCE(?3, grain_steps), grains = COALESCE(?4, grains),
         core_seconds = COALESCE(?5, core_seconds), wall_seconds = COALESCE(?6, wall_seconds),
         threads = COALESCE(?7, threads)"
    };
}

/// What the worker measured as the parameters of [`set_measured`]: grain-steps [-], grains
/// [-], core seconds [core s], wall seconds [s], threads [-]; all NULL when it did not say.
type MeasuredValues = (
    Option<f64>,
    Option<i64>,
    Option<f64>,
    Option<f64>,
    Option<i64>,
);

fn measured_values(m: Option<&Measured>) -> MeasuredValues {
    (
        m.map(|m| m.grain_steps),
        m.map(|m| m.grains as i64),
        m.map(|m| m.core_seconds),
        m.map(|m| m.wall_seconds),
        m.map(|m| i64::from(m.threads)),
    )
}

/// Completes job `id` under lease `token` on the writer: an accepted completion also stores
/// what the worker `measured`.
fn complete_on(
    conn: &Connection,
    id: i64,
    token: i64,
    result: Option<&UpliftRow>,
    measured: Option<&Measured>,
) -> rusqlite::Result<ApiResult<Completion>> {
    let Some(row) = lease_row(conn, id)? else {
        return Ok(Err(no_job(id)));
    };
    if row.state == "done" {
        let delivered: Option<i64> = if row.kind == "uplift" {
            conn.prepare_cached("SELECT token FROM results WHERE job_id = ?")?
                .query_row([id], |r| r.get(0))
                .optional()?
        } else {
            Some(row.token)
        };
        if delivered == Some(token) {
            let lease = Lease {
                attempt: Some(row.attempts),
                token: Some(token),
                worker: None,
            };
            events::record(conn, id, JobEvent::Duplicate, lease, None)?;
            return Ok(Ok(Completion::Duplicate));
        }
        let message = format!("job {id} was completed by another lease");
        return stale(conn, id, row.attempts, token, message);
    }
    // A result from the latest lease is good even if the lease just expired (nobody else
    // holds the job then); anything older is stale.
    let current = token == row.token && matches!(row.state.as_str(), "leased" | "queued");
    if !current {
        let message = format!(
            "job {id}: token {token} is stale (job is {}, current token {})",
            row.state, row.token
        );
        return stale(conn, id, row.attempts, token, message);
    }
    let mut state = row.state.as_str();
    if revivable(conn, id, state)? {
        // The lease expired (its attempt refunded) and nobody claimed the job since: the
        // attempt that delivered this result counts again.
        revive(conn, id, token, row.attempts, row.worker.as_deref())?;
        state = "leased";
    }
    if row.kind == "uplift" {
        let Some(result) = result else {
            return Ok(Err(ApiError::bad_request(
                "result",
                "an uplift job completes with its result",
            )));
        };
        if !insert_result(conn, id, token, row.worker.as_deref(), result)? {
            return Ok(Err(ApiError::Internal(format!(
                "job {id}: the guarded result insert found no current lease"
            ))));
        }
        finish_uplift(conn, id, token, state, row.worker.as_deref(), measured)?;
        return Ok(Ok(Completion::Accepted));
    }
    let ready: Option<i64> = conn
        .prepare_cached("SELECT 1 FROM packings WHERE hash = ? AND data IS NOT NULL")?
        .query_row([&row.packing_hash], |r| r.get(0))
        .optional()?;
    if ready.is_none() {
        return Ok(Err(ApiError::conflict(
            "result",
            "upload the packing with PUT /api/packings/{hash} before completing",
        )));
    }
    conn.prepare_cached(
        "UPDATE jobs SET state = 'queued' WHERE packing_hash = ? AND state = 'waiting'",
    )?
    .execute([&row.packing_hash])?;
    let (g, n, c, w, t) = measured_values(measured);
    conn.prepare_cached(concat!(
        "UPDATE jobs SET state = 'done', progress = 1, finished_ms = ?1, lease_expires_ms = NULL, ",
        set_measured!(),
        " WHERE id = ?2"
    ))?
    .execute(params![now_ms(), id, g, n, c, w, t])?;
    let lease = Lease {
        attempt: Some(row.attempts),
        token: Some(token),
        worker: row.worker.as_deref(),
    };
    events::record(conn, id, JobEvent::Done, lease, None)?;
    Ok(Ok(Completion::Accepted))
}

/// Marks uplift job `id` done once its result is stored (leaving state `from`), with what
/// the worker `measured` when it says; counts the change itself (`self_counted`, see
/// store::counts) and records the `done` event.
fn finish_uplift(
    conn: &Connection,
    id: i64,
    token: i64,
    from: &str,
    worker: Option<&str>,
    measured: Option<&Measured>,
) -> rusqlite::Result<()> {
    let (g, n, c, w, t) = measured_values(measured);
    let (kind, est_grain_steps, started_ms, expirations, attempts): (
        String,
        f64,
        Option<i64>,
        i64,
        i64,
    ) = conn
        .prepare_cached(concat!(
            "UPDATE jobs SET state = 'done', progress = 1, finished_ms = ?1,
                    lease_expires_ms = NULL, self_counted = self_counted + 1, ",
            set_measured!(),
            " WHERE id = ?2
             RETURNING kind, est_grain_steps, started_ms, expirations, attempts"
        ))?
        .query_row(params![now_ms(), id, g, n, c, w, t], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })?;
    counts::note(
        conn,
        &counts::Move {
            job: id,
            kind: &kind,
            from,
            to: "done",
            est_grain_steps,
            started_ms,
            expirations,
        },
    )?;
    let lease = Lease {
        attempt: Some(attempts),
        token: Some(token),
        worker,
    };
    events::record(conn, id, JobEvent::Done, lease, None)
}

/// The scene's fields and the result's measurements as the SQL values of their columns, in
/// the order of [`SCENE_FIELDS`] then [`RESULT_COLUMNS`].
fn stored_values(scene: &Scene, result: &UpliftResult) -> Vec<rusqlite::types::Value> {
    let fields = dem::fields::scene_values(scene);
    let json = serde_json::to_value(result).unwrap_or_default();
    let scene_part = SCENE_FIELDS
        .iter()
        .map(|f| to_sql(fields.get(f.name).unwrap_or(&Value::Null), f.value_type));
    let result_part = RESULT_COLUMNS
        .iter()
        .map(|c| to_sql(&dem::fields::result_value(&json, c), c.value_type));
    scene_part.chain(result_part).collect()
}

/// The guarded insert of a result: the service's columns, every scene field and every
/// stored measurement (from `dem::fields`), the rest of the result, the series and the
/// snapshot; only if the lease is still current.
fn insert_sql() -> &'static str {
    static SQL: OnceLock<String> = OnceLock::new();
    SQL.get_or_init(|| {
        let mut columns = vec!["job_id", "token", "worker", "group_key"];
        columns.extend(SCENE_FIELDS.iter().map(|f| f.name));
        columns.extend(RESULT_COLUMNS.iter().map(|c| c.name));
        columns.extend(["result", "series_len", "series", "snapshot", "finished_ms"]);
        let marks = vec!["?"; columns.len()].join(", ");
        format!(
            "INSERT INTO results ({}) SELECT {marks}
             WHERE EXISTS (SELECT 1 FROM jobs WHERE id = ? AND token = ? AND kind = 'uplift'
                           AND state IN ('leased', 'queued'))",
            columns.join(", ")
        )
    })
}

/// Stores a result if `token` is still the job's current lease (leased, or expired and not
/// yet re-claimed); [`finish_uplift`] then marks the job done. Returns whether it was
/// stored.
fn insert_result(
    conn: &Connection,
    id: i64,
    token: i64,
    worker: Option<&str>,
    row: &UpliftRow,
) -> rusqlite::Result<bool> {
    use rusqlite::types::Value as Sql;
    let p = &row.prepared;
    let head = [
        Sql::Integer(id),
        Sql::Integer(token),
        worker.map_or(Sql::Null, |w| Sql::Text(w.to_string())),
        Sql::Text(row.group_key.clone()),
    ];
    let tail = [
        Sql::Text(p.summary.clone()),
        Sql::Integer(p.series_len),
        Sql::Blob(p.series.clone()),
        p.snapshot.clone().map_or(Sql::Null, Sql::Text),
        Sql::Integer(now_ms()),
        Sql::Integer(id),
        Sql::Integer(token),
    ];
    let values = head.iter().chain(&row.columns).chain(tail.iter());
    let n = conn
        .prepare_cached(insert_sql())?
        .execute(params_from_iter(values))?;
    Ok(n == 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use serde_json::{json, Value};

    /// The steps the default scene takes: ceil(duration / dt).
    fn default_steps() -> u64 {
        let s = Scene::default();
        (s.duration() / s.time_step()).ceil() as u64
    }

    /// A completion body of the shape workers send, every value drawn at random: series
    /// arrays of unrelated lengths, counts anywhere in u64, any finite float, a packed
    /// series of random bytes, measured figures at random.
    fn body() -> impl Strategy<Value = Value> {
        let floats = || prop::collection::vec(-1e6f64..1e6, 0..6);
        (
            prop_oneof![
                (floats(), floats(), floats()),
                (0usize..6).prop_flat_map(|n| {
                    let v = move || prop::collection::vec(-1e6f64..1e6, n);
                    (v(), v(), v())
                }),
            ],
            (
                // The steps and dt of the default scene half the time, so that bodies also
                // pass the scene check and reach the encoding.
                prop_oneof![Just(default_steps()), any::<u64>()],
                prop_oneof![0u64..100_000, any::<u64>()],
                prop_oneof![0u64..1000, any::<u64>()],
                prop_oneof![0u64..1000, any::<u64>()],
            ),
            (
                prop_oneof![Just(Scene::default().time_step()), any::<f64>()],
                -1e3f64..1e3,
                any::<i64>(),
            ),
            prop::option::of(prop::collection::vec(any::<u8>(), 0..40)),
            prop::option::of((any::<f64>(), any::<u64>(), any::<f64>(), any::<u32>())),
        )
            .prop_map(|((t, dy, f), counts, (dt, f0, token), packed, measured)| {
                use base64::Engine;
                let finite = |x: f64| if x.is_finite() { x } else { 0.0 };
                let mut b = json!({
                    "token": token,
                    "result": {
                        "f0": f0, "t_peak": 0.25, "delta_y_peak": 0.1, "f_post": null,
                        "f_s": 1.0, "m_h": 2.0, "n_gamma": 1.2, "t_w": 0.3, "rho": 0.8,
                        "plate": {"grains": counts.3, "width": 4.0, "depth": 4.0,
                                  "height": 5.0, "mass": 3.0},
                        "f_initial": -3.0, "steps": counts.0, "dt": finite(dt),
                        "grains": counts.1, "list_builds": counts.2, "max_overlap": 0.01,
                        "ledger": {"work_plate": 1.0, "energy_change": 0.5,
                                   "dissipated": 0.5, "closure": 1e-4},
                        "wall_s": 0.5,
                        "series": {"t": t, "delta_y": dy, "f": f}
                    }
                });
                if let Some(bytes) = packed {
                    b["series_f32"] =
                        json!(base64::engine::general_purpose::STANDARD.encode(bytes));
                }
                if let Some((gs, grains, cs, threads)) = measured {
                    b["measured"] = json!({"grain_steps": finite(gs), "grains": grains,
                        "core_seconds": finite(cs), "wall_seconds": 1.0, "threads": threads});
                }
                b
            })
    }

    /// What the completion path does with a body before the database: parse, check the
    /// measured figures, pair the packed series, check the result against its scene and
    /// encode its row. The error's field when refused.
    fn through_the_door(body: &Value, scene: &Scene) -> Result<UpliftRow, String> {
        let req: protocol::CompleteRequest =
            serde_json::from_value(body.clone()).map_err(|e| format!("body: {e}"))?;
        if let Some(m) = &req.measured {
            m.check()?;
        }
        let delivered = Delivered::of(req.result, req.series_f32)
            .map_err(|e| e.to_string())?
            .ok_or("no result")?;
        uplift_row(7, scene, delivered.result, delivered.packed).map_err(|e| format!("{e:?}"))
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        /// No completion body panics the path, and one that passes has a series of one
        /// length and counts SQLite stores as they are.
        #[test]
        fn no_completion_body_panics_and_what_passes_is_storable(body in body()) {
            let scene = Scene::default();
            let outcome = std::panic::catch_unwind(|| through_the_door(&body, &scene));
            prop_assert!(outcome.is_ok(), "panicked on {}", body);
            if let Ok(Ok(row)) = outcome {
                let r = &body["result"];
                let len = |k: &str| r["series"][k].as_array().map_or(0, Vec::len);
                prop_assert!(len("t") == len("delta_y") && len("t") == len("f"));
                for k in ["steps", "grains", "list_builds"] {
                    prop_assert!(r[k].as_u64().is_some_and(|v| v <= i64::MAX as u64), "{k}");
                }
                prop_assert!(row.prepared.series_len >= 0);
            }
        }

        /// Any bytes at all as a body: the parse answers an error, never a panic.
        #[test]
        fn arbitrary_bytes_never_panic_the_parse(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
            let outcome = std::panic::catch_unwind(|| {
                serde_json::from_slice::<protocol::CompleteRequest>(&bytes).is_ok()
            });
            prop_assert!(outcome.is_ok());
        }
    }

    #[test]
    fn the_random_bodies_reach_the_encoding() {
        // Runs the property here too (its own test may run on another thread, in any order).
        use proptest::test_runner::{RngAlgorithm, TestRng, TestRunner};
        let config = ProptestConfig {
            cases: 500,
            ..ProptestConfig::default()
        };
        let rng = TestRng::deterministic_rng(RngAlgorithm::ChaCha);
        let mut runner = TestRunner::new_with_rng(config, rng);
        let scene = Scene::default();
        let passed = std::cell::Cell::new(0);
        runner
            .run(&body(), |b| {
                if through_the_door(&b, &scene).is_ok() {
                    passed.set(passed.get() + 1);
                }
                Ok(())
            })
            .unwrap();
        // Half the bodies have three equal series lengths, half of those the scene's dt, half
        // of those its steps, and the counts are small 3/8 of the time: ~2 % of 500, ~11
        // expected (the runner's seed is fixed).
        eprintln!("{} of 500 random bodies passed every check", passed.get());
        assert!(
            passed.get() >= 3,
            "{} random bodies passed every check",
            passed.get()
        );
    }

    #[test]
    fn unequal_series_and_counts_above_i64_max_are_refused_naming_the_field() {
        let scene = Scene::default();
        let base = json!({"token": 1, "result": {
            "f0": 1.5, "t_peak": 0.25, "delta_y_peak": 0.1, "f_post": null, "f_s": 1.0,
            "m_h": 2.0, "n_gamma": 1.2, "t_w": 0.3, "rho": 0.8,
            "plate": {"grains": 4, "width": 4.0, "depth": 4.0, "height": 5.0, "mass": 3.0},
            "f_initial": -3.0, "steps": 10, "dt": 0.01, "grains": 120, "list_builds": 2,
            "max_overlap": 0.01,
            "ledger": {"work_plate": 1.0, "energy_change": 0.5, "dissipated": 0.5,
                       "closure": 1e-4},
            "wall_s": 0.5, "series": {"t": [0.0, 0.1], "delta_y": [0.0], "f": [1.0, 2.0]}}});
        let err = match through_the_door(&base, &scene) {
            Err(e) => e,
            Ok(_) => panic!("unequal series accepted"),
        };
        assert!(
            err.contains("t, delta_y and f must have one length"),
            "{err}"
        );
        assert!(err.contains(r#"field: "result.series""#), "{err}");
        for field in ["steps", "grains", "list_builds"] {
            let mut b = base.clone();
            b["result"]["series"] = json!({"t": [], "delta_y": [], "f": []});
            b["result"][field] = json!(1u64 << 63);
            let err = match through_the_door(&b, &scene) {
                Err(e) => e,
                Ok(_) => panic!("{field} = 2^63 accepted"),
            };
            assert!(err.contains("signed 64-bit"), "{field}: {err}");
            assert!(
                err.contains(&format!(r#"field: "result.{field}""#)),
                "{err}"
            );
        }
        let mut b = base.clone();
        b["result"]["series"] = json!({"t": [], "delta_y": [], "f": []});
        b["result"]["plate"]["grains"] = json!(1u64 << 63);
        assert!(through_the_door(&b, &scene).is_err());
    }
}
