//! The service with its real binaries on loopback: `coordinator
//! serve` over an SQLite file in a temporary directory, `worker` processes pulling from
//! it, and this test as the HTTP client. Results are compared byte for byte with the
//! library's in-process `shared::identification::identify` of the same spec.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

use drillid_tests::{
    Binaries, Cell, Coordinator, FakeWorker, Http, TempDir, Worker, query, wait_for,
};
use serde_json::Value;

pub(crate) fn bins() -> Binaries {
    Binaries {
        coordinator: PathBuf::from(env!("CARGO_BIN_EXE_drillid-test-coordinator")),
        worker: PathBuf::from(env!("CARGO_BIN_EXE_drillid-test-worker")),
    }
}

/// A reduced grid that converges by the tolerance at different n_s per δ; ~0.05 s per
/// realization.
/// SMALL with a 10× finer step: the same job, ≈ 10× longer in `running` (several
/// seconds with one worker thread), so that a poll every 25 ms sees `running` even
/// when the machine is loaded by the other tests.
const SLOWER: &str = r#"{
  "name": "small",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.0001, "t_end": 60}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 40, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

pub(crate) const SMALL: &str = r#"{
  "name": "small",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 40, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// SMALL with four experiments (three germs of one synthetic record and one of another),
/// sticking realizations left out, and the common-basis likelihood; calibrated (the
/// default): 2 × 4 experiments ≤ min_realizations. At Ω = 3.5 rad/s some realizations of
/// δ = 0.06 stick (ω_bit ≤ 0), so the rejection has something to reject.
const MULTI: &str = r#"{
  "name": "multi",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60, "omega": 3.5}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": [{"synthetic": {"delta": 0.06, "seed": 2024, "count": 3}},
                 {"synthetic": {"delta": 0.05, "seed": 5}}],
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 40,
               "window": 2, "tol": 0.02, "reject": "stick"},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000, "likelihood": "common_basis"}
}"#;

/// SMALL with two synthetic records that carry ROP, TOB and WOB besides ω_bit, and the
/// likelihood chosen by `auto` (the learned summary alone, with channels), calibrated
/// on 10 folds of 2 germs: the channels travel the wire and the store.
const CHANNELS: &str = r#"{
  "name": "channels",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024, "count": 2,
                               "channels": ["rop", "tob", "wob"]}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 20, "max_realizations": 40,
               "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000, "likelihood": "auto"}
}"#;

/// The same shape, five times slower per realization (for restarts and lost workers).
pub(crate) const MEDIUM: &str = r#"{
  "name": "medium",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.0002, "t_end": 60}},
  "deltas": [0.04, 0.08],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 3, "batch_size": 5, "min_realizations": 10, "max_realizations": 20, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// Plenty of slow work (~0.3 s per realization): for cancellation and draining.
const SLOW: &str = r#"{
  "name": "slow",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.0001, "t_end": 60}},
  "deltas": [0.02, 0.04, 0.06, 0.08, 0.10, 0.12],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"batch_size": 5, "min_realizations": 20, "max_realizations": 40},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// `serde_json::to_vec` of the library's `identify` of `spec` (computed once per spec).
pub(crate) fn reference(spec: &'static str) -> Vec<u8> {
    static CACHE: Mutex<BTreeMap<&'static str, Vec<u8>>> = Mutex::new(BTreeMap::new());
    let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
    cache
        .entry(spec)
        .or_insert_with(|| {
            let spec = shared::job::JobSpec::from_json(spec).expect("test spec parses");
            let result = shared::identification::identify(&spec, 2, &mut |_| {}).expect("identify");
            serde_json::to_vec(&result).expect("serialize")
        })
        .clone()
}

pub(crate) const LONG: Duration = Duration::from_secs(240);
pub(crate) const POLL: Duration = Duration::from_millis(25);

