//! The error body of every endpoint: `{"error": "...", "detail": ...}` (docs/api.md).

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

use crate::scheduler::SpecError;
use crate::service::ServiceError;

/// A refusal as the client gets it: a status and the body `{"error", "detail"}`
/// (docs/api.md, "Endpoints"), with `Retry-After` when it is temporary.
#[derive(Debug)]
pub struct ApiError {
    /// The HTTP status.
    pub status: StatusCode,
    /// The body's `error`: the message, starting with the field at fault if there is one.
    pub error: String,
    /// The body's `detail`: `field`, `reason` and what else the refusal names; null for none.
    pub detail: Value,
    /// Seconds for a `Retry-After` header: the refusal is temporary.
    pub retry_after: Option<u64>,
}

impl ApiError {
    /// A refusal with `status` and the message `error`, no detail, no `Retry-After`.
    pub fn new(status: StatusCode, error: impl Into<String>) -> ApiError {
        ApiError {
            status,
            error: error.into(),
            detail: Value::Null,
            retry_after: None,
        }
    }

    /// The same refusal with `detail` as the body's `detail`.
    pub fn with_detail(mut self, detail: Value) -> ApiError {
        self.detail = detail;
        self
    }

    /// 404 with the message `what`: something the request names does not exist.
    pub fn not_found(what: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::NOT_FOUND, what)
    }

    /// 400 with `message`: a request that is not well formed (body, path or query).
    pub fn bad_request(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, message)
    }

    /// A write refused because the database cannot grow (SQLITE_FULL: its disk is full,
    /// or it reached `serve --max-database-size`): 503, as the condition passes when
    /// space is freed. Nothing of the request was stored.
    pub fn database_full(e: &crate::store::StoreError) -> ApiError {
        tracing::warn!(error = %e, "database full: a write was refused with 503");
        let mut refused = ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "the coordinator's database is full (SQLITE_FULL: its disk, or the --max-database-size \
             of `coordinator serve`, is exhausted): nothing of this request was stored; retry once \
             space is freed (purge finished jobs, grow the disk or the limit)",
        )
        .with_detail(json!({"reason": "database_full", "field": "database"}));
        refused.retry_after = Some(DATABASE_FULL_RETRY_SECONDS);
        refused
    }

    /// An internal error (SQL, I/O, a failed task): the log line has its text, under
    /// the request's id; the client gets the fixed body of a 500 with that id
    /// ([`super::request_id`]) and nothing of the text.
    pub fn internal(e: impl std::fmt::Display) -> ApiError {
        tracing::error!(error = %e, "internal error");
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal error")
    }
}

/// The `Retry-After` of a refusal for a full database: space comes back by a purge or
/// an operator, not within a second.
const DATABASE_FULL_RETRY_SECONDS: u64 = 30;

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = (
            self.status,
            axum::Json(json!({"error": self.error, "detail": self.detail})),
        )
            .into_response();
        if let Some(seconds) = self.retry_after {
            response
                .headers_mut()
                .insert(axum::http::header::RETRY_AFTER, seconds.into());
        }
        response
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> ApiError {
        if e.is_full() {
            ApiError::database_full(&e)
        } else {
            ApiError::internal(e)
        }
    }
}

/// Parse a JSON body, whose content type the router has already checked (`415`
/// otherwise: a form type, the default of `curl -d`, is refused before any handler
/// reads the body). A refusal names the field it stopped at (`detail.field`).
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let text = std::str::from_utf8(body).map_err(|e| {
        ApiError::bad_request(format!("body: the body is not UTF-8: {e}"))
            .with_detail(json!({"field": "body"}))
    })?;
    shared::job::parse_json(text).map_err(|e| {
        ApiError::bad_request(format!("invalid request body: {e}"))
            .with_detail(json!({"field": e.field}))
    })
}

/// The answer to every refusal of the service, in one place (docs/api.md lists them).
impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> ApiError {
        let message = e.to_string();
        let conflict = |detail: Value| {
            ApiError::new(StatusCode::CONFLICT, message.clone()).with_detail(detail)
        };
        match e {
            ServiceError::NoJob { .. } => {
                ApiError::not_found(message).with_detail(json!({"field": "id"}))
            }
            ServiceError::NoAnalysis { .. } => {
                ApiError::not_found(message).with_detail(json!({"field": "number"}))
            }
            ServiceError::NotStored { .. } => conflict(json!({"reason": "not_stored"})),
            ServiceError::AnalysisState { state, .. } => {
                conflict(json!({"analysis_state": state.as_str()}))
            }
            ServiceError::NoBatch { batch } => ApiError::not_found(message)
                .with_detail(json!({"reason": "not_found", "batch": batch})),
            ServiceError::NotOwner { owner, user, .. } => {
                ApiError::new(StatusCode::FORBIDDEN, message)
                    .with_detail(json!({"field": "authorization", "owner": owner, "user": user}))
            }
            ServiceError::JobState { state, .. } => conflict(json!({"state": state.as_str()})),
            // The message starts with the field ("deltas[1]: …"), which `detail.field` repeats.
            ServiceError::Spec(SpecError::Parse(e)) => {
                ApiError::bad_request(message).with_detail(json!({"field": e.field}))
            }
            ServiceError::Spec(SpecError::Invalid(e)) => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message)
                    .with_detail(json!({"field": e.field}))
            }
            ServiceError::Stale {
                mismatches: None, ..
            } => conflict(json!({"reason": "stale"})),
            ServiceError::Stale {
                batch,
                attempt,
                mismatches: Some(mismatches),
            } => conflict(json!({
                "reason": "stale", "batch": batch, "attempt": attempt, "mismatches": mismatches
            })),
            ServiceError::Gone { batch } => conflict(json!({"reason": "gone", "batch": batch})),
            ServiceError::Mismatch { batch, mismatches } => {
                conflict(json!({"reason": "mismatch", "batch": batch, "mismatches": mismatches}))
            }
            ServiceError::Invalid {
                batch, field, then, ..
            } => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, message).with_detail(json!({
                "reason": "invalid", "field": field, "batch": batch, "batch_is": then.as_str(),
            })),
            ServiceError::Unreadable { batch, then, .. } => {
                let mut detail = json!({"reason": "unreadable", "field": "body", "batch": batch});
                if let Some(then) = then {
                    detail["batch_is"] = json!(then.as_str());
                }
                ApiError::bad_request(message).with_detail(detail)
            }
            ServiceError::Protocol(_) => conflict(json!({"reason": "protocol"})),
            ServiceError::Numerics {
                worker_numerics,
                coordinator_numerics,
                accepted,
                build,
                ..
            } => conflict(json!({
                "reason": "numerics",
                "worker_numerics": worker_numerics,
                "coordinator_numerics": coordinator_numerics,
                "accepted_numerics": accepted,
                "build": build,
            })),
            ServiceError::Store(e) => e.into(),
            ServiceError::Internal(text) => ApiError::internal(text),
        }
    }
}

impl IntoResponse for ServiceError {
    fn into_response(self) -> Response {
        ApiError::from(self).into_response()
    }
}
