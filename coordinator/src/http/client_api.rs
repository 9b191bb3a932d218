//! The client API (docs/api.md): submit, list, status, result, cancel; and the workers seen.

use axum::body::Bytes;
use axum::extract::rejection::QueryRejection;
use axum::extract::{FromRequestParts, Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde_json::{Value, json};

use super::answers::{
    Cancelled, DeltaView, GrownView, JobList, JobListEntry, JobView, NumericsView, OwnerView,
    Patched, ProgressView, Purged, QueueAnswer, QueueView, RefusedWorkerView, Submitted,
    WaitingEntry, WhoAmI, WorkerView, Workers,
};
use super::detached::detached;
use super::error::ApiError;
use crate::access::User;
use crate::service::{Growth, RefusalReason, WaitReason};
use crate::state::AppState;
use crate::store::{JobFilter, JobState, QueueStanding};

/// `POST /v1/jobs`: validate, store, expand into batches; the job is the caller's. An
/// invalid body is refused with the field at fault, and nothing is stored. With
/// `dry_run=true`: validated, planned and its step timed, nothing stored.
pub async fn submit(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    query: SubmitQuery,
    body: Bytes,
) -> Result<Response, ApiError> {
    // One check of the body, and no copy: the text moves into the write's task.
    let text = super::params::utf8_body(body)?;
    if query.dry_run {
        let answer = state.service.jobs().dry_run(&text).await?;
        return Ok(Json(answer).into_response());
    }
    let (service, owner) = (state.service.clone(), user.clone());
    let job = detached(async move { service.jobs().submit(&text, &owner).await }).await?;
    let url = format!("/v1/jobs/{}", job.uid);
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, url.clone())],
        Json(Submitted {
            id: job.uid,
            status_url: url,
        }),
    )
        .into_response())
}

/// The query of `POST /v1/jobs`: `dry_run=true` answers what the job would do and
/// stores nothing (docs/api.md).
#[derive(Clone, Copy, Debug, Default)]
pub struct SubmitQuery {
    dry_run: bool,
}

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for SubmitQuery {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, ApiError> {
        let [dry_run] = flags(parts, state, ["dry_run"], "POST /v1/jobs").await?;
        Ok(SubmitQuery { dry_run })
    }
}

/// Jobs per page of `GET /v1/jobs` unless `limit` says otherwise, and the most.
pub const DEFAULT_PAGE: usize = 100;
/// The largest `limit` of `GET /v1/jobs` (a larger one is 400).
pub const MAX_PAGE: usize = 1000;