/// Poll the job until it is done (panics on failed/cancelled or timeout); returns the
/// distinct states seen, in order.
pub(crate) fn follow(http: &Http, id: &str) -> Vec<String> {
    let mut states: Vec<String> = Vec::new();
    let mut result_checked_while_running = false;
    let finished = wait_for(LONG, POLL, || {
        let job = http.job(id);
        let state = job["state"].as_str().expect("state").to_string();
        if states.last() != Some(&state) {
            states.push(state.clone());
        }
        if state == "running" && !result_checked_while_running {
            let r = http.get(&format!("/v1/jobs/{id}/result"));
            assert_eq!(r.status, 409, "result while running: {}", r.text());
            result_checked_while_running = true;
        }
        match state.as_str() {
            "done" => Some(job),
            "failed" | "cancelled" => panic!("job ended {state}: {job}"),
            _ => None,
        }
    });
    let job =
        finished.unwrap_or_else(|| panic!("job {id} not done in {LONG:?}; states {states:?}"));
    assert_eq!(job["error"], Value::Null);
    assert_eq!(
        job["progress"]["realizations_done"], job["progress"]["realizations_planned"],
        "a done job has every planned realization: {job}"
    );
    states
}

/// The result over HTTP, and a check that it equals the library's, byte for byte.
pub(crate) fn assert_result_is_reference(http: &Http, id: &str, spec: &'static str) {
    let r = http.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(r.status, 200, "{}", r.text());
    let expected = reference(spec);
    if r.body != expected {
        let got: Value = r.json();
        let want: Value = serde_json::from_slice(&expected).unwrap();
        for key in want.as_object().unwrap().keys() {
            if got[key] != want[key] {
                panic!(
                    "the service's result differs from identify() at '{key}':\n service: {}\n library: {}",
                    got[key], want[key]
                );
            }
        }
        panic!("the service's result differs from identify() in its bytes only");
    }
    // The summary of GET /v1/jobs/{id} is the result's curve and δ_opt.
    let job = http.job(id);
    let want: Value = serde_json::from_slice(&expected).unwrap();
    assert_eq!(job["result"]["delta_opt"], want["delta_opt"]);
    assert_eq!(job["result"]["curve"], want["curve"]);
    assert_eq!(job["result"]["on_grid_edge"], want["on_grid_edge"]);
    assert_eq!(job["result"]["confidence_set"], want["confidence_set"]);
    for (d, point) in job["deltas"]
        .as_array()
        .unwrap()
        .iter()
        .zip(want["curve"].as_array().unwrap())
    {
        assert_eq!(d["n_s"], point["n_s"]);
        assert_eq!(d["converged"], true);
        assert_eq!(d["log_likelihood"], point["log_likelihood"]);
    }
}

#[test]
fn one_worker_gives_the_librarys_result_and_the_states_advance_in_order() {
    let b = bins();
    let dir = TempDir::new("one-worker");
    // The analysis waits 700 ms so that the poll sees `analyzing`.
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &["--analysis-delay-ms", "700"],
    );
    let http = c.client();
    assert_eq!(http.get("/healthz").text(), "ok");
    let id = http.submit(SLOWER);
    let job = http.job(&id);
    assert_eq!(job["state"], "queued");
    assert_eq!(job["name"], "small");
    let r = http.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(r.status, 409, "result before done");
    assert_eq!(r.json()["detail"]["state"], "queued");

    // `queued` was seen above, before any worker existed; the worker may claim before
    // the first poll of `follow`, so the sequence starts from that observation.
    let _w = Worker::start(&b.worker, &c.url, 1, dir.path(), "w1", &[]);
    let mut states = vec!["queued".to_string()];
    for s in follow(&http, &id) {
        if states.last() != Some(&s) {
            states.push(s);
        }
    }
    assert_eq!(
        states,
        ["queued", "running", "analyzing", "done"],
        "states seen"
    );
    assert_result_is_reference(&http, &id, SLOWER);

    let listed = http.get("/v1/jobs").json();
    assert_eq!(listed["jobs"][0]["id"], id.as_str());
    assert_eq!(listed["jobs"][0]["state"], "done");
    let metrics = http.get("/metrics").text();
    assert!(
        metrics.contains("drillid_jobs{state=\"done\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("drillid_claim_seconds_bucket"),
        "{metrics}"
    );
    assert!(
        metrics.contains("drillid_upload_seconds_count"),
        "{metrics}"
    );
}

