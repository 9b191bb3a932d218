//! Fencing and duplicates against the real coordinator, with the
//! test playing the workers. The router-level test `stale_attempts_are_fenced_and_expired_leases_come_back`
//! (coordinator/tests/service/app.rs) shows the 409s and a retried upload; this one adds what
//! only the stored bytes can show: a late upload of a reclaimed lease — identical or
//! not — never replaces or doubles the stored copy, a repeat of an accepted upload is
//! idempotent, and a differing duplicate is recorded as a mismatch (the coordinator's
//! log and `/metrics` name the worker).

use std::path::Path;
use std::time::Duration;

use drillid_tests::{
    Cell, Coordinator, FakeWorker, TempDir, batch_parts, query, simulate, wait_for,
};
use shared::job::JobSpec;
use shared::protocol::{F64s, TaskOutput};

use crate::service::bins;

/// A job whose realizations take milliseconds: one δ, batches of two, a given
/// experiment spectrum (so the only fixed task is the deterministic run).
pub(crate) const TINY: &str = r#"{"name": "tiny",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
  "deltas": [0.05],
  "experiment": {"spectrum": {"values": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]}},
  "sampling": {"batch_size": 2, "min_realizations": 2, "max_realizations": 4, "window": 1, "tol": 0.5},
  "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8}}"#;

/// Every stored realization of the database, every column but `id` and `stored_at`.
fn stored_rows(db: &Path) -> Vec<Vec<Cell>> {
    query(
        db,
        "SELECT job_id, kind, delta_index, idx, conv, g, stats, batch_id, attempt, worker_id, \
         spectrum, omega_decimated, record FROM realizations ORDER BY job_id, kind, delta_index, idx",
    )
}

/// `outputs` with the first spectrum value nudged by one ulp: what a faulty worker (or a
/// different build) would send.
fn nudged(outputs: &[TaskOutput]) -> Vec<TaskOutput> {
    let mut out = outputs.to_vec();
    let mut values = out[0].output.spectrum.values();
    values[0] = f64::from_bits(values[0].to_bits() + 1);
    out[0].output.spectrum = F64s::from_values(&values);
    out
}

#[test]
fn a_reclaimed_lease_fences_its_old_holder_and_duplicates_are_verified_bit_for_bit() {
    let b = bins();
    let dir = TempDir::new("fencing");
    let db = dir.path().join("db.sqlite");
    let c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lease-seconds", "0.5"],
    );
    let http = c.client();
    let id = http.submit(TINY);
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let a = FakeWorker::new(&http, "worker-a");
    let bw = FakeWorker::new(&http, "worker-b");

    // The deterministic run, uploaded at once.
    let det = a.claim_batch().expect("the deterministic batch");
    let (det_id, det_attempt, det_tasks) = batch_parts(&det);
    let r = a.upload(det_id, det_attempt, &simulate(&job, &det_tasks));
    assert_eq!(r.status, 200, "{}", r.text());

    // a takes the sample batch and goes silent; its lease expires and b gets it.
    let first = a.claim_batch().expect("a sample batch");
    let (batch, a1, tasks) = batch_parts(&first);
    let outputs = simulate(&job, &tasks);
    let second = wait_for(Duration::from_secs(30), Duration::from_millis(50), || {
        bw.claim_batch()
            .filter(|b| b["batch_id"].as_i64() == Some(batch))
    })
    .expect("the expired batch is offered again");
    let a2 = second["attempt"].as_i64().unwrap();
    assert_eq!(a2, a1 + 1);

    // The old holder is fenced: 409 on heartbeat and upload, nothing stored.
    let before = stored_rows(&db);
    let r = a.heartbeat(batch, a1);
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(r.json()["detail"]["reason"], "stale");
    let r = a.upload(batch, a1, &outputs);
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(r.json()["detail"]["reason"], "stale");
    assert_eq!(stored_rows(&db), before, "a stale upload wrote something");
    assert_eq!(before.len(), 1, "only the deterministic run is stored");

    // The new holder heartbeats and uploads.
    let r = bw.heartbeat(batch, a2);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["action"], "continue");
    let r = bw.upload(batch, a2, &outputs);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["stored"], 2);
    let stored = stored_rows(&db);
    assert_eq!(stored.len(), 3);
    for row in &stored[1..] {
        assert_eq!(row[8], Cell::Int(a2), "stored by attempt {a2}");
        assert_eq!(row[9], Cell::Text("worker-b".into()));
    }

    // a's late upload, identical: still 409, verified equal, nothing replaced or added.
    let r = a.heartbeat(batch, a1);
    assert_eq!(r.status, 409, "{}", r.text());
    let r = a.upload(batch, a1, &outputs);
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(r.json()["detail"]["mismatches"], 0);
    assert_eq!(stored_rows(&db), stored);
    assert_eq!(http.metric("drillid_duplicate_mismatches_total"), Some(0.0));

    // a's late upload with other bytes: 409, the stored copy kept, a mismatch of worker-a.
    let r = a.upload(batch, a1, &nudged(&outputs));
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(r.json()["detail"]["mismatches"], 1);
    assert_eq!(
        stored_rows(&db),
        stored,
        "a differing late upload replaced data"
    );
    assert_eq!(http.metric("drillid_duplicate_mismatches_total"), Some(1.0));
    assert_eq!(
        http.metric("drillid_duplicate_mismatches_by_worker_total{worker=\"worker-a\"}"),
        Some(1.0)
    );

    // b repeats its accepted upload: idempotent.
    let r = bw.upload(batch, a2, &outputs);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["already_accepted"], true);
    assert_eq!(r.json()["stored"], 0);
    assert_eq!(stored_rows(&db), stored);
    assert_eq!(http.metric("drillid_duplicate_mismatches_total"), Some(1.0));

    // b repeats it with other bytes: refused as a mismatch, counted, b named.
    let r = bw.upload(batch, a2, &nudged(&outputs));
    assert_eq!(r.status, 409, "{}", r.text());
    assert_eq!(r.json()["detail"]["reason"], "mismatch");
    assert_eq!(stored_rows(&db), stored, "a differing repeat replaced data");
    assert_eq!(http.metric("drillid_duplicate_mismatches_total"), Some(2.0));
    assert_eq!(
        http.metric("drillid_duplicate_mismatches_by_worker_total{worker=\"worker-b\"}"),
        Some(1.0)
    );
    let log = wait_for(Duration::from_secs(10), Duration::from_millis(50), || {
        let log = c.log();
        (log.matches("differs from the stored copy").count() >= 2).then_some(log)
    })
    .expect("the mismatches are logged");
    for worker in ["worker-a", "worker-b"] {
        assert!(
            log.lines()
                .any(|l| l.contains("differs from the stored copy") && l.contains(worker)),
            "the log does not name {worker}:\n{log}"
        );
    }

    // The job saw each realization once.
    let view = http.job(&id);
    assert_eq!(view["progress"]["realizations_done"], 3, "{view}");
    assert_eq!(view["deltas"][0]["realizations"], 2, "{view}");
}
