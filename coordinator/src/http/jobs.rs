//! The client API (api.md): submit, list, status, result, cancel; and the workers seen.

use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

use super::error::ApiError;
use crate::AppState;
use crate::scheduler::SubmitError;
use crate::store::{CancelOutcome, ResultLookup};

/// `POST /v1/jobs`: validate, store, expand into batches. An invalid body is refused
/// with the field at fault, and nothing is stored.
pub async fn submit(State(state): State<AppState>, body: Bytes) -> Result<Response, ApiError> {
    let text = std::str::from_utf8(&body).map_err(|e| {
        ApiError::bad_request(format!("the body is not UTF-8: {e}"))
            .with_detail(json!({"field": "body"}))
    })?;
    match state.scheduler.submit(text).await {
        Ok(job) => {
            tracing::info!(job = job.id, id = %job.uid, name = %job.name, "job submitted");
            let url = format!("/v1/jobs/{}", job.uid);
            Ok((
                StatusCode::CREATED,
                [(header::LOCATION, url.clone())],
                Json(json!({"id": job.uid, "status_url": url})),
            )
                .into_response())
        }
        Err(SubmitError::Parse(e)) => Err(ApiError::new(StatusCode::BAD_REQUEST, e.message)
            .with_detail(json!({"field": e.field}))),
        Err(SubmitError::Invalid(e)) => {
            Err(ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.message)
                .with_detail(json!({"field": e.field})))
        }
        Err(SubmitError::Store(e)) => Err(e.into()),
    }
}

/// `GET /v1/jobs`.
pub async fn list(State(state): State<AppState>) -> Result<Json<Value>, ApiError> {
    let jobs = state.store().list_jobs().await?;
    let jobs: Vec<Value> = jobs
        .iter()
        .map(|j| json!({"id": j.uid, "name": j.name, "state": j.state.as_str(), "created_at": j.created_at}))
        .collect();
    Ok(Json(json!({"jobs": jobs})))
}

/// `GET /v1/jobs/{id}`.
pub async fn status(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let view = state
        .store()
        .job_view(&id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    let deltas: Vec<Value> = view
        .deltas
        .iter()
        .map(|d| {
            json!({
                "delta": d.delta,
                "realizations": d.stored,
                "converged": d.n_s.is_some(),
                "n_s": d.n_s,
                "planned": d.planned,
                "conv": d.conv,
                "n_red": d.n_red,
                "log_likelihood": d.log_likelihood,
            })
        })
        .collect();
    let result = match &view.summary {
        Some(text) => serde_json::from_str(text).map_err(ApiError::internal)?,
        None => Value::Null,
    };
    let j = &view.job;
    Ok(Json(json!({
        "id": j.uid,
        "name": j.name,
        "state": j.state.as_str(),
        "created_at": j.created_at,
        "updated_at": j.updated_at,
        "progress": {
            "realizations_done": view.realizations_done,
            "realizations_planned": view.realizations_planned,
        },
        "deltas": deltas,
        "result": result,
        "error": j.error,
    })))
}

/// `GET /v1/jobs/{id}/result`: the whole result (identification.md §5), 409 until done.
/// The body is the stored JSON, byte for byte.
pub async fn result(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    match state.store().result(&id).await? {
        ResultLookup::Ready(text) => {
            Ok(([(header::CONTENT_TYPE, "application/json")], text).into_response())
        }
        ResultLookup::NotReady(s) => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "job {id} is {}: its result exists once it is done",
                s.as_str()
            ),
        )
        .with_detail(json!({"state": s.as_str()}))),
        ResultLookup::NotFound => Err(ApiError::not_found(format!("no job {id}"))),
    }
}

/// `DELETE /v1/jobs/{id}`: cancel; the holders of its batches are told to stop.
pub async fn cancel(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    match state.store().cancel_job(&id).await? {
        CancelOutcome::Cancelled { id: job_id } => {
            tracing::info!(job = job_id, id = %id, "job cancelled");
            state.scheduler.forget(job_id);
            Ok(Json(json!({"id": id, "state": "cancelled"})))
        }
        CancelOutcome::NotActive(s) => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!("job {id} is already {}", s.as_str()),
        )
        .with_detail(json!({"state": s.as_str()}))),
        CancelOutcome::NotFound => Err(ApiError::not_found(format!("no job {id}"))),
    }
}

/// `GET /v1/workers`: the workers seen, most recent first.
pub async fn workers(State(state): State<AppState>) -> Result<Json<Value>, ApiError> {
    let now = crate::store::now_ms();
    let workers: Vec<Value> = state
        .store()
        .workers()
        .await?
        .into_iter()
        .map(|(id, host, build, threads, first_seen, last_seen)| {
            json!({
                "id": id, "host": host, "build": build, "threads": threads,
                "first_seen_ms": first_seen, "last_seen_ms": last_seen,
                "seconds_since_seen": (now - last_seen) as f64 / 1000.0,
            })
        })
        .collect();
    Ok(Json(json!({"workers": workers})))
}