#[test]
fn three_workers_with_speculative_batches_give_the_same_bytes() {
    let b = bins();
    let dir = TempDir::new("three-workers");
    // Lookahead: batches beyond what the rule needs are run and then never read; a
    // δ's convergence cancels them. The result must not notice.
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &["--lookahead-batches", "2"],
    );
    let http = c.client();
    let id = http.submit(SMALL);
    let _workers: Vec<Worker> = (0..3)
        .map(|k| Worker::start(&b.worker, &c.url, 1, dir.path(), &format!("w{k}"), &[]))
        .collect();
    let states = follow(&http, &id);
    assert_eq!(states.last().map(String::as_str), Some("done"));
    assert_result_is_reference(&http, &id, SMALL);
    let workers = http.get("/v1/workers").json();
    assert_eq!(workers["workers"].as_array().unwrap().len(), 3, "{workers}");
}

#[test]
fn several_experiments_rejection_and_calibration_give_the_librarys_bytes() {
    let b = bins();
    let dir = TempDir::new("multi");
    let db = dir.path().join("db.sqlite");
    let c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lookahead-batches", "1"],
    );
    let http = c.client();
    let id = http.submit(MULTI);
    let _workers: Vec<Worker> = (0..3)
        .map(|k| Worker::start(&b.worker, &c.url, 1, dir.path(), &format!("w{k}"), &[]))
        .collect();
    follow(&http, &id);
    assert_result_is_reference(&http, &id, MULTI);

    let result = http.get(&format!("/v1/jobs/{id}/result")).json();
    assert!(
        result["confidence_set"].is_object(),
        "{}",
        result["confidence_set"]
    );
    assert!(
        result["calibration"]
            .as_array()
            .is_some_and(|rows| !rows.is_empty()),
        "{}",
        result["calibration"]
    );
    assert_eq!(
        result["experiment_spectra"].as_array().map(Vec::len),
        Some(4)
    );
    assert_eq!(result["experiment_gs"].as_array().map(Vec::len), Some(4));
    // One experiment task per germ, stored under its index.
    assert_eq!(
        query(
            &db,
            "SELECT idx FROM realizations WHERE kind = 'experiment' ORDER BY idx"
        ),
        (0..4).map(|i| vec![Cell::Int(i)]).collect::<Vec<_>>()
    );
    // The service's stick counts per δ are its stored rows'; those the result looked at
    // (its prefix) are a part of them.
    let job = http.job(&id);
    for (d, delta) in result["deltas"].as_array().unwrap().iter().enumerate() {
        let view = &job["deltas"][d];
        assert!(
            view["stick"].as_u64() >= delta["stick"].as_u64(),
            "δ #{d}: {view} / stick {}",
            delta["stick"]
        );
        assert_eq!(
            delta["rejected"], delta["stick"],
            "δ #{d}: every stick is rejected"
        );
        assert!(
            view["failed_realizations"].as_u64()
                >= delta["failed"].as_array().map(|f| f.len() as u64),
            "δ #{d}: {view} / failed {}",
            delta["failed"]
        );
    }
    let rejected: u64 = result["deltas"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["rejected"].as_u64().unwrap())
        .sum();
    assert!(rejected > 0, "nothing was rejected: {}", job["deltas"]);
    drillid_tests::assert_prefixes_stored_once(&db, &id);
}

/// Channels beyond ω_bit and `auto` through the service: two workers, the result the
/// library's bytes, every finished sample row holding its 6 channel moments (48 bytes),
/// and the result naming the channels and the choice.
#[test]
fn channels_and_auto_give_the_librarys_bytes() {
    let b = bins();
    let dir = TempDir::new("channels");
    let db = dir.path().join("db.sqlite");
    let c = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = c.client();
    let id = http.submit(CHANNELS);
    let _workers: Vec<Worker> = (0..2)
        .map(|k| Worker::start(&b.worker, &c.url, 1, dir.path(), &format!("w{k}"), &[]))
        .collect();
    follow(&http, &id);
    assert_result_is_reference(&http, &id, CHANNELS);
    let result = http.get(&format!("/v1/jobs/{id}/result")).json();
    assert_eq!(
        result["summary"]["channels"],
        serde_json::json!(["rop", "tob", "wob"]),
        "{}",
        result["summary"]
    );
    assert_eq!(
        result["likelihood_choice"]["chosen"], "learned_summary",
        "{}",
        result["likelihood_choice"]
    );
    assert_eq!(
        query(
            &db,
            "SELECT DISTINCT length(channels) FROM realizations WHERE failure IS NULL"
        ),
        vec![vec![Cell::Int(48)]]
    );
}

