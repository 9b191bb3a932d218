//! The HTTP surface: the client API of docs/api.md ([`client_api`]), the worker protocol
//! ([`worker_protocol`], messages in [`crate::protocol`]), `/healthz`, `/metrics`, and
//! the OpenAPI document of all of them ([`openapi`], its answers' types in [`answers`]).
//!
//! Around every route: a request id and no internal text in any answer
//! ([`request_id`]), the `Host` one of the coordinator's names (421, [`hosts`]), bearer
//! tokens by kind ([`auth`]: 401 without a valid token, 403 for the other kind's token,
//! 429 after too many failures from one address), the `{id}` of a path checked before
//! any handler runs (400 naming `id`), writes from the coordinator's own origin only
//! (403 naming `origin`), a JSON content type (415 naming `content-type`), the body
//! limit (413) and the request timeout (408). Every error, including those made by the
//! layers, has the JSON body of docs/api.md (`{"error", "detail"}`). Every answer is
//! counted by method, matched route and status (`drillid_http_requests_total`).
//!
//! The handlers call the service layer ([`crate::service`]) only: they parse requests
//! and turn outcomes into answers.

pub mod analyses;
pub mod answers;
pub mod auth;
pub mod client_api;
pub mod detached;
pub mod error;
pub mod failure_limit;
pub mod figures;
pub mod hosts;
pub mod openapi;
pub mod pages;
pub mod params;
pub mod request_id;
pub mod worker_protocol;

use axum::Router;
use axum::extract::rejection::RawPathParamsRejection;
use axum::extract::{DefaultBodyLimit, MatchedPath, RawPathParams, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::json;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultMakeSpan, TraceLayer};

use crate::metrics::{CONTENT_TYPE, RequestLabels};
use crate::state::AppState;
use auth::Kind;
use error::ApiError;
pub(crate) use params::shown;
pub use params::{MAX_JOB_ID, check_batch_id, check_job_id};

/// The whole service as a router (no socket: `tower::ServiceExt::oneshot` can drive it).
pub fn app(state: AppState) -> Router {
    with_layers(routes(state.clone()), state)
}

/// Every route, each with the checks of its kind (tokens, ids, origin, content type).
pub fn routes(state: AppState) -> Router<AppState> {
    // route_layer: the last added runs first, so authentication comes before any look
    // at the path or the body.
    let client = Router::new()
        .route("/v1/jobs", post(client_api::submit).get(client_api::list))
        .route(
            "/v1/jobs/{id}",
            get(client_api::status)
                .delete(client_api::delete)
                .patch(client_api::patch),
        )
        .route("/v1/jobs/{id}/result", get(client_api::result))
        .route("/v1/jobs/{id}/result.csv", get(client_api::result_csv))
        .route("/v1/jobs/{id}/spectra.npz", get(client_api::spectra_npz))
        .route("/v1/jobs/{id}/figures", get(figures::list))
        .route("/v1/jobs/{id}/figures/{file}", get(figures::svg))
        .route(
            "/v1/jobs/{id}/analyses",
            post(analyses::request).get(analyses::list),
        )
        .route("/v1/jobs/{id}/analyses/{number}", get(analyses::get))
        .route(
            "/v1/jobs/{id}/analyses/{number}/result",
            get(analyses::result),
        )
        .route(
            "/v1/jobs/{id}/analyses/{number}/figures",
            get(figures::analysis_list),
        )
        .route(
            "/v1/jobs/{id}/analyses/{number}/figures/{file}",
            get(figures::analysis_svg),
        )
        .route("/v1/workers", get(client_api::workers))
        .route("/v1/whoami", get(client_api::whoami))
        .route("/v1/queue", get(client_api::queue))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            client_request,
        ))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::client_auth,
        ));
    let work = Router::new()
        .route("/v1/work/claim", post(worker_protocol::claim))
        .route(
            "/v1/work/batches/{id}/heartbeat",
            post(worker_protocol::heartbeat),
        )
        .route(
            "/v1/work/batches/{id}/result",
            post(worker_protocol::upload),
        )
        .route(
            "/v1/work/batches/{id}/release",
            post(worker_protocol::release),
        )
        .route("/v1/work/batches/{id}/fail", post(worker_protocol::fail))
        .route_layer(middleware::from_fn_with_state(state.clone(), work_request))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::worker_auth,
        ));
    // The pages (docs/api.md, "Pages"): public HTML whose script calls the client API
    // with the user's token; every answer carries the pages' security headers.
    let pages = Router::new()
        .route("/", get(pages::index))
        .route("/jobs/{id}", get(pages::job))
        .route("/assets/{name}", get(pages::asset))
        .route_layer(middleware::map_response(pages::security_headers));
    Router::new()
        .merge(client)
        .merge(work)
        .merge(pages)
        .route("/healthz", get(|| async { "ok" }))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/openapi.json", get(openapi::serve))
        .fallback(|| async {
            ApiError::not_found("path: no such endpoint").with_detail(json!({"field": "path"}))
        })
}

