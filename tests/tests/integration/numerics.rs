//! The numerics fingerprint over real processes (docs/api.md, "Numerics"): a worker
//! whose self-test does not give this build's bits is refused at its claim, stores
//! nothing (`GET /v1/workers` lists it as refused), and exits non-zero, while the job finishes on the good workers with the
//! library's bytes; `--accept-numerics` admits it knowingly, and the result names it.
//!
//! The odd worker is the real worker binary with the hidden `--test-perturb-numerics`:
//! its self-test is one ulp off, its simulations are this build's.

use std::process::{Command, Stdio};
use std::time::Duration;

use drillid_tests::{Cell, Coordinator, TempDir, Worker, query, wait_exit};
use serde_json::{Value, json};
use shared::numerics::{SelfTest, fingerprint, self_test};

use crate::service::{SMALL, assert_result_is_reference, bins, follow, reference};

fn count(db: &std::path::Path, sql: &str) -> i64 {
    match query(db, sql).first().and_then(|r| r.first()) {
        Some(Cell::Int(n)) => *n,
        other => panic!("{sql}: {other:?}"),
    }
}

#[test]
fn print_numerics_gives_this_builds_fingerprint() {
    let b = bins();
    let run = |extra: &[&str]| {
        let out = Command::new(&b.worker)
            .arg("--print-numerics")
            .args(extra)
            .stderr(Stdio::inherit())
            .output()
            .expect("run the worker");
        assert!(out.status.success(), "{out:?}");
        String::from_utf8(out.stdout).unwrap().trim().to_string()
    };
    // The worker binary and this test are two binaries of the same build: the same bits.
    assert_eq!(run(&[]), fingerprint());
    assert_eq!(
        run(&["--test-perturb-numerics"]),
        self_test(SelfTest::OneUlpOff)
    );
    assert_ne!(fingerprint(), self_test(SelfTest::OneUlpOff));
}

