//! The worker protocol (messages and their rules: [`crate::protocol`]): each handler
//! parses its message, calls the service's [`Work`](crate::service::Work), and turns the
//! outcome into an answer (409 for a stale attempt, 404 for an unknown batch).

use std::time::Instant;

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};

use super::detached::detached;
use super::error::{ApiError, parse_json};
use crate::state::AppState;
use shared::protocol::{
    ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest, ReleaseResponse,
    UploadRequest, UploadResponse,
};

/// Upload bodies decoded at once.
static DECODING: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(2);

/// `POST /v1/work/claim`.
pub async fn claim(
    State(state): State<AppState>,
    body: Bytes,
) -> Result<Json<ClaimResponse>, ApiError> {
    let started = Instant::now();
    let req: ClaimRequest = parse_json(&body)?;
    let service = state.service.clone();
    let response = detached(async move { service.work().claim(&req).await }).await?;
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
    let service = state.service.clone();
    let response = detached(async move { service.work().heartbeat(batch_id, &req).await }).await?;
    Ok(Json(response))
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
            let refused = detached(async move {
                let fencing = header.as_ref().map(|h| (h.attempt, h.worker_id.as_str()));
                service
                    .work()
                    .upload_unreadable(batch_id, fencing, &message)
                    .await
            })
            .await;
            return Err(refused.into());
        }
    };
    let service = state.service.clone();
    let report = detached(async move { service.work().upload(batch_id, &req).await }).await?;
    Ok(Json(UploadResponse {
        stored: report.stored,
        duplicates: report.duplicates,
        already_accepted: report.already_accepted,
    }))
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
    let service = state.service.clone();
    detached(async move { service.work().fail(batch_id, &req).await }).await?;
    Ok(Json(ReleaseResponse { released: true }))
}
