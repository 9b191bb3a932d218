//! Purge and retention (docs/api.md, "DELETE /v1/jobs/{id}"): a finished job purged
//! leaves no row of it and gives its pages back to the file system; with
//! `keep_results` its status, result and figures stay; an active job is refused; the
//! retention of `serve --retain-days` purges finished jobs in the upkeep loop.

use crate::common;

use std::time::Duration;

use axum::http::StatusCode;
use common::{TINY, assert_tally_matches_rows, call, fixture, get_bytes, snapshot};
use coordinator::Settings;
use serde_json::Value;

async fn finish(s: &coordinator::AppState, id: &str) {
    common::finish(s, id, TINY).await
}

async fn submit(s: &coordinator::AppState) -> String {
    common::submit(s, TINY).await
}

/// Rows per table.
async fn counts(db: &std::path::Path) -> Vec<(String, usize)> {
    snapshot(db)
        .await
        .into_iter()
        .map(|(t, rows)| (t, rows.len()))
        .collect()
}

#[tokio::test]
async fn a_purged_job_leaves_no_row_and_the_file_shrinks() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    // A first job makes the rows that outlive jobs: the owner's fair-share account and
    // the worker seen. Purged, it leaves only those.
    let first = submit(s).await;
    finish(s, &first).await;
    let (status, body) = common::delete_job(s, &first, "purge=true").await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let before = counts(&f.db).await;
    eprintln!("rows before: {before:?}");

    let id = submit(s).await;
    // Active: refused, nothing changed.
    let (status, body) = common::delete_job(s, &id, "purge=true").await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("cancel it first"),
        "{body}"
    );
    finish(s, &id).await;
    let during = counts(&f.db).await;
    let rows_of = |c: &[(String, usize)], t: &str| c.iter().find(|(n, _)| n == t).unwrap().1;
    assert!(rows_of(&during, "realizations") > 0 && rows_of(&during, "results") == 1);
    s.store().checkpoint().await.unwrap();
    let (full, _) = coordinator::store::file_sizes(&f.db);

    // Bad parameters name themselves.
    for (query, field) in [
        ("purge=yes", "purge"),
        ("keep_results=true", "keep_results"),
        ("wipe=true", "wipe"),
    ] {
        let (status, body) = common::delete_job(s, &id, query).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{query}: {body}");
        assert_eq!(body["detail"]["field"], field, "{body}");
    }
    let (status, body) = common::delete_job(s, &id, "purge=true").await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["kept_result"], false);
    assert!(body["realizations_removed"].as_u64().unwrap() > 0);
    let (status, _) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert_eq!(
        counts(&f.db).await,
        before,
        "the rows of every table return"
    );
    assert_tally_matches_rows(s).await;
    let (shrunk, wal) = coordinator::store::file_sizes(&f.db);
    eprintln!("database {full} B with the job, {shrunk} B after the purge (WAL {wal} B)");
    assert!(shrunk < full, "{shrunk} >= {full}");
    // /metrics shows the sizes.
    let (_, _, text) = get_bytes(s, "/metrics").await;
    let text = String::from_utf8(text).unwrap();
    assert!(
        text.contains(&format!(
            "drillid_database_bytes{{file=\"database\"}} {shrunk}"
        )),
        "{text}"
    );
}

#[tokio::test]
async fn keep_results_drops_the_realizations_and_serves_the_result() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let id = submit(s).await;
    finish(s, &id).await;
    let (_, _, result) = get_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    let (status, body) = common::delete_job(s, &id, "purge=true&keep_results=true").await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(job["realizations"], "purged", "{job}");
    assert_eq!(job["state"], "done");
    let (status, _, again) = get_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(again, result, "the result's bytes are kept");
    let (status, _, svg) =
        get_bytes(s, &format!("/v1/jobs/{id}/figures/fig3b-likelihood.svg")).await;
    assert_eq!(status, StatusCode::OK);
    assert!(svg.starts_with(b"<svg "));
    let rows = snapshot(&f.db).await;
    for table in ["realizations", "batches", "claims"] {
        assert!(common::rows(&rows, table).is_empty(), "{table}");
    }
    assert_eq!(common::rows(&rows, "results").len(), 1);
    assert_tally_matches_rows(s).await;
}

#[tokio::test]
async fn retention_purges_finished_jobs_in_the_upkeep_loop() {
    let f = fixture(Settings {
        retention: Some(Duration::ZERO),
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    let id = submit(s).await;
    finish(s, &id).await;
    let mut gone = false;
    for _ in 0..100 {
        let (status, _): (StatusCode, Value) =
            call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
        if status == StatusCode::NOT_FOUND {
            gone = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(gone, "the finished job was not purged");
    assert!(common::rows(&snapshot(&f.db).await, "realizations").is_empty());
    assert_tally_matches_rows(s).await;
}