/// `GET /v1/jobs[?limit=N][&after=ID]`: the jobs oldest first, a page at a time.
/// `next_after` is the id to pass as `after` for the next page (null on the last).
pub async fn list(
    State(state): State<AppState>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Json<JobList>, ApiError> {
    let pairs = query
        .map_err(|e| {
            ApiError::bad_request(format!("query: not a query string: {}", e.body_text()))
                .with_detail(json!({"field": "query"}))
        })?
        .0;
    let (limit, after, filter) = page_params(pairs)?;
    let page = state
        .service
        .jobs()
        .list(after.as_deref(), limit, &filter)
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
    let jobs: Vec<JobListEntry> = page
        .jobs
        .iter()
        .map(|j| {
            let standing = standings.get(&j.id);
            JobListEntry {
                created_at: j.created_at.clone(),
                id: j.uid.clone(),
                name: j.name.clone(),
                owner: j.owner.clone(),
                priority: standing.map(|q| q.priority),
                queue: standing.map(queue_view),
                state: j.state.as_str(),
            }
        })
        .collect();
    let next_after = page
        .more
        .then(|| page.jobs.last().map(|j| j.uid.clone()))
        .flatten();
    Ok(Json(JobList {
        jobs,
        limit,
        next_after,
    }))
}

/// The query of `GET /v1/jobs`: `limit` in 1..=MAX_PAGE, `after` a job id, `order`
/// (`oldest`, `newest`), `owner`, `state`, `name`; each at most once, nothing else.
fn page_params(
    pairs: Vec<(String, String)>,
) -> Result<(usize, Option<String>, JobFilter), ApiError> {
    let bad = |field: &str, message: String| {
        ApiError::bad_request(format!("{field}: {message}")).with_detail(json!({"field": field}))
    };
    let (mut limit, mut after) = (None, None);
    let (mut order, mut owner, mut state, mut name) = (None, None, None, None);
    // What the client gave, cut and quoted, for a message.
    let shown = |v: &str| format!("{:?}", v.chars().take(40).collect::<String>());
    const KNOWN: [&str; 6] = ["limit", "after", "order", "owner", "state", "name"];
    let mut seen = std::collections::BTreeSet::new();
    for (key, value) in pairs {
        if KNOWN.contains(&key.as_str()) && !seen.insert(key.clone()) {
            return Err(bad(&key, "given twice".into()));
        }
        match key.as_str() {
            "limit" => {
                let n = value
                    .parse::<usize>()
                    .ok()
                    .filter(|n| (1..=MAX_PAGE).contains(n))
                    .ok_or_else(|| {
                        bad("limit", format!("must be a whole number in 1..={MAX_PAGE}"))
                    })?;
                limit = Some(n);
            }
            "after" => {
                super::params::check_job_id(&value)
                    .map_err(|_| bad("after", "must be a job id".into()))?;
                after = Some(value);
            }
            "order" => {
                order = Some(match value.as_str() {
                    "oldest" => false,
                    "newest" => true,
                    _ => {
                        let message = format!("must be oldest or newest, not {}", shown(&value));
                        return Err(bad("order", message));
                    }
                });
            }
            "owner" => {
                if value.is_empty() || value.len() > 200 {
                    return Err(bad("owner", "must be a user name of 1 to 200 bytes".into()));
                }
                owner = Some(value);
            }
            "state" => {
                let parsed = value.parse::<JobState>().map_err(|_| {
                    let known: Vec<&str> = JobState::ALL.iter().map(|s| s.as_str()).collect();
                    let message =
                        format!("must be one of {}, not {}", known.join(", "), shown(&value));
                    bad("state", message)
                })?;
                state = Some(parsed);
            }
            "name" => {
                if value.is_empty() || value.len() > 200 {
                    return Err(bad("name", "must be a text of 1 to 200 bytes".into()));
                }
                name = Some(value);
            }
            _ => {
                return Err(bad(
                    "query",
                    format!(
                        "unknown parameter {} (known: {})",
                        shown(&key),
                        KNOWN.join(", ")
                    ),
                ));
            }
        }
    }
    let filter = JobFilter {
        newest_first: order.unwrap_or(false),
        owner,
        state,
        name,
    };
    Ok((limit.unwrap_or(DEFAULT_PAGE), after, filter))
}

/// The `queue` of a job in the view and the list (docs/api.md, "Fair shares").
fn queue_view(q: &QueueStanding) -> QueueView {
    QueueView {
        eta_seconds: q.eta_seconds(),
        position: q.position,
        realizations_per_second: q.rate,
        remaining: q.remaining,
        remaining_at_most: q.remaining_at_most,
        share: q.share(),
    }
}

/// One entry of the job view's `waiting` (docs/api.md, "Why a job waits"): its reason,
/// a sentence, and the numbers behind it.
fn waiting_entry(w: &WaitReason) -> WaitingEntry {
    let mut entry = WaitingEntry {
        active_numerics: None,
        admitted: None,
        detail: w.detail(),
        jobs_ahead: None,
        max_share_per_owner: None,
        numerics: None,
        owner: None,
        reason: w.name(),
        share: None,
        timeout_seconds: None,
    };
    match w {
        WaitReason::NoAdmittedWorker {
            numerics,
            admitted,
            active,
            ..
        } => {
            entry.numerics = Some(numerics.clone());
            entry.admitted = Some(admitted.clone());
            entry.active_numerics = Some(active.clone());
        }
        WaitReason::NoActiveWorker { timeout_seconds } => {
            entry.timeout_seconds = Some(*timeout_seconds);
        }
        WaitReason::OwnerShareCap {
            owner,
            share,
            max_share,
        } => {
            entry.owner = Some(owner.clone());
            entry.share = Some(*share);
            entry.max_share_per_owner = Some(*max_share);
        }
        WaitReason::JobsAhead { count } => entry.jobs_ahead = Some(*count),
    }
    entry
}

/// `GET /v1/jobs/{id}`.
pub async fn status(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    let view = state.service.jobs().status(&id).await?;
    let deltas: Vec<DeltaView> = view
        .deltas
        .iter()
        .map(|d| DeltaView {
            conv: d.conv,
            converged: d.n_s.is_some(),
            delta: d.delta,
            error: d.error.clone(),
            failed: d.error.is_some(),
            failed_realizations: d.failed,
            log_likelihood: d.log_likelihood,
            n_red: d.n_red,
            n_s: d.n_s,
            planned: d.planned,
            realizations: d.stored,
            stick: d.stick,
        })
        .collect();
    let result = match &view.summary {
        Some(text) => serde_json::from_str(text).map_err(ApiError::internal)?,
        None => Value::Null,
    };
    let j = &view.job;
    let standing = state.service.jobs().standings(&[j.id]).await?.remove(&j.id);
    let waiting = state
        .service
        .waiting(j)
        .await?
        .map(|reasons| reasons.iter().map(waiting_entry).collect());
    Ok(Json(JobView {
        created_at: j.created_at.clone(),
        deltas,
        error: j.error.clone(),
        id: j.uid.clone(),
        name: j.name.clone(),
        owner: j.owner.clone(),
        priority: standing.as_ref().map(|q| q.priority),
        progress: ProgressView {
            realizations_done: view.realizations_done,
            realizations_planned: view.realizations_planned,
            reused: j.reused,
        },
        queue: standing.as_ref().map(queue_view),
        realizations: j.realizations_purged.then_some("purged"),
        result,
        state: j.state.as_str(),
        updated_at: j.updated_at.clone(),
        waiting,
    }))
}

/// `GET /v1/jobs/{id}/result`: the whole result (docs/method.md §5), 409 until done.
/// The body is the stored JSON, byte for byte.
pub async fn result(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let text = state.service.jobs().result(&id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], text).into_response())
}

