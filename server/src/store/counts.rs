//! The kept progress counts of the hot path: a claim and a stored result, noted as they
//! happen and added to `sweep_counts` once per group commit.
//!
//! `sweep_counts` holds one row per (sweep, kind, state): how many of the sweep's jobs are
//! there, their summed estimates and so on (migration 0005). Its `job_counted` trigger moves
//! a job's share from one row to another at every change of state, at an UPDATE and an
//! upsert of `sweep_counts` each. The two changes of every round trip (queued -> leased at
//! a claim, -> done at a stored result) are instead counted here (migration 0009): the
//! statement that makes the change bumps `jobs.self_counted`, which the trigger skips, and
//! calls [`note`]. The note is split at once over the sweeps the job serves at that moment
//! (so a membership added or removed later in the transaction changes nothing), and kept in
//! memory on the writer thread. Before the COMMIT the writer adds the notes, summed per row,
//! with one UPDATE (or INSERT) per row touched ([`apply`]): a batch of claims and
//! completions of one sweep costs three, instead of four statements per round trip.
//!
//! The notes follow the transaction: [`mark`] before a call's savepoint, [`rollback_to`]
//! when the call is rolled back, [`clear`] when the transaction is (store::writer runs a
//! batch's calls in savepoints only once one of them has failed). The counts are exact at
//! every commit. `max_grain_steps` stays an upper bound of the largest estimate in its row:
//! it is reset when the row is empty at a commit (the trigger resets it whenever the row
//! empties).

use std::cell::RefCell;
use std::collections::HashMap;

use rusqlite::{params, Connection};

/// A job's change of state, as the statement that made it left the job.
pub(crate) struct Move<'a> {
    /// jobs.id.
    pub job: i64,
    /// jobs.kind.
    pub kind: &'a str,
    /// The state before.
    pub from: &'a str,
    /// The state after.
    pub to: &'a str,
    /// jobs.est_grain_steps [-] (unchanged by the move).
    pub est_grain_steps: f64,
    /// jobs.started_ms after the move [Unix ms].
    pub started_ms: Option<i64>,
    /// jobs.expirations (unchanged by the move).
    pub expirations: i64,
}

/// What one move adds to one row of `sweep_counts`.
#[derive(Clone, Copy, Default)]
struct Delta {
    n: i64,
    grain_steps: f64,
    new_grain_steps: f64,
    /// Largest estimate that entered the row [-].
    max_in: Option<f64>,
    /// Earliest start of a non-reused job that entered the row [Unix ms].
    started_ms: Option<i64>,
    expirations: i64,
}

impl Delta {
    fn add(&mut self, d: &Delta) {
        self.n += d.n;
        self.grain_steps += d.grain_steps;
        self.new_grain_steps += d.new_grain_steps;
        self.max_in = either(self.max_in, d.max_in, f64::max);
        self.started_ms = either(self.started_ms, d.started_ms, i64::min);
        self.expirations += d.expirations;
    }
}

/// `pick` of the two where both are there, else the one that is.
fn either<T: Copy>(a: Option<T>, b: Option<T>, pick: fn(T, T) -> T) -> Option<T> {
    match (a, b) {
        (Some(a), Some(b)) => Some(pick(a, b)),
        (a, None) => a,
        (None, b) => b,
    }
}

/// A row of `sweep_counts`: (sweep_id, kind, state).
type Key = (String, String, String);

thread_local! {
    /// The notes of the writer thread's open transaction, in order.
    static NOTES: RefCell<Vec<(Key, Delta)>> = const { RefCell::new(Vec::new()) };
}

/// Notes `m` in every sweep job `m.job` serves now: it leaves (kind, from) and enters
/// (kind, to). Call it after the statement that made the move, on the writer thread.
pub(crate) fn note(conn: &Connection, m: &Move<'_>) -> rusqlite::Result<()> {
    let mut stmt =
        conn.prepare_cached("SELECT sweep_id, reused FROM sweep_jobs WHERE job_id = ?")?;
    let rows = stmt.query_map([m.job], |r| {
        Ok((r.get::<_, String>(0)?, r.get::<_, bool>(1)?))
    })?;
    let memberships = rows.collect::<rusqlite::Result<Vec<_>>>()?;
    NOTES.with(|notes| {
        let mut notes = notes.borrow_mut();
        for (sweep, reused) in memberships {
            let new = if reused { 0.0 } else { m.est_grain_steps };
            let leave = Delta {
                n: -1,
                grain_steps: -m.est_grain_steps,
                new_grain_steps: -new,
                expirations: -m.expirations,
                ..Delta::default()
            };
            let enter = Delta {
                n: 1,
                grain_steps: m.est_grain_steps,
                new_grain_steps: new,
                max_in: Some(m.est_grain_steps),
                started_ms: if reused { None } else { m.started_ms },
                expirations: m.expirations,
            };
            let key = |state: &str| (sweep.clone(), m.kind.to_string(), state.to_string());
            notes.push((key(m.from), leave));
            notes.push((key(m.to), enter));
        }
    });
    Ok(())
}

/// Where the notes stand: taken before a call, for [`rollback_to`].
pub(super) fn mark() -> usize {
    NOTES.with(|n| n.borrow().len())
}

/// Forgets the notes made since `mark` (the call was rolled back).
pub(super) fn rollback_to(mark: usize) {
    NOTES.with(|n| n.borrow_mut().truncate(mark));
}

/// Forgets every note (the transaction was rolled back).
pub(super) fn clear() {
    NOTES.with(|n| n.borrow_mut().clear());
}

/// Adds the transaction's notes to `sweep_counts`, one statement per row touched, and
/// forgets them. Runs on the writer thread before its COMMIT.
pub(super) fn apply(conn: &Connection) -> rusqlite::Result<()> {
    let notes = NOTES.with(|n| std::mem::take(&mut *n.borrow_mut()));
    if notes.is_empty() {
        return Ok(());
    }
    let mut rows: HashMap<Key, Delta> = HashMap::new();
    for (key, d) in notes {
        rows.entry(key).or_default().add(&d);
    }
    let mut update = conn.prepare_cached(
        "UPDATE sweep_counts SET
             n = n + ?4, grain_steps = grain_steps + ?5,
             new_grain_steps = new_grain_steps + ?6,
             max_grain_steps = CASE WHEN n + ?4 = 0 THEN NULL
                                    WHEN ?7 IS NULL THEN max_grain_steps
                                    WHEN max_grain_steps IS NULL THEN ?7
                                    ELSE MAX(max_grain_steps, ?7) END,
             first_started_ms = COALESCE(MIN(first_started_ms, ?8), first_started_ms, ?8),
             expirations = expirations + ?9
         WHERE sweep_id = ?1 AND kind = ?2 AND state = ?3",
    )?;
    let mut insert = conn.prepare_cached(
        "INSERT INTO sweep_counts (sweep_id, kind, state, n, grain_steps, new_grain_steps,
                                   max_grain_steps, first_started_ms, expirations)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, CASE WHEN ?4 = 0 THEN NULL ELSE ?7 END, ?8, ?9)",
    )?;
    for ((sweep, kind, state), d) in &rows {
        let values = params![
            sweep,
            kind,
            state,
            d.n,
            d.grain_steps,
            d.new_grain_steps,
            d.max_in,
            d.started_ms,
            d.expirations
        ];
        if update.execute(values)? == 0 {
            insert.execute(values)?;
        }
    }
    Ok(())
}
