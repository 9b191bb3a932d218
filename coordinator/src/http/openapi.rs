//! `GET /v1/openapi.json`: the OpenAPI 3.1 document of every route (docs/api.md, "The
//! OpenAPI document"), so that a client can validate a job spec before it submits and
//! generate code for the answers.
//!
//! Why it is built here and not written by hand: the schemas are derived (schemars, JSON
//! Schema 2020-12, the dialect of OpenAPI 3.1) from the very types that read the requests
//! and write the answers — the job spec of `shared::job` with its defaults and limits,
//! the answers of [`super::answers`], the result, the worker protocol of
//! `shared::protocol` — so the document follows the code. The paths, their statuses and
//! their media types are listed below, one entry per route of [`super::routes`]; the test
//! `coordinator/tests/service/openapi.rs` fails when a route of the router is missing
//! here, or a path here is not served. The document is made once per process and served
//! as the same bytes on every call (serde_json's maps are sorted).

use std::sync::OnceLock;

use axum::http::header;
use axum::response::{IntoResponse, Response};
use schemars::generate::SchemaSettings;
use schemars::{JsonSchema, SchemaGenerator};
use serde_json::{Map, Value, json};

use super::answers;
use crate::scheduler::DryRun;
use shared::identification::IdentificationResult;
use shared::job::{AnalysisSpec, JobSpec};
use shared::protocol::{
    ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest, ReleaseResponse,
    UploadRequest, UploadResponse,
};

/// `GET /v1/openapi.json`: open, like `/healthz` (it tells nothing a token guards).
pub async fn serve() -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        document().as_str(),
    )
        .into_response()
}

/// The document's text, made once.
pub fn document() -> &'static String {
    static DOCUMENT: OnceLock<String> = OnceLock::new();
    DOCUMENT.get_or_init(|| build().to_string())
}

/// Who may call an operation.
#[derive(Clone, Copy, PartialEq)]
enum Access {
    /// The client token (`/v1/jobs…`, `/v1/workers`, `/v1/whoami`, `/v1/queue`).
    Client,
    /// The worker token (`/v1/work…`).
    Worker,
    /// Anyone (`/healthz`, `/readyz`, `/metrics`, the pages, this document).
    Open,
}

/// What an operation takes and answers; the document's entry is made from it.
struct Operation {
    method: &'static str,
    path: &'static str,
    summary: &'static str,
    access: Access,
    /// Its query parameters: name, schema, description.
    query: Vec<(&'static str, Value, &'static str)>,
    /// The JSON schema of its body, if it takes one.
    body: Option<Value>,
    /// Its answers: status, media type and schema (None: no schema, e.g. a file).
    answers: Vec<(u16, &'static str, Option<Value>)>,
    /// The refusals besides those of its access and path, each with the error body.
    refusals: &'static [u16],
}

/// The refusals every operation of a kind may answer (docs/api.md, "Endpoints"): the
/// `Host` check (421), the timeout (408), an internal error (500), and for the token
/// routes no token or an unknown one (401), the other kind's (403), too many failures
/// (429).
fn common_refusals(access: Access) -> &'static [u16] {
    match access {
        Access::Client | Access::Worker => &[401, 403, 408, 421, 429, 500],
        Access::Open => &[408, 421, 500],
    }
}

