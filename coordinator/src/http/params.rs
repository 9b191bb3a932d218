//! The parameters of a path (job and batch ids, analysis numbers), a body as text, and
//! how a value the client sent is quoted back in a message: checked before anything
//! reads the database, and never echoed unbounded.

use serde_json::json;

use super::error::ApiError;

/// The longest job id accepted in a path (ours are UUIDs, 36 characters; those of
/// earlier versions 19 hex digits).
pub const MAX_JOB_ID: usize = 64;

/// Whether `id` has the form of a job id: 1 to [`MAX_JOB_ID`] ASCII letters, digits,
/// `-` or `_` (also the client commands' check, before any call).
pub fn is_job_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= MAX_JOB_ID
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// A job id in a path: 1 to [`MAX_JOB_ID`] ASCII letters, digits, `-` or `_` (a
/// well-formed id that names no job is a 404).
pub fn check_job_id(id: &str) -> Result<(), ApiError> {
    if is_job_id(id) {
        return Ok(());
    }
    Err(ApiError::bad_request(format!(
        "id: a job id is 1 to {MAX_JOB_ID} letters, digits, '-' or '_' (got {})",
        shown(id)
    ))
    .with_detail(json!({"field": "id"})))
}

/// A batch id in a path: a decimal integer >= 1.
pub fn check_batch_id(id: &str) -> Result<i64, ApiError> {
    match id.parse::<i64>() {
        Ok(n) if n >= 1 && id.bytes().all(|b| b.is_ascii_digit()) => Ok(n),
        _ => Err(ApiError::bad_request(format!(
            "id: a batch id is a decimal integer >= 1 (got {})",
            shown(id)
        ))
        .with_detail(json!({"field": "id"}))),
    }
}

/// The number of an analysis of a job in a path: a decimal integer >= 0 (0 is the job's
/// own analysis), at most 9 digits.
pub fn check_analysis_number(number: &str) -> Result<i64, ApiError> {
    match number.parse::<i64>() {
        Ok(n) if number.len() <= 9 && number.bytes().all(|b| b.is_ascii_digit()) => Ok(n),
        _ => Err(ApiError::bad_request(format!(
            "number: an analysis number is a decimal integer >= 0 (got {})",
            shown(number)
        ))
        .with_detail(json!({"field": "number"}))),
    }
}

/// A request body as text, without a copy (it moves into the write's task); 400 naming
/// `body` when it is not UTF-8.
pub fn utf8_body(body: axum::body::Bytes) -> Result<String, ApiError> {
    String::from_utf8(Vec::from(body)).map_err(|e| {
        ApiError::bad_request(format!("body: the body is not UTF-8: {}", e.utf8_error()))
            .with_detail(json!({"field": "body"}))
    })
}

/// A user-supplied value in a message: quoted, escaped, and cut to 40 characters.
pub(crate) fn shown(value: &str) -> String {
    let mut s: String = value.chars().take(40).collect();
    if s.len() < value.len() {
        s.push('…');
    }
    format!("{s:?}")
}
