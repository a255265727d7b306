//! Bearer-token protection of the write and worker endpoints (and of `/api/sql`).

use axum::extract::{Request, State};
use axum::http::header::AUTHORIZATION;
use axum::middleware::Next;
use axum::response::Response;
use sha2::{Digest, Sha256};

use crate::error::ApiError;
use crate::AppState;

/// Whether `given` is the token, in time independent of both (their lengths included): the
/// SHA-256 digests of the two, always 32 bytes, are compared without an early exit.
pub fn same_token(given: &[u8], token: &[u8]) -> bool {
    let (a, b) = (Sha256::digest(given), Sha256::digest(token));
    a.iter()
        .zip(b.iter())
        .fold(0u8, |acc, (x, y)| acc | (x ^ y))
        == 0
}

/// The credentials of an `Authorization` header value with the `Bearer` scheme, whose name
/// is case-insensitive (RFC 9110, section 11.1): `Bearer T`, `bearer T`, `BEARER  T`.
pub fn bearer(value: &str) -> Option<&str> {
    let value = value.trim_start();
    let (scheme, rest) = value.split_once([' ', '\t'])?;
    if !scheme.eq_ignore_ascii_case("bearer") {
        return None;
    }
    let token = rest.trim();
    (!token.is_empty()).then_some(token)
}

/// Middleware: when the server has a token, the request must carry
/// `Authorization: Bearer <token>`; otherwise 401.
pub async fn require_token(
    State(state): State<AppState>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if let Some(token) = &state.config.token {
        let given = req
            .headers()
            .get(AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(bearer);
        // An absent token is compared too, so the answer takes the same time.
        let ok = same_token(given.unwrap_or("").as_bytes(), token.as_bytes());
        if !(given.is_some() && ok) {
            return Err(ApiError::Unauthorized);
        }
    }
    Ok(next.run(req).await)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scheme_is_case_insensitive_and_the_token_exact() {
        for v in [
            "Bearer s3cret",
            "bearer s3cret",
            "BEARER   s3cret ",
            "BeArEr\ts3cret",
        ] {
            assert_eq!(bearer(v), Some("s3cret"), "{v:?}");
        }
        for v in ["Basic s3cret", "Bearers3cret", "Bearer ", "s3cret", ""] {
            assert_eq!(bearer(v), None, "{v:?}");
        }
        assert!(same_token(b"s3cret", b"s3cret"));
        for wrong in [&b"s3cre"[..], b"s3cret!", b"S3cret", b""] {
            assert!(!same_token(wrong, b"s3cret"));
        }
    }
}
