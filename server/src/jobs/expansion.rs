//! A sweep definition validated as a whole and expanded into its packing and uplift jobs.
//!
//! The grid's fields are taken in sorted order and expanded row-major into their cartesian
//! product; each grid point is repeated for realisations r = 0..N-1, and the realisation sets
//! the scene's `seed` to `scene.seed + r`. Grid values are set on the user's scene JSON and
//! the result is deserialised into `dem::Scene`, so every field rule is `dem`'s own.

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;

use dem::{Limits, PackingParams, Scene};
use serde_json::Value;

use crate::analysis::frames::{self, FramesEstimate};
use crate::analysis::precision::{self, PrecisionPlan, Unit};
use crate::analysis::requires::{self, Delivery, Plan, Setting, Tally};
use crate::definition::{
    canonical_json, packing_hash, uplift_hash, Output, SweepDefinition, Target, MAX_REALIZATIONS,
};
use crate::error::{join, ApiError};

/// One packing a sweep needs.
#[derive(Clone, Debug)]
pub struct PackingSpec {
    /// Content hash (see [`packing_hash`]).
    pub hash: String,
    /// Its parameters as canonical JSON.
    pub params_json: String,
    /// Estimated grain-steps of its preparation.
    pub grain_steps: f64,
    /// Estimated grains of the packing, free and fixed [-].
    pub grains: usize,
    /// Realisation index of the first uplift test that uses it.
    pub realization: i64,
}

/// One uplift test a sweep needs.
#[derive(Clone, Debug)]
pub struct UpliftSpec {
    /// Content hash (see [`uplift_hash`]).
    pub hash: String,
    /// Hash of its packing.
    pub packing_hash: String,
    /// The scene as canonical JSON.
    pub scene_json: String,
    /// Index of the grid point.
    pub point: i64,
    /// Realisation index.
    pub realization: i64,
    /// Estimated grain-steps of the test ([`requires::uplift_grain_steps`]).
    pub grain_steps: f64,
    /// Estimated grains of the test, free and fixed [-].
    pub grains: usize,
}

/// A validated, expanded sweep.
#[derive(Clone, Debug)]
pub struct Expansion {
    /// Distinct packings, in first-use order.
    pub packings: Vec<PackingSpec>,
    /// Uplift tests, in grid order then realisation order.
    pub uplifts: Vec<UpliftSpec>,
    /// The outputs the sweep requires.
    pub requires: Vec<Output>,
    /// The settings derived from them (or set by the preset, or left to the user), with why
    /// and what each saves.
    pub settings: Vec<Setting>,
    /// The precision target and its units, when the sweep states one.
    pub precision: Option<PrecisionPlan>,
    /// What the tests deliver of each output, required or not ([`Plan::deliveries`]).
    pub delivers: Vec<Delivery>,
    /// The frames of its tests, sized ([`crate::analysis::frames`]).
    pub frames: FramesEstimate,
}

/// Estimated grain-steps of preparing a packing (the engine's empirical settling estimate).
fn packing_grain_steps(scene: &Scene) -> f64 {
    scene.packing_params().estimated_grain_steps()
}

fn scene_error(e: dem::SceneError, grid: &BTreeMap<String, Vec<Option<f64>>>) -> ApiError {
    let field = e.field();
    let prefix = if grid.contains_key(field) {
        "grid"
    } else {
        "scene"
    };
    ApiError::invalid(join(prefix, field), e.to_string())
}

fn deserialize_scene(value: Value, prefix: &str) -> Result<Scene, ApiError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let message = e.inner().to_string();
        let path = e.path().to_string();
        let base = if path == "." { "" } else { path.as_str() };
        let name = message
            .strip_prefix("unknown field `")
            .and_then(|rest| rest.split('`').next());
        let path = join(prefix, base);
        let field = match name {
            Some(n) if !(base == n || base.ends_with(&format!(".{n}"))) => join(&path, n),
            _ => path,
        };
        ApiError::bad_request(field, message)
    })
}

