//! Fair shares with the real binaries (docs/api.md, "Fair shares"): a small job
//! submitted behind a big one finishes while the big one runs, and neither result
//! changes for it; owners share the claims by their jobs' priorities, measured from
//! the database's claims.

use std::os::unix::fs::PermissionsExt;
use std::time::{Duration, Instant};

use drillid_tests::{CannedOutputs, Coordinator, FakeWorker, TempDir, Worker, query, wait_for};
use serde_json::Value;

use crate::service::{LONG, POLL, assert_result_is_reference, bins, follow};

/// The user's scenario: 4 δ × 300 realizations at Δt = 1 ms (60 s simulated).
const BIG: &str = r#"{
  "name": "big",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.03, 0.05, 0.07, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 11, "batch_size": 10, "min_realizations": 300, "max_realizations": 300},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// … and 2 δ × 50 submitted right after it.
const LITTLE: &str = r#"{
  "name": "little",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.04, 0.08],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 12, "batch_size": 10, "min_realizations": 50, "max_realizations": 50},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// LITTLE with its own germs: submitted behind the big job, it simulates its own
/// realizations (LITTLE's are stored, and a job of the same spec would read them:
/// docs/api.md, "Reuse across jobs").
const LITTLE_AGAIN: &str = r#"{
  "name": "little",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.04, 0.08],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 13, "batch_size": 10, "min_realizations": 50, "max_realizations": 50},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as i64
}

fn job_row_id(db: &std::path::Path, uid: &str) -> i64 {
    query(db, &format!("SELECT id FROM jobs WHERE uid = '{uid}'"))[0][0].int()
}

/// Realizations claimed for job `id` with `from ≤ at ≤ to` (unix ms).
fn claimed(db: &std::path::Path, id: i64, from: i64, to: i64) -> i64 {
    query(
        db,
        &format!(
            "SELECT COALESCE(SUM(realizations), 0) FROM claims WHERE job_id = {id} AND at BETWEEN {from} AND {to}"
        ),
    )[0][0]
        .int()
}

#[test]
fn a_small_job_behind_a_big_one_finishes_first_and_no_result_changes() {
    let b = bins();
    let dir = TempDir::new("sharing-scenario");
    let db = dir.path().join("db.sqlite");
    let coord = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = coord.client();
    let _workers: Vec<Worker> = (0..2)
        .map(|k| Worker::start(&b.worker, &coord.url, 1, dir.path(), &format!("w{k}"), &[]))
        .collect();

    // The small job alone: its wall time, and its result.
    let started = Instant::now();
    let alone = http.submit(LITTLE);
    follow(&http, &alone);
    let wall_alone = started.elapsed();
    assert_result_is_reference(&http, &alone, LITTLE);

    // The big job, then the small one right after its first claims.
    let big = http.submit(BIG);
    let big_id = job_row_id(&db, &big);
    wait_for(LONG, POLL, || {
        (claimed(&db, big_id, 0, i64::MAX) > 0).then_some(())
    })
    .expect("the big job is claimed");
    let submitted_at = now_ms();
    let started = Instant::now();
    let little = http.submit(LITTLE_AGAIN);
    let little_id = job_row_id(&db, &little);
    follow(&http, &little);
    let wall_shared = started.elapsed();
    let big_state = http.job(&big)["state"].as_str().unwrap().to_string();
    assert_eq!(
        big_state, "running",
        "the small job finished while the big one was still running"
    );
    // While the small job was in the queue, the big one got no more than twice the
    // small one's realizations (equal shares give about as many): at the same rate of
    // work that is a wall time within 3 × of the small job alone. Oldest-first claims
    // would have given the big job all of its 1 200 first.
    let last = query(
        &db,
        &format!("SELECT MAX(at) FROM claims WHERE job_id = {little_id}"),
    )[0][0]
        .int();
    let little_total = claimed(&db, little_id, 0, i64::MAX);
    let big_meanwhile = claimed(&db, big_id, submitted_at, last);
    eprintln!(
        "small job alone {:.2} s, behind the big one {:.2} s ({:.2} ×); realizations claimed meanwhile: \
         big {big_meanwhile}, small {little_total}",
        wall_alone.as_secs_f64(),
        wall_shared.as_secs_f64(),
        wall_shared.as_secs_f64() / wall_alone.as_secs_f64()
    );
    assert!(
        big_meanwhile <= 2 * little_total,
        "the big job took {big_meanwhile} realizations while the small one took {little_total}"
    );
    // Its result is the library's, as the job alone's is: no job beside it changes it.
    assert_result_is_reference(&http, &little, LITTLE_AGAIN);
    follow(&http, &big);
    assert_result_is_reference(&http, &big, BIG);
}

const TOKENS: [(&str, &str); 4] = [
    ("alice", "alice-share-token-4b1d9c"),
    ("bob", "bob-share-token-a7e25f"),
    ("carol", "carol-share-token-0c83de"),
    ("dave", "dave-share-token-5f6a12"),
];

