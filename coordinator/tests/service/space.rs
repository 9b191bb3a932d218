//! The database's space (docs/deploy.md, "The database"): after the analysis every
//! realization keeps its decimated ω_bit (a reanalysis may need any δ's), and the rows
//! still give the result again; a database that
//! cannot grow (SQLITE_FULL: a full disk, here `Store::limit_size`) answers uploads
//! with 503, stores nothing of them, and carries on once space is freed.

use crate::common;

use std::time::Duration;

use axum::http::StatusCode;
use common::{
    TINY, assert_tally_matches_rows, call, claim, claim_body, fixture, get_bytes, read_only,
    snapshot, upload, upload_body_of, wait_for_state,
};
use coordinator::Settings;
use serde_json::Value;
use shared::identification::Task;
use sqlx::ConnectOptions;

/// Two δ with the example job's stored sizes (docs/deploy.md, "The database"): 250
/// frequencies, and n_t = 10 000 samples, so 1 000 of ω_bit decimated; a short window
/// keeps it quick.
fn space_job() -> String {
    let ones = vec!["1.0"; 250].join(", ");
    format!(
        r#"{{"name": "space",
  "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001, "t_end": 12}}}},
  "deltas": [0.05, 0.1],
  "experiment": {{"spectrum": {{"values": [{ones}]}}}},
  "sampling": {{"batch_size": 5, "min_realizations": 10, "max_realizations": 10, "window": 1, "tol": 0.5}},
  "analysis": {{"t_window": [2.0, 12.0], "n_t": 10000, "n_freq": 250}}}}"#
    )
}

/// The pages of the realizations table and its indexes, in bytes (SQLite's dbstat).
async fn realization_bytes(db: &std::path::Path) -> i64 {
    sqlx::query_scalar(
        "SELECT sum(pgsize) FROM dbstat WHERE name = 'realizations' OR name IN
            (SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'realizations')",
    )
    .fetch_one(&mut read_only(db).await)
    .await
    .unwrap()
}

/// (δ index, decimated ω_bit bytes) of every sample realization.
async fn series(db: &std::path::Path) -> Vec<(i64, i64)> {
    sqlx::query_as(
        "SELECT delta_index, length(omega_decimated) FROM realizations WHERE kind = 'sample'
         ORDER BY delta_index, idx",
    )
    .fetch_all(&mut read_only(db).await)
    .await
    .unwrap()
}

