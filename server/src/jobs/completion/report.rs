//! What a worker reports when a job is done, checked before anything is stored: the
//! completion body as a [`Report`] (the packed series paired with its result, the measured
//! figures in range), and an uplift test's result against the job's scene (the shape of its
//! series and counts, its time step and steps), encoded as the row it will be
//! ([`UpliftRow`]).

use dem::{Scene, UpliftResult};
use protocol::{ClaimNext, CompleteRequest, Measured, PackedSeries};
use serde_json::Value;

use crate::error::{ApiError, ApiResult};
use crate::jobs::results::PreparedResult;
use crate::store::columns::to_sql;
use dem::fields::{RESULT_COLUMNS, SCENE_FIELDS};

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
/// values of the scene fields and measurements, in the order of the result insert (`completion::insert_sql`).
pub(super) struct UpliftRow {
    pub(super) group_key: String,
    pub(super) columns: Vec<rusqlite::types::Value>,
    pub(super) prepared: PreparedResult,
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

/// Checks the result of job `id` against its scene ([`check_result`]) and encodes its row.
pub(super) fn uplift_row(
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

impl Report {
    /// The report of a completion body for job `id`, checked before anything is read: the
    /// packed series paired with its result ([`Delivered::of`]) and the measured figures
    /// (422 naming the one out of range). `next` is the caller's.
    pub fn of(id: i64, req: CompleteRequest) -> ApiResult<(Report, Option<ClaimNext>)> {
        let result = Delivered::of(req.result, req.series_f32)?;
        if let Some(m) = &req.measured {
            m.check()
                .map_err(|field| ApiError::invalid(field, "a finite, non-negative measurement"))?;
        }
        let report = Report {
            id,
            token: req.token,
            result,
            job_hash: req.job_hash,
            measured: req.measured,
        };
        Ok((report, req.next))
    }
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
                let mut r = crate::jobs::results::sample_result_json();
                r["f0"] = json!(f0);
                r["steps"] = json!(counts.0);
                r["grains"] = json!(counts.1);
                r["list_builds"] = json!(counts.2);
                r["plate"]["grains"] = json!(counts.3);
                r["dt"] = json!(finite(dt));
                r["series"] = json!({"t": t, "delta_y": dy, "f": f});
                let mut b = json!({"token": token, "result": r});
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

    /// What the completion path does with a body before the database: parse, the handler's
    /// checks ([`Report::of`]), the result against its scene and the encoding of its row.
    /// The error, field included, when refused.
    fn through_the_door(body: &Value, scene: &Scene) -> Result<UpliftRow, String> {
        let req: CompleteRequest =
            serde_json::from_value(body.clone()).map_err(|e| format!("body: {e}"))?;
        let (report, _) = Report::of(7, req).map_err(|e| format!("{e:?}"))?;
        let delivered = report.result.ok_or("no result")?;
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
        let mut base = json!({"token": 1, "result": crate::jobs::results::sample_result_json()});
        base["result"]["series"] = json!({"t": [0.0, 0.1], "delta_y": [0.0], "f": [1.0, 2.0]});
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
