//! What the router tests share: a service over a real temporary SQLite file, requests
//! through `tower::ServiceExt::oneshot`, and a snapshot of every table's rows.

use std::path::PathBuf;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use serde_json::Value;
use sqlx::Row;
use tower::ServiceExt;

use coordinator::protocol::{TaskOutput, UploadRequest, WireOutput};
use coordinator::store::Store;
use coordinator::{AppState, Settings, app};
use serde_json::json;
use shared::identification::Task;
use shared::job::JobSpec;

/// A job that runs in seconds: one δ, Δt = 1 ms, 40 s simulated, 8 frequencies.
pub const TINY: &str = r#"{"name": "tiny",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
  "deltas": [0.05],
  "experiment": {"spectrum": {"values": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]}},
  "sampling": {"batch_size": 2, "min_realizations": 2, "max_realizations": 4, "window": 1, "tol": 0.5},
  "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8}}"#;

pub struct Fixture {
    pub state: AppState,
    pub db: PathBuf,
    _dir: TempDir,
}

pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        let dir =
            std::env::temp_dir().join(format!("drillid-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub async fn fixture(settings: Settings) -> Fixture {
    let dir = TempDir::new("app");
    let db = dir.0.join("db.sqlite");
    let store = Store::open(&db).await.unwrap();
    let state = AppState::start(store, settings).await.unwrap();
    Fixture {
        state,
        db,
        _dir: dir,
    }
}

/// Send one request to the router (no socket); the whole response.
pub async fn respond(state: &AppState, req: Request<Body>) -> axum::response::Response {
    app(state.clone()).oneshot(req).await.unwrap()
}

/// Send one request; the answer's status and body (JSON, or the text as a JSON string).
pub async fn send(state: &AppState, req: Request<Body>) -> (StatusCode, Value) {
    let response = respond(state, req).await;
    let status = response.status();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    let value = serde_json::from_slice(&bytes)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&bytes).into_owned()));
    (status, value)
}

pub async fn call(
    state: &AppState,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<String>,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(path);
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    // As every client must (curl -H 'Content-Type: application/json' -d …).
    if body.is_some() {
        req = req.header("content-type", "application/json");
    }
    let req = req.body(body.map_or(Body::empty(), Body::from)).unwrap();
    send(state, req).await
}

/// A read-only connection to the database at `db`, beside the service's own.
pub async fn read_only(db: &std::path::Path) -> sqlx::SqliteConnection {
    use sqlx::ConnectOptions;
    sqlx::sqlite::SqliteConnectOptions::new()
        .filename(db)
        .read_only(true)
        .connect()
        .await
        .unwrap()
}

/// Every row of every table, as text, table by table: equal snapshots mean the
/// database did not change.
pub async fn snapshot(db: &std::path::Path) -> Vec<(String, Vec<String>)> {
    let mut conn = read_only(db).await;
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'
         AND name NOT LIKE '_sqlx%' ORDER BY name",
    )
    .fetch_all(&mut conn)
    .await
    .unwrap();
    let mut out = Vec::new();
    for t in tables {
        // Every column as text (blobs as hex literals), rows sorted.
        let columns: Vec<String> = sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT name FROM pragma_table_info('{t}')"
        )))
        .fetch_all(&mut conn)
        .await
        .unwrap()
        .iter()
        .map(|r| r.get::<String, _>(0))
        .collect();
        let expr = columns
            .iter()
            .map(|c| format!("quote(\"{c}\")"))
            .collect::<Vec<_>>()
            .join(" || '|' || ");
        let mut rows: Vec<String> =
            sqlx::query_scalar(sqlx::AssertSqlSafe(format!("SELECT {expr} FROM \"{t}\"")))
                .fetch_all(&mut conn)
                .await
                .unwrap();
        rows.sort();
        out.push((t, rows));
    }
    out
}

/// The rows of one table.
pub fn rows<'a>(snapshot: &'a [(String, Vec<String>)], table: &str) -> &'a [String] {
    snapshot
        .iter()
        .find(|(t, _)| t == table)
        .map(|(_, r)| r.as_slice())
        .unwrap_or_else(|| panic!("no table {table}"))
}

/// The store's in-memory tally (what `/metrics` and claims read) equals a fresh count of
/// the rows.
pub async fn assert_tally_matches_rows(state: &AppState) {
    let counted = state.store().count_rows().await.unwrap();
    assert_eq!(
        state.store().tally().snapshot(),
        counted,
        "the in-memory tally drifted from the rows"
    );
}

