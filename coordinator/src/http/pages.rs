//! The pages of docs/api.md ("Pages"): the job list (`GET /`), one job
//! (`GET /jobs/{id}`) and their assets (`GET /assets/{name}`), plain HTML, CSS and
//! JavaScript compiled into the binary. They are public; their script calls the JSON API
//! with the client token the user types, kept in the tab's session storage.
//!
//! Every answer of these routes carries [`CSP`] (nothing from another origin; figures are
//! shown from `blob:` URLs, since an `<img src>` cannot carry a bearer token),
//! `X-Content-Type-Options: nosniff` and `Referrer-Policy: no-referrer`.

use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::error::ApiError;

/// The Content-Security-Policy of the pages: only this origin, images also from the
/// `blob:` URLs the script makes of the figures, no plugins, no `<base>`, no form
/// submission, no framing.
pub const CSP: &str = "default-src 'self'; img-src 'self' blob:; object-src 'none'; \
                       base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

const HTML: &str = "text/html; charset=utf-8";

/// The assets: (name, content type, bytes).
pub const ASSETS: &[(&str, &str, &[u8])] = &[
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_bytes!("../../assets/app.js"),
    ),
    (
        "app.css",
        "text/css; charset=utf-8",
        include_bytes!("../../assets/app.css"),
    ),
    (
        "favicon.svg",
        "image/svg+xml",
        include_bytes!("../../assets/favicon.svg"),
    ),
];

/// The two pages' HTML.
pub const INDEX_HTML: &str = include_str!("../../assets/index.html");
/// The page of one job, `GET /jobs/{id}` (`INDEX_HTML` is `GET /`).
pub const JOB_HTML: &str = include_str!("../../assets/job.html");

/// The bytes served by the pages in all: both HTML files and every asset.
pub fn total_size() -> usize {
    INDEX_HTML.len() + JOB_HTML.len() + ASSETS.iter().map(|(_, _, b)| b.len()).sum::<usize>()
}

/// `GET /`: the job list.
pub async fn index() -> Response {
    ([(header::CONTENT_TYPE, HTML)], INDEX_HTML).into_response()
}

/// `GET /jobs/{id}`: one job (the id is checked like the API's; the script reads it from
/// the path).
pub async fn job(Path(id): Path<String>) -> Result<Response, ApiError> {
    super::params::check_job_id(&id)?;
    Ok(([(header::CONTENT_TYPE, HTML)], JOB_HTML).into_response())
}

/// `GET /assets/{name}`.
pub async fn asset(Path(name): Path<String>) -> Result<Response, ApiError> {
    let (_, content_type, bytes) = ASSETS.iter().find(|(n, _, _)| *n == name).ok_or_else(|| {
        ApiError::not_found("path: no such asset").with_detail(json!({"field": "path"}))
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, *content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        *bytes,
    )
        .into_response())
}

/// The headers of every answer of the pages' routes, errors included.
pub async fn security_headers(mut response: Response) -> Response {
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    headers
        .entry(header::CACHE_CONTROL)
        .or_insert(HeaderValue::from_static("no-cache"));
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pages_load_nothing_from_elsewhere() {
        let all = [INDEX_HTML, JOB_HTML]
            .into_iter()
            .map(str::as_bytes)
            .chain(ASSETS.iter().map(|(_, _, b)| *b));
        for bytes in all {
            let text = std::str::from_utf8(bytes).unwrap();
            for bad in [
                "https://", "//cdn", "@import", "style=\"", "onclick", "<script>",
            ] {
                assert!(!text.contains(bad), "{bad:?} in an asset");
            }
            // The only absolute URL is the SVG namespace.
            for (k, _) in text.match_indices("http://") {
                assert!(
                    text[k..].starts_with("http://www.w3.org/2000/svg"),
                    "{}",
                    &text[k..k + 40]
                );
            }
        }
        assert!(total_size() < 64 << 10, "{} bytes", total_size());
    }
}
