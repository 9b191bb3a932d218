//! The router without a socket (`tower::ServiceExt::oneshot`): authentication (401
//! without a valid token, 403 with the other kind's), refusal of invalid jobs, pages of
//! the job list, and the lease protocol's fencing (stale attempts get 409 and change
//! nothing, an expired lease is offered again with a new attempt, a retried upload is
//! idempotent).

use crate::common;

use std::time::Duration;

use serde_json::{Value, json};

use axum::body::Body;
use axum::http::Request;
use axum::http::StatusCode;
use common::{
    TINY, assert_tally_matches_rows, call, claim, claim_body, fixture, get_bytes, send, upload,
    upload_body,
};
use coordinator::Settings;
use coordinator::protocol::{TaskOutput, UploadRequest, WireOutput};
use shared::identification::Task;
use shared::job::JobSpec;

#[tokio::test]
async fn tokens_guard_their_own_endpoints() {
    let f = fixture(Settings {
        client_token: Some("client-secret".into()),
        worker_token: Some("worker-secret".into()),
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    assert_eq!(
        call(s, "GET", "/healthz", None, None).await.0,
        StatusCode::OK
    );
    assert_eq!(
        call(s, "GET", "/metrics", None, None).await.0,
        StatusCode::OK
    );
    let (status, body) = call(s, "GET", "/v1/jobs", None, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert!(body["error"].is_string());
    assert_eq!(body["detail"]["field"], "authorization");
    assert_eq!(
        call(s, "GET", "/v1/jobs", Some("not-a-token"), None)
            .await
            .0,
        StatusCode::UNAUTHORIZED
    );
    // The other kind's token: known, but not for this endpoint.
    let (status, body) = call(s, "GET", "/v1/jobs", Some("worker-secret"), None).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    assert!(
        !body.to_string().contains("worker-secret"),
        "the token is not echoed"
    );
    assert_eq!(
        call(s, "GET", "/v1/jobs", Some("client-secret"), None)
            .await
            .0,
        StatusCode::OK
    );
    let claim = Some(claim_body("w"));
    assert_eq!(
        call(
            s,
            "POST",
            "/v1/work/claim",
            Some("client-secret"),
            claim.clone()
        )
        .await
        .0,
        StatusCode::FORBIDDEN
    );
    assert_eq!(
        call(s, "POST", "/v1/work/claim", None, claim.clone())
            .await
            .0,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        call(s, "POST", "/v1/work/claim", Some("worker-secret"), claim)
            .await
            .0,
        StatusCode::OK
    );
    assert_eq!(
        call(s, "GET", "/nope", None, None).await.0,
        StatusCode::NOT_FOUND
    );
    // The figures are the client API's: its token, and 404 for an unknown job behind it.
    for path in [
        "/v1/jobs/no-such-job/figures",
        "/v1/jobs/no-such-job/figures/fig3b-likelihood.svg",
    ] {
        assert_eq!(
            call(s, "GET", path, None, None).await.0,
            StatusCode::UNAUTHORIZED,
            "{path}"
        );
        assert_eq!(
            call(s, "GET", path, Some("worker-secret"), None).await.0,
            StatusCode::FORBIDDEN,
            "{path}"
        );
        assert_eq!(
            call(s, "GET", path, Some("client-secret"), None).await.0,
            StatusCode::NOT_FOUND,
            "{path}"
        );
    }
}

#[tokio::test]
async fn an_invalid_job_names_its_field_and_stores_nothing() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let bad = TINY.replace("\"deltas\": [0.05]", "\"deltas\": [0.05, 0.01]");
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some(bad)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(body["detail"]["field"], "deltas[1]");
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some("{\"model\": 3}".into())).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(body["detail"]["field"], "model");
    assert!(
        body["error"].as_str().unwrap().starts_with("model: "),
        "{body}"
    );
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some("{\"model\": ".into())).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(body["detail"]["field"], "body");
    assert!(s.store().list_jobs().await.unwrap().is_empty());
    let counts = s.store().count_rows().await.unwrap();
    assert_eq!(counts, coordinator::store::Counts::default());
    assert_tally_matches_rows(s).await;
}