fn build() -> Value {
    let settings = SchemaSettings::draft2020_12().with(|s| {
        s.definitions_path = "/components/schemas".into();
        s.meta_schema = None;
    });
    let mut generator = SchemaGenerator::new(settings);
    let operations = operations(&mut generator);
    let error = schema::<answers::ErrorBody>(&mut generator);
    let mut paths = Map::new();
    for op in &operations {
        let mut responses = Map::new();
        for (status, media, schema) in &op.answers {
            let content = match schema {
                Some(s) => json!({ *media: {"schema": s} }),
                None => json!({ *media: {} }),
            };
            responses.insert(
                status.to_string(),
                json!({"description": status_text(*status), "content": content}),
            );
        }
        let mut refusals: Vec<u16> = common_refusals(op.access).to_vec();
        refusals.extend_from_slice(op.refusals);
        // A path's `{…}`, a query or a body can be malformed.
        if op.path.contains('{') || !op.query.is_empty() || op.body.is_some() {
            refusals.push(400);
        }
        refusals.sort_unstable();
        refusals.dedup();
        for status in refusals {
            let mut answer = json!({
                "description": status_text(status),
                "content": {"application/json": {"schema": error}},
            });
            if matches!(status, 429 | 503) {
                answer["headers"] = json!({"Retry-After": {
                    "description": "seconds to wait before asking again",
                    "schema": {"type": "integer"},
                }});
            }
            responses.insert(status.to_string(), answer);
        }
        let mut parameters: Vec<Value> = path_parameters(op.path, op.access);
        parameters.extend(op.query.iter().map(|(name, schema, description)| {
            json!({"name": name, "in": "query", "required": false, "schema": schema,
                   "description": description})
        }));
        let mut entry = json!({
            "operationId": operation_id(op.method, op.path),
            "summary": op.summary,
            "responses": responses,
            "security": match op.access {
                Access::Client => json!([{"client_token": []}]),
                Access::Worker => json!([{"worker_token": []}]),
                Access::Open => json!([]),
            },
        });
        if !parameters.is_empty() {
            entry["parameters"] = Value::Array(parameters);
        }
        if let Some(body) = &op.body {
            entry["requestBody"] = json!({
                "required": true,
                "content": {"application/json": {"schema": body}},
            });
        }
        let item = paths
            .entry(op.path.to_string())
            .or_insert_with(|| json!({}));
        item[op.method] = entry;
    }
    let schemas = generator.take_definitions(true);
    json!({
        "openapi": "3.1.0",
        "jsonSchemaDialect": "https://json-schema.org/draft/2020-12/schema",
        "info": {
            "title": "drillid coordinator",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "The client API and the worker protocol of docs/api.md. Every refusal is {\"error\", \"detail\"}; detail.field names the part of the request at fault.",
        },
        "paths": paths,
        "components": {
            "schemas": schemas,
            "securitySchemes": {
                "client_token": {"type": "http", "scheme": "bearer",
                                 "description": "a client token (--client-token, --client-tokens)"},
                "worker_token": {"type": "http", "scheme": "bearer",
                                 "description": "the worker token (--worker-token, --worker-token-file)"},
            },
        },
    })
}

/// The reference to `T`'s schema (its definition goes into `components.schemas`).
fn schema<T: JsonSchema>(generator: &mut SchemaGenerator) -> Value {
    generator.subschema_for::<T>().to_value()
}

/// The parameters of a path's `{…}`: a job id, a batch id (worker protocol), an
/// analysis number, a figure's file or an asset's name (docs/api.md).
fn path_parameters(path: &str, access: Access) -> Vec<Value> {
    let job_id = json!({"type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$"});
    path.split('/')
        .filter_map(|part| part.strip_prefix('{')?.strip_suffix('}'))
        .map(|name| {
            let (schema, description) = match (name, access) {
                ("id", Access::Worker) => (
                    json!({"type": "string", "pattern": "^[0-9]{1,18}$"}),
                    "a batch id: a decimal integer >= 1",
                ),
                ("id", _) => (
                    job_id.clone(),
                    "a job id: 1 to 64 letters, digits, '-' or '_'",
                ),
                ("number", _) => (
                    json!({"type": "string", "pattern": "^[0-9]{1,9}$"}),
                    "an analysis number: 0 (the job's own), 1, 2, …",
                ),
                ("file", _) => (json!({"type": "string"}), "NAME.svg, a figure of the list"),
                _ => (
                    json!({"type": "string"}),
                    "an asset: app.js, app.css, favicon.svg",
                ),
            };
            json!({"name": name, "in": "path", "required": true, "schema": schema,
                   "description": description})
        })
        .collect()
}

/// `GET /v1/jobs/{id}/result` → `get_v1_jobs_id_result`.
fn operation_id(method: &str, path: &str) -> String {
    let mut id = method.to_string();
    for part in path.split('/').filter(|p| !p.is_empty()) {
        id.push('_');
        id.extend(
            part.chars()
                .filter(|c| !matches!(c, '{' | '}'))
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }),
        );
    }
    if path == "/" {
        id.push_str("_index");
    }
    id
}

fn status_text(status: u16) -> &'static str {
    axum::http::StatusCode::from_u16(status)
        .ok()
        .and_then(|s| s.canonical_reason())
        .unwrap_or("answer")
}

fn boolean_flag() -> Value {
    json!({"type": "string", "enum": ["true", "false"]})
}

