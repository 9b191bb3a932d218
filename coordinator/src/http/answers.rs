//! The JSON bodies the client API answers (docs/api.md), as types: the handlers fill
//! them, serde writes them, and `GET /v1/openapi.json` ([`super::openapi`]) derives their
//! schemas from the same types, so the document cannot drift from the answers.
//!
//! Why the fields are in alphabetical order: these answers were `serde_json::json!`
//! objects, whose keys serde_json sorts, and a client may compare bytes; a struct
//! writes its fields in declaration order, so the order below keeps every answer the same
//! bytes. A field that an answer carries only sometimes is skipped when absent (and
//! `default`, so the schema does not require it).

use schemars::{JsonSchema, Schema, SchemaGenerator, json_schema};
use serde::Serialize;
use serde_json::Value;

use crate::store::JobState;

/// The states of a job, as the API names them (from [`JobState::ALL`]).
pub fn job_state_schema(_: &mut SchemaGenerator) -> Schema {
    let names: Vec<&str> = JobState::ALL.iter().map(|s| s.as_str()).collect();
    json_schema!({"type": "string", "enum": names})
}

/// Every refusal: `{"error", "detail"}` (docs/api.md, "Endpoints").
#[derive(Serialize, JsonSchema)]
pub struct ErrorBody {
    /// `field` (the part of the request at fault), `reason`, and what else the refusal
    /// names; null for none.
    #[schemars(schema_with = "error_detail_schema")]
    pub detail: Value,
    /// The message, starting with the field at fault if there is one.
    pub error: String,
}

fn error_detail_schema(_: &mut SchemaGenerator) -> Schema {
    json_schema!({
        "type": ["object", "null"],
        "properties": {
            "field": {"type": "string", "description": "the part of the request at fault: `id`, a query parameter, `body`, or the JSON path of a field (`sampling.batch_size`, `deltas[3]`)"},
            "reason": {"type": "string"},
            "request_id": {"type": "string"},
            "limit_bytes": {"type": "integer"},
            "limit_ms": {"type": "integer"},
            "state": {"type": "string"},
        },
    })
}

/// `201` of `POST /v1/jobs`.
#[derive(Serialize, JsonSchema)]
pub struct Submitted {
    /// The job's id.
    pub id: String,
    /// `/v1/jobs/{id}`.
    pub status_url: String,
}

/// A job's `queue` standing (docs/api.md, "Fair shares").
#[derive(Serialize, JsonSchema)]
pub struct QueueView {
    /// `remaining` or `remaining_at_most`, the larger, over the rate, s.
    pub eta_seconds: Option<f64>,
    /// Its rank among the queued and running jobs, from 1.
    pub position: Option<i64>,
    /// Its realizations claimed per second over the last minute.
    pub realizations_per_second: Option<f64>,
    /// Realizations in its open batches.
    pub remaining: i64,
    /// What is left without replacements.
    pub remaining_at_most: i64,
    /// Its fraction of the realizations claimed over the last minute.
    pub share: Option<f64>,
}

/// One job of `GET /v1/jobs`.
#[derive(Serialize, JsonSchema)]
pub struct JobListEntry {
    /// When it was submitted (UTC, `YYYY-MM-DD HH:MM:SS`).
    pub created_at: String,
    /// Its id.
    pub id: String,
    /// Its name.
    pub name: String,
    /// The user who submitted it.
    pub owner: String,
    /// Its weight in the fair share (null once it is past running).
    pub priority: Option<i64>,
    /// Where it stands (null once it is past running).
    pub queue: Option<QueueView>,
    /// Its state.
    #[schemars(schema_with = "job_state_schema")]
    pub state: &'static str,
}

/// `GET /v1/jobs`.
#[derive(Serialize, JsonSchema)]
pub struct JobList {
    /// A page of jobs.
    pub jobs: Vec<JobListEntry>,
    /// The page's size.
    pub limit: usize,
    /// The `after` of the next page; null on the last.
    pub next_after: Option<String>,
}

/// One reason a queued job waits (docs/api.md, "Why a job waits"): `reason` and
/// `detail`, and the numbers of that reason.
#[derive(Serialize, JsonSchema)]
pub struct WaitingEntry {
    /// The fingerprints of the active workers (`no_admitted_worker`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub active_numerics: Option<Vec<String>>,
    /// The fingerprints the coordinator admits (`no_admitted_worker`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub admitted: Option<Vec<String>>,
    /// A sentence for a person.
    pub detail: String,
    /// How many jobs come first (`jobs_ahead`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jobs_ahead: Option<i64>,
    /// `--max-share-per-owner` (`owner_share_cap`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_share_per_owner: Option<f64>,
    /// The job's pin (`no_admitted_worker`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numerics: Option<String>,
    /// The owner over the cap (`owner_share_cap`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub owner: Option<String>,
    /// Which reason.
    #[schemars(extend("enum" = ["no_admitted_worker", "no_active_worker", "owner_share_cap", "jobs_ahead"]))]
    pub reason: &'static str,
    /// The owner's share of the last minute (`owner_share_cap`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub share: Option<f64>,
    /// `--worker-death-timeout-seconds` (`no_active_worker`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_seconds: Option<f64>,
}