#[test]
fn cancelling_a_job_stops_the_batches_of_its_workers() {
    let b = bins();
    let dir = TempDir::new("cancel");
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &["--lease-seconds", "1.5"],
    );
    let http = c.client();
    let id = http.submit(SLOW);
    let mut workers: Vec<Worker> = (0..2)
        .map(|k| Worker::start(&b.worker, &c.url, 1, dir.path(), &format!("w{k}"), &[]))
        .collect();
    wait_for(LONG, POLL, || {
        let job = http.job(&id);
        (job["progress"]["realizations_done"].as_u64() >= Some(3)).then_some(())
    })
    .expect("some realizations stored");

    let r = http.delete(&format!("/v1/jobs/{id}"));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["state"], "cancelled");
    let stored_at_cancel = http.job(&id)["progress"]["realizations_done"]
        .as_u64()
        .unwrap();
    assert_eq!(http.job(&id)["state"], "cancelled");
    assert_eq!(http.get(&format!("/v1/jobs/{id}/result")).status, 409);
    assert_eq!(
        http.delete(&format!("/v1/jobs/{id}")).status,
        409,
        "cancelling twice"
    );
    assert_eq!(http.metric("drillid_batches{state=\"leased\"}"), Some(0.0));
    assert_eq!(http.metric("drillid_batches{state=\"pending\"}"), Some(0.0));

    // The workers holding its batches are told to stop at their next heartbeat (or
    // have their upload refused), and nothing more is stored.
    wait_for(Duration::from_secs(30), POLL, || {
        workers
            .iter()
            .any(|w| {
                let log = w.log();
                log.contains("the coordinator says stop") || log.contains("not accepted")
            })
            .then_some(())
    })
    .unwrap_or_else(|| {
        let logs: Vec<String> = workers.iter().map(Worker::log).collect();
        panic!(
            "no worker stopped its batch; logs:\n{}",
            logs.join("\n---\n")
        )
    });
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(
        http.job(&id)["progress"]["realizations_done"]
            .as_u64()
            .unwrap(),
        stored_at_cancel,
        "realizations stored after the cancellation"
    );
    // The workers are idle, not dead, and drain at once on SIGTERM.
    for w in &mut workers {
        assert!(
            w.child.try_wait().unwrap().is_none(),
            "a worker exited; log:\n{}",
            w.log()
        );
        let status = w
            .terminate(Duration::from_secs(20))
            .expect("worker exits on SIGTERM");
        assert!(status.success(), "worker exit status {status}");
    }
}

#[test]
fn a_restarted_coordinator_continues_the_job_on_the_same_file() {
    let b = bins();
    let dir = TempDir::new("restart");
    let db = dir.path().join("db.sqlite");
    let mut first = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lease-seconds", "3"],
    );
    let addr = first.addr;
    let http = first.client();
    let id = http.submit(MEDIUM);
    let worker = Worker::start(
        &b.worker,
        &first.url,
        1,
        dir.path(),
        "w1",
        &["--death-timeout", "120"],
    );
    wait_for(LONG, POLL, || {
        let job = http.job(&id);
        (job["progress"]["realizations_done"].as_u64() >= Some(8)).then_some(())
    })
    .expect("some realizations stored");
    first.kill(); // a crash: no graceful shutdown
    std::thread::sleep(Duration::from_secs(2)); // the worker's calls fail meanwhile

    // Same file, same port: the worker, which has been retrying, carries on.
    let second = Coordinator::start(
        &b.coordinator,
        &db,
        &addr.to_string(),
        &["--lease-seconds", "3"],
    );
    let http = second.client();
    let job = http.job(&id);
    assert!(
        matches!(
            job["state"].as_str(),
            Some("running" | "analyzing" | "done")
        ),
        "state after restart: {job}"
    );
    follow(&http, &id);
    assert_result_is_reference(&http, &id, MEDIUM);
    assert!(
        worker.log().contains("retrying"),
        "the worker did not notice the outage:\n{}",
        worker.log()
    );
}