/// `--max-analysis-memory-mib`: a job whose analysis may need more is refused at submit
/// (422 naming `sampling.max_realizations`, with the estimate and the bound), and
/// nothing is stored; a job within it is accepted. TINY at max_realizations 4 needs
/// 35 MB + 6 × 8 B × (7.5 × 8 + 2 × 200) ≈ 35.02 MB; at 200 000 … it needs ≈ 4.4 GB.
#[tokio::test]
async fn a_job_beyond_the_analysis_memory_bound_is_refused_and_nothing_is_stored() {
    let f = fixture(Settings {
        max_analysis_memory: Some(64 << 20),
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    let big = TINY
        .replace("\"max_realizations\": 4", "\"max_realizations\": 100000")
        .replace("\"deltas\": [0.05]", "\"deltas\": [0.05, 0.06]");
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some(big)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["detail"]["field"], "sampling.max_realizations");
    let message = body["error"].as_str().unwrap();
    assert!(
        message.contains("--max-analysis-memory-mib 64") && message.contains("200002 realizations"),
        "{message}"
    );
    assert_eq!(
        s.store().count_rows().await.unwrap(),
        coordinator::store::Counts::default()
    );
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    assert_tally_matches_rows(s).await;
}

/// The browser's side of the cross-site rule: a submit whose `Origin` is the
/// coordinator's own (the pages) is accepted; the same from another port is 403 and stores
/// nothing (the hostile cases hold the rest).
#[tokio::test]
async fn a_same_origin_write_is_accepted_and_a_cross_origin_one_is_not() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let submit = |origin: &'static str| {
        Request::builder()
            .method("POST")
            .uri("/v1/jobs")
            .header("host", "127.0.0.1:8080")
            .header("origin", origin)
            .header("content-type", "application/json")
            .body(Body::from(TINY))
            .unwrap()
    };
    let (status, body) = send(s, submit("http://127.0.0.1:9999")).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    assert_eq!(body["detail"]["field"], "origin");
    assert_eq!(
        s.store().count_rows().await.unwrap(),
        coordinator::store::Counts::default()
    );
    let (status, body) = send(s, submit("http://127.0.0.1:8080")).await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
}