#[test]
fn a_worker_with_other_numerics_is_refused_and_the_job_finishes_with_the_reference_bytes() {
    let b = bins();
    let dir = TempDir::new("numerics");
    let db = dir.path().join("db.sqlite");
    let c = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = c.client();
    let id = http.submit(SMALL);
    let own = fingerprint();
    let odd = self_test(SelfTest::OneUlpOff);

    // The odd worker alone: every claim refused, so it exits non-zero, having stored
    // nothing and held nothing.
    let mut w = Worker::start(
        &b.worker,
        &c.url,
        1,
        dir.path(),
        "odd",
        &["--test-perturb-numerics"],
    );
    let status = wait_exit(&mut w.child, Duration::from_secs(60)).expect("the odd worker exits");
    assert!(!status.success(), "the odd worker exited {status}");
    let log = w.log();
    for needle in [own, odd.as_str(), "--accept-numerics", "commit="] {
        assert!(
            log.contains(needle),
            "{needle} not in the worker's log:\n{log}"
        );
    }
    assert_eq!(http.job(&id)["state"], "queued");
    assert_eq!(count(&db, "SELECT COUNT(*) FROM realizations"), 0);
    assert_eq!(
        count(
            &db,
            "SELECT COUNT(*) FROM batches WHERE attempt > 0 OR numerics IS NOT NULL"
        ),
        0
    );
    assert_eq!(count(&db, "SELECT COUNT(*) FROM workers"), 0);

    // The same refusal by hand: 409, reason numerics, naming both fingerprints and the
    // build.
    let body = json!({"worker_id": "by-hand", "host": "h", "build": "stale-build-1",
                      "threads": 1, "protocol": shared::protocol::PROTOCOL_VERSION,
                      "numerics": "00000000deadbeef"});
    let r = http.post("/v1/work/claim", body.to_string().as_bytes());
    assert_eq!(r.status, 409, "{}", r.text());
    let v = r.json();
    assert_eq!(v["detail"]["reason"], "numerics", "{v}");
    assert_eq!(v["detail"]["worker_numerics"], "00000000deadbeef");
    assert_eq!(v["detail"]["coordinator_numerics"], own);
    assert_eq!(v["detail"]["build"], "stale-build-1");
    let message = v["error"].as_str().unwrap();
    for needle in ["00000000deadbeef", own, "stale-build-1"] {
        assert!(message.contains(needle), "{needle} not in {message}");
    }

    // Two good workers finish the job: the library's bytes, this build's fingerprint.
    let _good: Vec<Worker> = (0..2)
        .map(|k| Worker::start(&b.worker, &c.url, 1, dir.path(), &format!("good{k}"), &[]))
        .collect();
    follow(&http, &id);
    assert_result_is_reference(&http, &id, SMALL);
    let result = http.get(&format!("/v1/jobs/{id}/result")).json();
    assert_eq!(
        result["numerics"],
        json!({"fingerprint": own, "contributors": [own]})
    );
    assert_eq!(
        count(
            &db,
            &format!(
                "SELECT COUNT(*) FROM batches WHERE numerics IS NOT NULL AND numerics != '{own}'"
            )
        ),
        0
    );
    let workers = http.get("/v1/workers").json();
    assert_eq!(workers["numerics"]["coordinator"], own, "{workers}");
    let listed = workers["workers"].as_array().unwrap();
    assert_eq!(listed.len(), 2, "{workers}");
    assert!(listed.iter().all(|w| w["numerics"] == own), "{workers}");
    assert!(
        listed
            .iter()
            .all(|w| w["build"].as_str().unwrap().contains("commit=")),
        "{workers}"
    );
    // The refused ones are listed apart, with their fingerprint and reason.
    let refused: Vec<(&str, &str, &str)> = workers["refused"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| {
            assert!(w["refusals"].as_u64().unwrap() >= 1, "{w}");
            (
                w["id"].as_str().unwrap(),
                w["numerics"].as_str().unwrap(),
                w["reason"].as_str().unwrap(),
            )
        })
        .collect();
    assert!(
        refused.contains(&("by-hand", "00000000deadbeef", "numerics")),
        "{workers}"
    );
    assert!(
        refused
            .iter()
            .any(|(id, n, r)| *n == odd && *r == "numerics" && *id != "by-hand"),
        "the odd worker: {workers}"
    );
}

#[test]
fn accept_numerics_admits_one_other_fingerprint_and_the_result_names_it() {
    let b = bins();
    let dir = TempDir::new("numerics-accept");
    let db = dir.path().join("db.sqlite");
    let odd = self_test(SelfTest::OneUlpOff);
    let c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--accept-numerics", &odd],
    );
    let http = c.client();
    let id = http.submit(SMALL);
    let _odd = Worker::start(
        &b.worker,
        &c.url,
        2,
        dir.path(),
        "odd",
        &["--test-perturb-numerics"],
    );
    follow(&http, &id);
    let mut result: Value = http.get(&format!("/v1/jobs/{id}/result")).json();
    assert_eq!(
        result["numerics"],
        json!({"fingerprint": fingerprint(), "contributors": [odd]})
    );
    // Its simulations are this build's, so the rest is the library's result.
    result["numerics"] = json!({"fingerprint": fingerprint(), "contributors": [fingerprint()]});
    let expected: Value = serde_json::from_slice(&reference(SMALL)).unwrap();
    assert_eq!(result, expected);
    let workers = http.get("/v1/workers").json();
    assert_eq!(workers["numerics"]["accepted"], odd.as_str(), "{workers}");
}

#[test]
fn accept_numerics_that_is_not_a_fingerprint_is_a_usage_error() {
    let b = bins();
    let out = Command::new(&b.coordinator)
        .args(["serve", "--accept-numerics", "ABC"])
        .output()
        .expect("run the coordinator");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--accept-numerics") && err.contains("16 lowercase hex digits"),
        "{err}"
    );
}