/// One δ of the job view.
#[derive(Serialize, JsonSchema)]
pub struct DeltaView {
    /// conv(prefix), over the finished realizations.
    pub conv: Option<f64>,
    /// Whether the prefix rule has converged.
    pub converged: bool,
    /// The candidate δ.
    pub delta: f64,
    /// Why the δ could not be sampled.
    pub error: Option<String>,
    /// Whether it could not be sampled.
    pub failed: bool,
    /// Stored realizations the solver could not finish.
    pub failed_realizations: i64,
    /// L(δ), once done.
    pub log_likelihood: Option<f64>,
    /// N_red, once done.
    pub n_red: Option<i64>,
    /// The realizations it converged with.
    pub n_s: Option<i64>,
    /// Realizations with batches.
    pub planned: i64,
    /// Realizations stored.
    pub realizations: i64,
    /// Stored realizations with ω_bit ≤ 0 in the window.
    pub stick: i64,
}

/// The job view's `progress`.
#[derive(Serialize, JsonSchema)]
pub struct ProgressView {
    /// Every realization stored in the job's streams.
    pub realizations_done: i64,
    /// The realizations of its batches not cancelled.
    pub realizations_planned: i64,
    /// Realizations already stored when it was submitted.
    pub reused: i64,
}

/// `GET /v1/jobs/{id}`.
#[derive(Serialize, JsonSchema)]
pub struct JobView {
    /// When it was submitted.
    pub created_at: String,
    /// Per δ.
    pub deltas: Vec<DeltaView>,
    /// Why it failed.
    pub error: Option<String>,
    /// Its id.
    pub id: String,
    /// Its name.
    pub name: String,
    /// The user who submitted it.
    pub owner: String,
    /// Its weight in the fair share (null once past running).
    pub priority: Option<i64>,
    /// What is stored and planned.
    pub progress: ProgressView,
    /// Where it stands (null once past running).
    pub queue: Option<QueueView>,
    /// `"purged"` once its realizations were purged (`keep_results`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("enum" = ["purged"]))]
    pub realizations: Option<&'static str>,
    /// The result's summary once done, else null.
    #[schemars(with = "Option<crate::service::ResultSummary<'static>>")]
    pub result: Value,
    /// Its state.
    #[schemars(schema_with = "job_state_schema")]
    pub state: &'static str,
    /// When it last changed.
    pub updated_at: String,
    /// Why it waits, while queued or running with batches nobody holds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waiting: Option<Vec<WaitingEntry>>,
}

/// `GET /v1/whoami`.
#[derive(Serialize, JsonSchema)]
pub struct WhoAmI {
    /// The user of the token.
    pub user: String,
}

/// `DELETE /v1/jobs/{id}`: cancelled.
#[derive(Serialize, JsonSchema)]
pub struct Cancelled {
    /// The job.
    pub id: String,
    /// `cancelled`.
    #[schemars(extend("enum" = ["cancelled"]))]
    pub state: &'static str,
}

/// `DELETE /v1/jobs/{id}?purge=true`.
#[derive(Serialize, JsonSchema)]
pub struct Purged {
    /// The job.
    pub id: String,
    /// Whether its result was kept (`keep_results`).
    pub kept_result: bool,
    /// `true`.
    pub purged: bool,
    /// Realization rows deleted.
    pub realizations_removed: u64,
}

/// A worker seen, in `GET /v1/workers`.
#[derive(Serialize, JsonSchema)]
pub struct WorkerView {
    /// Its build.
    pub build: String,
    /// Unix ms of its first request.
    pub first_seen_ms: i64,
    /// Its host.
    pub host: String,
    /// Its id.
    pub id: String,
    /// Unix ms of its last request.
    pub last_seen_ms: i64,
    /// Its numerics fingerprint.
    pub numerics: String,
    /// Seconds since its last request.
    pub seconds_since_seen: f64,
    /// Realizations it runs at once.
    pub threads: i64,
}

