//! The runs of the validation sweeps, read through SQL from the service's database (the
//! stable `runs` view and `sweeps` table of docs/service.md), and the campaign's cost.

use anyhow::{Context, Result};
use rusqlite::{Connection, OpenFlags};

/// One finished uplift test. Units: forces [mg], masses [m], times [t_g], lengths [d].
#[derive(Clone, Debug)]
pub struct Run {
    /// Name of the sweep it belongs to.
    pub sweep: String,
    /// The run's fit group (`runs.group_key`: its scene less v_inf and seed).
    pub group_key: String,
    /// The run's id (`runs.run_id`, the uplift test's job id).
    pub run_id: i64,
    pub plate_width: f64,
    pub depth_ratio: f64,
    pub youngs_modulus: f64,
    pub restitution: f64,
    pub v_inf: f64,
    pub tau: f64,
    pub seed: i64,
    pub f0: f64,
    pub t_peak: f64,
    pub f_post: Option<f64>,
    pub f_s: f64,
    pub m_h: f64,
    pub t_w: f64,
    /// What the test cost: its grain-steps (grains x steps) [-].
    pub grain_steps: f64,
}

/// What the campaign cost.
#[derive(Clone, Debug, Default)]
pub struct Cost {
    /// Sweeps, uplift tests and packings [-].
    pub sweeps: i64,
    pub tests: i64,
    pub packings: i64,
    /// Sum of the tests' wall times (each on one core) [core s].
    pub test_core_s: f64,
    /// Sum of the packing jobs' durations [s].
    pub packing_s: f64,
    /// Grain-steps of the tests [-].
    pub grain_steps: f64,
    /// From the first submission to the last finished job [s].
    pub wall_s: f64,
}

/// Opens the database read-only.
pub fn open(path: &std::path::Path) -> Result<Connection> {
    Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_URI,
    )
    .with_context(|| format!("opening {}", path.display()))
}

/// The validation sweeps: of those named `validation: ...`, the latest submission of each name
/// (a campaign submitted twice reuses its finished tests, and counts them once).
const LATEST: &str = "WITH latest AS (SELECT s.id FROM sweeps s WHERE s.name LIKE 'validation:%'
    AND s.created_ms = (SELECT MAX(created_ms) FROM sweeps t WHERE t.name = s.name))";

/// Whether every validation sweep has ended, and how many jobs they still wait for.
pub fn pending(db: &Connection) -> Result<(i64, i64)> {
    db.query_row(
        &format!(
            "{LATEST} SELECT COUNT(*), COALESCE(SUM(state = 'active'), 0) FROM sweeps
             WHERE id IN (SELECT id FROM latest)"
        ),
        [],
        |r| Ok((r.get(0)?, r.get(1)?)),
    )
    .context("reading the sweeps' states")
}

/// The columns read of every run: every scene field and every stored measurement, named by
/// `dem::fields` (the table the service makes the `runs` view from), so that the report
/// reads no list of its own.
fn run_columns() -> Vec<&'static str> {
    dem::fields::SCENE_FIELDS
        .iter()
        .map(|f| f.name)
        .chain(dem::fields::RESULT_COLUMNS.iter().map(|c| c.name))
        .chain(["grain_steps"])
        .collect()
}

