//! The one error type of the API. Each variant says its HTTP status; every error body is
//! `{"error": "...", "field": "..."}` (the field is omitted when no field is at fault).
//! Database and internal errors are logged and answered as a bare 500.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

/// An error answered to a client.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400: the body is not JSON, or JSON of the wrong shape.
    #[error("{message}")]
    BadRequest { field: String, message: String },
    /// 422: well-formed, but a value is not allowed.
    #[error("{message}")]
    Invalid { field: String, message: String },
    /// 401: a protected endpoint without the right bearer token.
    #[error("missing or wrong bearer token")]
    Unauthorized,
    /// 404: no such resource.
    #[error("{message}")]
    NotFound { field: String, message: String },
    /// 409: the request conflicts with the resource's state (stale lease, already cancelled).
    #[error("{message}")]
    Conflict { field: String, message: String },
    /// 413: the body exceeds the limit.
    #[error(
        "request body too large (limits: {} MiB for JSON requests, {} MiB for packings and results)",
        crate::BODY_LIMIT >> 20,
        crate::LARGE_BODY_LIMIT >> 20
    )]
    TooLarge,
    /// 429: a capped resource is busy; answered with `Retry-After: retry_after_s`.
    #[error("{message}")]
    TooBusy { message: String, retry_after_s: u64 },
    /// 426: the worker's protocol version is older than this coordinator accepts.
    #[error("{message}")]
    UpgradeRequired { field: String, message: String },
    /// 415: the body is not declared as JSON.
    #[error("expected Content-Type: application/json")]
    UnsupportedMediaType,
    /// 507: the database's disk is full; reads still answer, writes are refused until space
    /// is freed (the store recovers by itself then, without a restart).
    #[error("the database's disk is full: writes are refused until space is freed ({0})")]
    StorageFull(String),
    /// 500: the database failed; details go to the log only.
    #[error(transparent)]
    Database(#[from] sqlx::Error),
    /// 500: anything else that is our fault; details go to the log only.
    #[error("internal error: {0}")]
    Internal(String),
}

/// The JSON body of every error.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    /// What went wrong, in words.
    pub error: String,
    /// The request field at fault (JSON path such as `scene.tau`, or `id`, `body`, `token`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

impl ApiError {
    /// 400 naming `field`.
    pub fn bad_request(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError::BadRequest {
            field: field.into(),
            message: message.into(),
        }
    }
    /// 422 naming `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }
    /// 404 naming `field`.
    pub fn not_found(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError::NotFound {
            field: field.into(),
            message: message.into(),
        }
    }
    /// 409 naming `field`.
    pub fn conflict(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError::Conflict {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The HTTP status of this error.
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::BadRequest { .. } => StatusCode::BAD_REQUEST,
            ApiError::Invalid { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::Conflict { .. } => StatusCode::CONFLICT,
            ApiError::TooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::TooBusy { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::StorageFull(_) => StatusCode::INSUFFICIENT_STORAGE,
            ApiError::UpgradeRequired { .. } => StatusCode::UPGRADE_REQUIRED,
            ApiError::Database(_) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn field(&self) -> Option<String> {
        match self {
            ApiError::BadRequest { field, .. }
            | ApiError::Invalid { field, .. }
            | ApiError::NotFound { field, .. }
            | ApiError::Conflict { field, .. }
            | ApiError::UpgradeRequired { field, .. } => Some(field.clone()),
            ApiError::Unauthorized => Some("authorization".into()),
            ApiError::TooLarge => Some("body".into()),
            ApiError::UnsupportedMediaType => Some("content-type".into()),
            ApiError::TooBusy { .. }
            | ApiError::StorageFull(_)
            | ApiError::Database(_)
            | ApiError::Internal(_) => None,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(error = %self, "request failed");
            return (
                status,
                Json(ErrorBody {
                    error: "internal server error".into(),
                    field: None,
                }),
            )
                .into_response();
        }
        let body = ErrorBody {
            error: self.to_string(),
            field: self.field(),
        };
        if let ApiError::TooBusy { retry_after_s, .. } = &self {
            let retry = [(axum::http::header::RETRY_AFTER, retry_after_s.to_string())];
            return (status, retry, Json(body)).into_response();
        }
        (status, Json(body)).into_response()
    }
}

/// Whether a rusqlite error is SQLite's `SQLITE_FULL`.
pub fn rusqlite_disk_full(e: &rusqlite::Error) -> bool {
    matches!(e, rusqlite::Error::SqliteFailure(f, _) if f.code == rusqlite::ErrorCode::DiskFull)
}

/// Result of a handler.
pub type ApiResult<T> = Result<T, ApiError>;

/// `a.b` (or `b` when `a` is empty).
pub fn join(base: &str, name: &str) -> String {
    if base.is_empty() {
        name.to_string()
    } else {
        format!("{base}.{name}")
    }
}