#[tokio::test]
async fn every_series_stays_after_the_analysis_and_the_rows_still_give_the_result() {
    let spec = space_job();
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    // The analysis waits until the series are read "before" it.
    let held_analysis = s.service.hold_analyses().await;
    let id = common::submit(s, &spec).await;
    // The deterministic run first (its row holds the whole record, ~MB): the pages it
    // takes are the base the samples' pages are counted from.
    let mut claimed = Vec::new();
    while let Some(c) = claim(s, "w").await {
        claimed.push(c);
    }
    claimed.sort_by_key(|(_, _, tasks)| !tasks.contains(&Task::Deterministic));
    assert_eq!(claimed[0].2, [Task::Deterministic]);
    let mut accepted = Vec::new();
    let mut base = None;
    loop {
        for (batch, attempt, tasks) in claimed.drain(..) {
            let body = upload_body_of(&spec, "w", attempt, &tasks);
            let (status, answer) = upload(s, batch, body.clone()).await;
            assert_eq!(status, StatusCode::OK, "{answer}");
            if tasks == [Task::Deterministic] {
                base = Some(realization_bytes(&f.db).await);
            }
            accepted.push((batch, tasks, body));
        }
        match claim(s, "w").await {
            Some(c) => claimed.push(c),
            None => break,
        }
    }
    let base = base.unwrap();
    // Before the analysis: every realization holds its series.
    wait_for_state(s, &id, "analyzing").await;
    let stored = series(&f.db).await;
    assert_eq!(stored.len(), 20);
    assert!(
        stored.iter().all(|&(_, bytes)| bytes == 8_000),
        "{stored:?}"
    );
    let before = realization_bytes(&f.db).await - base;
    drop(held_analysis);

    wait_for_state(s, &id, "done").await;
    // After it: every series stays (a reanalysis or a growth may pick another δ_opt,
    // whose figures read them), so the rows take what they took before.
    s.store().reclaim().await.unwrap();
    assert_eq!(series(&f.db).await, stored);
    let after = realization_bytes(&f.db).await - base;
    let n = stored.len() as f64;
    eprintln!(
        "the 20 sample realizations' pages: {before} B before the analysis ({:.0} B per          realization), {after} B after ({:.0} B per realization); the deterministic run's          {base} B not counted",
        before as f64 / n,
        after as f64 / n
    );
    assert!(after >= before, "{after} B after, {before} B before");

    // The rows as they are now still give the stored result, byte for byte.
    let (status, _, result) = get_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    assert_eq!(status, StatusCode::OK);
    let again = common::recomputed(s, &id).await;
    assert!(
        again.as_bytes() == result.as_slice(),
        "the trimmed rows give another result"
    );

    // Done jobs of earlier versions kept δ_opt's series only: such rows are refused a
    // reanalysis (its figures would miss them), and a late duplicate of a trimmed
    // realization is still checked (its spectrum, bit for bit) and agrees.
    let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(&f.db)
        .connect()
        .await
        .unwrap();
    sqlx::query(
        "UPDATE realizations SET omega_decimated = x'' WHERE kind = 'sample' AND delta_index = 0",
    )
    .execute(&mut conn)
    .await
    .unwrap();
    drop(conn);
    let (status, answer) = call(
        s,
        "POST",
        &format!("/v1/jobs/{id}/analyses"),
        None,
        Some(r#"{"analysis": {"pca_eps": 0.001}}"#.into()),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "{answer}");
    assert_eq!(answer["detail"]["reason"], "not_stored", "{answer}");
    assert!(
        answer["error"].as_str().unwrap().contains("δ_opt only"),
        "{answer}"
    );
    let (batch, _, body) = accepted
        .iter()
        .find(|(_, tasks, _)| matches!(tasks[0], Task::Sample { delta_index: 0, .. }))
        .expect("a batch of δ #0");
    let (status, answer) = upload(s, *batch, body.clone()).await;
    assert_eq!(status, StatusCode::OK, "{answer}");
    assert_eq!(answer["already_accepted"], true, "{answer}");
    let (_, _, metrics) = get_bytes(s, "/metrics").await;
    let metrics = String::from_utf8(metrics).unwrap();
    assert!(
        metrics.contains("drillid_duplicate_mismatches_total 0"),
        "{metrics}"
    );
}

/// An upload answered 503 for a full database: status, the cause named, Retry-After.
async fn refused_full(s: &coordinator::AppState, batch: i64, body: String) {
    let req = axum::http::Request::builder()
        .method("POST")
        .uri(format!("/v1/work/batches/{batch}/result"))
        .header("content-type", "application/json")
        .body(axum::body::Body::from(body))
        .unwrap();
    let response = common::respond(s, req).await;
    assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(response.headers()["retry-after"], "30");
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    let answer: Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(answer["detail"]["reason"], "database_full", "{answer}");
    assert_eq!(answer["detail"]["field"], "database", "{answer}");
    assert!(
        answer["error"]
            .as_str()
            .unwrap()
            .contains("database is full (SQLITE_FULL"),
        "{answer}"
    );
}

fn refusals(metrics: &str) -> u64 {
    metrics
        .lines()
        .find_map(|l| l.strip_prefix("drillid_writes_refused_full_total "))
        .unwrap_or_else(|| panic!("{metrics}"))
        .parse()
        .unwrap()
}

#[tokio::test]
async fn a_full_database_refuses_uploads_with_503_loses_nothing_and_recovers() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    // The reference result, from a database of its own (here the job would read the
    // realizations of an equal job).
    let reference = {
        let g = fixture(Settings::default()).await;
        let id = common::submit(&g.state, TINY).await;
        common::finish(&g.state, &id, TINY).await;
        get_bytes(&g.state, &format!("/v1/jobs/{id}/result"))
            .await
            .2
    };
    // A finished job that shares no stream with TINY (another step); purging it later
    // is the space that returns.
    let other = TINY.replace(r#""dt": 0.001"#, r#""dt": 0.0005"#);
    assert_ne!(other, TINY);
    let first = common::submit(s, &other).await;
    common::finish(s, &first, &other).await;

    // TINY's analysis is held until the limit at its result is in force (else it may
    // store its result first on a loaded machine).
    let held_analysis = s.service.hold_analyses().await;
    let id = common::submit(s, TINY).await;
    let mut held = Vec::new();
    while let Some(claimed) = claim(s, "w").await {
        held.push(claimed);
    }
    assert!(!held.is_empty());
    // No free page left to reuse, and the file may not grow: the disk is full.
    s.store().reclaim().await.unwrap();
    let (size, _) = coordinator::store::file_sizes(&f.db);
    let limit = s.store().limit_size(Some(1)).await.unwrap();
    eprintln!("database {size} B, limited to {limit} B");
    let rows = snapshot(&f.db).await;
    for _ in 0..2 {
        for (batch, attempt, tasks) in &held {
            refused_full(s, *batch, upload_body_of(TINY, "w", *attempt, tasks)).await;
        }
    }
    assert_eq!(snapshot(&f.db).await, rows, "a refused upload changed rows");
    assert_tally_matches_rows(s).await;
    // Reads go on.
    let (status, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(
        (status, job["state"].as_str()),
        (StatusCode::OK, Some("running"))
    );
    let (_, _, metrics) = get_bytes(s, "/metrics").await;
    assert_eq!(
        refusals(&String::from_utf8(metrics).unwrap()),
        2 * held.len() as u64
    );

    // Space returns: a purge frees the first job's pages under the limit, and the
    // workers' retries of the same uploads go in.
    let (status, body) = common::delete_job(s, &first, "purge=true").await;
    assert_eq!(status, StatusCode::OK, "{body}");
    for (batch, attempt, tasks) in &held {
        let (status, answer) = upload(s, *batch, upload_body_of(TINY, "w", *attempt, tasks)).await;
        assert_eq!(status, StatusCode::OK, "{answer}");
    }
    // The rest of the job, up to its analysis, then a full disk again at the result:
    // the job waits in `analyzing` (it does not fail), and is done once the limit goes.
    while let Some((batch, attempt, tasks)) = claim(s, "w").await {
        let (status, answer) = upload(s, batch, upload_body_of(TINY, "w", attempt, &tasks)).await;
        assert_eq!(status, StatusCode::OK, "{answer}");
    }
    s.store().reclaim().await.unwrap();
    s.store().limit_size(Some(1)).await.unwrap();
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(job["state"], "analyzing", "{job}");
    drop(held_analysis);
    let waited = std::time::Instant::now();
    let mut refused = 0;
    while waited.elapsed() < Duration::from_secs(3) {
        let (_, _, metrics) = get_bytes(s, "/metrics").await;
        refused = refusals(&String::from_utf8(metrics).unwrap());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(job["state"], "analyzing", "{job}");
    assert!(
        refused > 2 * held.len() as u64,
        "the result's write was not refused: {refused}"
    );
    // A claim while full and nothing to do: answered, nothing to claim.
    let (status, answer) = call(s, "POST", "/v1/work/claim", None, Some(claim_body("w"))).await;
    assert!(
        status == StatusCode::OK || status == StatusCode::SERVICE_UNAVAILABLE,
        "{status} {answer}"
    );
    s.store().limit_size(None).await.unwrap();
    wait_for_state(s, &id, "done").await;
    let (_, _, result) = get_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    assert!(
        result == reference,
        "the job finished after the full disk with other bytes"
    );
    assert_tally_matches_rows(s).await;
}

/// A database made with 4 KiB pages (migrated up to 0008, in WAL, with rows) opened by
/// this build: 8 KiB pages (0009), still in WAL and auto_vacuum = INCREMENTAL, every
/// row as it was, and the file whole.
#[tokio::test]
async fn an_older_database_moves_to_8_kib_pages_and_keeps_its_rows() {
    let dir = common::TempDir::new("page-size");
    let db = dir.0.join("db.sqlite");
    {
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&db)
            .create_if_missing(true)
            .page_size(4096)
            .journal_mode(sqlx::sqlite::SqliteJournalMode::Wal)
            .connect()
            .await
            .unwrap();
        coordinator::store::MIGRATOR
            .run_to(8, &mut conn)
            .await
            .unwrap();
        let spec = shared::job::JobSpec::from_json(TINY)
            .unwrap()
            .prepare()
            .unwrap()
            .spec;
        sqlx::query("INSERT INTO jobs (uid, name, spec, state) VALUES ('0199a1b2c3d4e5f6071', 'old', ?, 'running')")
            .bind(serde_json::to_string(&spec).unwrap())
            .execute(&mut conn)
            .await
            .unwrap();
        for idx in 0..40i64 {
            sqlx::query(
                "INSERT INTO realizations (job_id, kind, delta_index, idx, conv, g, stats, batch_id,
                     attempt, worker_id, stored_at, spectrum, omega_decimated)
                 VALUES (1, 'sample', 0, ?, 1.5, '{}', '{}', 1, 1, 'w', 0, ?, ?)",
            )
            .bind(idx)
            .bind(vec![idx as u8; 2_000])
            .bind(vec![7u8; 8_000])
            .execute(&mut conn)
            .await
            .unwrap();
        }
        let size: i64 = sqlx::query_scalar("PRAGMA page_size")
            .fetch_one(&mut conn)
            .await
            .unwrap();
        assert_eq!(size, 4096);
    }
    let rows = snapshot(&db).await;
    let store = coordinator::store::Store::open(&db).await.unwrap();
    let mut conn = read_only(&db).await;
    let page_size = coordinator::store::PAGE_SIZE.to_string();
    for (pragma, expected) in [
        ("page_size", page_size.as_str()),
        ("journal_mode", "wal"),
        ("auto_vacuum", "2"),
        ("integrity_check", "ok"),
    ] {
        let value: String = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "SELECT CAST(\"{pragma}\" AS TEXT) FROM pragma_{pragma}"
        )))
        .fetch_one(&mut conn)
        .await
        .unwrap();
        assert_eq!(value, expected, "{pragma}");
    }
    // The same rows: each realization with the empty channels of migrations/0010 after
    // its columns, then its stream and no numerics (its batch is not stored); the job
    // with revision 0 (0011) and nothing reused (0012); the empty table of the
    // reanalyses (0011); and the job's own stream (0012).
    let mut rows: Vec<(String, Vec<String>)> = rows
        .into_iter()
        .map(|(table, r)| match table.as_str() {
            "realizations" => (table, r.into_iter().map(|x| x + "|X''|1|NULL").collect()),
            "jobs" => (table, r.into_iter().map(|x| x + "|0|0").collect()),
            _ => (table, r),
        })
        .collect();
    rows.push(("analyses".into(), Vec::new()));
    rows.push(("streams".into(), vec!["1|'job 1 sample 0'".into()]));
    rows.push(("job_streams".into(), vec!["1|'sample'|0|1".into()]));
    rows.sort();
    assert_eq!(snapshot(&db).await, rows, "the rows changed");
    store.close().await;

    // A new database is made with them.
    let fresh = dir.0.join("fresh.sqlite");
    let store = coordinator::store::Store::open(&fresh).await.unwrap();
    let size: i64 = sqlx::query_scalar("PRAGMA page_size")
        .fetch_one(&mut read_only(&fresh).await)
        .await
        .unwrap();
    assert_eq!(size, coordinator::store::PAGE_SIZE as i64);
    store.close().await;
}
