//! What the router tests share: a service over a real temporary SQLite file, requests
//! through `tower::ServiceExt::oneshot`, and a snapshot of every table's rows.

#![allow(dead_code)]

use std::path::PathBuf;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use serde_json::Value;
use sqlx::Row;
use tower::ServiceExt;

use coordinator::store::Store;
use coordinator::{AppState, Settings, app};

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

/// Send one request; the answer's status and body (JSON, or the text as a JSON string).
pub async fn send(state: &AppState, req: Request<Body>) -> (StatusCode, Value) {
    let response = app(state.clone()).oneshot(req).await.unwrap();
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
    let req = req.body(body.map_or(Body::empty(), Body::from)).unwrap();
    send(state, req).await
}

/// Every row of every table, as text, table by table: equal snapshots mean the
/// database did not change.
pub async fn snapshot(db: &std::path::Path) -> Vec<(String, Vec<String>)> {
    use sqlx::ConnectOptions;
    let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(db)
        .read_only(true)
        .connect()
        .await
        .unwrap();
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
