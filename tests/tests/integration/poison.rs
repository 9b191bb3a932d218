//! Poison work and bad workers against the real coordinator, with the
//! test playing the workers: an upload of the wrong size, with non-finite values, that
//! does not parse, or for a batch that does not exist is refused with a 4xx whose JSON
//! names what is wrong, and the batch is offered again at once (the lease is 600 s: it
//! cannot have expired); the third failed attempt of a batch fails its job, and the
//! job's error names the δ, the batch, every attempt and its worker.

use std::time::Duration;

use drillid_tests::{
    Cell, Coordinator, FakeWorker, Http, TempDir, batch_parts, query, simulate, upload_body,
};
use serde_json::Value;
use shared::job::{JobSpec, PreparedJob};
use shared::protocol::{F64s, TaskOutput};

use crate::fencing::TINY;
use crate::service::bins;

/// A worker claims, and the batch it gets must be `batch` again, with the next attempt.
fn reclaim(w: &FakeWorker, batch: i64, attempt: i64) -> (i64, Vec<shared::identification::Task>) {
    let again = w
        .claim_within(Duration::from_secs(5))
        .unwrap_or_else(|| panic!("batch {batch} was not offered again"));
    let (id, next, tasks) = batch_parts(&again);
    assert_eq!((id, next), (batch, attempt + 1), "{again}");
    (next, tasks)
}

fn with_spectrum(outputs: &[TaskOutput], f: impl Fn(&mut Vec<f64>)) -> Vec<TaskOutput> {
    let mut out = outputs.to_vec();
    let mut values = out[0].output.spectrum.values();
    f(&mut values);
    out[0].output.spectrum = F64s::from_values(&values);
    out
}

/// Submit TINY, upload its deterministic run (the first job's: the later ones read it,
/// docs/api.md "Reuse across jobs"), and claim its sample batch as `w`.
fn job_at_its_sample_batch(
    http: &Http,
    job: &PreparedJob,
    w: &FakeWorker,
) -> (String, i64, i64, Vec<TaskOutput>) {
    let id = http.submit(TINY);
    let reused = http.job(&id)["progress"]["reused"].as_i64().unwrap();
    if reused == 0 {
        let det = w.claim_batch().expect("the deterministic batch");
        let (det_id, det_attempt, det_tasks) = batch_parts(&det);
        assert_eq!(det_tasks.len(), 1);
        let r = w.upload(det_id, det_attempt, &simulate(job, &det_tasks));
        assert_eq!(r.status, 200, "{}", r.text());
    } else {
        assert_eq!(reused, 1, "only the deterministic run is stored");
    }
    let s = w.claim_batch().expect("the sample batch");
    let (batch, attempt, tasks) = batch_parts(&s);
    assert_eq!(tasks.len(), 2);
    (id, batch, attempt, simulate(job, &tasks))
}

fn assert_refused(r: &drillid_tests::Response, status: u16, field: &str, says: &str, then: &str) {
    assert_eq!(r.status, status, "{}", r.text());
    let e: Value = r.json();
    assert_eq!(e["detail"]["field"], field, "{e}");
    assert_eq!(e["detail"]["batch_is"], then, "{e}");
    assert!(
        e["error"].as_str().is_some_and(|m| m.contains(says)),
        "the error does not say '{says}': {e}"
    );
}