/// The first index whose value appeared earlier in the list (`0.0` and `-0.0` are one
/// value, as `==` says), in O(n log n): the indices sorted by value, then by position.
fn first_duplicate(values: &[Option<f64>]) -> Option<usize> {
    // +0.0 turns -0.0 into 0.0; JSON carries no NaN.
    let key = |i: usize| values[i].map(|x| x + 0.0);
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| {
        let by_value = match (key(a), key(b)) {
            (None, None) => std::cmp::Ordering::Equal,
            (None, Some(_)) => std::cmp::Ordering::Less,
            (Some(_), None) => std::cmp::Ordering::Greater,
            (Some(x), Some(y)) => x.total_cmp(&y),
        };
        by_value.then(a.cmp(&b))
    });
    // Within a run of equal values the indices ascend: the second one is that value's first
    // repeat.
    order
        .windows(2)
        .filter(|w| key(w[0]) == key(w[1]))
        .map(|w| w[1])
        .min()
}

/// Validates the whole definition and expands it: every grid point with its first
/// realisations (all of them, or a precision sweep's `min`). Nothing is stored; the first
/// problem is returned with the field it concerns.
pub fn expand(
    def: &SweepDefinition,
    limits: &Limits,
    max_jobs: u64,
) -> Result<Expansion, ApiError> {
    expand_seeds(def, limits, max_jobs, None)
}

