//! The worker protocol (messages and their rules: [`crate::protocol`]).

use std::time::Instant;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde_json::json;
use serde_json::value::RawValue;

use super::error::{ApiError, parse_json};
use crate::AppState;
use crate::metrics::Metrics;
use crate::protocol::{
    Action, Batch, ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest,
    PROTOCOL_VERSION, ReleaseResponse, UploadRequest, UploadResponse,
};
use crate::scheduler::UploadError;
use crate::store::{FailOutcome, HeartbeatOutcome, WorkerInfo, codec};

/// Upload bodies decoded at once.
static DECODING: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(2);

/// How long a worker with nothing to do waits before asking again.
const IDLE_RETRY_MS: u64 = 1000;

fn stale(batch: i64, attempt: i64) -> ApiError {
    ApiError::new(
        StatusCode::CONFLICT,
        format!("batch {batch}: attempt {attempt} is stale (the batch was leased again)"),
    )
    .with_detail(json!({"reason": "stale"}))
}

/// `POST /v1/work/claim`.
pub async fn claim(
    State(state): State<AppState>,
    body: Bytes,
) -> Result<Json<ClaimResponse>, ApiError> {
    let started = Instant::now();
    let req: ClaimRequest = parse_json(&body)?;
    if req.protocol != PROTOCOL_VERSION {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "worker protocol {} but this coordinator speaks {PROTOCOL_VERSION}",
                req.protocol
            ),
        )
        .with_detail(json!({"reason": "protocol"})));
    }
    let worker = WorkerInfo {
        id: req.worker_id.clone(),
        host: req.host.clone(),
        build: req.build.clone(),
        threads: req.threads as i64,
    };
    let lease_ms = state.settings.lease.as_millis() as i64;
    let (claimed, expired) = state
        .store()
        .claim(&worker, &req.known_jobs, lease_ms)
        .await?;
    if expired > 0 {
        tracing::info!(expired, "leases expired; their batches are offered again");
        Metrics::add(&state.metrics.lease_expiries, expired);
    }
    let response = match claimed {
        Some(c) => {
            let b = &c.batch;
            let tasks = codec::batch_tasks(&b.kind, b.delta_index, b.first, b.count)?;
            let spec = c
                .spec
                .map(RawValue::from_string)
                .transpose()
                .map_err(ApiError::internal)?;
            tracing::debug!(batch = b.id, attempt = b.attempt, worker = %req.worker_id, "batch leased");
            Metrics::add(&state.metrics.claims_with_batch, 1);
            ClaimResponse {
                batch: Some(Batch {
                    batch_id: b.id,
                    attempt: b.attempt,
                    job_id: c.job_uid,
                    spec,
                    tasks,
                    lease_expires_at_ms: c.lease_expires_at,
                    heartbeat_ms: (lease_ms / 3).max(100) as u64,
                }),
                retry_after_ms: 0,
                active_jobs: 1,
            }
        }
        None => {
            Metrics::add(&state.metrics.claims_empty, 1);
            ClaimResponse {
                batch: None,
                retry_after_ms: IDLE_RETRY_MS,
                active_jobs: state.store().active_jobs().await? as u64,
            }
        }
    };
    state.metrics.claim_seconds.observe(started.elapsed());
    Ok(Json(response))
}