#[test]
fn bad_uploads_are_refused_and_offered_again_and_a_third_failure_fails_the_job() {
    let b = bins();
    let dir = TempDir::new("poison");
    let db = dir.path().join("db.sqlite");
    let c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lease-seconds", "600"],
    );
    let http = c.client();
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let w: Vec<FakeWorker> = (0..8)
        .map(|k| FakeWorker::new(&http, &format!("bad-{k}")))
        .collect();

    // Unknown batches: 404 with a JSON error, for every call of the protocol.
    let r = w[0].upload(987_654, 1, &[]);
    assert_eq!(r.status, 404, "{}", r.text());
    assert_eq!(r.json()["detail"]["reason"], "not_found");
    assert!(r.json()["error"].as_str().unwrap().contains("987654"));
    assert_eq!(w[0].heartbeat(987_654, 1).status, 404);
    assert_eq!(w[0].fail(987_654, 1, "x").status, 404);
    assert_eq!(w[0].release(987_654, 1).json()["released"], false);

    // Job A: three bad attempts of its sample batch.
    let (id_a, batch, a1, good) = job_at_its_sample_batch(&http, &job, &w[0]);
    let short = with_spectrum(&good, |v| {
        v.pop();
    });
    let r = w[0].upload(batch, a1, &short);
    assert_refused(
        &r,
        422,
        "outputs[0].output.spectrum",
        "7 spectrum values",
        "offered_again",
    );
    let (a2, _) = reclaim(&w[1], batch, a1);
    let nan = with_spectrum(&good, |v| v[3] = f64::NAN);
    let r = w[1].upload(batch, a2, &nan);
    assert_refused(
        &r,
        422,
        "outputs[0].output.spectrum",
        "non-finite",
        "offered_again",
    );
    let (a3, _) = reclaim(&w[2], batch, a2);
    let r = w[2].fail(batch, a3, "the simulation diverged");
    assert_eq!(r.status, 200, "{}", r.text());
    let view = http.job(&id_a);
    assert_eq!(view["state"], "failed", "{view}");
    let error = view["error"].as_str().expect("the job's error");
    for needle in [
        "δ = 0.05",
        "deltas[0]",
        &format!("batch {batch}"),
        "failed on 3 attempts",
        &format!("attempt {a1} by worker 'bad-0'"),
        "7 spectrum values",
        &format!("attempt {a2} by worker 'bad-1'"),
        "non-finite",
        &format!("attempt {a3} by worker 'bad-2'"),
        "the simulation diverged",
    ] {
        assert!(
            error.contains(needle),
            "the job's error lacks '{needle}': {error}"
        );
    }
    // The δ itself is marked failed, with the same error.
    assert_eq!(view["deltas"][0]["failed"], true, "{view}");
    assert_eq!(view["deltas"][0]["error"].as_str(), Some(error));
    assert!(w[3].claim_batch().is_none(), "a failed job offers nothing");
    let rows = query(
        &db,
        &format!("SELECT state, failures FROM batches WHERE id = {batch}"),
    );
    assert_eq!(
        rows,
        vec![vec![Cell::Text("cancelled".into()), Cell::Int(3)]]
    );
    let samples = query(
        &db,
        "SELECT COUNT(*) FROM realizations WHERE kind = 'sample'",
    );
    assert_eq!(
        samples[0][0],
        Cell::Int(0),
        "a refused upload stored something"
    );

    // Job B: an unreadable upload, infinities, a wrong number of outputs: failed too.
    let (id_b, batch, b1, good) = job_at_its_sample_batch(&http, &job, &w[4]);
    let mut body: Value = serde_json::from_slice(&upload_body("bad-4", b1, &good)).unwrap();
    body["outputs"][1]["output"]["spectrum"] = Value::String("AAAAAAAAAA==".into()); // 7 bytes
    let r = w[4].upload_raw(batch, body.to_string().as_bytes());
    assert_refused(&r, 400, "body", "whole number of f64", "offered_again");
    let (b2, _) = reclaim(&w[5], batch, b1);
    let inf = with_spectrum(&good, |v| v[0] = f64::INFINITY);
    let r = w[5].upload(batch, b2, &inf);
    assert_refused(
        &r,
        422,
        "outputs[0].output.spectrum",
        "non-finite",
        "offered_again",
    );
    let (b3, _) = reclaim(&w[6], batch, b2);
    let r = w[6].upload(batch, b3, &good[..1]);
    assert_refused(
        &r,
        422,
        "outputs",
        "1 outputs for a batch of 2 tasks",
        "job_failed",
    );
    let view = http.job(&id_b);
    assert_eq!(view["state"], "failed", "{view}");
    let error = view["error"].as_str().unwrap();
    for worker in ["bad-4", "bad-5", "bad-6"] {
        assert!(error.contains(&format!("by worker '{worker}'")), "{error}");
    }

    // Job C: two bad attempts, then a good one is stored.
    let (id_c, batch, c1, good) = job_at_its_sample_batch(&http, &job, &w[7]);
    let mut wrong_task = good.clone();
    wrong_task[1].task = wrong_task[0].task;
    let r = w[7].upload(batch, c1, &wrong_task);
    assert_refused(&r, 422, "outputs[1].task", "listed twice", "offered_again");
    let (c2, _) = reclaim(&w[1], batch, c1);
    let neg_inf = {
        let mut o = good.clone();
        let mut v = o[1].output.omega_decimated.values();
        v[0] = f64::NEG_INFINITY;
        o[1].output.omega_decimated = F64s::from_values(&v);
        o
    };
    let r = w[1].upload(batch, c2, &neg_inf);
    assert_refused(
        &r,
        422,
        "outputs[1].output.omega_decimated",
        "non-finite",
        "offered_again",
    );
    let (c3, _) = reclaim(&w[2], batch, c2);
    let r = w[2].upload(batch, c3, &good);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["stored"], 2);
    let view = http.job(&id_c);
    assert!(
        matches!(
            view["state"].as_str(),
            Some("running" | "analyzing" | "done")
        ),
        "{view}"
    );
    assert_eq!(view["deltas"][0]["realizations"], 2, "{view}");
    assert_eq!(view["deltas"][0]["failed"], false, "{view}");
    assert_eq!(view["error"], Value::Null);

    // What /metrics counted.
    assert_eq!(http.metric("drillid_uploads_invalid_total"), Some(7.0));
    assert_eq!(http.metric("drillid_jobs{state=\"failed\"}"), Some(2.0));
    let log = c.log();
    assert!(
        log.lines()
            .any(|l| l.contains("invalid upload refused") && l.contains("bad-1")),
        "{log}"
    );
}
