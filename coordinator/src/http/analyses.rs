//! Reanalysis (docs/api.md, "Reanalysis"): `POST /v1/jobs/{id}/analyses` asks for
//! another analysis of a done job's stored realizations, `GET /v1/jobs/{id}/analyses`
//! lists them (its own first, number 0), `GET /v1/jobs/{id}/analyses/{number}` shows
//! one and `…/{number}/result` serves its result byte for byte (its figures are in
//! `figures.rs`).

use super::answers::{AnalysisList, AnalysisView};
use super::detached::detached;
use super::error::ApiError;
use super::params::check_analysis_number;
use crate::access::User;
use crate::service::AnalysisEntry;
use crate::state::AppState;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};

/// An analysis as the API shows it, with the links to its result and figures.
pub fn entry_view(id: &str, e: &AnalysisEntry) -> AnalysisView {
    let base = format!("/v1/jobs/{id}/analyses/{}", e.number);
    AnalysisView {
        analysis: e.analysis.clone(),
        created_at: e.created_at.clone(),
        error: e.error.clone(),
        figures_url: format!("{base}/figures"),
        number: e.number,
        requested_by: e.requested_by.clone(),
        result: e.summary.clone(),
        result_url: format!("{base}/result"),
        state: e.state.as_str(),
        status_url: base,
        updated_at: e.updated_at.clone(),
    }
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
    let body = entry_view(&id, &entry);
    let url = body.status_url.clone();
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, url)], Json(body)).into_response())
}

/// `GET /v1/jobs/{id}/analyses`: `{"analyses": […]}`, number 0 (the job's own) first.
pub async fn list(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<AnalysisList>, ApiError> {
    let entries = state.service.analyses().list(&id).await?;
    let analyses = entries.iter().map(|e| entry_view(&id, e)).collect();
    Ok(Json(AnalysisList { analyses, id }))
}

/// `GET /v1/jobs/{id}/analyses/{number}`.
pub async fn get(
    State(state): State<AppState>,
    Path((id, number)): Path<(String, String)>,
) -> Result<Json<AnalysisView>, ApiError> {
    let number = check_analysis_number(&number)?;
    let entry = state.service.analyses().get(&id, number).await?;
    Ok(Json(entry_view(&id, &entry)))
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