/// A job with more work than the window can take, in batches of one realization.
fn plenty(name: &str, priority: i64) -> String {
    format!(
        r#"{{"name": "{name}", "priority": {priority},
            "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001, "t_end": 40}}}},
            "deltas": [0.02, 0.04, 0.06, 0.08, 0.10],
            "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
            "sampling": {{"batch_size": 1, "min_realizations": 1000, "max_realizations": 1000}},
            "analysis": {{"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8}}}}"#
    )
}

fn submit_as(base: &str, token: &str, spec: &str) -> String {
    let client = reqwest::blocking::Client::new();
    let r = client
        .post(format!("{base}/v1/jobs"))
        .bearer_auth(token)
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(spec.to_string())
        .send()
        .unwrap();
    let status = r.status().as_u16();
    let body: Value = r.json().unwrap();
    assert_eq!(status, 201, "{body}");
    body["id"].as_str().unwrap().to_string()
}

/// Realizations claimed per owner with `from ≤ at < to`.
fn claimed_by_owner(
    db: &std::path::Path,
    from: i64,
    to: i64,
) -> std::collections::BTreeMap<String, i64> {
    query(
        db,
        &format!("SELECT owner, SUM(realizations) FROM claims WHERE at >= {from} AND at < {to} GROUP BY owner"),
    )
    .into_iter()
    .map(|r| (r[0].text().to_string(), r[1].int()))
    .collect()
}

/// Whether `a : b` is within 10 % of `ratio : 1`.
fn within_ten_percent(a: i64, b: i64, ratio: f64) -> bool {
    b > 0 && ((a as f64 / b as f64) / ratio - 1.0).abs() <= 0.1
}

#[test]
fn owners_share_the_claims_one_to_one_and_three_to_one_by_priority() {
    let b = bins();
    let dir = TempDir::new("sharing-owners");
    let db = dir.path().join("db.sqlite");
    let file = dir.path().join("tokens");
    let lines: String = TOKENS.iter().map(|(u, t)| format!("{u} {t}\n")).collect();
    std::fs::write(&file, lines).unwrap();
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let coord = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--client-tokens", file.to_str().unwrap()],
    );
    let http = coord.client();
    let token = |user: &str| TOKENS.iter().find(|(u, _)| *u == user).unwrap().1;
    let job = shared::job::JobSpec::from_json(&plenty("canned", 1))
        .unwrap()
        .prepare()
        .unwrap();
    let outputs = std::sync::Arc::new(CannedOutputs::of(&job).unwrap());

    // Four workers played by the test: claim, 20 ms of "work", upload the canned output.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let workers: Vec<_> = (0..4)
        .map(|k| {
            let (w, outputs, stop) = (
                FakeWorker::new(&http, &format!("fake{k}")),
                outputs.clone(),
                stop.clone(),
            );
            std::thread::spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let Some(batch) = w.claim_batch() else {
                        std::thread::sleep(Duration::from_millis(50));
                        continue;
                    };
                    let (id, attempt, tasks) = drillid_tests::batch_parts(&batch);
                    std::thread::sleep(Duration::from_millis(20));
                    let body = outputs.upload_body(&w.id, attempt, &tasks);
                    let r = w.upload_raw(id, body.as_bytes());
                    assert_eq!(r.status, 200, "upload: {}", r.text());
                }
            })
        })
        .collect();

    // The control: alice alone for 3 s gets every claim, which the check refuses.
    submit_as(&coord.url, token("alice"), &plenty("alice", 1));
    let t0 = now_ms();
    std::thread::sleep(Duration::from_secs(3));
    let alone = claimed_by_owner(&db, t0, now_ms());
    assert!(alone["alice"] > 0, "{alone:?}");
    assert!(
        !within_ten_percent(alone["alice"], alone.get("bob").copied().unwrap_or(0), 1.0),
        "the check rejects a 1:0 share: {alone:?}"
    );

    // Bob with priority 1 beside alice; carol with 3 beside dave with 1.
    submit_as(&coord.url, token("bob"), &plenty("bob", 1));
    submit_as(&coord.url, token("carol"), &plenty("carol", 3));
    submit_as(&coord.url, token("dave"), &plenty("dave", 1));
    std::thread::sleep(Duration::from_secs(2));
    let from = now_ms();
    std::thread::sleep(Duration::from_secs(30));
    let to = now_ms();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for w in workers {
        w.join().expect("a fake worker");
    }
    let c = claimed_by_owner(&db, from, to);
    eprintln!("realizations claimed over 30 s by owner: {c:?}");
    assert!(
        within_ten_percent(c["alice"], c["bob"], 1.0),
        "alice : bob {c:?}"
    );
    assert!(
        within_ten_percent(c["carol"], c["dave"], 3.0),
        "carol : dave {c:?}"
    );
    // The whole table, as the weights say: 1 : 1 : 3 : 1.
    assert!(within_ten_percent(c["carol"], c["alice"], 3.0), "{c:?}");
    // And GET /v1/queue says the same of the last minute.
    let client = reqwest::blocking::Client::new();
    let queue: Value = client
        .get(format!("{}/v1/queue", coord.url))
        .bearer_auth(token("dave"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let owners = queue["owners"].as_array().unwrap();
    assert_eq!(owners.len(), 4, "{queue}");
    for o in owners {
        assert_eq!(o["active_jobs"], 1, "{queue}");
        assert!(o["share"].as_f64().unwrap() > 0.0, "{queue}");
    }
}
