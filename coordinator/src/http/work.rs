//! The worker protocol (messages and their rules: [`crate::protocol`]): each handler
//! parses its message, calls the service's [`Work`](crate::service::Work), and turns the
//! outcome into an answer (409 for a stale attempt, 404 for an unknown batch).

use std::time::Instant;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde_json::json;

use super::detached;
use super::error::{ApiError, parse_json};
use crate::service::{ClaimError, UploadError};
use crate::state::AppState;
use crate::store::{FailOutcome, HeartbeatOutcome};
use shared::protocol::{
    Action, ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest,
    ReleaseResponse, UploadRequest, UploadResponse,
};

/// Upload bodies decoded at once.
static DECODING: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(2);

fn stale(batch: i64, attempt: i64) -> ApiError {
    ApiError::new(
        StatusCode::CONFLICT,
        format!("batch {batch}: attempt {attempt} is stale (the batch was leased again)"),
    )
    .with_detail(json!({"reason": "stale"}))
}

fn no_batch(batch_id: i64) -> ApiError {
    ApiError::not_found(format!("no batch {batch_id}"))
        .with_detail(json!({"reason": "not_found", "batch": batch_id}))
}

/// `POST /v1/work/claim`.
pub async fn claim(
    State(state): State<AppState>,
    body: Bytes,
) -> Result<Json<ClaimResponse>, ApiError> {
    let started = Instant::now();
    let req: ClaimRequest = parse_json(&body)?;
    let service = state.service.clone();
    let response = match detached(async move { service.work().claim(&req).await }).await {
        Ok(response) => response,
        Err(e @ ClaimError::Protocol(_)) => {
            return Err(ApiError::new(StatusCode::CONFLICT, e.to_string())
                .with_detail(json!({"reason": "protocol"})));
        }
        Err(
            ref e @ ClaimError::Numerics {
                ref worker_numerics,
                ref coordinator_numerics,
                ref accepted,
                ref build,
                ..
            },
        ) => {
            let detail = json!({
                "reason": "numerics",
                "worker_numerics": worker_numerics,
                "coordinator_numerics": coordinator_numerics,
                "accepted_numerics": accepted,
                "build": build,
            });
            return Err(ApiError::new(StatusCode::CONFLICT, e.to_string()).with_detail(detail));
        }
        Err(ClaimError::Store(e)) => return Err(e.into()),
        Err(e) => return Err(ApiError::internal(e)),
    };
    state
        .service
        .metrics()
        .claim_seconds
        .observe(started.elapsed().as_secs_f64());
    Ok(Json(response))
}

