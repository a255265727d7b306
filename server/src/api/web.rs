//! The browser page: `web/` embedded in the binary at build time, served at `/` and under
//! `/static/`; the validation report (docs/validation.md and its figures) at `/validation`. Nothing is read from disk at run time, so the page works from the single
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
        name: "sweep.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/sweep.js"),
    },
    Asset {
        name: "convergence.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/convergence.js"),
    },
    Asset {
        name: "grains.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/grains.js"),
    },
    Asset {
        name: "frames.js",
        content_type: "text/javascript; charset=utf-8",
        immutable: false,
        bytes: include_bytes!("../../../web/frames.js"),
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
        .route("/validation", get(validation))
        .route("/validation/{name}", get(figure))
}

/// The validation report, docs/validation.md (generated from the validation sweeps by
/// `validation-report`; see README, "Validation"), embedded at build time.
const VALIDATION: &str = include_str!("../../../docs/validation.md");

/// The report's figures, under `/validation/`: every `docs/validation/*.svg` at build time
/// (listed by `build.rs`).
const FIGURES: &[(&str, &[u8])] = include!(concat!(env!("OUT_DIR"), "/validation_figures.rs"));

/// The report as a page: its markdown rendered to HTML (tables included), the figures
/// relative to `/validation/`.
async fn validation() -> impl IntoResponse {
    let parser =
        pulldown_cmark::Parser::new_ext(VALIDATION, pulldown_cmark::Options::ENABLE_TABLES);
    let mut body = String::with_capacity(2 * VALIDATION.len());
    pulldown_cmark::html::push_html(&mut body, parser);
    let page = format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>Validation against the paper</title><link rel=\"icon\" href=\"data:,\">\
         <link rel=\"stylesheet\" href=\"/static/style.css\"></head><body>\
         <header><a class=\"brand\" href=\"/#/\">Uplift sweeps</a><nav><a href=\"/#/\">Sweeps</a>\
         <a href=\"/validation\" class=\"active\">Validation</a></nav></header>\
         <main class=\"report\">{body}</main></body></html>"
    );
    ([(header::CACHE_CONTROL, "no-cache")], Html(page))
}

async fn figure(Path(name): Path<String>) -> Response {
    match FIGURES.iter().find(|(n, _)| *n == name) {
        Some((_, bytes)) => (
            [
                (header::CONTENT_TYPE, "image/svg+xml"),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            *bytes,
        )
            .into_response(),
        None => (StatusCode::NOT_FOUND, "no such figure").into_response(),
    }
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
