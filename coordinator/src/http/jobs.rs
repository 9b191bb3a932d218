//! The client API (docs/api.md): submit, list, status, result, cancel; and the workers seen.

use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde_json::{Value, json};

use super::detached;
use super::error::ApiError;
use crate::access::User;
use crate::service::SubmitError;
use crate::state::AppState;
use crate::store::{CancelOutcome, PriorityOutcome, PurgeOutcome, QueueStanding, ResultLookup};

/// `POST /v1/jobs`: validate, store, expand into batches; the job is the caller's. An
/// invalid body is refused with the field at fault, and nothing is stored.
pub async fn submit(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    body: Bytes,
) -> Result<Response, ApiError> {
    // One check of the body, and no copy: the text moves into the write's task.
    let text = String::from_utf8(Vec::from(body)).map_err(|e| {
        ApiError::bad_request(format!("body: the body is not UTF-8: {}", e.utf8_error()))
            .with_detail(json!({"field": "body"}))
    })?;
    let (service, owner) = (state.service.clone(), user.clone());
    match detached(async move { service.jobs().submit(&text, &owner).await }).await {
        Ok(job) => {
            let url = format!("/v1/jobs/{}", job.uid);
            Ok((
                StatusCode::CREATED,
                [(header::LOCATION, url.clone())],
                Json(json!({"id": job.uid, "status_url": url})),
            )
                .into_response())
        }
        // The message starts with the field ("deltas[1]: …"), which `detail.field` repeats.
        Err(SubmitError::Parse(e)) => Err(ApiError::new(StatusCode::BAD_REQUEST, e.to_string())
            .with_detail(json!({"field": e.field}))),
        Err(SubmitError::Invalid(e)) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            e.to_string(),
        )
        .with_detail(json!({"field": e.field}))),
        Err(SubmitError::Store(e)) => Err(e.into()),
    }
}

/// Jobs per page of `GET /v1/jobs` unless `limit` says otherwise, and the most.
pub const DEFAULT_PAGE: usize = 100;
pub const MAX_PAGE: usize = 1000;

/// `GET /v1/jobs[?limit=N][&after=ID]`: the jobs oldest first, a page at a time.
/// `next_after` is the id to pass as `after` for the next page (null on the last).
pub async fn list(
    State(state): State<AppState>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let pairs = query
        .map_err(|e| {
            ApiError::bad_request(format!("query: not a query string: {}", e.body_text()))
                .with_detail(json!({"field": "query"}))
        })?
        .0;
    let (limit, after) = page_params(pairs)?;
    let page = state
        .service
        .jobs()
        .list(after.as_deref(), limit)
        .await?
        .ok_or_else(|| {
            ApiError::bad_request(format!(
                "after: no job {}",
                after.as_deref().unwrap_or_default()
            ))
            .with_detail(json!({"field": "after"}))
        })?;
    let ids: Vec<i64> = page.jobs.iter().map(|j| j.id).collect();
    let standings = state.service.jobs().standings(&ids).await?;
    let jobs: Vec<Value> = page
        .jobs
        .iter()
        .map(|j| {
            let standing = standings.get(&j.id);
            json!({
                "id": j.uid, "name": j.name, "owner": j.owner, "state": j.state.as_str(),
                "created_at": j.created_at,
                "priority": standing.map(|q| q.priority),
                "queue": standing.map(queue_json),
            })
        })
        .collect();
    let next_after = page
        .more
        .then(|| page.jobs.last().map(|j| j.uid.clone()))
        .flatten();
    Ok(Json(
        json!({"jobs": jobs, "next_after": next_after, "limit": limit}),
    ))
}

/// The query of `GET /v1/jobs`: `limit` in 1..=MAX_PAGE, `after` a job id; nothing else.
fn page_params(pairs: Vec<(String, String)>) -> Result<(usize, Option<String>), ApiError> {
    let bad = |field: &str, message: String| {
        ApiError::bad_request(format!("{field}: {message}")).with_detail(json!({"field": field}))
    };
    let (mut limit, mut after) = (None, None);
    for (key, value) in pairs {
        match key.as_str() {
            "limit" if limit.is_none() => {
                let n = value
                    .parse::<usize>()
                    .ok()
                    .filter(|n| (1..=MAX_PAGE).contains(n))
                    .ok_or_else(|| {
                        bad("limit", format!("must be a whole number in 1..={MAX_PAGE}"))
                    })?;
                limit = Some(n);
            }
            "after" if after.is_none() => {
                super::check_job_id(&value).map_err(|_| bad("after", "must be a job id".into()))?;
                after = Some(value);
            }
            "limit" | "after" => return Err(bad(&key, "given twice".into())),
            _ => {
                return Err(bad(
                    "query",
                    format!(
                        "unknown parameter {:?} (known: limit, after)",
                        key.chars().take(40).collect::<String>()
                    ),
                ));
            }
        }
    }
    Ok((limit.unwrap_or(DEFAULT_PAGE), after))
}