/// `POST /v1/work/batches/{id}/heartbeat`.
pub async fn heartbeat(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<HeartbeatResponse>, ApiError> {
    let req: LeaseRequest = parse_json(&body)?;
    let attempt = req.attempt;
    let service = state.service.clone();
    match detached(async move { service.work().heartbeat(batch_id, &req).await }).await? {
        HeartbeatOutcome::Continue { lease_expires_at } => Ok(Json(HeartbeatResponse {
            action: Action::Continue,
            lease_expires_at_ms: lease_expires_at,
        })),
        HeartbeatOutcome::Stop => Ok(Json(HeartbeatResponse {
            action: Action::Stop,
            lease_expires_at_ms: 0,
        })),
        HeartbeatOutcome::Stale => Err(stale(batch_id, attempt)),
        HeartbeatOutcome::NotFound => Err(no_batch(batch_id)),
    }
}

/// The fencing fields of an upload, read when its outputs do not parse.
#[derive(serde::Deserialize)]
struct UploadHeader {
    worker_id: String,
    attempt: i64,
}

/// `POST /v1/work/batches/{id}/result`.
pub async fn upload(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<UploadResponse>, ApiError> {
    let started = Instant::now();
    let outcome = upload_inner(&state, batch_id, body).await;
    state
        .service
        .metrics()
        .upload_seconds
        .observe(started.elapsed().as_secs_f64());
    outcome
}

async fn upload_inner(
    state: &AppState,
    batch_id: i64,
    body: Bytes,
) -> Result<Json<UploadResponse>, ApiError> {
    let req = match decode_upload(body).await? {
        Ok(req) => req,
        Err((message, header)) => {
            let service = state.service.clone();
            let reason = message.clone();
            let then = detached(async move {
                let fencing = header.as_ref().map(|h| (h.attempt, h.worker_id.as_str()));
                service
                    .work()
                    .upload_unreadable(batch_id, fencing, &reason)
                    .await
            })
            .await?;
            let mut detail = json!({"reason": "unreadable", "field": "body", "batch": batch_id});
            if let Some(then) = then {
                detail["batch_is"] = json!(then.as_str());
            }
            return Err(
                ApiError::bad_request(format!("invalid request body: {message}"))
                    .with_detail(detail),
            );
        }
    };
    let service = state.service.clone();
    match detached(async move { service.work().upload(batch_id, &req).await }).await {
        Ok(report) => Ok(Json(UploadResponse {
            stored: report.stored,
            duplicates: report.duplicates,
            already_accepted: report.already_accepted,
        })),
        Err(e) => Err(upload_error(batch_id, e)),
    }
}

/// A batch's outputs are a large body: decode them off the async threads, and a few at
/// a time (uploads pass the single writer one by one anyway), so that claims and
/// heartbeats keep their CPU. Err: why it does not parse, and its fencing fields if
/// those do (outputs that do not parse — a blob that is not whole f64s, a number out of
/// range… — from a worker that names its attempt are a bad upload of that attempt).
async fn decode_upload(
    body: Bytes,
) -> Result<Result<UploadRequest, (String, Option<UploadHeader>)>, ApiError> {
    let _permit = DECODING.acquire().await.map_err(ApiError::internal)?;
    Ok(crate::cpu::run(move || {
        serde_json::from_slice::<UploadRequest>(&body).map_err(|e| {
            (
                e.to_string(),
                serde_json::from_slice::<UploadHeader>(&body).ok(),
            )
        })
    })
    .await)
}

/// The answer to a refused upload.
fn upload_error(batch_id: i64, e: UploadError) -> ApiError {
    match e {
        UploadError::NotFound(_) => ApiError::not_found(e.to_string())
            .with_detail(json!({"reason": "not_found", "batch": batch_id})),
        UploadError::Stale {
            batch,
            attempt,
            mismatches,
        } => stale(batch, attempt).with_detail(json!({
            "reason": "stale", "batch": batch, "attempt": attempt, "mismatches": mismatches
        })),
        UploadError::Gone(_) => ApiError::new(StatusCode::CONFLICT, e.to_string())
            .with_detail(json!({"reason": "gone", "batch": batch_id})),
        UploadError::Mismatch { batch, mismatches } => {
            ApiError::new(StatusCode::CONFLICT, e.to_string()).with_detail(
                json!({"reason": "mismatch", "batch": batch, "mismatches": mismatches}),
            )
        }
        UploadError::Invalid {
            batch,
            ref field,
            ref then,
            ..
        } => {
            let detail = json!({
                "reason": "invalid",
                "field": field,
                "batch": batch,
                "batch_is": then.as_str(),
            });
            ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()).with_detail(detail)
        }
        UploadError::Store(e) => e.into(),
        UploadError::Job { .. } => ApiError::internal(e),
    }
}

/// `POST /v1/work/batches/{id}/release`: hand back a batch not (fully) worked on.
pub async fn release(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<ReleaseResponse>, ApiError> {
    let req: LeaseRequest = parse_json(&body)?;
    let service = state.service.clone();
    let released = detached(async move { service.work().release(batch_id, &req).await }).await?;
    Ok(Json(ReleaseResponse { released }))
}

/// `POST /v1/work/batches/{id}/fail`: a task could not be simulated.
pub async fn fail(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<ReleaseResponse>, ApiError> {
    let req: FailRequest = parse_json(&body)?;
    let attempt = req.attempt;
    let service = state.service.clone();
    match detached(async move { service.work().fail(batch_id, &req).await }).await? {
        FailOutcome::Requeued { .. } | FailOutcome::JobFailed { .. } => {
            Ok(Json(ReleaseResponse { released: true }))
        }
        FailOutcome::Stale => Err(stale(batch_id, attempt)),
        FailOutcome::NotFound => Err(no_batch(batch_id)),
    }
}