/// `GET /v1/whoami`: the user the request's token belongs to, as `owner` names it in
/// the job views (so that a script can list its own jobs: `GET /v1/jobs?owner=…`).
pub async fn whoami(Extension(user): Extension<User>) -> Json<WhoAmI> {
    Json(WhoAmI {
        user: user.as_str().to_string(),
    })
}

/// `GET /v1/jobs/{id}/result.csv`: the result as one table, a row per grid δ
/// (`shared::table`; docs/result.md, "As a table"), from the stored result.
pub async fn result_csv(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let text = state.service.jobs().result(&id).await?;
    let result: shared::identification::IdentificationResult =
        serde_json::from_str(&text).map_err(ApiError::internal)?;
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/csv; charset=utf-8; header=present",
        )],
        shared::table::per_delta_csv(&result),
    )
        .into_response())
}

/// `GET /v1/jobs/{id}/spectra.npz`: a done job's stored realizations as NumPy arrays
/// (docs/api.md), streamed as they are read; 409 before it is done.
pub async fn spectra_npz(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let chunks = state.service.spectra_npz(&id).await?;
    let stream = futures_util::stream::unfold(chunks, |mut rx| async move {
        rx.recv().await.map(|chunk| (chunk, rx))
    });
    Ok((
        [
            (header::CONTENT_TYPE, "application/zip".to_string()),
            (
                header::CONTENT_DISPOSITION,
                // The id is letters, digits, `-` and `_` (checked by the route).
                format!("attachment; filename=\"{id}-spectra.npz\""),
            ),
        ],
        axum::body::Body::from_stream(stream),
    )
        .into_response())
}

/// The query of `DELETE /v1/jobs/{id}`: `purge` and `keep_results`, each `true` or
/// `false`, nothing else; `keep_results` only with `purge`. A refusal is a 400 naming the
/// parameter (the names and values come from the client: cut, and quoted).
#[derive(Clone, Copy, Debug, Default)]
pub struct DeleteQuery {
    purge: bool,
    keep_results: bool,
}

