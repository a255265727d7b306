//! The progress feed: one task computes the list of sweeps with their progress (from the
//! kept counts, [`status::summaries`]) twice a second and publishes it on a
//! `tokio::sync::watch` channel; every event stream (`/api/events`, `/api/sweeps/{id}/events`)
//! reads that one snapshot, so 500 watchers cost what one does. The task stops on shutdown,
//! which closes the channel and ends every stream.
//!
//! Streams are capped ([`Streams`]): past `--max-streams` open at once, a new one is
//! answered 429 with `Retry-After`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};

use crate::analysis::status::{self, SweepSummary};
use crate::AppState;

/// How often the snapshot is recomputed.
pub const PERIOD: Duration = Duration::from_millis(500);

/// Every sweep with its progress at one instant.
#[derive(Debug, Default)]
pub struct Snapshot {
    /// Newest first, as `GET /api/sweeps` answers.
    pub list: Vec<SweepSummary>,
    /// `list` as JSON (the data of a `sweeps` event), serialised once for every stream.
    pub list_json: Arc<str>,
    /// Index in `list` by sweep id.
    pub by_id: HashMap<String, usize>,
    /// Whether at least one computation has run.
    pub ready: bool,
}

impl Snapshot {
    fn new(list: Vec<SweepSummary>) -> Snapshot {
        let list_json: Arc<str> = serde_json::to_string(&list).unwrap_or_default().into();
        let by_id = list
            .iter()
            .enumerate()
            .map(|(i, s)| (s.id.clone(), i))
            .collect();
        Snapshot {
            list,
            list_json,
            by_id,
            ready: true,
        }
    }

    /// The summary of sweep `id`, when it is in the snapshot.
    pub fn sweep(&self, id: &str) -> Option<&SweepSummary> {
        self.by_id.get(id).map(|&i| &self.list[i])
    }
}

/// The channel's two ends: the receiver every stream clones, the sender the feed task takes.
pub struct Feed {
    /// The latest snapshot.
    pub rx: watch::Receiver<Arc<Snapshot>>,
    tx: Mutex<Option<watch::Sender<Arc<Snapshot>>>>,
}

impl Feed {
    /// An empty feed (not `ready`) until [`run`] publishes.
    pub fn new() -> Feed {
        let (tx, rx) = watch::channel(Arc::new(Snapshot::default()));
        Feed {
            rx,
            tx: Mutex::new(Some(tx)),
        }
    }
}

impl Default for Feed {
    fn default() -> Self {
        Feed::new()
    }
}

/// The cap on open event streams.
pub struct Streams(Arc<Semaphore>);

impl Streams {
    /// At most `max` streams at once.
    pub fn new(max: usize) -> Streams {
        Streams(Arc::new(Semaphore::new(max)))
    }
    /// A place for one more stream, held until the stream ends; None when all are taken.
    pub fn admit(&self) -> Option<OwnedSemaphorePermit> {
        self.0.clone().try_acquire_owned().ok()
    }
}

/// The feed task: recomputes and publishes the snapshot every [`PERIOD`] until shutdown
/// (when it drops the sender, so that every stream ends).
pub(crate) async fn run(state: AppState) {
    let Some(tx) = state.feed.tx.lock().ok().and_then(|mut t| t.take()) else {
        return;
    };
    loop {
        let stop = state.stop.notified();
        if state.is_stopping() {
            break;
        }
        match status::summaries(&state.db).await {
            Ok(list) => {
                tx.send_if_modified(|old| {
                    if old.ready && old.list == list {
                        return false;
                    }
                    *old = Arc::new(Snapshot::new(list));
                    true
                });
            }
            Err(e) => tracing::error!(error = %e, "progress feed"),
        }
        tokio::select! {
            _ = tokio::time::sleep(PERIOD) => {}
            _ = stop => {}
        }
    }
    drop(tx);
}
