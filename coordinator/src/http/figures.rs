//! The figures of a done job (docs/api.md): `GET /v1/jobs/{id}/figures` lists them,
//! `GET /v1/jobs/{id}/figures/{name}.svg` serves one as `image/svg+xml`; the same under
//! `/v1/jobs/{id}/analyses/{number}/` for each of its analyses. Both are 409
//! (with `detail.state`) until the job is done and 404 for an unknown job. A figure
//! is inert when opened by itself ([`FIGURE_CSP`]), named for a download
//! (`Content-Disposition`), and never sniffed as another type (`nosniff`, on every
//! answer).

use axum::Json;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::answers::{FigureEntry, FigureList};

use super::error::ApiError;
use super::params::check_analysis_number;
use crate::state::AppState;

/// The content type of a figure.
pub const SVG: &str = "image/svg+xml";

/// The Content-Security-Policy of a figure: an SVG opened by itself is a document that
/// could run script or load from elsewhere; this one may do neither (inline styles
/// only, in a sandbox with no script, no form, no same origin).
pub const FIGURE_CSP: &str = "default-src 'none'; style-src 'unsafe-inline'; sandbox";

/// `GET /v1/jobs/{id}/figures`: `{"figures": [{"name", "title"}]}`, in name order.
pub async fn list(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<FigureList>, ApiError> {
    list_of(&state, &id, 0).await
}

/// `GET /v1/jobs/{id}/analyses/{number}/figures`: as `GET /v1/jobs/{id}/figures`, for
/// analysis `number`.
pub async fn analysis_list(
    State(state): State<AppState>,
    Path((id, number)): Path<(String, String)>,
) -> Result<Json<FigureList>, ApiError> {
    let number = check_analysis_number(&number)?;
    list_of(&state, &id, number).await
}

/// `GET /v1/jobs/{id}/analyses/{number}/figures/{name}.svg`: one figure of analysis
/// `number`.
pub async fn analysis_svg(
    State(state): State<AppState>,
    Path((id, number, file)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    let number = check_analysis_number(&number)?;
    svg_of(&state, &id, number, &file).await
}

async fn list_of(state: &AppState, id: &str, number: i64) -> Result<Json<FigureList>, ApiError> {
    let figures = state.service.figures().list(id, number).await?;
    let figures = figures
        .into_iter()
        .map(|f| FigureEntry {
            name: f.name.to_string(),
            title: f.title,
        })
        .collect();
    Ok(Json(FigureList { figures }))
}

/// `GET /v1/jobs/{id}/figures/{name}.svg`: one figure; 404 for a name the job's list
/// does not have.
pub async fn svg(
    State(state): State<AppState>,
    Path((id, file)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    svg_of(&state, &id, 0, &file).await
}

async fn svg_of(state: &AppState, id: &str, number: i64, file: &str) -> Result<Response, ApiError> {
    let name = file.strip_suffix(".svg").unwrap_or(file);
    let svg = state.service.figures().svg(id, number, name).await?;
    match svg {
        Some(svg) if file.ends_with(".svg") => {
            // The name is one of the job's figures (letters, digits, '_', '-'); kept to
            // those in the header whatever it is.
            let safe: String = name
                .chars()
                .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
                .collect();
            Ok((
                [
                    (header::CONTENT_TYPE, SVG.to_string()),
                    (header::CONTENT_SECURITY_POLICY, FIGURE_CSP.to_string()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("inline; filename=\"{safe}.svg\""),
                    ),
                ],
                svg,
            )
                .into_response())
        }
        _ => Err(ApiError::not_found(format!(
            "name: job {id} has no figure {:?} (GET /v1/jobs/{id}/figures lists them)",
            file.chars().take(80).collect::<String>()
        ))
        .with_detail(json!({"field": "name"}))),
    }
}