/// The flags of a query string, each `true` or `false`, of the names in `known` only
/// (`what` says in a refusal which request takes them): their values in the order of
/// `known`, `false` when absent. A refusal is a 400 naming the parameter.
async fn flags<S: Send + Sync, const N: usize>(
    parts: &mut axum::http::request::Parts,
    state: &S,
    known: [&str; N],
    what: &str,
) -> Result<[bool; N], ApiError> {
    let refuse = |field: &str, message: String| {
        ApiError::bad_request(message).with_detail(json!({"field": field}))
    };
    let Query(pairs) = Query::<Vec<(String, String)>>::from_request_parts(parts, state)
        .await
        .map_err(|e: QueryRejection| {
            let message = format!("query: not a query string: {}", e.body_text());
            refuse("query", message)
        })?;
    let mut values = [false; N];
    for (key, value) in pairs {
        let Some(at) = known.iter().position(|k| *k == key) else {
            let name: String = key.chars().take(40).collect();
            let message = format!(
                "{name}: unknown parameter {} ({what} takes {})",
                super::params::shown(&key),
                known.join(" and ")
            );
            return Err(refuse(&name, message));
        };
        values[at] = match value.as_str() {
            "true" => true,
            "false" => false,
            _ => {
                let message = format!(
                    "{key}: expected true or false, got {}",
                    super::params::shown(&value)
                );
                return Err(refuse(&key, message));
            }
        };
    }
    Ok(values)
}

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for DeleteQuery {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, ApiError> {
        let refuse = |field: &str, message: String| {
            ApiError::bad_request(message).with_detail(json!({"field": field}))
        };
        let [purge, keep_results] =
            flags(parts, state, ["purge", "keep_results"], "DELETE").await?;
        let q = DeleteQuery {
            purge,
            keep_results,
        };
        if q.keep_results && !q.purge {
            let message = "keep_results: only with purge=true".to_string();
            return Err(refuse("keep_results", message));
        }
        Ok(q)
    }
}

/// `DELETE /v1/jobs/{id}`: cancel the job, or with `?purge=true` purge it.
pub async fn delete(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    Path(id): Path<String>,
    query: DeleteQuery,
) -> Result<Response, ApiError> {
    Ok(if query.purge {
        purge(state, user, id, query.keep_results)
            .await?
            .into_response()
    } else {
        cancel(state, user, id).await?.into_response()
    })
}

/// Cancel, by the job's owner only (403 for another user, docs/api.md); the holders of
/// its batches are told to stop.
async fn cancel(state: AppState, user: User, id: String) -> Result<Json<Cancelled>, ApiError> {
    let (service, job) = (state.service.clone(), id.clone());
    detached(async move { service.jobs().cancel(&job, &user).await }).await?;
    Ok(Json(Cancelled {
        id,
        state: "cancelled",
    }))
}

/// Remove a finished job and everything of it (`keep_results`: all but its result), by
/// its owner only; 409 while it is active.
async fn purge(
    state: AppState,
    user: User,
    id: String,
    keep_results: bool,
) -> Result<Json<Purged>, ApiError> {
    let (service, job) = (state.service.clone(), id.clone());
    let realizations =
        detached(async move { service.jobs().purge(&job, &user, keep_results).await }).await?;
    Ok(Json(Purged {
        id,
        kept_result: keep_results,
        purged: true,
        realizations_removed: realizations,
    }))
}

/// `GET /v1/workers`: the workers seen, most recent first.
pub async fn workers(State(state): State<AppState>) -> Result<Json<Workers>, ApiError> {
    let now = crate::store::now_ms();
    let workers: Vec<WorkerView> = state
        .service
        .jobs()
        .workers()
        .await?
        .into_iter()
        .map(|w| WorkerView {
            build: w.build,
            first_seen_ms: w.first_seen,
            host: w.host,
            id: w.id,
            last_seen_ms: w.last_seen,
            numerics: w.numerics,
            seconds_since_seen: (now - w.last_seen) as f64 / 1000.0,
            threads: w.threads,
        })
        .collect();
    let refused: Vec<RefusedWorkerView> = state
        .service
        .jobs()
        .refused_workers()
        .into_iter()
        .map(|w| RefusedWorkerView {
            protocol: match w.reason {
                RefusalReason::Protocol(p) => Some(p),
                _ => None,
            },
            reason: w.reason.name(),
            build: w.build,
            first_refused_ms: w.first_refused,
            host: w.host,
            id: w.id,
            last_refused_ms: w.last_refused,
            numerics: w.numerics,
            refusals: w.refusals,
            seconds_since_refused: (now - w.last_refused) as f64 / 1000.0,
        })
        .collect();
    let admitted = state.service.numerics();
    Ok(Json(Workers {
        build: crate::build(),
        numerics: NumericsView {
            accepted: admitted.accepted.clone(),
            coordinator: admitted.own.clone(),
        },
        refused,
        workers,
    }))
}

