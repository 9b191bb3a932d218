//! The HTTP surface: the client API of api.md ([`jobs`]), the worker protocol
//! ([`work`], messages in [`crate::protocol`]), `/healthz` and `/metrics`.

pub mod error;
pub mod jobs;
pub mod work;

use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::AppState;
use error::ApiError;

/// The whole service as a router (no socket: `tower::ServiceExt::oneshot` can drive it).
pub fn app(state: AppState) -> Router {
    let client = Router::new()
        .route("/v1/jobs", post(jobs::submit).get(jobs::list))
        .route("/v1/jobs/{id}", get(jobs::status).delete(jobs::cancel))
        .route("/v1/jobs/{id}/result", get(jobs::result))
        .route("/v1/workers", get(jobs::workers))
        .route_layer(middleware::from_fn_with_state(state.clone(), client_auth));
    let work = Router::new()
        .route("/v1/work/claim", post(work::claim))
        .route("/v1/work/batches/{id}/heartbeat", post(work::heartbeat))
        .route("/v1/work/batches/{id}/result", post(work::upload))
        .route("/v1/work/batches/{id}/release", post(work::release))
        .route("/v1/work/batches/{id}/fail", post(work::fail))
        .route_layer(middleware::from_fn_with_state(state.clone(), worker_auth));
    let max_body = state.settings.max_body_bytes;
    Router::new()
        .merge(client)
        .merge(work)
        .route("/healthz", get(|| async { "ok" }))
        .route("/metrics", get(metrics))
        .fallback(|| async { ApiError::not_found("no such endpoint") })
        .layer(DefaultBodyLimit::disable())
        .layer(RequestBodyLimitLayer::new(max_body))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            Duration::from_secs(120),
        ))
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let (jobs, batches, realizations) = state.store().counts().await?;
    let text = state.metrics.render(&jobs, &batches, realizations);
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response())
}

/// Constant-time comparison of a presented token with the configured one.
fn token_matches(presented: &[u8], expected: &[u8]) -> bool {
    if presented.len() != expected.len() {
        return false;
    }
    presented
        .iter()
        .zip(expected)
        .fold(0u8, |acc, (a, b)| acc | (a ^ b))
        == 0
}

fn check_bearer(req: &Request, expected: Option<&str>) -> Result<(), ApiError> {
    let Some(expected) = expected else {
        return Ok(());
    };
    let presented = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim);
    match presented {
        Some(t) if token_matches(t.as_bytes(), expected.as_bytes()) => Ok(()),
        _ => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "missing or wrong bearer token",
        )),
    }
}

async fn client_auth(State(state): State<AppState>, req: Request, next: Next) -> Response {
    match check_bearer(&req, state.settings.client_token.as_deref()) {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

async fn worker_auth(State(state): State<AppState>, req: Request, next: Next) -> Response {
    match check_bearer(&req, state.settings.worker_token.as_deref()) {
        Ok(()) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}
