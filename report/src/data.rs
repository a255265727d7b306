//! The runs of the validation sweeps, read through SQL from the service's database (the
//! stable `runs` view and `sweeps` table of docs/service.md), and the campaign's cost.

use anyhow::{Context, Result};
use rusqlite::{Connection, OpenFlags};

/// One finished uplift test. Units: forces [mg], masses [m], times [t_g], lengths [d].
#[derive(Clone, Debug)]
pub struct Run {
    /// Name of the sweep it belongs to.
    pub sweep: String,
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

/// Every run of the sweeps whose name starts with `validation:`.
pub fn runs(db: &Connection) -> Result<Vec<Run>> {
    let mut st = db.prepare(
        "SELECT s.name, r.plate_width, r.depth_ratio, r.youngs_modulus, r.restitution, r.v_inf,
                r.tau, r.seed, r.f0, r.t_peak, r.f_post, r.f_s, r.m_h, r.t_w
         FROM runs r JOIN sweeps s ON s.id = r.sweep_id
         WHERE s.name LIKE 'validation:%'
         ORDER BY s.name, r.run_id",
    )?;
    let rows = st.query_map([], |r| {
        Ok(Run {
            sweep: r.get(0)?,
            plate_width: r.get(1)?,
            depth_ratio: r.get(2)?,
            youngs_modulus: r.get(3)?,
            restitution: r.get(4)?,
            v_inf: r.get(5)?,
            tau: r.get(6)?,
            seed: r.get(7)?,
            f0: r.get(8)?,
            t_peak: r.get(9)?,
            f_post: r.get(10)?,
            f_s: r.get(11)?,
            m_h: r.get(12)?,
            t_w: r.get(13)?,
        })
    })?;
    rows.collect::<Result<Vec<_>, _>>().context("reading runs")
}

/// The cost of the validation sweeps.
pub fn cost(db: &Connection) -> Result<Cost> {
    let mut c = Cost::default();
    db.query_row(
        "SELECT COUNT(*), COALESCE(SUM(wall_s), 0), COALESCE(SUM(grain_steps), 0)
         FROM runs r JOIN sweeps s ON s.id = r.sweep_id WHERE s.name LIKE 'validation:%'",
        [],
        |r| {
            c.tests = r.get(0)?;
            c.test_core_s = r.get(1)?;
            c.grain_steps = r.get(2)?;
            Ok(())
        },
    )?;
    db.query_row(
        "SELECT COUNT(DISTINCT j.id), COALESCE(SUM(j.finished_ms - j.started_ms), 0) / 1000.0
         FROM jobs j WHERE j.kind = 'packing' AND j.state = 'done' AND j.id IN (
           SELECT sj.job_id FROM sweep_jobs sj JOIN sweeps s ON s.id = sj.sweep_id
           WHERE s.name LIKE 'validation:%')",
        [],
        |r| {
            c.packings = r.get(0)?;
            c.packing_s = r.get(1)?;
            Ok(())
        },
    )?;
    db.query_row(
        "SELECT COUNT(*), (MAX(COALESCE(finished_ms, created_ms)) - MIN(created_ms)) / 1000.0
         FROM sweeps WHERE name LIKE 'validation:%'",
        [],
        |r| {
            c.sweeps = r.get(0)?;
            c.wall_s = r.get::<_, Option<f64>>(1)?.unwrap_or(0.0);
            Ok(())
        },
    )?;
    Ok(c)
}