/// `POST /v1/work/batches/{id}/heartbeat`.
pub async fn heartbeat(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<HeartbeatResponse>, ApiError> {
    let req: LeaseRequest = parse_json(&body)?;
    let lease_ms = state.settings.lease.as_millis() as i64;
    match state
        .store()
        .heartbeat(batch_id, req.attempt, &req.worker_id, lease_ms)
        .await?
    {
        HeartbeatOutcome::Continue { lease_expires_at } => Ok(Json(HeartbeatResponse {
            action: Action::Continue,
            lease_expires_at_ms: lease_expires_at,
        })),
        HeartbeatOutcome::Stop => Ok(Json(HeartbeatResponse {
            action: Action::Stop,
            lease_expires_at_ms: 0,
        })),
        HeartbeatOutcome::Stale => Err(stale(batch_id, req.attempt)),
        HeartbeatOutcome::NotFound => Err(ApiError::not_found(format!("no batch {batch_id}"))
            .with_detail(json!({"reason": "not_found", "batch": batch_id}))),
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
    state.metrics.upload_seconds.observe(started.elapsed());
    if outcome.is_err() {
        Metrics::add(&state.metrics.uploads_rejected, 1);
    }
    outcome
}

async fn upload_inner(
    state: &AppState,
    batch_id: i64,
    body: Bytes,
) -> Result<Json<UploadResponse>, ApiError> {
    // A batch's outputs are a large body: decode them off the async threads, and a few
    // at a time (uploads pass the single writer one by one anyway), so that claims and
    // heartbeats keep their CPU.
    let parsed: Result<UploadRequest, (String, Option<UploadHeader>)> = {
        let _permit = DECODING.acquire().await.map_err(ApiError::internal)?;
        tokio::task::spawn_blocking(move || {
            serde_json::from_slice::<UploadRequest>(&body).map_err(|e| {
                // Outputs that do not parse (a blob that is not whole f64s, a number out
                // of range…) from a worker that names its attempt: a bad upload of that
                // attempt, refused like invalid outputs.
                (
                    e.to_string(),
                    serde_json::from_slice::<UploadHeader>(&body).ok(),
                )
            })
        })
        .await
        .map_err(ApiError::internal)?
    };
    let req = match parsed {
        Ok(req) => req,
        Err((message, header)) => {
            let mut detail = json!({"reason": "unreadable", "field": "body", "batch": batch_id});
            if let Some(h) = header {
                Metrics::add(&state.metrics.uploads_invalid, 1);
                let then = state
                    .scheduler
                    .refuse_unreadable(batch_id, h.attempt, &h.worker_id, &message)
                    .await?;
                detail["batch_is"] = json!(then.as_str());
                tracing::warn!(batch = batch_id, attempt = h.attempt, worker = %h.worker_id,
                    error = %message, batch_is = then.as_str(), "unreadable upload refused");
            }
            return Err(
                ApiError::bad_request(format!("invalid request body: {message}"))
                    .with_detail(detail),
            );
        }
    };
    let outcome = state
        .scheduler
        .upload(batch_id, req.attempt, &req.worker_id, &req.outputs)
        .await;
    let mismatches = match &outcome {
        Ok(report) => report.mismatches,
        Err(UploadError::Stale { mismatches, .. } | UploadError::Mismatch { mismatches, .. }) => {
            *mismatches
        }
        Err(_) => 0,
    };
    if mismatches > 0 {
        state
            .metrics
            .record_mismatches(&req.worker_id, mismatches as u64);
    }
    match outcome {
        Ok(report) => {
            state
                .metrics
                .upload_write_seconds
                .observe(report.write_time);
            Metrics::add(&state.metrics.realizations_stored, report.stored as u64);
            Metrics::add(&state.metrics.duplicates, report.duplicates as u64);
            Ok(Json(UploadResponse {
                stored: report.stored,
                duplicates: report.duplicates,
                already_accepted: report.already_accepted,
            }))
        }
        Err(e) => Err(match e {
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
                ref message,
                ref then,
            } => {
                Metrics::add(&state.metrics.uploads_invalid, 1);
                tracing::warn!(batch, attempt = req.attempt, worker = %req.worker_id, field = %field,
                    error = %message, batch_is = then.as_str(), "invalid upload refused");
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()).with_detail(json!({
                    "reason": "invalid",
                    "field": field,
                    "batch": batch,
                    "batch_is": then.as_str(),
                }))
            }
            UploadError::Job { .. } | UploadError::Store(_) => ApiError::internal(e),
        }),
    }
}

/// `POST /v1/work/batches/{id}/release`: hand back a batch not (fully) worked on.
pub async fn release(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<ReleaseResponse>, ApiError> {
    let req: LeaseRequest = parse_json(&body)?;
    let released = state.store().release(batch_id, req.attempt).await?;
    if released {
        tracing::info!(batch = batch_id, worker = %req.worker_id, "batch handed back");
    }
    Ok(Json(ReleaseResponse { released }))
}

/// `POST /v1/work/batches/{id}/fail`: a task could not be simulated.
pub async fn fail(
    State(state): State<AppState>,
    Path(batch_id): Path<i64>,
    body: Bytes,
) -> Result<Json<ReleaseResponse>, ApiError> {
    let req: FailRequest = parse_json(&body)?;
    Metrics::add(&state.metrics.batch_failures, 1);
    let error = match req.task {
        Some(task) => format!("{task:?}: {}", req.error),
        None => req.error.clone(),
    };
    match state
        .scheduler
        .fail(batch_id, req.attempt, &req.worker_id, &error)
        .await?
    {
        FailOutcome::Requeued { .. } | FailOutcome::JobFailed { .. } => {
            Ok(Json(ReleaseResponse { released: true }))
        }
        FailOutcome::Stale => Err(stale(batch_id, req.attempt)),
        FailOutcome::NotFound => Err(ApiError::not_found(format!("no batch {batch_id}"))
            .with_detail(json!({"reason": "not_found", "batch": batch_id}))),
    }
}
