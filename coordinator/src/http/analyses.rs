//! Reanalysis (docs/api.md, "Reanalysis"): `POST /v1/jobs/{id}/analyses` asks for
//! another analysis of a done job's stored realizations, `GET /v1/jobs/{id}/analyses`
//! lists them (its own first, number 0), `GET /v1/jobs/{id}/analyses/{number}` shows
//! one and `…/{number}/result` serves its result byte for byte (its figures are in
//! `figures.rs`).

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde_json::{Value, json};

use super::detached::detached;
use super::error::ApiError;
use super::params::check_analysis_number;
use crate::access::User;
use crate::service::AnalysisEntry;
use crate::state::AppState;

/// An analysis as the API shows it, with the links to its result and figures.
pub fn entry_json(id: &str, e: &AnalysisEntry) -> Value {
    let base = format!("/v1/jobs/{id}/analyses/{}", e.number);
    json!({
        "number": e.number,
        "state": e.state.as_str(),
        "analysis": e.analysis,
        "requested_by": e.requested_by,
        "result": e.summary,
        "error": e.error,
        "created_at": e.created_at,
        "updated_at": e.updated_at,
        "status_url": base,
        "result_url": format!("{base}/result"),
        "figures_url": format!("{base}/figures"),
    })
}

/// `POST /v1/jobs/{id}/analyses` with `{"analysis": {…}}`, by the job's owner: 202 with
/// the new analysis (`analyzing`) and its `Location`.
pub async fn request(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let text = super::params::utf8_body(body)?;
    let (service, job, by) = (state.service.clone(), id.clone(), user.clone());
    let entry = detached(async move { service.analyses().request(&job, &text, &by).await }).await?;
    let body = entry_json(&id, &entry);
    let url = body["status_url"].as_str().unwrap_or_default().to_string();
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, url)], Json(body)).into_response())
}

/// `GET /v1/jobs/{id}/analyses`: `{"analyses": […]}`, number 0 (the job's own) first.
pub async fn list(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let entries = state.service.analyses().list(&id).await?;
    let entries: Vec<Value> = entries.iter().map(|e| entry_json(&id, e)).collect();
    Ok(Json(json!({"id": id, "analyses": entries})))
}

/// `GET /v1/jobs/{id}/analyses/{number}`.
pub async fn get(
    State(state): State<AppState>,
    Path((id, number)): Path<(String, String)>,
) -> Result<Json<Value>, ApiError> {
    let number = check_analysis_number(&number)?;
    let entry = state.service.analyses().get(&id, number).await?;
    Ok(Json(entry_json(&id, &entry)))
}

/// `GET /v1/jobs/{id}/analyses/{number}/result`: the whole result, as stored; 409 until
/// it is done.
pub async fn result(
    State(state): State<AppState>,
    Path((id, number)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let number = check_analysis_number(&number)?;
    let text = state.service.analyses().result(&id, number).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], text).into_response())
}
