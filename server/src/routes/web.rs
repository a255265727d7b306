//! The browser page: `web/` embedded in the binary at build time, served at `/` and under
//! `/static/`. Nothing is read from disk at run time, so the page works from the single
//! binary, offline.

use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;

use crate::AppState;

/// The page's shell.
const INDEX: &str = include_str!("../../../web/index.html");

/// One embedded file under `/static/`.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    /// Versioned files (the vendored library) may be cached for long; the page's own files
    /// are revalidated so a new server build shows at once.
    immutable: bool,
    bytes: &'static [u8],
}

/// Every file under `/static/`.
const ASSETS: &[Asset] = &[
    Asset {
        name: "app.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/app.js"),
    },
    Asset {
        name: "convergence.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/convergence.js"),
    },
    Asset {
        name: "style.css",
        content_type: "text/css; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/style.css"),
    },
    Asset {
        name: "plotly-basic-3.7.0.min.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: true,
        bytes: include_bytes!("../../../web/vendor/plotly/plotly-basic.min.js"),
    },
    Asset {
        name: "plotly-LICENSE.txt",
        content_type: "text/plain; charset=utf-8",
        immutable: true,
        bytes: include_bytes!("../../../web/vendor/plotly/LICENSE"),
    },
];

/// Routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/", get(index))
        .route("/static/{name}", get(asset))
}

async fn index() -> impl IntoResponse {
    ([(header::CACHE_CONTROL, "no-cache")], Html(INDEX))
}

async fn asset(Path(name): Path<String>) -> Response {
    match ASSETS.iter().find(|a| a.name == name) {
        Some(a) => {
            let cache = if a.immutable {
                "public, max-age=31536000, immutable"
            } else {
                "no-cache"
            };
            (
                [
                    (header::CONTENT_TYPE, a.content_type),
                    (header::CACHE_CONTROL, cache),
                ],
                a.bytes,
            )
                .into_response()
        }
        None => (StatusCode::NOT_FOUND, "no such file").into_response(),
    }
}