/// The layers around every route of `routes` (a test adds a route of its own, e.g. one
/// that panics, and gets it served as the service's are).
pub fn with_layers(routes: Router<AppState>, state: AppState) -> Router {
    let max_body = state.settings.max_body_bytes;
    let timeout = state.settings.request_timeout;
    routes
        // Innermost: a panicking handler becomes a 500 that the outermost layer answers.
        .layer(CatchPanicLayer::custom(request_id::panic_answer))
        .layer(DefaultBodyLimit::disable())
        .layer(RequestBodyLimitLayer::new(max_body))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .layer(middleware::map_response_with_state(
            state.clone(),
            json_errors,
        ))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            count_requests,
        ))
        // Method, URI and status only: never the headers (the Authorization header
        // carries a token).
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(DefaultMakeSpan::new().include_headers(false)),
        )
        .layer(middleware::from_fn_with_state(state.clone(), check_host))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            request_id::every_answer,
        ))
        .with_state(state)
}

/// Every request's `Host` must be one of the coordinator's names ([`hosts`]).
async fn check_host(State(state): State<AppState>, req: Request, next: Next) -> Response {
    if state.settings.cross_site_checks
        && let Err(e) = state.settings.allowed_hosts.check(&req)
    {
        return e.into_response();
    }
    next.run(req).await
}

/// `GET /metrics`: from memory, no query.
async fn metrics(State(state): State<AppState>) -> Response {
    (
        [(header::CONTENT_TYPE, CONTENT_TYPE)],
        state.service.render_metrics(),
    )
        .into_response()
}

/// `GET /readyz`: `200 ok` when the database answers a trivial query within
/// [`READY_TIMEOUT`], else `503` naming the database (docs/api.md). `/healthz` stays
/// the liveness answer: a busy or closed database makes the coordinator unready, not
/// dead (docs/deploy.md, probes).
async fn readyz(State(state): State<AppState>) -> Response {
    let error = match tokio::time::timeout(READY_TIMEOUT, state.store().ping()).await {
        Ok(Ok(())) => return "ok".into_response(),
        Ok(Err(e)) => e.to_string(),
        Err(_) => format!("no answer within {} s", READY_TIMEOUT.as_secs()),
    };
    tracing::warn!(%error, "not ready");
    ApiError::new(
        StatusCode::SERVICE_UNAVAILABLE,
        format!("database: not ready ({error})"),
    )
    .with_detail(json!({"field": "database"}))
    .into_response()
}

/// How long `/readyz` waits for the database (below a probe's usual 5 s timeout).
const READY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// Count the answer by method, matched route (its template: `/v1/jobs/{id}`) and status.
async fn count_requests(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let method = method_label(req.method());
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched", |m| m.as_str())
        .to_string();
    let response = next.run(req).await;
    state.service.metrics().record_request(RequestLabels {
        method,
        route,
        status: response.status().as_u16(),
    });
    response
}

/// A method as a label: one of the methods of HTTP/1.1, or `other` (a label's values
/// must stay few).
fn method_label(method: &Method) -> &'static str {
    [
        "GET", "POST", "PUT", "DELETE", "PATCH", "HEAD", "OPTIONS", "TRACE", "CONNECT",
    ]
    .into_iter()
    .find(|m| method.as_str() == *m)
    .unwrap_or("other")
}

/// Replace the body of an error response that is not JSON (made by a layer or by axum:
/// 413 of the body limit, 408 of the timeout, 405, a path that does not parse) with the
/// error body of docs/api.md.
async fn json_errors(
    State(state): State<AppState>,
    method: Method,
    response: Response,
) -> Response {
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 16 << 10)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let settings = &state.settings;
    let (error, detail) = match status {
        StatusCode::PAYLOAD_TOO_LARGE => (
            format!(
                "body: the request body is larger than the limit of {} bytes (--max-body-mib)",
                settings.max_body_bytes
            ),
            json!({"field": "body", "limit_bytes": settings.max_body_bytes}),
        ),
        StatusCode::REQUEST_TIMEOUT => (
            format!(
                "the request was not answered within {} ms (--request-timeout-seconds); a body that \
                 arrives too slowly is cut off too",
                settings.request_timeout.as_millis()
            ),
            json!({"limit_ms": settings.request_timeout.as_millis() as u64}),
        ),
        StatusCode::METHOD_NOT_ALLOWED => (
            format!("method: {method} is not allowed on this endpoint"),
            json!({"field": "method"}),
        ),
        _ if text.is_empty() => (
            status.canonical_reason().unwrap_or("error").to_string(),
            serde_json::Value::Null,
        ),
        _ => (text, serde_json::Value::Null),
    };
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    let body = json!({"error": error, "detail": detail}).to_string();
    Response::from_parts(parts, axum::body::Body::from(body))
}

