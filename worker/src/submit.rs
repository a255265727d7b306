//! The I/O of `worker sbatch`: the sweep's remaining work from the coordinator
//! (`GET /api/sweeps/{id}`), and `sbatch` for each array of the plan.

use std::path::Path;
use std::time::Duration;

use serde::Deserialize;

use crate::sbatch::{Plan, Work};
use crate::slurm::run_command;

/// Why `worker sbatch` could not ask or submit.
#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    #[error("cannot reach the coordinator at {url}: {source}")]
    Unreachable { url: String, source: reqwest::Error },
    #[error("the coordinator answered {status} for {url}: {body}")]
    Refused {
        url: String,
        status: u16,
        body: String,
    },
    #[error("unexpected answer from {url} (is the coordinator older than this worker?): {detail}")]
    Unexpected { url: String, detail: String },
    #[error("sbatch failed: {0}")]
    Sbatch(String),
}

#[derive(Deserialize)]
struct Detail {
    name: String,
    remaining: Remaining,
}

#[derive(Deserialize)]
struct Remaining {
    jobs: u64,
    packing_jobs: u64,
    core_seconds: f64,
    largest_job_core_seconds: f64,
    grain_steps_per_core_second: f64,
}

/// The sweep's name and its remaining work.
pub async fn fetch_work(
    client: &reqwest::Client,
    server: &str,
    sweep: &str,
) -> Result<(String, Work), SubmitError> {
    let url = format!("{}/api/sweeps/{sweep}", server.trim_end_matches('/'));
    let resp = client
        .get(&url)
        .timeout(Duration::from_secs(30))
        .send()
        .await
        .map_err(|source| SubmitError::Unreachable {
            url: url.clone(),
            source,
        })?;
    let status = resp.status();
    let text = resp.text().await.unwrap_or_default();
    if !status.is_success() {
        return Err(SubmitError::Refused {
            url,
            status: status.as_u16(),
            body: text.chars().take(300).collect(),
        });
    }
    let d: Detail = serde_json::from_str(&text).map_err(|e| SubmitError::Unexpected {
        url: url.clone(),
        detail: e.to_string(),
    })?;
    let r = d.remaining;
    Ok((
        d.name,
        Work {
            jobs: r.jobs,
            packing_jobs: r.packing_jobs,
            core_seconds: r.core_seconds,
            largest_job_core_seconds: r.largest_job_core_seconds,
            grain_steps_per_core_second: r.grain_steps_per_core_second,
        },
    ))
}

/// Submits the script once per array of the plan (`sbatch --parsable --array=SPEC FILE`);
/// returns the array job ids. The token is never on these command lines: the tasks get it
/// from the inherited environment or the token file.
pub fn submit(script: &Path, plan: &Plan) -> Result<Vec<String>, SubmitError> {
    let path = script.to_string_lossy();
    let mut ids = Vec::new();
    for chunk in &plan.arrays {
        let array = format!("--array={}", chunk.spec());
        let out = run_command(
            "sbatch",
            &["--parsable", &array, &path],
            Duration::from_secs(60),
        )
        .map_err(|e| {
            let done = if ids.is_empty() {
                String::new()
            } else {
                format!(" (arrays already submitted: {})", ids.join(", "))
            };
            SubmitError::Sbatch(format!("{e}{done}"))
        })?;
        let id = out.trim().split(';').next().unwrap_or_default().to_string();
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
            return Err(SubmitError::Sbatch(format!(
                "sbatch printed no job id: {out:?}"
            )));
        }
        ids.push(id);
    }
    Ok(ids)
}