/// The body of `PATCH /v1/jobs/{id}`: what may change of a job — its priority (while
/// active), or what it grows by (once done).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JobPatch {
    #[serde(default)]
    priority: Option<i64>,
    #[serde(default)]
    sampling: Option<SamplingPatch>,
    #[serde(default)]
    deltas: Option<Vec<f64>>,
}

/// The `sampling` of a growth: its realizations per δ at most.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SamplingPatch {
    max_realizations: usize,
}

/// `PATCH /v1/jobs/{id}`, by the job's owner only (403 for another user):
/// `{"priority": N}`, the job's weight in the fair share while it is active (409 after);
/// `{"sampling": {"max_realizations": N}, "deltas": [...]}` (either or both), a done job
/// grown, run again for the new work only and analysed again (docs/api.md, "Jobs that
/// grow"; 409 before it is done).
pub async fn patch(
    State(state): State<AppState>,
    Extension(user): Extension<User>,
    Path(id): Path<String>,
    body: Bytes,
) -> Result<Json<Patched>, ApiError> {
    let patch: JobPatch = shared::job::parse_json(std::str::from_utf8(&body).map_err(|e| {
        ApiError::bad_request(format!("body: the body is not UTF-8: {e}"))
            .with_detail(json!({"field": "body"}))
    })?)
    .map_err(|e| ApiError::bad_request(e.to_string()).with_detail(json!({"field": e.field})))?;
    let growth = Growth {
        max_realizations: patch.sampling.map(|s| s.max_realizations),
        deltas: patch.deltas,
    };
    let grows = growth.max_realizations.is_some() || growth.deltas.is_some();
    let mut answer = Patched {
        grown: None,
        id: id.clone(),
        previous_priority: None,
        priority: None,
        state: None,
    };
    match (patch.priority, grows) {
        (None, false) => {
            return Err(ApiError::bad_request(
                "body: nothing to change (priority, sampling.max_realizations or deltas)",
            )
            .with_detail(json!({"field": "body"})));
        }
        (Some(_), true) => {
            return Err(ApiError::bad_request(
                "body: a priority applies to an active job and a growth to a done one: send them apart",
            )
            .with_detail(json!({"field": "priority"})));
        }
        (Some(priority), false) => {
            let range = shared::job::limits::PRIORITIES;
            if !range.contains(&priority) {
                return Err(ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    format!(
                        "priority: must be a whole number from {} to {}, got {priority}",
                        range.start(),
                        range.end(),
                    ),
                )
                .with_detail(json!({"field": "priority"})));
            }
            let (service, job, by) = (state.service.clone(), id.clone(), user.clone());
            let previous =
                detached(async move { service.jobs().set_priority(&job, &by, priority).await })
                    .await?;
            answer.priority = Some(priority);
            answer.previous_priority = Some(previous);
        }
        (None, true) => {
            let (service, job, by) = (state.service.clone(), id.clone(), user.clone());
            let grown =
                detached(async move { service.jobs().grow(&job, &by, &growth).await }).await?;
            answer.state = Some(grown.state.as_str());
            answer.grown = Some(GrownView {
                batches: grown.batches,
                deltas: grown.deltas,
                max_realizations: grown.max_realizations,
            });
        }
    }
    Ok(Json(answer))
}

/// `GET /v1/queue`: per owner, its active jobs, the realizations claimed for it per
/// second over the last minute and its share of them.
pub async fn queue(State(state): State<AppState>) -> Result<Json<QueueAnswer>, ApiError> {
    let (owners, total) = state.service.jobs().queue().await?;
    let window = crate::store::share::SHARE_WINDOW_MS as f64 / 1000.0;
    let owners: Vec<OwnerView> = owners
        .iter()
        .map(|o| OwnerView {
            active_jobs: o.active_jobs,
            owner: o.owner.clone(),
            realizations_per_second: o.claimed_last_minute as f64 / window,
            share: (total > 0).then(|| o.claimed_last_minute as f64 / total as f64),
        })
        .collect();
    Ok(Json(QueueAnswer {
        max_share_per_owner: state.service.max_share_per_owner(),
        owners,
        realizations_per_second: total as f64 / window,
        window_seconds: window,
    }))
}