/// Every route of [`super::routes`], with what it takes and answers (docs/api.md).
fn operations(g: &mut SchemaGenerator) -> Vec<Operation> {
    let json_body = "application/json";
    let job_states: Vec<&str> = crate::store::JobState::ALL
        .iter()
        .map(|s| s.as_str())
        .collect();
    let result = schema::<IdentificationResult>(g);
    let figure_list = schema::<answers::FigureList>(g);
    let analysis = schema::<answers::AnalysisView>(g);
    let reanalysis = json!({
        "type": "object",
        "properties": {"analysis": schema::<AnalysisSpec>(g)},
        "required": ["analysis"],
        "additionalProperties": false,
        "description": "a JSON merge patch (RFC 7386) of the job's analysis block: the fields given replace the job's, null returns one to its default",
    });
    let patch = json!({
        "type": "object",
        "properties": {
            "priority": {"type": "integer", "minimum": shared::job::limits::PRIORITIES.start(),
                         "maximum": shared::job::limits::PRIORITIES.end()},
            "sampling": {"type": "object", "properties": {"max_realizations": {"type": "integer", "minimum": 0}},
                         "required": ["max_realizations"], "additionalProperties": false},
            "deltas": {"type": "array", "items": {"type": "number"}},
        },
        "additionalProperties": false,
        "description": "{\"priority\": N} for an active job, or a growth ({\"sampling\": {\"max_realizations\": N}} and/or {\"deltas\": [...]}) for a done one",
    });
    let op = |method, path, summary, access, answers: Vec<(u16, &'static str, Option<Value>)>| {
        Operation {
            method,
            path,
            summary,
            access,
            query: Vec::new(),
            body: None,
            answers,
            refusals: &[],
        }
    };
    use Access::{Client, Open, Worker};
    let text = "text/plain; charset=utf-8";
    let html = "text/html; charset=utf-8";
    vec![
        Operation {
            query: vec![(
                "dry_run",
                boolean_flag(),
                "true: check and plan the job, store nothing, answer what it would do",
            )],
            body: Some(schema::<JobSpec>(g)),
            refusals: &[413, 415, 422, 503],
            ..op(
                "post",
                "/v1/jobs",
                "submit a job",
                Client,
                vec![
                    (200, json_body, Some(schema::<DryRun>(g))),
                    (201, json_body, Some(schema::<answers::Submitted>(g))),
                ],
            )
        },
        Operation {
            query: vec![
                (
                    "limit",
                    json!({"type": "integer", "minimum": 1, "maximum": super::client_api::MAX_PAGE}),
                    "jobs per page (100)",
                ),
                (
                    "after",
                    json!({"type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$"}),
                    "the next_after of the previous page",
                ),
                (
                    "order",
                    json!({"type": "string", "enum": ["oldest", "newest"]}),
                    "oldest (the default) or newest first",
                ),
                (
                    "owner",
                    json!({"type": "string", "minLength": 1, "maxLength": 200}),
                    "only this user's jobs",
                ),
                (
                    "state",
                    json!({"type": "string", "enum": job_states}),
                    "only the jobs in this state",
                ),
                (
                    "name",
                    json!({"type": "string", "minLength": 1, "maxLength": 200}),
                    "only the jobs whose name contains it",
                ),
            ],
            refusals: &[400],
            ..op(
                "get",
                "/v1/jobs",
                "list jobs",
                Client,
                vec![(200, json_body, Some(schema::<answers::JobList>(g)))],
            )
        },
        Operation {
            refusals: &[404],
            ..op(
                "get",
                "/v1/jobs/{id}",
                "a job and where it stands",
                Client,
                vec![(200, json_body, Some(schema::<answers::JobView>(g)))],
            )
        },
        Operation {
            query: vec![
                ("purge", boolean_flag(), "true: remove a finished job"),
                (
                    "keep_results",
                    boolean_flag(),
                    "with purge: keep its result and figures",
                ),
            ],
            refusals: &[404, 409, 503],
            ..op(
                "delete",
                "/v1/jobs/{id}",
                "cancel, or purge a finished job",
                Client,
                vec![(
                    200,
                    json_body,
                    Some(
                        json!({"anyOf": [schema::<answers::Cancelled>(g), schema::<answers::Purged>(g)]}),
                    ),
                )],
            )
        },
        Operation {
            body: Some(patch),
            refusals: &[404, 409, 413, 415, 422, 503],
            ..op(
                "patch",
                "/v1/jobs/{id}",
                "change a job's priority, or grow a done job",
                Client,
                vec![(200, json_body, Some(schema::<answers::Patched>(g)))],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/result",
                "the whole result",
                Client,
                vec![(200, json_body, Some(result.clone()))],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/result.csv",
                "the result as one table",
                Client,
                vec![(200, "text/csv", None)],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/spectra.npz",
                "the stored realizations as NumPy arrays",
                Client,
                vec![(200, "application/zip", None)],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/figures",
                "the figures of a done job",
                Client,
                vec![(200, json_body, Some(figure_list.clone()))],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/figures/{file}",
                "one figure",
                Client,
                vec![(200, "image/svg+xml", None)],
            )
        },
        Operation {
            body: Some(reanalysis),
            refusals: &[404, 409, 413, 415, 422, 503],
            ..op(
                "post",
                "/v1/jobs/{id}/analyses",
                "analyse a done job again",
                Client,
                vec![(202, json_body, Some(analysis.clone()))],
            )
        },
        Operation {
            refusals: &[404],
            ..op(
                "get",
                "/v1/jobs/{id}/analyses",
                "every analysis of a job",
                Client,
                vec![(200, json_body, Some(schema::<answers::AnalysisList>(g)))],
            )
        },
        Operation {
            refusals: &[404],
            ..op(
                "get",
                "/v1/jobs/{id}/analyses/{number}",
                "one analysis",
                Client,
                vec![(200, json_body, Some(analysis))],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/analyses/{number}/result",
                "an analysis' result",
                Client,
                vec![(200, json_body, Some(result))],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/analyses/{number}/figures",
                "an analysis' figures",
                Client,
                vec![(200, json_body, Some(figure_list))],
            )
        },
        Operation {
            refusals: &[404, 409],
            ..op(
                "get",
                "/v1/jobs/{id}/analyses/{number}/figures/{file}",
                "one figure of an analysis",
                Client,
                vec![(200, "image/svg+xml", None)],
            )
        },
        op(
            "get",
            "/v1/workers",
            "the workers seen and refused",
            Client,
            vec![(200, json_body, Some(schema::<answers::Workers>(g)))],
        ),
        op(
            "get",
            "/v1/whoami",
            "the user of the token",
            Client,
            vec![(200, json_body, Some(schema::<answers::WhoAmI>(g)))],
        ),
        op(
            "get",
            "/v1/queue",
            "how the cluster is shared",
            Client,
            vec![(200, json_body, Some(schema::<answers::QueueAnswer>(g)))],
        ),
        Operation {
            body: Some(schema::<ClaimRequest>(g)),
            refusals: &[400, 409, 413, 415, 422, 503],
            ..op(
                "post",
                "/v1/work/claim",
                "claim a batch",
                Worker,
                vec![(200, json_body, Some(schema::<ClaimResponse>(g)))],
            )
        },
        Operation {
            body: Some(schema::<LeaseRequest>(g)),
            refusals: &[404, 409, 413, 415, 422, 503],
            ..op(
                "post",
                "/v1/work/batches/{id}/heartbeat",
                "extend the lease",
                Worker,
                vec![(200, json_body, Some(schema::<HeartbeatResponse>(g)))],
            )
        },
        Operation {
            body: Some(schema::<UploadRequest>(g)),
            refusals: &[404, 409, 413, 415, 422, 503],
            ..op(
                "post",
                "/v1/work/batches/{id}/result",
                "upload the outputs",
                Worker,
                vec![(200, json_body, Some(schema::<UploadResponse>(g)))],
            )
        },
        Operation {
            body: Some(schema::<LeaseRequest>(g)),
            refusals: &[404, 409, 413, 415, 422, 503],
            ..op(
                "post",
                "/v1/work/batches/{id}/release",
                "hand the batch back unstarted",
                Worker,
                vec![(200, json_body, Some(schema::<ReleaseResponse>(g)))],
            )
        },
        Operation {
            body: Some(schema::<FailRequest>(g)),
            refusals: &[404, 409, 413, 415, 422, 503],
            ..op(
                "post",
                "/v1/work/batches/{id}/fail",
                "report a simulation error",
                Worker,
                vec![(200, json_body, Some(schema::<ReleaseResponse>(g)))],
            )
        },
        op("get", "/", "the jobs page", Open, vec![(200, html, None)]),
        op(
            "get",
            "/jobs/{id}",
            "a job's page",
            Open,
            vec![(200, html, None)],
        ),
        Operation {
            refusals: &[404],
            ..op(
                "get",
                "/assets/{name}",
                "the pages' script, style and icon",
                Open,
                vec![(200, "*/*", None)],
            )
        },
        op("get", "/healthz", "liveness", Open, vec![(200, text, None)]),
        Operation {
            refusals: &[503],
            ..op(
                "get",
                "/readyz",
                "readiness: the database answers",
                Open,
                vec![(200, text, None)],
            )
        },
        op(
            "get",
            "/metrics",
            "Prometheus metrics",
            Open,
            vec![(200, "text/plain; version=0.0.4", None)],
        ),
        op(
            "get",
            "/v1/openapi.json",
            "this document",
            Open,
            vec![(200, json_body, Some(json!({"type": "object"})))],
        ),
    ]
}