/// [`expand`], or with `seeds` only the given grid points, each with the given range of
/// realisations (a precision sweep's added seeds).
pub fn expand_seeds(
    def: &SweepDefinition,
    limits: &Limits,
    max_jobs: u64,
    seeds: Option<&BTreeMap<usize, Range<u32>>>,
) -> Result<Expansion, ApiError> {
    if def.name.chars().count() > 200 {
        return Err(ApiError::invalid("name", "at most 200 characters"));
    }
    let base = deserialize_scene(Value::Object(def.scene.clone()), "scene")?;
    base.validate(limits)
        .map_err(|e| ApiError::invalid(join("scene", e.field()), e.to_string()))?;
    let plan = Plan::new(def)?.realizations_explicit(def.realizations.is_some());
    let realizations = plan.realizations(def);
    if realizations == 0 || realizations > MAX_REALIZATIONS {
        return Err(ApiError::invalid(
            "realizations",
            format!("must be in [1, {MAX_REALIZATIONS}], got {realizations}"),
        ));
    }
    let target = precision::check(def, &plan.requires)?;
    if def.grid.is_empty() {
        return Err(ApiError::invalid(
            "grid",
            "must name at least one scene field with its values",
        ));
    }
    // The job cap first: it costs one multiplication per field, and a body within the size
    // limit can list hundreds of thousands of values, each of which costs a scene to check.
    let jobs = def.uplift_test_count();
    if jobs > max_jobs {
        return Err(ApiError::invalid(
            "grid",
            format!("the sweep expands to {jobs} uplift tests, more than the cap of {max_jobs}"),
        ));
    }
    for (field, values) in &def.grid {
        let path = join("grid", field);
        if dem::fields::scene_field(field).is_some_and(|f| !f.grid) {
            return Err(ApiError::invalid(
                path,
                "the seed is set by realizations (seed = scene.seed + r), not by the grid",
            ));
        }
        if values.is_empty() {
            return Err(ApiError::invalid(path, "needs at least one value"));
        }
        if let Some(i) = first_duplicate(values) {
            let shown = values[i].map_or("null".to_string(), |x| x.to_string());
            return Err(ApiError::invalid(
                format!("{path}[{i}]"),
                format!("duplicate value {shown}"),
            ));
        }
        // Each field on its own first, so a bad value is named precisely.
        for (i, v) in values.iter().enumerate() {
            let mut obj = def.scene.clone();
            obj.insert(field.clone(), Value::from(*v));
            let scene = deserialize_scene(Value::Object(obj), "grid").map_err(|e| match e {
                ApiError::BadRequest { message, .. } if !message.starts_with("unknown field") => {
                    ApiError::bad_request(format!("{path}[{i}]"), message)
                }
                other => other,
            })?;
            if let Err(e) = scene.validate(limits) {
                if e.field() == field {
                    return Err(ApiError::invalid(format!("{path}[{i}]"), e.to_string()));
                }
            }
        }
    }

    let fields: Vec<(&String, &Vec<Option<f64>>)> = def.grid.iter().collect();
    let points: usize = fields.iter().map(|(_, v)| v.len()).product();
    let mut packings: Vec<PackingSpec> = Vec::new();
    let mut packing_index: HashMap<String, usize> = HashMap::new();
    let mut uplifts = Vec::with_capacity(jobs as usize);
    let mut tally = Tally::default();
    let mut units: BTreeMap<String, Vec<i64>> = BTreeMap::new();
    let first = 0..realizations;
    let chosen: Vec<(usize, Range<u32>)> = match seeds {
        Some(m) => m
            .iter()
            .filter(|(&p, _)| p < points)
            .map(|(&p, r)| (p, r.clone()))
            .collect(),
        None => (0..points).map(|p| (p, first.clone())).collect(),
    };
    for (point, range) in chosen {
        let mut obj = def.scene.clone();
        let mut rest = point;
        for (field, values) in fields.iter().rev() {
            obj.insert((*field).clone(), Value::from(values[rest % values.len()]));
            rest /= values.len();
        }
        let scene = deserialize_scene(Value::Object(obj), "grid")?;
        if let Some((t, _)) = target {
            let unit = match t {
                Target::Alpha => {
                    let mut probe = scene.clone();
                    probe.seed = base.seed;
                    dem::fields::group_key(&plan.apply(probe, &mut Tally::default()), None)
                }
                Target::F0 | Target::FPost => point.to_string(),
            };
            units.entry(unit).or_default().push(point as i64);
        }
        for r in range {
            let mut scene = scene.clone();
            scene.seed = base.seed.checked_add(u64::from(r)).ok_or_else(|| {
                ApiError::invalid("scene.seed", "scene.seed + realizations overflows")
            })?;
            let scene = plan.apply(scene, &mut tally);
            scene
                .validate(limits)
                .map_err(|e| scene_error(e, &def.grid))?;
            plan.check(&scene)?;
            let params: PackingParams = scene.packing_params();
            let params_json = canonical_json(&params);
            let p_hash = packing_hash(&params_json);
            if !packing_index.contains_key(&p_hash) {
                packing_index.insert(p_hash.clone(), packings.len());
                packings.push(PackingSpec {
                    hash: p_hash.clone(),
                    params_json,
                    grain_steps: packing_grain_steps(&scene),
                    grains: params.free_grain_count() + params.domain_width().ceil() as usize,
                    realization: i64::from(r),
                });
            }
            let est = scene.estimate();
            let scene_json = canonical_json(&scene);
            uplifts.push(UpliftSpec {
                hash: uplift_hash(&scene_json),
                packing_hash: p_hash,
                scene_json,
                point: point as i64,
                realization: i64::from(r),
                grain_steps: requires::uplift_grain_steps(&scene),
                grains: est.grains,
            });
        }
    }
    frames::check_sweep(&tally.frames, &plan.frames_field())?;
    let precision = target.map(|(target, value)| PrecisionPlan {
        target,
        value,
        min: realizations,
        max: def.realization_max(),
        units: units
            .into_iter()
            .map(|(key, points)| Unit { key, points })
            .collect(),
    });
    Ok(Expansion {
        packings,
        uplifts,
        settings: plan.settings(&tally),
        delivers: plan.deliveries(&tally),
        frames: tally.frames.clone(),
        requires: plan.requires,
        precision,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn def(json: &str) -> SweepDefinition {
        serde_json::from_str(json).expect("test definition parses")
    }

    #[test]
    fn grid_expands_to_the_product_times_realizations_with_seeds() {
        let d = def(
            r#"{"scene": {"plate_width": 4, "width_ratio": 3, "seed": 7},
                       "grid": {"v_inf": [0.5, 1], "tau": [0.1, 1, 2]}, "realizations": 2}"#,
        );
        let e = expand(&d, &Limits::default(), 1000).expect("valid sweep");
        assert_eq!(e.uplifts.len(), 12);
        assert_eq!(e.packings.len(), 2, "one packing per seed");
        let seeds: Vec<u64> = e
            .uplifts
            .iter()
            .map(|u| serde_json::from_str::<Scene>(&u.scene_json).unwrap().seed)
            .collect();
        assert_eq!(&seeds[..4], &[7, 8, 7, 8]);
        let distinct: std::collections::HashSet<_> = e.uplifts.iter().map(|u| &u.hash).collect();
        assert_eq!(distinct.len(), 12);
    }

    /// The delivery of `output` in an expansion.
    fn delivery(e: &Expansion, output: Output) -> &Delivery {
        e.delivers
            .iter()
            .find(|d| d.output == output)
            .expect("every output has a delivery")
    }

    #[test]
    fn the_plan_says_what_each_output_gets_and_why_not() {
        // The example sweep (examples/small-sweep.json): the default requires f_post, but
        // the scene stops at 2 d, so no test delivers it.
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../examples/small-sweep.json"
        ))
        .expect("the example sweep is readable");
        let e = expand(&def(&text), &Limits::default(), 1000).expect("valid sweep");
        assert_eq!(e.uplifts.len(), 16);
        assert_eq!(e.delivers.len(), Output::ALL.len());
        let post = delivery(&e, Output::FPost);
        assert!(post.required);
        assert_eq!((post.tests, post.of), (0, 16));
        assert_eq!(post.field.as_deref(), Some("scene.stop_displacement"));
        assert!(
            post.summary.starts_with(
                "f_post: required, but delivered by none of the 16 tests: stop_displacement = 2 d"
            ),
            "{}",
            post.summary
        );
        for o in [Output::F0, Output::TPeak, Output::Series] {
            let d = delivery(&e, o);
            assert_eq!(
                (d.required, d.tests, d.field.as_deref()),
                (true, 16, None),
                "{d:?}"
            );
        }
        let snap = delivery(&e, Output::Snapshot);
        assert_eq!((snap.required, snap.tests), (false, 0));

        // requires f0: the derived early stop (no field of the user's) keeps F_post out,
        // the derived sample_interval = 0 the series; half the grid asks for a snapshot.
        let d = def(r#"{"scene": {"plate_width": 4, "width_ratio": 3},
                        "grid": {"v_inf": [1, 2]}, "realizations": 2, "requires": ["f0"]}"#);
        let e = expand(&d, &Limits::default(), 1000).expect("valid sweep");
        let post = delivery(&e, Output::FPost);
        assert_eq!((post.required, post.tests, post.of), (false, 0, 4));
        assert_eq!(post.field.as_deref(), Some("stop_after_peak"));
        assert_eq!(
            delivery(&e, Output::Series).field.as_deref(),
            Some("sample_interval")
        );
        assert_eq!(delivery(&e, Output::TPeak).tests, 4);

        // A stop_time that ends half the tests before 8 d: delivered by the other half.
        let d = def(
            r#"{"scene": {"plate_width": 4, "width_ratio": 3, "stop_time": 12, "tau": 0.1},
                        "grid": {"v_inf": [0.5, 2]}}"#,
        );
        let e = expand(&d, &Limits::default(), 1000).expect("valid sweep");
        let post = delivery(&e, Output::FPost);
        assert_eq!((post.tests, post.of), (1, 2), "{post:?}");
        assert_eq!(post.field.as_deref(), Some("scene.stop_time"));
        assert!(
            post.summary
                .contains("delivered by 1 of the 2 tests; not by the others: stop_time = 12 t_g"),
            "{}",
            post.summary
        );
    }

    #[test]
    fn null_grid_values_leave_optional_fields_unset() {
        let d = def(r#"{"scene": {"plate_width": 4, "width_ratio": 3},
                       "grid": {"stop_after_peak": [null, 1.0, 0.5]}}"#);
        let e = expand(&d, &Limits::default(), 1000).expect("valid sweep");
        let stops: Vec<Option<f64>> = e
            .uplifts
            .iter()
            .map(|u| {
                serde_json::from_str::<Scene>(&u.scene_json)
                    .unwrap()
                    .stop_after_peak
            })
            .collect();
        assert_eq!(stops, vec![None, Some(1.0), Some(0.5)]);
        assert_eq!(
            e.packings.len(),
            1,
            "the stop rule does not change the packing"
        );
        let field = |json: &str| match expand(&def(json), &Limits::default(), 100) {
            Err(ApiError::Invalid { field, .. }) | Err(ApiError::BadRequest { field, .. }) => field,
            other => panic!("expected an error for {json}, got {other:?}"),
        };
        assert_eq!(field(r#"{"grid": {"v_inf": [1, null]}}"#), "grid.v_inf[1]");
        assert_eq!(
            field(r#"{"grid": {"stop_after_peak": [null, null]}}"#),
            "grid.stop_after_peak[1]"
        );
    }

    #[test]
    fn seeds_above_i64_max_are_refused_at_the_door() {
        let refused = |json: &str| match expand(&def(json), &Limits::default(), 100) {
            Err(ApiError::Invalid { field, message }) => (field, message),
            other => panic!("expected a 422 for {json}, got {other:?}"),
        };
        // 2^63: SQLite would store it as -2^63.
        let (field, message) = refused(
            r#"{"scene": {"plate_width": 4, "width_ratio": 3, "seed": 9223372036854775808},
                "grid": {"v_inf": [1]}}"#,
        );
        assert_eq!(field, "scene.seed");
        assert!(message.contains("9223372036854775807"), "{message}");
        // i64::MAX itself is stored as it is, but its second realisation would not be.
        let last = r#"{"scene": {"plate_width": 4, "width_ratio": 3, "seed": 9223372036854775807},
                       "grid": {"v_inf": [1]}"#;
        assert!(expand(&def(&format!("{last}}}")), &Limits::default(), 100).is_ok());
        let (field, _) = refused(&format!(r#"{last}, "realizations": 2}}"#));
        assert!(field.ends_with("seed"), "{field}");
    }

    #[test]
    fn an_unsafe_dt_fraction_needs_allow_unsafe() {
        let refused = |json: &str| match expand(&def(json), &Limits::default(), 100) {
            Err(ApiError::Invalid { field, message }) => (field, message),
            other => panic!("expected a 422 for {json}, got {other:?}"),
        };
        let (field, message) = refused(r#"{"grid": {"dt_fraction": [0.05, 0.5]}}"#);
        assert_eq!(field, "grid.dt_fraction[1]");
        assert!(message.contains("stability limit"), "{message}");
        let (field, _) = refused(r#"{"scene": {"dt_fraction": 0.3}, "grid": {"v_inf": [1]}}"#);
        assert_eq!(field, "scene.dt_fraction");
        let ok = def(r#"{"scene": {"dt_fraction": 0.3, "allow_unsafe": true},
                        "grid": {"v_inf": [1]}}"#);
        assert!(expand(&ok, &Limits::default(), 100).is_ok());
    }

    #[test]
    fn duplicates_are_found_in_n_log_n_as_the_first_repeat() {
        let naive = |v: &[Option<f64>]| (0..v.len()).find(|&i| v[..i].contains(&v[i]));
        let cases: Vec<Vec<Option<f64>>> = vec![
            vec![],
            vec![Some(1.0)],
            vec![Some(1.0), Some(2.0), Some(1.0)],
            vec![Some(3.0), Some(2.0), Some(2.0), Some(3.0)],
            vec![None, Some(1.0), None],
            vec![Some(0.0), Some(-0.0)],
            vec![Some(5.0), Some(4.0), Some(3.0), Some(4.0), Some(5.0)],
        ];
        for c in &cases {
            assert_eq!(first_duplicate(c), naive(c), "{c:?}");
        }
        // 200,000 distinct values, then one repeat: the answer in well under a second.
        let mut big: Vec<Option<f64>> = (0..200_000).map(|i| Some(f64::from(i) * 0.5)).collect();
        big.push(Some(7.5));
        let t = std::time::Instant::now();
        assert_eq!(first_duplicate(&big), Some(200_000));
        assert!(t.elapsed().as_secs_f64() < 1.0, "{:?}", t.elapsed());
    }

    #[test]
    fn bad_values_name_their_field() {
        let field = |json: &str| match expand(&def(json), &Limits::default(), 100) {
            Err(ApiError::Invalid { field, .. }) | Err(ApiError::BadRequest { field, .. }) => field,
            other => panic!("expected an error for {json}, got {other:?}"),
        };
        assert_eq!(field(r#"{"grid": {"v_inf": [1, -1]}}"#), "grid.v_inf[1]");
        assert_eq!(field(r#"{"grid": {"v_inf": []}}"#), "grid.v_inf");
        assert_eq!(field(r#"{"grid": {}}"#), "grid");
        assert_eq!(field(r#"{"grid": {"bogus": [1]}}"#), "grid.bogus");
        assert_eq!(
            field(r#"{"scene": {"tau": 0}, "grid": {"v_inf": [1]}}"#),
            "scene.tau"
        );
        assert_eq!(
            field(r#"{"scene": {"nope": 1}, "grid": {"v_inf": [1]}}"#),
            "scene.nope"
        );
        assert_eq!(
            field(r#"{"grid": {"v_inf": [1, 2, 3]}, "realizations": 40}"#),
            "grid"
        );
    }
}
