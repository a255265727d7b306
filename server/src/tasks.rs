//! The coordinator's background tasks: the lease reaper and the sweep watcher (the
//! progress feed is [`crate::analysis::feed`]).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use crate::analysis::{fits, precision};
use crate::error::ApiError;
use crate::jobs::leases;
use crate::store::now_ms;
use crate::AppState;

/// Requeues expired leases, a few times per lease length.
pub(crate) async fn reaper(state: AppState) {
    let period = (state.config.lease / 4).clamp(Duration::from_millis(50), Duration::from_secs(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !state.is_stopping() {
        tick.tick().await;
        match leases::reap_expired(&state.db, state.config.lease.as_millis() as i64).await {
            Ok(0) => {}
            Ok(_) => state.work.notify_waiters(),
            Err(e) => tracing::error!(error = %e, "lease reaper"),
        }
    }
}

/// Whether a summary over a running sweep's jobs, last computed at `at` in `took`, may be
/// computed again: at most once per max(2 s, 20 x `took`), so that a 100,000-job sweep is not
/// re-read on every result (the fits here, the measured cost in
/// [`crate::analysis::status::ActualCache`]).
pub(crate) fn recompute_due(at: Instant, took: Duration) -> bool {
    at.elapsed() >= (took * 20).max(Duration::from_secs(2))
}

/// When the fits of a running sweep were last computed, and from how many runs.
struct Refreshed {
    runs: i64,
    at: Instant,
    took: Duration,
}

/// Marks sweeps whose jobs have all ended as done (with their final fits), and refreshes the
/// fits of running sweeps as their results land: at most once per max(2 s, 20 x the time
/// the last refresh took), so a 100,000-run sweep is not re-read on every result.
pub(crate) async fn sweep_watcher(state: AppState) {
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut refreshed: HashMap<String, Refreshed> = HashMap::new();
    let mut looked = precision::Looked::default();
    while !state.is_stopping() {
        tick.tick().await;
        // Before ending sweeps: a precision sweep whose tests have all ended may be given
        // more seeds.
        if let Err(e) = precision::decide_all(&state, &mut looked).await {
            tracing::error!(error = %e, "sweep watcher: precision");
        }
        if let Err(e) = finish_sweeps(&state).await {
            tracing::error!(error = %e, "sweep watcher");
        }
        if let Err(e) = refresh_running(&state, &mut refreshed).await {
            tracing::error!(error = %e, "sweep watcher: fits");
        }
    }
}

async fn refresh_running(
    state: &AppState,
    refreshed: &mut HashMap<String, Refreshed>,
) -> Result<(), ApiError> {
    let snapshot = state.feed.rx.borrow().clone();
    refreshed.retain(|id, _| snapshot.sweep(id).is_some_and(|s| s.state == "active"));
    for s in snapshot.list.iter().filter(|s| s.state == "active") {
        let runs = s.progress.uplift.done;
        let due = match refreshed.get(&s.id) {
            None => runs > 0,
            Some(r) => r.runs != runs && recompute_due(r.at, r.took),
        };
        if !due {
            continue;
        }
        let t = Instant::now();
        fits::refresh(&state.db, &s.id).await?;
        refreshed.insert(
            s.id.clone(),
            Refreshed {
                runs,
                at: Instant::now(),
                took: t.elapsed(),
            },
        );
    }
    Ok(())
}

async fn finish_sweeps(state: &AppState) -> Result<(), ApiError> {
    let ended: Vec<(String,)> = sqlx::query_as(
        "SELECT s.id FROM sweeps s WHERE s.state = 'active' AND s.submitting = 0
           AND NOT EXISTS (SELECT 1 FROM sweep_counts c WHERE c.sweep_id = s.id
                             AND c.state IN ('waiting', 'queued', 'leased') AND c.n > 0)
           AND NOT EXISTS (SELECT 1 FROM precision_units u WHERE u.sweep_id = s.id
                             AND u.state = 'sampling')",
    )
    .fetch_all(&state.db.reader)
    .await?;
    for (id,) in ended {
        fits::refresh(&state.db, &id).await?;
        let outcome = precision::outcome(&state.db, &id).await?;
        let sweep = id.clone();
        state
            .db
            .write(move |conn| {
                conn.prepare_cached(
                    "UPDATE sweeps SET state = 'done', finished_ms = ?,
                            precision_outcome = COALESCE(?, precision_outcome)
                     WHERE id = ? AND state = 'active'",
                )?
                .execute(rusqlite::params![now_ms(), outcome, &sweep])?;
                Ok(Ok(()))
            })
            .await?;
        tracing::info!(sweep = %id, "sweep done");
    }
    Ok(())
}
