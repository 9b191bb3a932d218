//! `coordinator backup` while the service runs (docs/deploy.md, "The database"): the
//! copy, taken while a worker uploads, passes `PRAGMA integrity_check`, holds some of
//! the job's realizations but not all, and a coordinator started on the copy (the
//! original gone, as after a lost disk) finishes the job with the library's bytes.

use std::process::Command;

use drillid_tests::{Cell, Coordinator, TempDir, Worker, query, wait_for};

use crate::service::{LONG, MEDIUM, POLL, assert_result_is_reference, bins, follow};

fn count(db: &std::path::Path, sql: &str) -> i64 {
    match query(db, sql).first().and_then(|r| r.first()) {
        Some(Cell::Int(n)) => *n,
        other => panic!("{sql}: {other:?}"),
    }
}

#[test]
fn a_backup_taken_while_a_job_uploads_restores_and_finishes_the_job() {
    let b = bins();
    let dir = TempDir::new("backup");
    let db = dir.path().join("db.sqlite");
    let mut first = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lease-seconds", "3"],
    );
    let http = first.client();
    let id = http.submit(MEDIUM);
    let mut worker = Worker::start(&b.worker, &first.url, 2, dir.path(), "w1", &[]);
    wait_for(LONG, POLL, || {
        let job = http.job(&id);
        (job["progress"]["realizations_done"].as_u64() >= Some(8)).then_some(())
    })
    .expect("some realizations stored");

    let copy = dir.path().join("backup.sqlite");
    let out = Command::new(&b.coordinator)
        .args(["backup", "--db"])
        .arg(&db)
        .arg("--to")
        .arg(&copy)
        .output()
        .expect("the coordinator runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "backup: {}{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("integrity_check ok"), "{stdout}");
    // Taken mid-job: uploads went on beside it.
    let at_backup = count(&copy, "SELECT count(*) FROM realizations");
    eprintln!("{stdout}; {at_backup} realizations in the copy");
    assert!(at_backup >= 8, "{at_backup}");
    let report = query(&copy, "PRAGMA integrity_check");
    assert_eq!(report.len(), 1);
    assert!(
        matches!(&report[0][0], Cell::Text(t) if t == "ok"),
        "{report:?}"
    );
    // A second backup to the same file is refused: a backup never overwrites.
    let again = Command::new(&b.coordinator)
        .args(["backup", "--db"])
        .arg(&db)
        .arg("--to")
        .arg(&copy)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("the file exists"));

    // The original is lost; a coordinator on the copy carries the job on.
    worker.kill();
    first.kill();
    let restored = dir.path().join("restored.sqlite");
    std::fs::copy(&copy, &restored).unwrap();
    let second = Coordinator::start(
        &b.coordinator,
        &restored,
        "127.0.0.1:0",
        &["--lease-seconds", "3"],
    );
    let http = second.client();
    let job = http.job(&id);
    assert!(
        matches!(
            job["state"].as_str(),
            Some("running" | "queued" | "analyzing" | "done")
        ),
        "state on the copy: {job}"
    );
    let _worker = Worker::start(&b.worker, &second.url, 2, dir.path(), "w2", &[]);
    follow(&http, &id);
    assert_result_is_reference(&http, &id, MEDIUM);
    assert!(count(&restored, "SELECT count(*) FROM realizations") > at_backup);
}