/// `GET /v1/jobs` in pages: `limit`, `after`, `next_after`; the fields of docs/api.md kept.
#[tokio::test]
async fn job_lists_come_in_pages() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let mut ids = Vec::new();
    for _ in 0..5 {
        let (status, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
        assert_eq!(status, StatusCode::CREATED, "{created}");
        ids.push(created["id"].as_str().unwrap().to_string());
    }
    // Without parameters: every job (fewer than a default page), oldest first.
    let (status, all) = call(s, "GET", "/v1/jobs", None, None).await;
    assert_eq!(status, StatusCode::OK);
    let listed: Vec<&str> = all["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["id"].as_str().unwrap())
        .collect();
    assert_eq!(listed, ids);
    for key in ["id", "name", "state", "created_at"] {
        assert!(all["jobs"][0][key].is_string(), "{key}: {all}");
    }
    assert_eq!(all["next_after"], Value::Null);

    // Pages of 2, following next_after.
    let mut seen = Vec::new();
    let mut path = "/v1/jobs?limit=2".to_string();
    let mut pages = 0;
    loop {
        let (status, page) = call(s, "GET", &path, None, None).await;
        assert_eq!(status, StatusCode::OK, "{page}");
        let jobs = page["jobs"].as_array().unwrap();
        assert!(jobs.len() <= 2);
        seen.extend(jobs.iter().map(|j| j["id"].as_str().unwrap().to_string()));
        pages += 1;
        match page["next_after"].as_str() {
            Some(next) => path = format!("/v1/jobs?limit=2&after={next}"),
            None => break,
        }
    }
    assert_eq!(seen, ids);
    assert_eq!(pages, 3);

    // Bad parameters name themselves.
    for (query, field) in [
        ("limit=0", "limit"),
        ("limit=1001", "limit"),
        ("limit=ten", "limit"),
        ("after=..%2F..%2Fetc", "after"),
        ("after=ffffffffffffffffff", "after"),
        ("limit=1&limit=2", "limit"),
        ("offset=3", "query"),
    ] {
        let (status, body) = call(s, "GET", &format!("/v1/jobs?{query}"), None, None).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{query}: {body}");
        assert_eq!(body["detail"]["field"], field, "{query}: {body}");
    }
}

#[tokio::test]
async fn stale_attempts_are_fenced_and_expired_leases_come_back() {
    let f = fixture(Settings {
        lease: Duration::from_millis(300),
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    let (status, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();

    // The fixed task (the experiment is a given spectrum: only the deterministic run).
    let (_, c) = call(s, "POST", "/v1/work/claim", None, Some(claim_body("a"))).await;
    let det = &c["batch"];
    assert_eq!(det["tasks"], json!(["deterministic"]));
    assert!(det["spec"].is_object(), "the first claim carries the spec");
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(job["state"], "running");

    // Worker a takes the first sample batch and goes silent; its lease expires.
    let (_, c1) = call(s, "POST", "/v1/work/claim", None, Some(claim_body("a"))).await;
    let b1 = c1["batch"]["batch_id"].as_i64().unwrap();
    let a1 = c1["batch"]["attempt"].as_i64().unwrap();
    let tasks: Vec<Task> = serde_json::from_value(c1["batch"]["tasks"].clone()).unwrap();
    tokio::time::sleep(Duration::from_millis(400)).await;
    // Claim order puts the expired batch (lowest index) first again, for worker b.
    let mut c2 = Value::Null;
    for _ in 0..4 {
        let (_, c) = call(s, "POST", "/v1/work/claim", None, Some(claim_body("b"))).await;
        if c["batch"]["batch_id"].as_i64() == Some(b1) {
            c2 = c;
            break;
        }
    }
    let a2 = c2["batch"]["attempt"]
        .as_i64()
        .expect("the expired batch is offered again");
    assert_eq!(a2, a1 + 1);

    // a's writes are now stale: 409, nothing stored.
    let hb = json!({"worker_id": "a", "attempt": a1}).to_string();
    let (status, body) = call(
        s,
        "POST",
        &format!("/v1/work/batches/{b1}/heartbeat"),
        None,
        Some(hb),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    let stale = upload_body("a", a1, &tasks);
    let (status, _) = call(
        s,
        "POST",
        &format!("/v1/work/batches/{b1}/result"),
        None,
        Some(stale),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT);
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(job["progress"]["realizations_done"], 0);

    // b heartbeats and uploads; a retry of the same upload is accepted once.
    let hb = json!({"worker_id": "b", "attempt": a2}).to_string();
    let (status, body) = call(
        s,
        "POST",
        &format!("/v1/work/batches/{b1}/heartbeat"),
        None,
        Some(hb),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["action"], "continue");
    let fresh = upload_body("b", a2, &tasks);
    let (status, body) = call(
        s,
        "POST",
        &format!("/v1/work/batches/{b1}/result"),
        None,
        Some(fresh.clone()),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["stored"], 2);
    let (status, body) = call(
        s,
        "POST",
        &format!("/v1/work/batches/{b1}/result"),
        None,
        Some(fresh),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(body["already_accepted"], true);
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(job["deltas"][0]["realizations"], 2);
    let (_, metrics) = call(s, "GET", "/metrics", None, None).await;
    let metrics = metrics.as_str().unwrap().to_string();
    assert!(
        metrics.contains("drillid_lease_expiries_total 1")
            || metrics.contains("drillid_lease_expiries_total 2"),
        "{metrics}"
    );

    // Cancelling: the next heartbeat of a holder says stop.
    let (_, c3) = call(s, "POST", "/v1/work/claim", None, Some(claim_body("b"))).await;
    let (b3, a3) = (
        c3["batch"]["batch_id"].as_i64().unwrap(),
        c3["batch"]["attempt"].as_i64().unwrap(),
    );
    assert!(
        c3["batch"]["spec"].is_object(),
        "no known_jobs in the claim: the spec comes along"
    );
    let row = s.store().job_by_uid(&id).await.unwrap().unwrap().id;
    assert!(s.service.scheduler().is_cached(row));
    let (status, _) = call(s, "DELETE", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(
        !s.service.scheduler().is_cached(row),
        "the service's cancel drops the prepared job"
    );
    let hb = json!({"worker_id": "b", "attempt": a3}).to_string();
    let (_, body) = call(
        s,
        "POST",
        &format!("/v1/work/batches/{b3}/heartbeat"),
        None,
        Some(hb),
    )
    .await;
    assert_eq!(body["action"], "stop");
    let (status, body) = call(s, "GET", &format!("/v1/jobs/{id}/result"), None, None).await;
    assert_eq!(status, StatusCode::CONFLICT);
    assert_eq!(body["detail"]["state"], "cancelled");
    assert_tally_matches_rows(s).await;
}

/// The output a worker uploads for a sample the solver could not finish at any step.
fn failed_output(job: &shared::job::PreparedJob, task: Task, reason: &str) -> TaskOutput {
    let Task::Sample { delta_index, index } = task else {
        panic!("only samples fail: {task:?}")
    };
    let g = shared::random::realization_matrix(
        Some(job.deltas[delta_index]),
        shared::random::streams::Domain::Simulation,
        job.spec.sampling.seed,
        index,
    );
    let output = shared::identification::RealizationOutput {
        spectrum: Vec::new(),
        conv: 0.0,
        omega_decimated: Vec::new(),
        g,
        stats: Default::default(),
        refined_dt: Some(job.model.params.dt / 32.0),
        stick: false,
        failure: Some(reason.to_string()),
        channels: None,
    };
    TaskOutput {
        task,
        output: WireOutput::from_output(&output),
        record: None,
    }
}

fn body_of(worker: &str, attempt: i64, outputs: Vec<TaskOutput>) -> String {
    serde_json::to_string(&UploadRequest {
        worker_id: worker.into(),
        attempt,
        outputs,
    })
    .unwrap()
}

#[tokio::test]
async fn a_failed_sample_is_stored_skipped_by_the_rule_and_reported_in_the_result() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let (status, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();

    // Realization 0 fails at every step; the others finish.
    let reason = "Newton did not converge at t = 12.3 s (at dt = 3.125e-5 s, after 5 re-runs at half the step)";
    let mut uploads = 0;
    while let Some((batch, attempt, tasks)) = claim(s, "w").await {
        let outputs: Vec<TaskOutput> = tasks
            .iter()
            .map(|&task| match task {
                Task::Sample { index: 0, .. } => failed_output(&job, task, reason),
                _ => serde_json::from_str::<UploadRequest>(&upload_body("w", attempt, &[task]))
                    .unwrap()
                    .outputs
                    .remove(0),
            })
            .collect();
        let (status, body) = upload(s, batch, body_of("w", attempt, outputs.clone())).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        if tasks.contains(
            &(Task::Sample {
                delta_index: 0,
                index: 0,
            }),
        ) {
            // A repeat with another failure text is a mismatch, not a second copy.
            let mut other = outputs.clone();
            let k = tasks
                .iter()
                .position(|t| matches!(t, Task::Sample { index: 0, .. }))
                .unwrap();
            other[k] = failed_output(&job, tasks[k], "another reason");
            let (status, body) = upload(s, batch, body_of("w", attempt, other)).await;
            assert_eq!(status, StatusCode::CONFLICT, "{body}");
            assert_eq!(body["detail"]["reason"], "mismatch", "{body}");
            // And one with another refined step too.
            let mut other = outputs.clone();
            let mut o = failed_output(&job, tasks[k], reason);
            o.output.refined_dt = Some(job.model.params.dt / 16.0);
            other[k] = o;
            let (status, body) = upload(s, batch, body_of("w", attempt, other)).await;
            assert_eq!(status, StatusCode::CONFLICT, "{body}");
        }
        uploads += 1;
        assert!(uploads < 20, "the job never stops asking");
    }
    let mut view = Value::Null;
    for _ in 0..600 {
        view = call(s, "GET", &format!("/v1/jobs/{id}"), None, None)
            .await
            .1;
        if view["state"] != "running" && view["state"] != "analyzing" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(view["state"], "done", "{view}");
    let row = s.store().job_by_uid(&id).await.unwrap().unwrap().id;
    assert!(
        !s.service.scheduler().is_cached(row),
        "the end of the analysis drops the prepared job"
    );
    assert_eq!(view["deltas"][0]["failed_realizations"], 1, "{view}");
    assert_eq!(view["deltas"][0]["failed"], false, "{view}");
    let (status, result) = call(s, "GET", &format!("/v1/jobs/{id}/result"), None, None).await;
    assert_eq!(status, StatusCode::OK);
    let d = &result["deltas"][0];
    assert_eq!(d["failed"], json!([{"index": 0, "reason": reason}]), "{d}");
    let drawn = d["drawn"].as_u64().unwrap() as usize;
    assert_eq!(d["n_s"].as_u64().unwrap() as usize, drawn - 1, "{d}");
    assert_eq!(view["deltas"][0]["n_s"], d["n_s"]);

    // The service's result is the library's analysis of the same outputs, byte for byte.
    let (det, record) = job.run(Task::Deterministic).unwrap();
    let samples: Vec<_> = (0..drawn as u64)
        .map(|index| {
            let task = Task::Sample {
                delta_index: 0,
                index,
            };
            if index == 0 {
                failed_output(&job, task, reason).output.to_output()
            } else {
                job.run(task).unwrap().0
            }
        })
        .collect();
    let expected = shared::identification::analyze(
        &job,
        &[samples],
        (&det, &record),
        &Default::default(),
        shared::identification::NumericsRecord::this_process(),
    )
    .unwrap();
    assert_eq!(result, serde_json::to_value(&expected).unwrap());
    assert_tally_matches_rows(s).await;
}

#[tokio::test]
async fn a_delta_without_enough_usable_realizations_fails_the_job() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let (_, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    let id = created["id"].as_str().unwrap().to_string();
    let (batch, attempt, tasks) = claim(s, "w").await.unwrap();
    assert_eq!(tasks, vec![Task::Deterministic]);

    // Only a sample can be uploaded as failed.
    let mut det =
        serde_json::from_str::<UploadRequest>(&upload_body("w", attempt, &tasks)).unwrap();
    det.outputs[0].output.failure = Some("no".into());
    let (status, body) = upload(s, batch, serde_json::to_string(&det).unwrap()).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(
        body["detail"]["field"], "outputs[0].output.failure",
        "{body}"
    );
    let (batch, attempt, tasks) = claim(s, "w").await.unwrap();
    assert_eq!(tasks, vec![Task::Deterministic], "offered again");
    let (status, body) = upload(s, batch, upload_body("w", attempt, &tasks)).await;
    assert_eq!(status, StatusCode::OK, "{body}");

    // A failed sample carries no spectrum.
    let (batch, attempt, tasks) = claim(s, "w").await.unwrap();
    let mut outputs: Vec<TaskOutput> = tasks
        .iter()
        .map(|&t| failed_output(&job, t, "diverged"))
        .collect();
    let real =
        serde_json::from_str::<UploadRequest>(&upload_body("w", attempt, &tasks[..1])).unwrap();
    outputs[0].output.spectrum = real.outputs[0].output.spectrum.clone();
    let (status, body) = upload(s, batch, body_of("w", attempt, outputs)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(
        body["detail"]["field"], "outputs[0].output.spectrum",
        "{body}"
    );

    // Every realization fails: after 2 × max_realizations = 8 the δ is given up.
    let mut drawn = 0;
    while let Some((batch, attempt, tasks)) = claim(s, "w").await {
        drawn += tasks.len();
        let outputs = tasks
            .iter()
            .map(|&t| failed_output(&job, t, "diverged"))
            .collect();
        let (status, body) = upload(s, batch, body_of("w", attempt, outputs)).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert!(drawn <= 8, "more than the cap was drawn");
    }
    assert_eq!(drawn, 8);
    let (_, view) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(view["state"], "failed", "{view}");
    let d = &view["deltas"][0];
    assert_eq!(d["failed"], true, "{view}");
    assert_eq!(d["failed_realizations"], 8, "{view}");
    let error = view["error"].as_str().unwrap();
    assert!(
        error.contains("only 0 of its first 8 realizations are usable"),
        "{error}"
    );
    assert_eq!(d["error"], view["error"]);
    let row = s.store().job_by_uid(&id).await.unwrap().unwrap().id;
    assert!(
        !s.service.scheduler().is_cached(row),
        "a failed job's prepared form is dropped"
    );
    assert_tally_matches_rows(s).await;
}

/// `/metrics` from memory: rows by state as the tally keeps them, requests by matched
/// route and status, the build, the workers seen within the death timeout; and the
/// tally survives a restart (counted again from the rows).
#[tokio::test]
async fn metrics_name_routes_build_and_active_workers() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let (status, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    assert_eq!(
        uuid::Uuid::parse_str(&id).unwrap().get_version_num(),
        7,
        "new ids are UUID v7: {id}"
    );
    call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    call(s, "GET", "/v1/jobs/no-such-job", None, None).await;
    call(s, "GET", "/nope", None, None).await;
    let (_, c) = call(s, "POST", "/v1/work/claim", None, Some(claim_body("w-1"))).await;
    assert!(c["batch"].is_object(), "{c}");
    let (_, metrics) = call(s, "GET", "/metrics", None, None).await;
    let text = metrics.as_str().unwrap().to_string();
    for line in [
        r#"drillid_http_requests_total{method="POST",route="/v1/jobs",status="201"} 1"#,
        r#"drillid_http_requests_total{method="GET",route="/v1/jobs/{id}",status="200"} 1"#,
        r#"drillid_http_requests_total{method="GET",route="/v1/jobs/{id}",status="404"} 1"#,
        r#"drillid_http_requests_total{method="GET",route="unmatched",status="404"} 1"#,
        r#"drillid_http_requests_total{method="POST",route="/v1/work/claim",status="200"} 1"#,
        r#"drillid_jobs{state="running"} 1"#,
        r#"drillid_batches{state="leased"} 1"#,
        r#"drillid_realizations 0"#,
        r#"drillid_workers_active 1"#,
        r#"drillid_claims_total 1"#,
    ] {
        assert!(text.contains(&format!("{line}\n")), "{line} not in\n{text}");
    }
    assert!(
        text.contains(&format!(
            "drillid_build_info{{version=\"{}\",protocol=\"{}\",commit=\"{}\",numerics=\"{}\"}} 1\n",
            env!("CARGO_PKG_VERSION"),
            coordinator::protocol::PROTOCOL_VERSION,
            shared::identification::build_commit(),
            shared::numerics::fingerprint(),
        )),
        "{text}"
    );
    assert_tally_matches_rows(s).await;

    // A restart counts the rows again, and remembers the worker as recently seen.
    let store = coordinator::store::Store::open(&f.db).await.unwrap();
    let again = coordinator::AppState::start(store, Settings::default())
        .await
        .unwrap();
    assert_eq!(
        again.store().tally().snapshot(),
        s.store().tally().snapshot()
    );
    let (_, metrics) = call(&again, "GET", "/metrics", None, None).await;
    let text = metrics.as_str().unwrap();
    assert!(text.contains("drillid_workers_active 1\n"), "{text}");
    assert!(
        text.contains("drillid_jobs{state=\"running\"} 1\n"),
        "{text}"
    );
}

/// A job stored by an earlier version keeps its id (19 hex digits, not a UUID): it is
/// listed, shown and cancelled by that id.
#[tokio::test]
async fn ids_of_earlier_versions_still_work() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let old = "0199a1b2c3d4e5f6071";
    s.store()
        .create_job(&coordinator::store::NewJob {
            uid: old.into(),
            name: "old".into(),
            owner: "default".into(),
            priority: 1,
            numerics: shared::numerics::fingerprint().into(),
            spec_json: serde_json::to_string(&job.spec).unwrap(),
            state: coordinator::store::JobState::Queued,
            error: None,
            reused: 0,
            deltas: job
                .deltas
                .iter()
                .map(|d| coordinator::store::NewDelta {
                    delta: d.value(),
                    ..Default::default()
                })
                .collect(),
            streams: Vec::new(),
            batches: Vec::new(),
        })
        .await
        .unwrap();
    let (status, view) = call(s, "GET", &format!("/v1/jobs/{old}"), None, None).await;
    assert_eq!(status, StatusCode::OK, "{view}");
    assert_eq!(view["id"], old);
    let (_, list) = call(s, "GET", "/v1/jobs", None, None).await;
    assert_eq!(list["jobs"][0]["id"], old);
    let (status, body) = call(s, "DELETE", &format!("/v1/jobs/{old}"), None, None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_tally_matches_rows(s).await;
}

#[tokio::test]
async fn figures_are_409_until_done_then_the_renderers_svg() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let (_, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    let id = created["id"].as_str().unwrap().to_string();
    let list = format!("/v1/jobs/{id}/figures");
    let one = format!("/v1/jobs/{id}/figures/fig3b-likelihood.svg");
    for path in [&list, &one] {
        let (status, body) = call(s, "GET", path, None, None).await;
        assert_eq!(status, StatusCode::CONFLICT, "{path}: {body}");
        assert_eq!(body["detail"]["state"], "queued", "{body}");
        assert!(body["error"].as_str().unwrap().contains("done"), "{body}");
    }
    for path in [
        "/v1/jobs/0199a1b2c3d4e5f60718/figures",
        "/v1/jobs/0199a1b2c3d4e5f60718/figures/fig1a-bit-displacement.svg",
    ] {
        let (status, body) = call(s, "GET", path, None, None).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{path}: {body}");
        assert_eq!(body["detail"]["field"], "id", "{body}");
    }

    // Run the job to its end.
    while let Some((batch, attempt, tasks)) = claim(s, "w").await {
        let (status, body) = upload(s, batch, upload_body("w", attempt, &tasks)).await;
        assert_eq!(status, StatusCode::OK, "{body}");
    }
    let mut state = Value::Null;
    for _ in 0..600 {
        state = call(s, "GET", &format!("/v1/jobs/{id}"), None, None)
            .await
            .1["state"]
            .clone();
        if state == "done" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(state, "done");

    let (status, listed) = call(s, "GET", &list, None, None).await;
    assert_eq!(status, StatusCode::OK, "{listed}");
    let (_, _, result) = get_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    let result: shared::identification::IdentificationResult =
        serde_json::from_slice(&result).unwrap();
    let expected = coordinator::figures::figures(&result);
    let names: Vec<&str> = listed["figures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, expected.iter().map(|f| f.name).collect::<Vec<_>>());
    assert!(names.contains(&"fig3b-likelihood"), "{names:?}");
    for (entry, figure) in listed["figures"].as_array().unwrap().iter().zip(&expected) {
        assert_eq!(entry["title"], figure.title.as_str());
        let (status, content_type, svg) =
            get_bytes(s, &format!("/v1/jobs/{id}/figures/{}.svg", figure.name)).await;
        assert_eq!(status, StatusCode::OK, "{}", figure.name);
        assert_eq!(content_type, "image/svg+xml");
        // Inert when opened by itself, named for a download, never sniffed.
        let req = axum::http::Request::builder()
            .uri(format!("/v1/jobs/{id}/figures/{}.svg", figure.name))
            .body(axum::body::Body::empty())
            .unwrap();
        let headers = common::respond(s, req).await.headers().clone();
        assert_eq!(
            headers["content-security-policy"],
            "default-src 'none'; style-src 'unsafe-inline'; sandbox"
        );
        assert_eq!(headers["x-content-type-options"], "nosniff");
        assert_eq!(
            headers["content-disposition"],
            format!("inline; filename=\"{}.svg\"", figure.name).as_str()
        );
        assert_eq!(
            svg,
            figure.svg().into_bytes(),
            "{}: the renderer's bytes",
            figure.name
        );
    }
    for bad in [
        "fig3b-likelihood",
        "fig3b-likelihood.png",
        "fig9-nothing.svg",
        "..svg",
    ] {
        let (status, body) = call(
            s,
            "GET",
            &format!("/v1/jobs/{id}/figures/{bad}"),
            None,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{bad}: {body}");
        assert_eq!(body["detail"]["field"], "name", "{body}");
    }
}

const ALICE: &str = "alice-token-5f1c9e2a";
const BOB: &str = "bob-token-0d77b3c1e4";
const LEGACY: &str = "legacy-client-token";

/// Two users of a `--client-tokens` file beside a `--client-token` (the user
/// `default`): everyone lists and reads every job, with its owner; another user's cancel
/// is 403 naming the owner and changes nothing; the owner's cancel works.
#[tokio::test]
async fn owners_read_every_job_and_cancel_only_their_own() {
    let dir = common::TempDir::new("owners");
    let file = dir.0.join("tokens");
    std::fs::write(
        &file,
        format!("# users\nalice {ALICE}\n\nbob@lab.example  {BOB}\n"),
    )
    .unwrap();
    let client_tokens = coordinator::access::read_client_tokens(
        &file,
        coordinator::access::Reserved {
            default_token: Some(LEGACY),
            worker_token: Some("worker-secret"),
        },
    )
    .unwrap();
    let f = fixture(Settings {
        client_token: Some(LEGACY.into()),
        client_tokens,
        worker_token: Some("worker-secret".into()),
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    let mut ids = Vec::new();
    for token in [ALICE, BOB, LEGACY] {
        let (status, created) = call(s, "POST", "/v1/jobs", Some(token), Some(TINY.into())).await;
        assert_eq!(status, StatusCode::CREATED, "{created}");
        ids.push(created["id"].as_str().unwrap().to_string());
    }
    let owners = ["alice", "bob@lab.example", "default"];

    // Everyone lists and reads everyone's jobs, and sees who owns them.
    for token in [ALICE, BOB, LEGACY] {
        let (status, list) = call(s, "GET", "/v1/jobs", Some(token), None).await;
        assert_eq!(status, StatusCode::OK, "{list}");
        let listed: Vec<(&str, &str)> = list["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| (j["id"].as_str().unwrap(), j["owner"].as_str().unwrap()))
            .collect();
        let expected: Vec<(&str, &str)> = ids.iter().map(String::as_str).zip(owners).collect();
        assert_eq!(listed, expected);
        for (id, owner) in &expected {
            let (status, view) = call(s, "GET", &format!("/v1/jobs/{id}"), Some(token), None).await;
            assert_eq!(status, StatusCode::OK, "{view}");
            assert_eq!(view["owner"], *owner);
        }
    }

    // Another user's cancel: 403 naming the owner rule, and the database is unchanged.
    let before = common::snapshot(&f.db).await;
    for (token, id, owner) in [
        (BOB, &ids[0], "alice"),
        (LEGACY, &ids[0], "alice"),
        (ALICE, &ids[1], "bob@lab.example"),
        (ALICE, &ids[2], "default"),
    ] {
        let (status, body) = call(s, "DELETE", &format!("/v1/jobs/{id}"), Some(token), None).await;
        assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
        let error = body["error"].as_str().unwrap();
        assert!(
            error.starts_with("authorization: ") && error.contains("only its owner may cancel it"),
            "{body}"
        );
        assert_eq!(body["detail"]["field"], "authorization", "{body}");
        assert_eq!(body["detail"]["owner"], owner, "{body}");
        for secret in [ALICE, BOB, LEGACY] {
            assert!(!body.to_string().contains(secret), "a token in {body}");
        }
    }
    assert_eq!(
        common::snapshot(&f.db).await,
        before,
        "a refused cancel changed rows"
    );
    let (_, view) = call(s, "GET", &format!("/v1/jobs/{}", ids[0]), Some(BOB), None).await;
    assert_eq!(view["state"], "queued", "{view}");

    // The owners' cancels work, the legacy token's for the job of `default`.
    for (token, id) in [(ALICE, &ids[0]), (BOB, &ids[1]), (LEGACY, &ids[2])] {
        let (status, body) = call(s, "DELETE", &format!("/v1/jobs/{id}"), Some(token), None).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(body["state"], "cancelled");
    }
    let (_, view) = call(s, "GET", &format!("/v1/jobs/{}", ids[0]), Some(BOB), None).await;
    assert_eq!(view["state"], "cancelled", "{view}");
    // An ended job of another user is still the owner rule's 403, before the 409.
    let (status, _) = call(
        s,
        "DELETE",
        &format!("/v1/jobs/{}", ids[0]),
        Some(BOB),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::FORBIDDEN);
    let (status, _) = call(
        s,
        "DELETE",
        &format!("/v1/jobs/{}", ids[0]),
        Some(ALICE),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT);

    // Tokens of the file are client tokens: 401 without, 403 on the worker protocol.
    assert_eq!(
        call(s, "GET", "/v1/jobs", Some("alice"), None).await.0,
        StatusCode::UNAUTHORIZED
    );
    let (status, body) = call(
        s,
        "POST",
        "/v1/work/claim",
        Some(BOB),
        Some(claim_body("w")),
    )
    .await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    let (status, body) = call(s, "GET", "/v1/jobs", Some("worker-secret"), None).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    assert_tally_matches_rows(s).await;
}

/// A `--client-tokens` file alone (no `--client-token`) also closes the client API, and
/// without any client token everybody is `default`, free to cancel.
#[tokio::test]
async fn a_tokens_file_alone_closes_the_api_and_open_means_default() {
    let f = fixture(Settings {
        client_tokens: vec![coordinator::access::ClientToken::new("alice", ALICE)],
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    assert_eq!(
        call(s, "GET", "/v1/jobs", None, None).await.0,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(
        call(s, "GET", "/v1/jobs", Some(LEGACY), None).await.0,
        StatusCode::UNAUTHORIZED
    );
    let (status, created) = call(s, "POST", "/v1/jobs", Some(ALICE), Some(TINY.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let (_, view) = call(
        s,
        "GET",
        &format!("/v1/jobs/{}", created["id"].as_str().unwrap()),
        Some(ALICE),
        None,
    )
    .await;
    assert_eq!(view["owner"], "alice");

    let open = fixture(Settings::default()).await;
    let s = &open.state;
    let (_, created) = call(s, "POST", "/v1/jobs", None, Some(TINY.into())).await;
    let id = created["id"].as_str().unwrap();
    let (_, list) = call(s, "GET", "/v1/jobs", None, None).await;
    assert_eq!(list["jobs"][0]["owner"], "default", "{list}");
    // A bearer token on an open API changes nothing: still `default`.
    let (status, body) = call(s, "DELETE", &format!("/v1/jobs/{id}"), Some(ALICE), None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
}

/// A job stored before jobs had owners (a database migrated to 0003, a row written by
/// that schema) belongs to `default` once the coordinator opens it (0004): listed and
/// shown with that owner, and cancelled by the user `default` only.
#[tokio::test]
async fn jobs_stored_before_owners_belong_to_default() {
    let dir = common::TempDir::new("owner-migration");
    let db = dir.0.join("db.sqlite");
    {
        use sqlx::ConnectOptions;
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&db)
            .create_if_missing(true)
            .connect()
            .await
            .unwrap();
        coordinator::store::MIGRATOR
            .run_to(3, &mut conn)
            .await
            .unwrap();
        let columns: Vec<String> = sqlx::query_scalar("SELECT name FROM pragma_table_info('jobs')")
            .fetch_all(&mut conn)
            .await
            .unwrap();
        assert!(!columns.iter().any(|c| c == "owner"), "{columns:?}");
        let spec = JobSpec::from_json(TINY).unwrap().prepare().unwrap().spec;
        sqlx::query("INSERT INTO jobs (uid, name, spec, state) VALUES ('0199a1b2c3d4e5f6071', 'old', ?, 'queued')")
            .bind(serde_json::to_string(&spec).unwrap())
            .execute(&mut conn)
            .await
            .unwrap();
        sqlx::query("INSERT INTO job_deltas (job_id, delta_index, delta) VALUES (1, 0, 0.05)")
            .execute(&mut conn)
            .await
            .unwrap();
    }
    let store = coordinator::store::Store::open(&db).await.unwrap();
    let s = coordinator::AppState::start(
        store,
        Settings {
            client_token: Some(LEGACY.into()),
            client_tokens: vec![coordinator::access::ClientToken::new("alice", ALICE)],
            ..Settings::default()
        },
    )
    .await
    .unwrap();
    let owner: Vec<String> = {
        use sqlx::ConnectOptions;
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&db)
            .read_only(true)
            .connect()
            .await
            .unwrap();
        sqlx::query_scalar("SELECT owner FROM jobs")
            .fetch_all(&mut conn)
            .await
            .unwrap()
    };
    assert_eq!(owner, ["default"]);
    let (_, list) = call(&s, "GET", "/v1/jobs", Some(ALICE), None).await;
    assert_eq!(list["jobs"][0]["owner"], "default", "{list}");
    let (_, view) = call(&s, "GET", "/v1/jobs/0199a1b2c3d4e5f6071", Some(ALICE), None).await;
    assert_eq!(view["owner"], "default", "{view}");
    let (status, body) = call(
        &s,
        "DELETE",
        "/v1/jobs/0199a1b2c3d4e5f6071",
        Some(ALICE),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    let (status, body) = call(
        &s,
        "DELETE",
        "/v1/jobs/0199a1b2c3d4e5f6071",
        Some(LEGACY),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
}
