//! The coordinator's background tasks: the lease reaper and the sweep watcher.

use std::time::Duration;

use crate::error::ApiError;
use crate::store::now_ms;
use crate::{fits, leases, AppState};

/// Requeues expired leases, a few times per lease length.
pub(crate) async fn reaper(state: AppState) {
    let period = (state.config.lease / 4).clamp(Duration::from_millis(50), Duration::from_secs(1));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !state.is_stopping() {
        tick.tick().await;
        match leases::reap_expired(&state.db).await {
            Ok(0) => {}
            Ok(_) => state.work.notify_waiters(),
            Err(e) => tracing::error!(error = %e, "lease reaper"),
        }
    }
}

/// Marks sweeps whose jobs have all ended as done and refreshes their fits.
pub(crate) async fn sweep_watcher(state: AppState) {
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !state.is_stopping() {
        tick.tick().await;
        if let Err(e) = finish_sweeps(&state).await {
            tracing::error!(error = %e, "sweep watcher");
        }
    }
}

async fn finish_sweeps(state: &AppState) -> Result<(), ApiError> {
    let ended: Vec<(String,)> = sqlx::query_as(
        "SELECT s.id FROM sweeps s WHERE s.state = 'active' AND NOT EXISTS (
             SELECT 1 FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
             WHERE sj.sweep_id = s.id AND j.state IN ('waiting', 'queued', 'leased'))",
    )
    .fetch_all(&state.db.reader)
    .await?;
    for (id,) in ended {
        fits::refresh(&state.db, &id).await?;
        sqlx::query(
            "UPDATE sweeps SET state = 'done', finished_ms = ? WHERE id = ? AND state = 'active'",
        )
        .bind(now_ms())
        .bind(&id)
        .execute(&state.db.writer)
        .await?;
        tracing::info!(sweep = %id, "sweep done");
    }
    Ok(())
}