/// The `queue` of a job in the view and the list (docs/api.md, "Fair shares").
fn queue_json(q: &QueueStanding) -> Value {
    json!({
        "position": q.position,
        "share": q.share(),
        "realizations_per_second": q.rate,
        "remaining": q.remaining,
        "remaining_at_most": q.remaining_at_most,
        "eta_seconds": q.eta_seconds(),
    })
}

fn no_job(id: &str) -> ApiError {
    ApiError::not_found(format!("id: no job {id}")).with_detail(json!({"field": "id"}))
}

/// `GET /v1/jobs/{id}`.
pub async fn status(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let view = state
        .service
        .jobs()
        .status(&id)
        .await?
        .ok_or_else(|| no_job(&id))?;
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
                "failed": d.error.is_some(),
                "error": d.error,
                "stick": d.stick,
                "failed_realizations": d.failed,
            })
        })
        .collect();
    let result = match &view.summary {
        Some(text) => serde_json::from_str(text).map_err(ApiError::internal)?,
        None => Value::Null,
    };
    let j = &view.job;
    let standing = state.service.jobs().standings(&[j.id]).await?.remove(&j.id);
    let mut body = json!({
        "id": j.uid,
        "name": j.name,
        "owner": j.owner,
        "priority": standing.as_ref().map(|q| q.priority),
        "queue": standing.as_ref().map(queue_json),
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
    });
    if j.realizations_purged {
        body["realizations"] = json!("purged");
    }
    Ok(Json(body))
}

/// `GET /v1/jobs/{id}/result`: the whole result (docs/method.md §5), 409 until done.
/// The body is the stored JSON, byte for byte.
pub async fn result(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    match state.service.jobs().result(&id).await? {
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
        ResultLookup::NotFound => Err(no_job(&id)),
    }
}

/// `DELETE /v1/jobs/{id}`: cancel, by the job's owner only (403 for another user,
/// docs/api.md); the holders of its batches are told to stop. With `?purge=true`:
/// remove a finished job and everything of it (`&keep_results=true`: all but its
/// result), 409 while it is active.
pub async fn cancel(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    Path(id): Path<String>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let refuse = |field: &str, message: String| {
        ApiError::bad_request(message).with_detail(json!({"field": field}))
    };
    let pairs = query
        .map_err(|e| {
            refuse(
                "query",
                format!("query: not a query string: {}", e.body_text()),
            )
        })?
        .0;
    let (mut purge, mut keep_results) = (false, false);
    for (key, value) in pairs {
        let flag = match key.as_str() {
            "purge" => &mut purge,
            "keep_results" => &mut keep_results,
            _ => {
                // The name comes from the client: cut, and quoted in the message.
                let name: String = key.chars().take(40).collect();
                let message = format!(
                    "{name}: unknown parameter {} (DELETE takes purge and keep_results)",
                    super::shown(&key)
                );
                return Err(refuse(&name, message));
            }
        };
        *flag = match value.as_str() {
            "true" => true,
            "false" => false,
            _ => {
                let message = format!(
                    "{key}: expected true or false, got {}",
                    super::shown(&value)
                );
                return Err(refuse(&key, message));
            }
        };
    }
    if keep_results && !purge {
        return Err(refuse(
            "keep_results",
            "keep_results: only with purge=true".into(),
        ));
    }
    let not_owner = |owner: String, what: &str| {
        ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "authorization: job {id} belongs to {owner}; only its owner may {what} it (you \
                 are {user})"
            ),
        )
        .with_detail(json!({"field": "authorization", "owner": owner, "user": user.as_str()}))
    };
    let (service, job, by) = (state.service.clone(), id.clone(), user.clone());
    if purge {
        return match detached(async move { service.jobs().purge(&job, &by, keep_results).await })
            .await?
        {
            PurgeOutcome::Purged {
                kept_result,
                realizations,
                ..
            } => Ok(Json(json!({
                "id": id,
                "purged": true,
                "kept_result": kept_result,
                "realizations_removed": realizations,
            }))),
            PurgeOutcome::NotOwner { owner } => Err(not_owner(owner, "purge")),
            PurgeOutcome::Active(s) => Err(ApiError::new(
                StatusCode::CONFLICT,
                format!("job {id} is {}; cancel it first, then purge it", s.as_str()),
            )
            .with_detail(json!({"state": s.as_str()}))),
            PurgeOutcome::NotFound => Err(no_job(&id)),
        };
    }
    match detached(async move { service.jobs().cancel(&job, &by).await }).await? {
        CancelOutcome::Cancelled { .. } => Ok(Json(json!({"id": id, "state": "cancelled"}))),
        CancelOutcome::NotOwner { owner } => Err(not_owner(owner, "cancel")),
        CancelOutcome::NotActive(s) => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!("job {id} is already {}", s.as_str()),
        )
        .with_detail(json!({"state": s.as_str()}))),
        CancelOutcome::NotFound => Err(no_job(&id)),
    }
}