#[test]
fn a_lost_workers_lease_expires_and_another_worker_finishes() {
    let b = bins();
    let dir = TempDir::new("lost-worker");
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &["--lease-seconds", "1.5"],
    );
    let http = c.client();
    let id = http.submit(MEDIUM);
    let mut first = Worker::start(&b.worker, &c.url, 1, dir.path(), "w1", &[]);
    wait_for(LONG, POLL, || {
        let job = http.job(&id);
        let leased = http
            .metric("drillid_batches{state=\"leased\"}")
            .unwrap_or(0.0);
        (job["progress"]["realizations_done"].as_u64() >= Some(3) && leased >= 1.0).then_some(())
    })
    .expect("the first worker holds a batch");
    first.kill(); // SIGKILL: its lease is never released, it must expire
    let _second = Worker::start(&b.worker, &c.url, 1, dir.path(), "w2", &[]);
    follow(&http, &id);
    assert_result_is_reference(&http, &id, MEDIUM);
    assert!(
        http.metric("drillid_lease_expiries_total").unwrap_or(0.0) >= 1.0,
        "no lease expired"
    );
}

/// The batch leased to `owner` in the database, if any: (id, attempt, count).
fn held_by(db: &std::path::Path, owner: &str) -> Option<(i64, i64, i64)> {
    query(
        db,
        &format!(
            "SELECT id, attempt, count FROM batches WHERE state = 'leased' AND lease_owner = '{owner}'"
        ),
    )
    .first()
    .map(|r| (r[0].int(), r[1].int(), r[2].int()))
}

#[test]
fn sigterm_drains_a_worker_handing_its_batches_back_at_once() {
    let b = bins();
    let dir = TempDir::new("drain");
    let db = dir.path().join("db.sqlite");
    // A 600 s lease: a batch offered again within the test was handed back, not expired.
    let c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lease-seconds", "600"],
    );
    let http = c.client();
    let id = http.submit(SLOW);

    // A one-thread worker in the middle of a batch of five: one task running, four not
    // started. SIGTERM: the batch is handed back at once and the worker exits 0.
    let mut w1 = Worker::start(&b.worker, &c.url, 1, dir.path(), "w1", &[]);
    let (batch, attempt, _) = wait_for(LONG, POLL, || {
        held_by(&db, "w1").filter(|&(_, _, count)| count == 5)
    })
    .expect("w1 holds a sample batch");
    let status = w1
        .terminate(Duration::from_secs(60))
        .expect("the worker exits after draining");
    assert!(status.success(), "exit status {status}; log:\n{}", w1.log());
    let log = w1.log();
    assert!(log.contains("draining"), "{log}");
    assert!(log.contains("batch handed back"), "{log}");
    assert_eq!(
        query(
            &db,
            &format!("SELECT state, attempt, lease_owner FROM batches WHERE id = {batch}")
        ),
        vec![vec![
            Cell::Text("pending".into()),
            Cell::Int(attempt),
            Cell::Null
        ]],
        "the batch is back in the queue, not leased until its lease ends"
    );
    // Another worker gets it now, 600 s before its lease would have ended.
    let probe = FakeWorker::new(&http, "probe");
    let again = probe
        .claim_within(Duration::from_secs(10))
        .expect("the handed-back batch is offered");
    assert_eq!(again["batch_id"].as_i64(), Some(batch), "{again}");
    assert_eq!(again["attempt"].as_i64(), Some(attempt + 1), "{again}");
    assert_eq!(probe.release(batch, attempt + 1).json()["released"], true);

    // A worker whose every task of its batch has started: SIGTERM hands the batch back
    // at once too, and the worker still finishes it; nobody claimed it meanwhile, so
    // its upload (same attempt) is stored.
    let mut w2 = Worker::start(&b.worker, &c.url, 5, dir.path(), "w2", &[]);
    let (batch2, attempt2, _) = wait_for(LONG, POLL, || {
        held_by(&db, "w2").filter(|&(_, _, count)| count == 5)
    })
    .expect("w2 holds a sample batch");
    wait_for(LONG, POLL, || {
        w2.log()
            .contains("every task of the batch started")
            .then_some(())
    })
    .expect("w2 started every task");
    let status = w2
        .terminate(Duration::from_secs(120))
        .expect("the worker exits after draining");
    assert!(status.success(), "exit status {status}; log:\n{}", w2.log());
    let log = w2.log();
    assert!(log.contains("batch handed back"), "{log}");
    assert!(log.contains("uploaded"), "{log}");
    assert_eq!(
        query(
            &db,
            &format!("SELECT state, attempt FROM batches WHERE id = {batch2}")
        ),
        vec![vec![Cell::Text("done".into()), Cell::Int(attempt2)]]
    );
    let stored = query(
        &db,
        &format!(
            "SELECT COUNT(*) FROM realizations WHERE batch_id = {batch2} AND worker_id = 'w2'"
        ),
    );
    assert_eq!(stored[0][0], Cell::Int(5));

    assert_eq!(
        http.metric("drillid_batches{state=\"leased\"}"),
        Some(0.0),
        "a batch is still leased"
    );
    assert_eq!(http.metric("drillid_lease_expiries_total"), Some(0.0));
    assert_eq!(http.job(&id)["state"], "running");
}