/// What every request with a body must send: `Content-Type: application/json` (or a
/// `+json` type), nothing else. A page of another site may send a form type, or no type
/// at all, without the browser asking first (a "simple" request, `fetch` in `no-cors`
/// mode): refusing both keeps such a page from submitting a job or talking the worker
/// protocol, since the JSON type makes the browser ask (CORS preflight), and this
/// service never answers yes. A body known to be empty (Content-Length 0, or none and not
/// chunked) needs no type.
fn check_content_type(req: &Request) -> Result<(), ApiError> {
    let empty = axum::body::HttpBody::size_hint(req.body()).exact() == Some(0);
    let Some(value) = req.headers().get(header::CONTENT_TYPE) else {
        if empty {
            return Ok(());
        }
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "content-type: a body must be sent with Content-Type: application/json",
        )
        .with_detail(json!({"field": "content-type"})));
    };
    let mime = value
        .to_str()
        .ok()
        .and_then(|v| v.split(';').next())
        .map(|v| v.trim().to_ascii_lowercase())
        .unwrap_or_default();
    let json_like =
        mime == "application/json" || (mime.starts_with("application/") && mime.ends_with("+json"));
    if json_like {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        format!(
            "content-type: the body must be JSON (Content-Type: application/json), got {}",
            shown(&mime)
        ),
    )
    .with_detail(json!({"field": "content-type"})))
}

/// A request that changes state (any method but GET, HEAD, OPTIONS) and names an
/// `Origin` must come from the coordinator's own: the origin's host and port must be the
/// request's `Host`. A browser sends `Origin` on every cross-site write; the pages are
/// same-origin, curl and the workers send none.
fn check_origin(req: &Request) -> Result<(), ApiError> {
    if matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS) {
        return Ok(());
    }
    let Some(origin) = req.headers().get(header::ORIGIN) else {
        return Ok(());
    };
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|h| h.to_str().ok());
    let authority = origin
        .to_str()
        .ok()
        .and_then(|o| o.split_once("://"))
        .map(|(_, rest)| rest.trim_end_matches('/'));
    match (authority, host) {
        (Some(a), Some(h)) if a.eq_ignore_ascii_case(h) => Ok(()),
        _ => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "origin: a request from another site ({}) may not change anything here",
                shown(&String::from_utf8_lossy(origin.as_bytes()))
            ),
        )
        .with_detail(json!({"field": "origin"}))),
    }
}

/// The `{id}` of the path, the origin and the content type, checked before the handler.
async fn check_request(
    params: Result<RawPathParams, RawPathParamsRejection>,
    kind: Kind,
    cross_site_checks: bool,
    req: Request,
    next: Next,
) -> Response {
    let checked = (|| {
        match &params {
            Ok(params) => {
                // `{id}` is a job or batch id, `{number}` an analysis'; a figure's `{file}`
                // is looked up by name.
                for (name, value) in params.iter() {
                    match (name, kind) {
                        ("id", Kind::Client) => check_job_id(value)?,
                        ("id", Kind::Worker) => {
                            check_batch_id(value)?;
                        }
                        ("number", _) => {
                            params::check_analysis_number(value)?;
                        }
                        _ => {}
                    }
                }
            }
            Err(RawPathParamsRejection::InvalidUtf8InPathParam(_)) => {
                return Err(
                    ApiError::bad_request("id: the id is not UTF-8 once percent-decoded")
                        .with_detail(json!({"field": "id"})),
                );
            }
            // A route without parameters.
            Err(_) => {}
        }
        if cross_site_checks {
            check_origin(&req)?;
            if matches!(*req.method(), Method::POST | Method::PUT | Method::PATCH) {
                check_content_type(&req)?;
            }
        }
        Ok::<(), ApiError>(())
    })();
    match checked {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

async fn client_request(
    State(state): State<AppState>,
    params: Result<RawPathParams, RawPathParamsRejection>,
    req: Request,
    next: Next,
) -> Response {
    let checks = state.settings.cross_site_checks;
    check_request(params, Kind::Client, checks, req, next).await
}

async fn work_request(
    State(state): State<AppState>,
    params: Result<RawPathParams, RawPathParamsRejection>,
    req: Request,
    next: Next,
) -> Response {
    let checks = state.settings.cross_site_checks;
    check_request(params, Kind::Worker, checks, req, next).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_checked() {
        assert!(check_job_id("0199a1b2c3d4e5f60718").is_ok());
        assert!(check_job_id(&crate::service::jobs::new_job_id()).is_ok());
        assert!(check_job_id("550e8400-e29b-41d4-a716-446655440000").is_ok());
        for bad in ["", "../etc", "a b", "x".repeat(65).as_str(), "é"] {
            assert!(check_job_id(bad).is_err(), "{bad}");
        }
        assert_eq!(check_batch_id("42").unwrap(), 42);
        for bad in ["0", "-1", "+1", "1.0", "abc", "99999999999999999999", ""] {
            assert!(check_batch_id(bad).is_err(), "{bad}");
        }
    }
}