/// `GET /v1/workers`: the workers seen, most recent first.
pub async fn workers(State(state): State<AppState>) -> Result<Json<Value>, ApiError> {
    let now = crate::store::now_ms();
    let workers: Vec<Value> = state
        .service
        .jobs()
        .workers()
        .await?
        .into_iter()
        .map(|w| {
            json!({
                "id": w.id, "host": w.host, "build": w.build, "numerics": w.numerics,
                "threads": w.threads,
                "first_seen_ms": w.first_seen, "last_seen_ms": w.last_seen,
                "seconds_since_seen": (now - w.last_seen) as f64 / 1000.0,
            })
        })
        .collect();
    let admitted = state.service.numerics();
    Ok(Json(json!({
        "workers": workers,
        "numerics": {"coordinator": admitted.own, "accepted": admitted.accepted},
        "build": crate::build(),
    })))
}

/// The body of `PATCH /v1/jobs/{id}`: what may change of a job (its priority).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JobPatch {
    priority: i64,
}

/// `PATCH /v1/jobs/{id}` with `{"priority": N}`: the job's weight in the fair share,
/// by its owner only (403 for another user), while it is active (409 after).
pub async fn patch(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let patch: JobPatch = shared::job::parse_json(std::str::from_utf8(&body).map_err(|e| {
        ApiError::bad_request(format!("body: the body is not UTF-8: {e}"))
            .with_detail(json!({"field": "body"}))
    })?)
    .map_err(|e| ApiError::bad_request(e.to_string()).with_detail(json!({"field": e.field})))?;
    let range = shared::job::limits::PRIORITIES;
    if !range.contains(&patch.priority) {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!(
                "priority: must be a whole number from {} to {}, got {}",
                range.start(),
                range.end(),
                patch.priority
            ),
        )
        .with_detail(json!({"field": "priority"})));
    }
    let (service, job, by) = (state.service.clone(), id.clone(), user.clone());
    let priority = patch.priority;
    match detached(async move { service.jobs().set_priority(&job, &by, priority).await }).await? {
        PriorityOutcome::Changed { previous } => Ok(Json(
            json!({"id": id, "priority": priority, "previous_priority": previous}),
        )),
        PriorityOutcome::NotOwner { owner } => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!(
                "authorization: job {id} belongs to {owner}; only its owner may change its \
                 priority (you are {user})"
            ),
        )
        .with_detail(json!({"field": "authorization", "owner": owner, "user": user.as_str()}))),
        PriorityOutcome::NotActive(s) => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!(
                "job {id} is already {}: its priority no longer matters",
                s.as_str()
            ),
        )
        .with_detail(json!({"state": s.as_str()}))),
        PriorityOutcome::NotFound => Err(no_job(&id)),
    }
}

/// `GET /v1/queue`: per owner, its active jobs, the realizations claimed for it per
/// second over the last minute and its share of them.
pub async fn queue(State(state): State<AppState>) -> Result<Json<Value>, ApiError> {
    let (owners, total) = state.service.jobs().queue().await?;
    let window = crate::store::share::SHARE_WINDOW_MS as f64 / 1000.0;
    let owners: Vec<Value> = owners
        .iter()
        .map(|o| {
            json!({
                "owner": o.owner,
                "active_jobs": o.active_jobs,
                "realizations_per_second": o.claimed_last_minute as f64 / window,
                "share": (total > 0).then(|| o.claimed_last_minute as f64 / total as f64),
            })
        })
        .collect();
    Ok(Json(json!({
        "window_seconds": window,
        "realizations_per_second": total as f64 / window,
        "max_share_per_owner": state.service.max_share_per_owner(),
        "owners": owners,
    })))
}