/// Every run of the validation sweeps ([`LATEST`]).
pub fn runs(db: &Connection) -> Result<Vec<Run>> {
    let columns = run_columns();
    let mut st = db.prepare(&format!(
        "{LATEST} SELECT s.name, r.group_key, r.run_id, {}
         FROM runs r JOIN sweeps s ON s.id = r.sweep_id
         WHERE s.id IN (SELECT id FROM latest)
         ORDER BY s.name, r.run_id",
        columns
            .iter()
            .map(|c| format!("r.{c}"))
            .collect::<Vec<_>>()
            .join(", ")
    ))?;
    let rows = st.query_map([], |r| {
        let at = |name: &str| {
            3 + columns
                .iter()
                .position(|c| *c == name)
                .unwrap_or(usize::MAX - 3)
        };
        Ok(Run {
            sweep: r.get(0)?,
            group_key: r.get(1)?,
            run_id: r.get(2)?,
            plate_width: r.get(at("plate_width"))?,
            depth_ratio: r.get(at("depth_ratio"))?,
            youngs_modulus: r.get(at("youngs_modulus"))?,
            restitution: r.get(at("restitution"))?,
            v_inf: r.get(at("v_inf"))?,
            tau: r.get(at("tau"))?,
            seed: r.get(at("seed"))?,
            f0: r.get(at("f0"))?,
            t_peak: r.get(at("t_peak"))?,
            f_post: r.get(at("f_post"))?,
            f_s: r.get(at("f_s"))?,
            m_h: r.get(at("m_h"))?,
            t_w: r.get(at("t_w"))?,
            grain_steps: r.get(at("grain_steps"))?,
        })
    })?;
    rows.collect::<Result<Vec<_>, _>>().context("reading runs")
}

/// The stored F(delta_y) series of one run (`results.series`, little-endian f32 triples t,
/// delta_y, F); empty when the sweep did not require series.
pub fn series(db: &Connection, run_id: i64) -> Result<dem::uplift::Series> {
    let bytes: Vec<u8> = db
        .query_row(
            "SELECT series FROM results WHERE job_id = ?",
            [run_id],
            |r| r.get(0),
        )
        .with_context(|| format!("reading the series of run {run_id}"))?;
    Ok(protocol::series::unpack(&bytes))
}

/// The cost of the validation sweeps.
pub fn cost(db: &Connection) -> Result<Cost> {
    let mut c = Cost::default();
    db.query_row(
        &format!(
            "{LATEST} SELECT COUNT(*), COALESCE(SUM(wall_s), 0), COALESCE(SUM(grain_steps), 0)
             FROM runs r WHERE r.sweep_id IN (SELECT id FROM latest)"
        ),
        [],
        |r| {
            c.tests = r.get(0)?;
            c.test_core_s = r.get(1)?;
            c.grain_steps = r.get(2)?;
            Ok(())
        },
    )?;
    db.query_row(
        &format!(
            "{LATEST} SELECT COUNT(DISTINCT j.id),
                COALESCE(SUM(j.finished_ms - j.started_ms), 0) / 1000.0
             FROM jobs j WHERE j.kind = 'packing' AND j.state = 'done' AND j.id IN (
               SELECT sj.job_id FROM sweep_jobs sj WHERE sj.sweep_id IN (SELECT id FROM latest))"
        ),
        [],
        |r| {
            c.packings = r.get(0)?;
            c.packing_s = r.get(1)?;
            Ok(())
        },
    )?;
    db.query_row(
        &format!(
            "{LATEST} SELECT COUNT(*),
                ((SELECT MAX(r.finished_ms) FROM runs r WHERE r.sweep_id IN (SELECT id FROM latest))
                 - MIN(created_ms)) / 1000.0
             FROM sweeps WHERE id IN (SELECT id FROM latest)"
        ),
        [],
        |r| {
            c.sweeps = r.get(0)?;
            c.wall_s = r.get::<_, Option<f64>>(1)?.unwrap_or(0.0);
            Ok(())
        },
    )?;
    Ok(c)
}

/// The stored snapshot at t_peak of one run (`results.snapshot`, the JSON of
/// `dem::snapshot::Snapshot`); None when its scene did not set `snapshot_at_peak`.
pub fn snapshot(db: &Connection, run_id: i64) -> Result<Option<dem::snapshot::Snapshot>> {
    let text: Option<String> = db
        .query_row(
            "SELECT snapshot FROM results WHERE job_id = ?",
            [run_id],
            |r| r.get(0),
        )
        .with_context(|| format!("reading the snapshot of run {run_id}"))?;
    text.map(|t| {
        serde_json::from_str(&t).with_context(|| format!("parsing the snapshot of run {run_id}"))
    })
    .transpose()
}
