//! A JSON extractor whose rejections use the API's error shape and name the field at fault.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::header::CONTENT_TYPE;
use serde::de::DeserializeOwned;

use crate::error::{join, ApiError};

/// Like `axum::Json`, but a rejection is an [`ApiError`] naming the JSON path at fault
/// (`scene.tau`, `grid.v_inf[2]`, `name`), or `body` for what is not JSON at all.
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let json_declared = req
            .headers()
            .get(CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.trim_start().starts_with("application/json"));
        if !json_declared {
            return Err(ApiError::UnsupportedMediaType);
        }
        let bytes = read_body(req, state).await?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// Reads the whole body within the route's `DefaultBodyLimit`.
pub async fn read_body<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, ApiError> {
    Bytes::from_request(req, state)
        .await
        .map_err(|rejection| match rejection.status().as_u16() {
            413 => ApiError::TooLarge,
            _ => ApiError::bad_request("body", rejection.body_text()),
        })
}

/// Parses JSON into `T`, naming the offending field in the error. A body that parses takes
/// the plain parser (the hot path: a completion carries a thousand-sample series); only a
/// refused one is parsed again with the path tracking that names the field.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    if let Ok(value) = serde_json::from_slice(bytes) {
        return Ok(value);
    }
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let inner = e.inner();
        let path = e.path().to_string();
        if inner.is_eof() || inner.is_io() {
            return ApiError::bad_request("body", format!("invalid JSON: {inner}"));
        }
        if inner.is_syntax() {
            // The path where parsing stopped names the field (`grid.v_inf[0]` for a NaN).
            let field = if path == "." {
                "body".to_string()
            } else {
                path
            };
            return ApiError::bad_request(field, format!("invalid JSON: {inner}"));
        }
        let message = inner.to_string();
        let field = field_of(&path, &message);
        ApiError::bad_request(field, message)
    })?;
    de.end()
        .map_err(|e| ApiError::bad_request("body", format!("invalid JSON: {e}")))?;
    Ok(value)
}

/// The JSON path of the field an error is about: the path where it happened, plus the name
/// quoted in "unknown field `x`" or "missing field `x`" messages.
fn field_of(path: &str, message: &str) -> String {
    if path.starts_with('[') {
        return "body".into();
    }
    let base = if path == "." { "" } else { path };
    for prefix in ["unknown field `", "missing field `"] {
        if let Some(rest) = message.strip_prefix(prefix) {
            if let Some(name) = rest.split('`').next() {
                // serde_path_to_error already ends the path with an unknown key.
                if base == name || base.ends_with(&format!(".{name}")) {
                    return base.to_string();
                }
                return join(base, name);
            }
        }
    }
    if base.is_empty() {
        "body".into()
    } else {
        base.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        inner: Inner,
    }
    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        x: f64,
    }

    fn field(json: &str) -> String {
        match parse_json::<Outer>(json.as_bytes()) {
            Err(ApiError::BadRequest { field, .. }) => field,
            other => panic!("expected a 400 for {json}, got {other:?}"),
        }
    }

    #[test]
    fn rejections_name_the_field() {
        assert_eq!(field(r#"{"inner": {"x": "a"}}"#), "inner.x");
        assert_eq!(field(r#"{"inner": {"x": 1, "y": 2}}"#), "inner.y");
        assert_eq!(field(r#"{"inner": {}}"#), "inner.x");
        assert_eq!(field(r#"{}"#), "inner");
        assert_eq!(field(r#"{"inner": "#), "body");
        assert_eq!(field(r#"{"inner": {"x": 1}} trailing"#), "body");
    }
}