#[test]
fn an_invalid_body_is_refused_naming_the_field_and_nothing_is_stored() {
    let b = bins();
    let dir = TempDir::new("invalid");
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[],
    );
    let http = c.client();
    let exp = r#""experiment": {"synthetic": {"delta": 0.06, "seed": 1}}"#;
    let cases: Vec<(String, u16, &str, &str)> = vec![
        (format!(r#"{{"model": {{"preset": "axial-torsional"}}, {exp}, "bogus": 1}}"#), 400, "bogus", "bogus"),
        ("this is not json".into(), 400, "body", ""),
        (format!(r#"{{"model": {{"preset": "axial-torsional"}}, "deltas": [0.9], {exp}}}"#), 422, "deltas[0]", ""),
        (format!(r#"{{"model": {{"preset": "axial-torsional"}}, "deltas": [], {exp}}}"#), 422, "deltas", ""),
        (format!(r#"{{"model": {{"preset": "no-such-preset"}}, {exp}}}"#), 422, "model.preset", ""),
        (
            format!(r#"{{"model": {{"preset": "axial-torsional"}}, {exp}, "analysis": {{"t_window": [150.0, 300.0]}}}}"#),
            422,
            "analysis.t_window",
            "",
        ),
        (
            format!(
                r#"{{"model": {{"preset": "axial-torsional"}}, {exp}, "sampling": {{"min_realizations": 50, "max_realizations": 10}}}}"#
            ),
            422,
            "sampling.max_realizations",
            "",
        ),
        (
            r#"{"model": {"preset": "axial-torsional"}, "experiment": {"spectrum": {"values": [1.0, 2.0]}}}"#.into(),
            422,
            "experiment.spectrum.values",
            "",
        ),
        (
            format!(r#"{{"model": {{"preset": "axial-torsional", "params": {{"no_such_param": 1}}}}, {exp}}}"#),
            422,
            "model.params.no_such_param",
            "no_such_param",
        ),
    ];
    for (body, status, field, mentions) in &cases {
        let r = http.post("/v1/jobs", body.as_bytes());
        assert_eq!(r.status, *status, "body {body}: {}", r.text());
        let e = r.json();
        assert_eq!(e["detail"]["field"], *field, "body {body}: {e}");
        assert!(
            e["error"].as_str().is_some_and(|m| m.contains(mentions)),
            "body {body}: {e}"
        );
        assert_eq!(
            http.get("/v1/jobs").json()["jobs"],
            serde_json::json!([]),
            "a job was stored for {body}"
        );
    }
    assert_eq!(http.metric("drillid_jobs{state=\"queued\"}"), Some(0.0));
    assert_eq!(http.metric("drillid_batches{state=\"pending\"}"), Some(0.0));
    // And a valid one is accepted.
    http.submit(SMALL);
    assert_eq!(
        http.get("/v1/jobs").json()["jobs"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
}

#[test]
fn a_crash_during_the_analysis_is_recovered_from_the_stored_realizations() {
    let b = bins();
    let dir = TempDir::new("recompute");
    let db = dir.path().join("db.sqlite");
    // The analysis waits (test hook) long enough for the crash to land in `analyzing`.
    let mut first = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--analysis-delay-ms", "600000"],
    );
    let http = first.client();
    let id = http.submit(SMALL);
    let mut workers: Vec<Worker> = (0..2)
        .map(|k| Worker::start(&b.worker, &first.url, 1, dir.path(), &format!("w{k}"), &[]))
        .collect();
    wait_for(LONG, POLL, || {
        (http.job(&id)["state"] == "analyzing").then_some(())
    })
    .expect("the job reaches analyzing");
    for w in &mut workers {
        w.kill();
    }
    let snapshot = "SELECT kind, delta_index, idx, conv, spectrum, omega_decimated, batch_id, attempt \
                    FROM realizations ORDER BY kind, delta_index, idx";
    let stored = query(&db, snapshot);
    first.kill(); // SIGKILL in the middle of `analyzing`
    assert_eq!(
        query(&db, "SELECT state FROM jobs"),
        vec![vec![Cell::Text("analyzing".into())]]
    );
    assert_eq!(
        query(&db, "SELECT COUNT(*) FROM results"),
        vec![vec![Cell::Int(0)]]
    );

    // Restarted (no workers, no delay): the analysis runs again from the stored rows.
    let second = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = second.client();
    follow(&http, &id);
    assert_result_is_reference(&http, &id, SMALL);
    assert!(
        second.log().contains("resuming the analysis"),
        "{}",
        second.log()
    );
    // Every row as it was: a done job keeps every series (docs/deploy.md, "The
    // database").
    assert_eq!(query(&db, snapshot), stored, "the realizations changed");
    drillid_tests::assert_prefixes_stored_once(&db, &id);
}

/// SMALL before it grew: two of its δ, half its realizations.
const SMALL_BEFORE_GROWTH: &str = r#"{
  "name": "small",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.03, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 20, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// SMALL analysed with the common-basis likelihood.
const SMALL_COMMON_BASIS: &str = r#"{
  "name": "small",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 40, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000, "likelihood": "common_basis"}
}"#;

/// A job run to done by a coordinator with two real workers of one thread each; the
/// processes live as long as this does.
pub(crate) struct Done {
    pub(crate) http: Http,
    pub(crate) id: String,
    _workers: Vec<Worker>,
    _coordinator: Coordinator,
    _dir: TempDir,
}

impl Done {
    pub(crate) fn run(name: &str, spec: &str) -> Done {
        let b = bins();
        let dir = TempDir::new(name);
        let c = Coordinator::start(
            &b.coordinator,
            &dir.path().join("db.sqlite"),
            "127.0.0.1:0",
            &[],
        );
        let http = c.client();
        let id = http.submit(spec);
        let workers: Vec<Worker> = (0..2)
            .map(|k| Worker::start(&b.worker, &c.url, 1, dir.path(), &format!("w{k}"), &[]))
            .collect();
        follow(&http, &id);
        Done {
            http,
            id,
            _workers: workers,
            _coordinator: c,
            _dir: dir,
        }
    }
}

/// Real workers that keep running while their job grows (their cached spec is the old
/// one: the grown job is known to them by a new revision) and a reanalysis through the
/// API: each result is the library's of the final spec, byte for byte.
#[test]
fn a_job_grown_then_reanalysed_under_running_workers_gives_the_librarys_bytes() {
    let done = Done::run("grow", SMALL_BEFORE_GROWTH);
    let (http, id) = (&done.http, &done.id);
    let grown = http
        .request(
            reqwest::Method::PATCH,
            &format!("/v1/jobs/{id}"),
            Some(br#"{"sampling": {"max_realizations": 40}, "deltas": [0.03, 0.06, 0.09]}"#),
        )
        .unwrap();
    assert_eq!(grown.status, 200, "{}", grown.text());
    assert_eq!(grown.json()["state"], "queued", "{}", grown.text());
    follow(http, id);
    assert_result_is_reference(http, id, SMALL);

    let asked = http.post(
        &format!("/v1/jobs/{id}/analyses"),
        br#"{"analysis": {"likelihood": "common_basis"}}"#,
    );
    assert_eq!(asked.status, 202, "{}", asked.text());
    let done = wait_for(LONG, POLL, || {
        let a = http.get(&format!("/v1/jobs/{id}/analyses/1")).json();
        (a["state"] != "analyzing").then_some(a)
    })
    .expect("the reanalysis ends");
    assert_eq!(done["state"], "done", "{done}");
    let again = http.get(&format!("/v1/jobs/{id}/analyses/1/result"));
    assert_eq!(again.status, 200, "{}", again.text());
    assert!(
        again.body == reference(SMALL_COMMON_BASIS),
        "the reanalysis differs from identify() of its spec"
    );
}
