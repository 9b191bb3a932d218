//! What every answer gets, from the outermost layer: a request id, and nothing
//! internal in it (docs/api.md, "Errors").
//!
//! - Every request gets an id (a UUID v7), in the `X-Request-Id` header of its answer
//!   and in the log span of everything logged while it is handled, the writes it
//!   detaches included.
//! - A 500 — an internal error (SQL, I/O, a task that failed) or a handler that
//!   panicked, caught by tower-http's catch-panic layer — is answered
//!   `{"error": "internal error, request id …", "detail": {"request_id": …}}`, whatever
//!   its body was: the client never sees the internal text, the log has it under the
//!   same id.
//! - Every answer carries `X-Content-Type-Options: nosniff`; over HTTPS,
//!   `Strict-Transport-Security` too.

use std::any::Any;

use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde_json::json;
use tracing::Instrument;

use crate::state::AppState;

/// The id of one request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RequestId(pub String);

/// The header that carries it.
pub const REQUEST_ID: &str = "x-request-id";

/// What the catch-panic layer leaves on the 500 it makes: the panic's message, for the
/// log line of [`every_answer`] (which knows the request id).
#[derive(Clone, Debug)]
struct Panicked(String);

/// The 500 of a panicking handler (tower-http's `CatchPanicLayer::custom`).
pub fn panic_answer(panic: Box<dyn Any + Send + 'static>) -> Response {
    let message = panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "a panic without a message".to_string());
    let mut response = StatusCode::INTERNAL_SERVER_ERROR.into_response();
    response.extensions_mut().insert(Panicked(message));
    response
}

/// The outermost layer (see the module doc).
pub async fn every_answer(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let id = uuid::Uuid::now_v7().to_string();
    req.extensions_mut().insert(RequestId(id.clone()));
    let span = tracing::info_span!("request", id = %id);
    let mut response = next.run(req).instrument(span.clone()).await;
    if response.status() == StatusCode::INTERNAL_SERVER_ERROR {
        let _entered = span.enter();
        match response.extensions().get::<Panicked>() {
            Some(Panicked(message)) => {
                state.service.metrics().panics.inc();
                tracing::error!(request_id = %id, panic = %message, "a handler panicked: answered 500");
            }
            None => tracing::error!(request_id = %id, "answered 500 (internal error)"),
        }
        response = internal_error(&id);
    }
    let headers = response.headers_mut();
    if let Ok(value) = HeaderValue::from_str(&id) {
        headers.insert(REQUEST_ID, value);
    }
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    if let Some(max_age) = state.settings.hsts_max_age {
        let value = format!("max-age={}", max_age.as_secs());
        if let Ok(value) = HeaderValue::from_str(&value) {
            headers.insert(header::STRICT_TRANSPORT_SECURITY, value);
        }
    }
    response
}

/// The one body of a 500.
fn internal_error(id: &str) -> Response {
    (
        StatusCode::INTERNAL_SERVER_ERROR,
        axum::Json(json!({
            "error": format!(
                "internal error, request id {id} (the coordinator's log has the detail under this id)"
            ),
            "detail": {"request_id": id},
        })),
    )
        .into_response()
}
