//! The jobs leased out, remembered from their claim answers: a completion takes its job's
//! content hash and scene from here instead of reading the job's row through the reader
//! pool and parsing its payload again (a hand-off to a sqlx thread and a JSON parse per
//! round trip).
//!
//! A job's kind, hash and payload never change once stored, so an entry is never stale;
//! a job that is not here (the coordinator restarted since its claim, or the entries were
//! dropped at [`MAX_REMEMBERED`]) is read from the database as before. Everything a
//! completion is checked against besides (lease, token, state) is still read and decided
//! on the job writer thread.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use dem::Scene;
use protocol::{ClaimedJob, Work};

/// Most jobs remembered; past it every entry is dropped (a worker's slot holds one lease at
/// a time, so this is far more leases than the coordinator serves at once).
pub const MAX_REMEMBERED: usize = 65_536;

/// What a completion needs to know of its job.
#[derive(Debug)]
pub struct LeasedJob {
    /// Content hash of the job (`jobs.hash`).
    pub hash: String,
    /// The scene of an uplift job; None for a packing job.
    pub scene: Option<Scene>,
}

/// The jobs leased out, by id.
#[derive(Debug, Default)]
pub struct Leased {
    jobs: Mutex<HashMap<i64, Arc<LeasedJob>>>,
}

impl Leased {
    /// Remembers a job as its claim answered it.
    pub fn remember(&self, job: &ClaimedJob) {
        let scene = match &job.work {
            Work::Uplift(scene) => Some(scene.clone()),
            Work::Packing(_) => None,
        };
        let entry = Arc::new(LeasedJob {
            hash: job.hash.clone(),
            scene,
        });
        if let Ok(mut jobs) = self.jobs.lock() {
            if jobs.len() >= MAX_REMEMBERED {
                jobs.clear();
            }
            jobs.insert(job.id, entry);
        }
    }

    /// The job `id`, if remembered.
    pub fn get(&self, id: i64) -> Option<Arc<LeasedJob>> {
        self.jobs.lock().ok()?.get(&id).cloned()
    }

    /// Forgets job `id` (its result is stored).
    pub fn forget(&self, id: i64) {
        if let Ok(mut jobs) = self.jobs.lock() {
            jobs.remove(&id);
        }
    }

    /// Jobs remembered.
    pub fn len(&self) -> usize {
        self.jobs.lock().map_or(0, |jobs| jobs.len())
    }

    /// Whether no job is remembered.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn claimed(id: i64, work: Work) -> ClaimedJob {
        ClaimedJob {
            id,
            hash: format!("h{id}"),
            packing_hash: "p".into(),
            work,
            token: 1,
            attempt: 1,
            lease_s: 30.0,
            est_grain_steps: None,
            report_measured: true,
            packed_series: true,
        }
    }

    #[test]
    fn a_claimed_job_is_remembered_until_forgotten_and_the_memory_is_bounded() {
        let leased = Leased::default();
        let scene = Scene {
            v_inf: 2.5,
            ..Scene::default()
        };
        leased.remember(&claimed(1, Work::Uplift(scene.clone())));
        let params = scene.packing_params();
        leased.remember(&claimed(2, Work::Packing(params)));
        let one = leased.get(1).expect("job 1");
        assert_eq!(
            (one.hash.as_str(), one.scene.as_ref()),
            ("h1", Some(&scene))
        );
        assert!(leased.get(2).expect("job 2").scene.is_none());
        assert!(leased.get(3).is_none());
        leased.forget(1);
        assert!(leased.get(1).is_none());
        for id in 0..MAX_REMEMBERED as i64 + 10 {
            leased.remember(&claimed(id + 10, Work::Uplift(scene.clone())));
        }
        assert!(leased.len() <= MAX_REMEMBERED, "{}", leased.len());
        assert!(leased.get(MAX_REMEMBERED as i64 + 19).is_some());
    }
}
