//! The page's assets, compiled into the binary (`include_str!`): the page
//! works offline, with nothing fetched from the network, and `vibc serve`
//! needs no files beside the binary. All of it is the project's own code:
//! the plots, gauges and animation are drawn on canvases by `plot.js` and
//! `app.js` (docs/serve.md says why no plotting library).
//!
//! In: a request for `/` or `/assets/NAME`. Out: the asset with its
//! content type, or 404.
//!
//! Must not: read the assets from disk at run time.

use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

/// Every asset: its name under `/assets/`, content type and text.
const ASSETS: &[(&str, &str, &str)] = &[
    ("app.js", "text/javascript; charset=utf-8", include_str!("page/app.js")),
    ("plot.js", "text/javascript; charset=utf-8", include_str!("page/plot.js")),
    ("style.css", "text/css; charset=utf-8", include_str!("page/style.css")),
];

const INDEX: &str = include_str!("page/index.html");

fn page(content_type: &'static str, text: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type), (header::CACHE_CONTROL, "no-store")], text).into_response()
}

pub async fn index() -> Response {
    page("text/html; charset=utf-8", INDEX)
}

pub async fn asset(Path(name): Path<String>) -> Response {
    match ASSETS.iter().find(|(n, _, _)| *n == name) {
        Some((_, ty, text)) => page(ty, text),
        None => (StatusCode::NOT_FOUND, "no such asset").into_response(),
    }
}
