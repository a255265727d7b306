//! One module per resource, each owning its `router()`.

pub mod auth;
pub mod events;
pub mod extract;
pub mod frames;
pub mod jobs;
pub mod meta;
pub mod openapi;
pub mod packings;
pub mod runs;
pub mod sql;
pub mod sweep_runs;
pub mod sweeps;
pub mod web;

use crate::error::ApiError;

/// Parses a sweep id from the path (a UUID), naming `id` when malformed.
pub fn sweep_id(raw: &str) -> Result<String, ApiError> {
    uuid::Uuid::parse_str(raw)
        .map(|u| u.hyphenated().to_string())
        .map_err(|e| ApiError::bad_request("id", format!("not a sweep id (UUID): {e}")))
}

/// Parses a job or run id from the path (a positive integer), naming `id` when malformed.
pub fn job_id(raw: &str) -> Result<i64, ApiError> {
    raw.parse::<i64>()
        .ok()
        .filter(|&i| i > 0)
        .ok_or_else(|| ApiError::bad_request("id", format!("not a job id: {raw:?}")))
}
