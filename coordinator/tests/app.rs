//! The router without a socket (`tower::ServiceExt::oneshot`): authentication (401
//! without a valid token, 403 with the other kind's), refusal of invalid jobs, pages of
//! the job list, and the lease protocol's fencing (stale attempts get 409 and change
//! nothing, an expired lease is offered again with a new attempt, a retried upload is
//! idempotent).

mod common;

use std::time::Duration;

use serde_json::{Value, json};

use axum::http::StatusCode;
use common::{TINY, call, fixture};
use coordinator::Settings;
use coordinator::protocol::{TaskOutput, UploadRequest, WireOutput};
use shared::identify::procedure::Task;
use shared::job::JobSpec;

fn claim_body(worker: &str) -> String {
    json!({"worker_id": worker, "host": "test", "build": "test", "threads": 1,
           "protocol": coordinator::protocol::PROTOCOL_VERSION})
    .to_string()
}

fn upload_body(worker: &str, attempt: i64, tasks: &[Task]) -> String {
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let outputs = tasks
        .iter()
        .map(|&task| {
            let (output, record) = job.run(task).unwrap();
            TaskOutput {
                task,
                output: WireOutput::from_output(&output),
                record: (task == Task::Deterministic).then_some(record),
            }
        })
        .collect();
    serde_json::to_string(&UploadRequest {
        worker_id: worker.into(),
        attempt,
        outputs,
    })
    .unwrap()
}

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
    let (jobs, batches, realizations) = s.store().counts().await.unwrap();
    assert!(jobs.is_empty() && batches.is_empty() && realizations == 0);
}

/// `GET /v1/jobs` in pages: `limit`, `after`, `next_after`; the fields of api.md kept.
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
    let (status, _) = call(s, "DELETE", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(status, StatusCode::OK);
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
}