/// The claim of a worker named `worker` with this build's numerics.
pub fn claim_body(worker: &str) -> String {
    json!({"worker_id": worker, "host": "test", "build": "test", "threads": 1,
           "protocol": coordinator::protocol::PROTOCOL_VERSION,
           "numerics": shared::numerics::fingerprint()})
    .to_string()
}

/// The upload of `tasks` as the library computes them for [`TINY`].
pub fn upload_body(worker: &str, attempt: i64, tasks: &[Task]) -> String {
    upload_body_of(TINY, worker, attempt, tasks)
}

/// Submit `spec` (JSON); the job's id.
pub async fn submit(s: &AppState, spec: &str) -> String {
    let (status, created) = call(s, "POST", "/v1/jobs", None, Some(spec.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    created["id"].as_str().unwrap().to_string()
}

/// Claim and upload every batch of the job `id` of `spec` as one worker would (the
/// only job in the queue), then wait for `done`.
pub async fn finish(s: &AppState, id: &str, spec: &str) {
    while let Some((batch, attempt, tasks)) = claim(s, "w").await {
        let (status, body) = upload(s, batch, upload_body_of(spec, "w", attempt, &tasks)).await;
        assert_eq!(status, StatusCode::OK, "{body}");
    }
    wait_for_state(s, id, "done").await;
}

/// `DELETE /v1/jobs/{id}?{query}` (a purge: `purge=true`, `purge=true&keep_results=true`).
pub async fn delete_job(s: &AppState, id: &str, query: &str) -> (StatusCode, Value) {
    call(s, "DELETE", &format!("/v1/jobs/{id}?{query}"), None, None).await
}

/// Wait until the job `id` is in `state` (30 s at most).
pub async fn wait_for_state(s: &AppState, id: &str, state: &str) {
    let mut last = Value::Null;
    for _ in 0..600 {
        let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
        if job["state"] == state {
            return;
        }
        last = job;
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    panic!("job {id} did not reach {state}: {last}");
}

/// The upload of `tasks` as the library computes them for the job `spec`.
pub fn upload_body_of(spec: &str, worker: &str, attempt: i64, tasks: &[Task]) -> String {
    let job = JobSpec::from_json(spec).unwrap().prepare().unwrap();
    let outputs = tasks
        .iter()
        .map(|&task| {
            let (output, record) = job.run(task).unwrap();
            TaskOutput {
                task,
                output: WireOutput::from_output(&output),
                record: (task == Task::Deterministic).then_some(record),
            }
        })
        .collect();
    serde_json::to_string(&UploadRequest {
        worker_id: worker.into(),
        attempt,
        outputs,
    })
    .unwrap()
}

/// Claim one batch as `worker`: (id, attempt, tasks), None when the queue is empty.
pub async fn claim(s: &coordinator::AppState, worker: &str) -> Option<(i64, i64, Vec<Task>)> {
    let (status, c) = call(s, "POST", "/v1/work/claim", None, Some(claim_body(worker))).await;
    assert_eq!(status, StatusCode::OK, "{c}");
    let b = &c["batch"];
    if b.is_null() {
        return None;
    }
    Some((
        b["batch_id"].as_i64().unwrap(),
        b["attempt"].as_i64().unwrap(),
        serde_json::from_value(b["tasks"].clone()).unwrap(),
    ))
}

/// Upload `body` for `batch`.
pub async fn upload(s: &coordinator::AppState, batch: i64, body: String) -> (StatusCode, Value) {
    call(
        s,
        "POST",
        &format!("/v1/work/batches/{batch}/result"),
        None,
        Some(body),
    )
    .await
}

/// `GET path`: status, content type and the body's bytes.
pub async fn get_bytes(s: &coordinator::AppState, path: &str) -> (StatusCode, String, Vec<u8>) {
    let req = Request::builder().uri(path).body(Body::empty()).unwrap();
    let response = respond(s, req).await;
    let status = response.status();
    let content_type = response
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let body = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    (status, content_type, body.to_vec())
}

/// The result bytes the analysis gives now, from the job's stored rows (a fixed grid's
/// job: its analysis ends in a result, never in an adaptive stage).
pub async fn recomputed(s: &AppState, id: &str) -> String {
    let row = s.store().job_by_uid(id).await.unwrap().unwrap();
    let coordinator::service::Analysed::Result(again) =
        coordinator::analysis::compute(&s.service, row.id)
            .await
            .unwrap()
    else {
        panic!("a fixed grid's analysis asked for a stage");
    };
    again.result
}