/// A worker whose claims were refused, in `GET /v1/workers`.
#[derive(Serialize, JsonSchema)]
pub struct RefusedWorkerView {
    /// Its build.
    pub build: String,
    /// Unix ms of its first refusal.
    pub first_refused_ms: i64,
    /// Its host.
    pub host: String,
    /// Its id.
    pub id: String,
    /// Unix ms of its last refusal.
    pub last_refused_ms: i64,
    /// Its numerics fingerprint.
    pub numerics: String,
    /// Its protocol version (`reason` = `protocol`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<u32>,
    /// The 409's `detail.reason`.
    #[schemars(extend("enum" = ["numerics", "protocol"]))]
    pub reason: &'static str,
    /// How many of its claims were refused.
    pub refusals: u64,
    /// Seconds since its last refusal.
    pub seconds_since_refused: f64,
}

/// The fingerprints a coordinator admits.
#[derive(Serialize, JsonSchema)]
pub struct NumericsView {
    /// `--accept-numerics`, if given.
    pub accepted: Option<String>,
    /// Its own.
    pub coordinator: String,
}

/// `GET /v1/workers`.
#[derive(Serialize, JsonSchema)]
pub struct Workers {
    /// The coordinator's build.
    pub build: String,
    /// The fingerprints it admits.
    pub numerics: NumericsView,
    /// The workers refused since the start, most recently refused first.
    pub refused: Vec<RefusedWorkerView>,
    /// The workers seen, most recent first.
    pub workers: Vec<WorkerView>,
}

/// What a growth planned (`PATCH /v1/jobs/{id}`).
#[derive(Serialize, JsonSchema)]
pub struct GrownView {
    /// Batches offered for the new work.
    pub batches: u64,
    /// The δ of the grown grid.
    pub deltas: usize,
    /// Its realizations per δ at most.
    pub max_realizations: usize,
}

/// `PATCH /v1/jobs/{id}`: a priority changed (`priority`, `previous_priority`) or a job
/// grown (`state`, `grown`).
#[derive(Serialize, JsonSchema)]
pub struct Patched {
    /// What the growth planned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grown: Option<GrownView>,
    /// The job.
    pub id: String,
    /// The priority before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub previous_priority: Option<i64>,
    /// The priority now.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub priority: Option<i64>,
    /// The grown job's state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(schema_with = "job_state_schema")]
    pub state: Option<&'static str>,
}

/// One owner of `GET /v1/queue`.
#[derive(Serialize, JsonSchema)]
pub struct OwnerView {
    /// Its queued and running jobs.
    pub active_jobs: i64,
    /// The user.
    pub owner: String,
    /// Its realizations claimed per second over the window.
    pub realizations_per_second: f64,
    /// Its share of them (null when nobody claimed).
    pub share: Option<f64>,
}

/// `GET /v1/queue`.
#[derive(Serialize, JsonSchema)]
pub struct QueueAnswer {
    /// `--max-share-per-owner`.
    pub max_share_per_owner: f64,
    /// Per owner.
    pub owners: Vec<OwnerView>,
    /// Realizations claimed per second over the window, all owners.
    pub realizations_per_second: f64,
    /// The window, s.
    pub window_seconds: f64,
}

/// An analysis of a job (docs/api.md, "Reanalysis").
#[derive(Serialize, JsonSchema)]
pub struct AnalysisView {
    /// Its analysis block.
    #[schemars(with = "shared::job::AnalysisSpec")]
    pub analysis: Value,
    /// When it was asked.
    pub created_at: String,
    /// Why it failed.
    pub error: Option<String>,
    /// Its figures.
    pub figures_url: String,
    /// 0 for the job's own, then 1, 2, …
    pub number: i64,
    /// The user who asked.
    pub requested_by: String,
    /// Its result's summary once done.
    #[schemars(with = "Option<crate::service::ResultSummary<'static>>")]
    pub result: Option<Value>,
    /// Its result.
    pub result_url: String,
    /// `analyzing`, `done` or `failed`.
    #[schemars(schema_with = "job_state_schema")]
    pub state: &'static str,
    /// `/v1/jobs/{id}/analyses/{number}`.
    pub status_url: String,
    /// When it last changed.
    pub updated_at: String,
}

/// `GET /v1/jobs/{id}/analyses`.
#[derive(Serialize, JsonSchema)]
pub struct AnalysisList {
    /// Number 0 first.
    pub analyses: Vec<AnalysisView>,
    /// The job.
    pub id: String,
}

/// One figure of `GET /v1/jobs/{id}/figures`.
#[derive(Serialize, JsonSchema)]
pub struct FigureEntry {
    /// Its name (the file is `NAME.svg`).
    pub name: String,
    /// Its title.
    pub title: String,
}

/// `GET /v1/jobs/{id}/figures`.
#[derive(Serialize, JsonSchema)]
pub struct FigureList {
    /// In the catalogue's order.
    pub figures: Vec<FigureEntry>,
}
