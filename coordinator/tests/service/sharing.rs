//! Fair shares without a socket (docs/api.md, "Fair shares"): the order of claims
//! between owners and their jobs, priorities at submission and by `PATCH`, the queue
//! standing of the job view and `GET /v1/queue`; and that the priority stays out of
//! the stored spec.

use crate::common;

use std::collections::BTreeMap;

use axum::http::StatusCode;
use serde_json::json;

use common::{call, fixture, snapshot};
use coordinator::Settings;

const ALICE: &str = "alice-sharing-token-7f3a";
const BOB: &str = "bob-sharing-token-1c9e";
const CAROL: &str = "carol-sharing-token-5d2b";

/// A job with plenty of pending batches of one realization (they are claimed and
/// never uploaded here: only the order of the claims is looked at).
fn plenty(name: &str, priority: Option<i64>) -> String {
    let mut spec = json!({
        "name": name,
        "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
        "deltas": [0.03, 0.06],
        "experiment": {"spectrum": {"values": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]}},
        "sampling": {"batch_size": 1, "min_realizations": 200, "max_realizations": 200},
        "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8}
    });
    if let Some(p) = priority {
        spec["priority"] = json!(p);
    }
    spec.to_string()
}

/// A coordinator whose client users are alice, bob and carol, with `settings` besides.
async fn users_with(settings: Settings) -> common::Fixture {
    let dir = common::TempDir::new("sharing-tokens");
    let file = dir.0.join("tokens");
    std::fs::write(&file, format!("alice {ALICE}\nbob {BOB}\ncarol {CAROL}\n")).unwrap();
    let client_tokens = coordinator::access::read_client_tokens(
        &file,
        coordinator::access::Reserved {
            default_token: None,
            worker_token: Some("worker-secret"),
        },
    )
    .unwrap();
    fixture(Settings {
        client_tokens,
        worker_token: Some("worker-secret".into()),
        ..settings
    })
    .await
}

async fn users() -> common::Fixture {
    users_with(Settings::default()).await
}

async fn submit(s: &coordinator::AppState, token: &str, spec: &str) -> String {
    let (status, created) = call(s, "POST", "/v1/jobs", Some(token), Some(spec.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    created["id"].as_str().unwrap().to_string()
}

/// The job id of each of `n` claims.
async fn claims(s: &coordinator::AppState, n: usize) -> Vec<String> {
    let body = json!({"worker_id": "w", "host": "test", "build": "test", "threads": 1,
                      "protocol": coordinator::protocol::PROTOCOL_VERSION,
           "numerics": shared::numerics::fingerprint()})
    .to_string();
    let mut jobs = Vec::with_capacity(n);
    for _ in 0..n {
        let (status, c) = call(
            s,
            "POST",
            "/v1/work/claim",
            Some("worker-secret"),
            Some(body.clone()),
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{c}");
        jobs.push(c["batch"]["job_id"].as_str().expect("a batch").to_string());
    }
    jobs
}

fn counts(jobs: &[String]) -> BTreeMap<&str, usize> {
    let mut c = BTreeMap::new();
    for j in jobs {
        *c.entry(j.as_str()).or_default() += 1;
    }
    c
}

#[tokio::test]
async fn owners_share_by_priority_and_a_later_job_starts_at_once() {
    let f = users().await;
    let s = &f.state;
    // Alice's big job alone takes every claim.
    let big = submit(s, ALICE, &plenty("big", None)).await;
    assert!(claims(s, 20).await.iter().all(|j| *j == big));
    // Bob's job, submitted after, starts at its next claim and gets every other one
    // (it starts level with alice: no credit for the time before it came).
    let small = submit(s, BOB, &plenty("small", None)).await;
    let next = claims(s, 40).await;
    let c = counts(&next);
    assert_eq!((c[big.as_str()], c[small.as_str()]), (20, 20), "{next:?}");
    assert_eq!(next[0], big, "a tie goes to the first owner by name");
    assert!(
        next.windows(2).all(|w| w[0] != w[1]),
        "equal shares alternate: {next:?}"
    );

    // Priority 3 against 1: three claims to one.
    let (status, patched) = call(
        s,
        "PATCH",
        &format!("/v1/jobs/{small}"),
        Some(BOB),
        Some(r#"{"priority": 3}"#.into()),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{patched}");
    assert_eq!(patched["previous_priority"], 1);
    let next = claims(s, 80).await;
    let c = counts(&next);
    // 1/3 is not exact in binary: a tie may fall either way once.
    assert!(c[small.as_str()].abs_diff(60) <= 1, "{c:?}");
    let mut small_claims = 20 + c[small.as_str()];

    // A second job of alice's shares alice's part; it does not add to it.
    let (status, _) = call(
        s,
        "PATCH",
        &format!("/v1/jobs/{small}"),
        Some(BOB),
        Some(r#"{"priority": 1}"#.into()),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let other = submit(s, ALICE, &plenty("other", None)).await;
    let next = claims(s, 80).await;
    let c = counts(&next);
    assert_eq!(
        (c[big.as_str()] + c[other.as_str()], c[small.as_str()]),
        (40, 40),
        "{next:?}"
    );
    assert!(
        c[big.as_str()].abs_diff(c[other.as_str()]) <= 1,
        "alice's jobs share her part: {next:?}"
    );
    small_claims += c[small.as_str()];

    // Where each stands: every job is queued or running, so has a position; the
    // shares of the last minute are the claims above.
    let (_, view) = call(s, "GET", &format!("/v1/jobs/{small}"), Some(CAROL), None).await;
    assert_eq!(view["priority"], 1);
    let q = &view["queue"];
    assert!(q["position"].as_i64().unwrap() >= 1, "{view}");
    let total = 20 + 40 + 80 + 80;
    assert!(
        (q["share"].as_f64().unwrap() - small_claims as f64 / total as f64).abs() < 1e-12,
        "{q}"
    );
    // Leased batches are work not done: nothing was uploaded, so all 2 × 200 samples and
    // the deterministic run remain.
    assert_eq!(q["remaining"], 2 * 200 + 1, "{q}");
    assert_eq!(q["remaining_at_most"], 2 * 200 + 1, "min = max: {q}");
    assert!(
        q["eta_seconds"].is_null(),
        "no rate before a claim 5 s old: {q}"
    );
    let (status, queue) = call(s, "GET", "/v1/queue", Some(CAROL), None).await;
    assert_eq!(status, StatusCode::OK, "{queue}");
    let owners: BTreeMap<String, (i64, f64)> = queue["owners"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            (
                o["owner"].as_str().unwrap().to_string(),
                (
                    o["active_jobs"].as_i64().unwrap(),
                    o["share"].as_f64().unwrap(),
                ),
            )
        })
        .collect();
    assert_eq!(owners["alice"].0, 2);
    assert_eq!(owners["bob"].0, 1);
    assert!((owners["bob"].1 - small_claims as f64 / total as f64).abs() < 1e-12);
    let (_, list) = call(s, "GET", "/v1/jobs", Some(CAROL), None).await;
    let positions: Vec<i64> = list["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["queue"]["position"].as_i64().unwrap())
        .collect();
    let mut sorted = positions.clone();
    sorted.sort();
    assert_eq!(sorted, vec![1, 2, 3], "{list}");
}

#[tokio::test]
async fn a_capped_owner_waits_while_another_has_work() {
    let f = users_with(Settings {
        max_share_per_owner: 0.6,
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    // Alone, alice gets everything: the cap holds only while another owner has work.
    let a = submit(s, ALICE, &plenty("a", Some(100))).await;
    assert!(claims(s, 30).await.iter().all(|j| *j == a));
    // Bob then gets every claim until alice's share of the minute is down to the cap
    // (30 of 50), although alice's priority is 100 times his; then alice stays at it.
    let b = submit(s, BOB, &plenty("b", None)).await;
    let next = claims(s, 20).await;
    assert!(next.iter().all(|j| *j == b), "{next:?}");
    let next = claims(s, 40).await;
    let alice = next.iter().filter(|j| **j == a).count();
    assert!(
        (22..=26).contains(&alice),
        "alice near 0.6 of all 90 claims: {} of 90",
        30 + alice
    );
    // Without the cap her priority would take 100 claims to his one: the control.
    let f = users().await;
    let s = &f.state;
    let a = submit(s, ALICE, &plenty("a", Some(100))).await;
    claims(s, 30).await;
    submit(s, BOB, &plenty("b", None)).await;
    let next = claims(s, 60).await;
    assert!(
        next.iter().filter(|j| **j == a).count() >= 58,
        "uncapped, alice takes nearly all: {next:?}"
    );
}

#[tokio::test]
async fn priorities_out_of_range_or_of_another_user_change_nothing() {
    let f = users().await;
    let s = &f.state;
    // At submission: 422 naming the field, nothing stored.
    let before = snapshot(&f.db).await;
    for bad in [0, 101, -3] {
        let (status, body) = call(
            s,
            "POST",
            "/v1/jobs",
            Some(ALICE),
            Some(plenty("bad", Some(bad))),
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{bad}: {body}");
        assert_eq!(body["detail"]["field"], "priority", "{body}");
    }
    let (status, body) = call(
        s,
        "POST",
        "/v1/jobs",
        Some(ALICE),
        Some(plenty("bad", None).replace(r#""name""#, r#""priority": "high", "name""#)),
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(snapshot(&f.db).await, before, "nothing is stored");

    let id = submit(s, ALICE, &plenty("p", Some(7))).await;
    // The priority is the job's, not its spec's: the stored spec has none.
    let jobs = snapshot(&f.db).await;
    let (_, rows) = jobs.iter().find(|(t, _)| t == "jobs").unwrap();
    assert!(
        rows.iter().all(|r| !r.contains(r#""priority""#)),
        "{rows:?}"
    );
    let (_, view) = call(s, "GET", &format!("/v1/jobs/{id}"), Some(BOB), None).await;
    assert_eq!(view["priority"], 7);

    let before = snapshot(&f.db).await;
    let patch = |token: &'static str, body: &'static str| {
        let path = format!("/v1/jobs/{id}");
        async move { call(s, "PATCH", &path, Some(token), Some(body.into())).await }
    };
    let (status, body) = patch(BOB, r#"{"priority": 2}"#).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    assert_eq!(body["detail"]["owner"], "alice");
    assert_eq!(body["detail"]["user"], "bob");
    for (body, expected, field) in [
        (
            r#"{"priority": 0}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
            "priority",
        ),
        (
            r#"{"priority": 1000}"#,
            StatusCode::UNPROCESSABLE_ENTITY,
            "priority",
        ),
        (
            r#"{"priority": 2, "name": "x"}"#,
            StatusCode::BAD_REQUEST,
            "name",
        ),
        (r#"{"priority": 2.5}"#, StatusCode::BAD_REQUEST, "priority"),
        (r#"{}"#, StatusCode::BAD_REQUEST, "priority"),
        (r#"not json"#, StatusCode::BAD_REQUEST, ""),
    ] {
        let (status, answer) = patch(ALICE, body).await;
        assert_eq!(status, expected, "{body}: {answer}");
        assert!(answer["error"].is_string(), "{answer}");
        if !field.is_empty() {
            assert!(
                answer["error"].as_str().unwrap().contains(field),
                "{body}: {answer}"
            );
        }
    }
    let (status, body) = call(
        s,
        "PATCH",
        "/v1/jobs/no-such-job",
        Some(ALICE),
        Some(r#"{"priority": 2}"#.into()),
    )
    .await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body}");
    assert_eq!(snapshot(&f.db).await, before, "nothing changed");

    // An ended job's priority is 409.
    let (status, _) = call(s, "DELETE", &format!("/v1/jobs/{id}"), Some(ALICE), None).await;
    assert_eq!(status, StatusCode::OK);
    let (status, body) = patch(ALICE, r#"{"priority": 2}"#).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert_eq!(body["detail"]["state"], "cancelled");
    let (_, view) = call(s, "GET", &format!("/v1/jobs/{id}"), Some(ALICE), None).await;
    assert!(view["queue"]["position"].is_null(), "{view}");
    assert!(view["queue"]["eta_seconds"].is_null(), "{view}");
}

/// `GET /v1/whoami` names the token's user, and `GET /v1/jobs` finds that user's jobs: newest first with `order=newest` (paged by
/// `after` the same way), and `owner`, `state` and `name` (a part of it) filters that
/// combine; a bad value is a 400 naming its parameter.
#[tokio::test]
async fn lists_filter_by_owner_state_and_name_newest_first() {
    let f = users().await;
    let s = &f.state;
    for (token, user) in [(ALICE, "alice"), (BOB, "bob")] {
        let (status, me) = call(s, "GET", "/v1/whoami", Some(token), None).await;
        assert_eq!((status, me), (StatusCode::OK, json!({"user": user})));
    }
    let first = submit(s, ALICE, &plenty("alpha-1", None)).await;
    let other = submit(s, BOB, &plenty("beta", None)).await;
    let second = submit(s, ALICE, &plenty("alpha-2", None)).await;
    let (status, _) = call(s, "DELETE", &format!("/v1/jobs/{first}"), Some(ALICE), None).await;
    assert_eq!(status, StatusCode::OK);
    let ids = |query: &str| {
        let path = format!("/v1/jobs?{query}");
        async move {
            let (status, page) = call(s, "GET", &path, Some(BOB), None).await;
            assert_eq!(status, StatusCode::OK, "{path}: {page}");
            let ids: Vec<String> = page["jobs"]
                .as_array()
                .unwrap()
                .iter()
                .map(|j| j["id"].as_str().unwrap().to_string())
                .collect();
            (ids, page["next_after"].as_str().map(String::from))
        }
    };
    assert_eq!(
        ids("order=oldest").await.0,
        [first.as_str(), other.as_str(), second.as_str()]
    );
    assert_eq!(
        ids("order=newest").await.0,
        [second.as_str(), other.as_str(), first.as_str()]
    );
    assert_eq!(
        ids("owner=alice").await.0,
        [first.as_str(), second.as_str()]
    );
    assert_eq!(ids("owner=bob&order=newest").await.0, [other.as_str()]);
    assert_eq!(ids("state=cancelled").await.0, [first.as_str()]);
    assert_eq!(ids("state=queued&owner=alice").await.0, [second.as_str()]);
    assert_eq!(ids("name=alpha").await.0, [first.as_str(), second.as_str()]);
    assert_eq!(ids("name=pha-2").await.0, [second.as_str()]);
    assert!(
        ids("name=ALPHA").await.0.is_empty(),
        "names match case-sensitively"
    );
    assert!(ids("owner=carol").await.0.is_empty());
    // Newest first in pages of one: the cursor walks down.
    let (page, next) = ids("order=newest&owner=alice&limit=1").await;
    assert_eq!(page, [second.as_str()]);
    let next = next.expect("a second page");
    let (page, next) = ids(&format!("order=newest&owner=alice&limit=1&after={next}")).await;
    assert_eq!((page, next), (vec![first.clone()], None));

    for (query, field) in [
        ("order=sideways", "order"),
        ("order=newest&order=oldest", "order"),
        ("state=finished", "state"),
        ("owner=", "owner"),
        ("name=", "name"),
        ("sort=name", "query"),
    ] {
        let (status, body) = call(s, "GET", &format!("/v1/jobs?{query}"), Some(BOB), None).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{query}: {body}");
        assert_eq!(body["detail"]["field"], field, "{query}: {body}");
    }
}

/// The reasons of a job view's `waiting`, in order; None when the field is absent.
fn reasons(view: &serde_json::Value) -> Option<Vec<String>> {
    view.get("waiting").map(|w| {
        w.as_array()
            .expect("waiting is a list")
            .iter()
            .map(|r| {
                assert!(r["detail"].as_str().is_some_and(|d| !d.is_empty()), "{r}");
                r["reason"].as_str().unwrap().to_string()
            })
            .collect()
    })
}

/// `GET /v1/jobs/{id}` as carol (who owns nothing).
async fn view(s: &coordinator::AppState, id: &str) -> serde_json::Value {
    let (status, view) = call(s, "GET", &format!("/v1/jobs/{id}"), Some(CAROL), None).await;
    assert_eq!(status, StatusCode::OK, "{view}");
    view
}

/// A queued job says why it waits (docs/api.md, "Why a job waits"): no worker at all;
/// a pin no worker can have (a job of another build's coordinator, in the same
/// database); the owner cap while another owner has work; the jobs ahead. A job with
/// nothing unclaimed has no `waiting`. A worker refused for its numerics is listed by
/// `GET /v1/workers` with its fingerprint and count, and stored nowhere.
#[tokio::test]
async fn a_queued_job_says_why_it_waits_and_a_refused_worker_is_listed() {
    let f = users_with(Settings {
        max_share_per_owner: 0.6,
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    let a = submit(s, ALICE, &plenty("a", None)).await;
    assert_eq!(
        reasons(&view(s, &a).await).unwrap(),
        ["no_active_worker"],
        "no worker has ever claimed"
    );
    let w = &view(s, &a).await["waiting"][0];
    assert_eq!(w["timeout_seconds"], 60.0, "{w}");

    // A job pinned to a fingerprint this coordinator does not admit, as if a coordinator
    // of another build had stored it: no claim takes it, and it says so.
    let pinned = submit(s, BOB, &plenty("pinned", None)).await;
    let odd = "00000000deadbeef";
    {
        use sqlx::ConnectOptions;
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&f.db)
            .connect()
            .await
            .unwrap();
        sqlx::query("UPDATE jobs SET numerics = ? WHERE uid = ?")
            .bind(odd)
            .bind(&pinned)
            .execute(&mut conn)
            .await
            .unwrap();
    }
    assert!(
        claims(s, 30).await.iter().all(|j| *j == a),
        "never the pinned job"
    );
    let v = view(s, &pinned).await;
    assert_eq!(reasons(&v).unwrap(), ["no_admitted_worker"], "{v}");
    let w = &v["waiting"][0];
    assert_eq!(w["numerics"], odd);
    assert_eq!(w["admitted"], json!([shared::numerics::fingerprint()]));
    assert!(
        w["detail"].as_str().unwrap().contains("--accept-numerics"),
        "{w}"
    );
    // Alice took every claim (over the cap of 0.6), but nobody else has work a worker
    // can take: nothing holds her job back.
    assert_eq!(reasons(&view(s, &a).await).unwrap(), Vec::<String>::new());

    // Carol's job: claimable, carol under the cap, so it comes first and alice's waits.
    let c = submit(s, CAROL, &plenty("c", None)).await;
    let v = view(s, &a).await;
    assert_eq!(
        reasons(&v).unwrap(),
        ["owner_share_cap", "jobs_ahead"],
        "{v}"
    );
    assert_eq!(v["waiting"][0]["share"], 1.0, "{v}");
    assert_eq!(v["waiting"][0]["max_share_per_owner"], 0.6, "{v}");
    assert_eq!(v["waiting"][1]["jobs_ahead"], 1, "{v}");
    assert_eq!(reasons(&view(s, &c).await).unwrap(), Vec::<String>::new());
    // The claims agree: carol's job is next.
    assert_eq!(claims(s, 1).await, std::slice::from_ref(&c));

    // An ended job has no `waiting`.
    let (status, _) = call(s, "DELETE", &format!("/v1/jobs/{pinned}"), Some(BOB), None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(reasons(&view(s, &pinned).await), None);

    // A worker of another build: refused twice, listed with its reason, stored nowhere.
    let before = snapshot(&f.db).await;
    let refused = json!({"worker_id": "stale-1", "host": "old-node", "build": "old-build",
                         "threads": 1, "protocol": coordinator::protocol::PROTOCOL_VERSION,
                         "numerics": odd})
    .to_string();
    for _ in 0..2 {
        let (status, body) = call(
            s,
            "POST",
            "/v1/work/claim",
            Some("worker-secret"),
            Some(refused.clone()),
        )
        .await;
        assert_eq!(status, StatusCode::CONFLICT, "{body}");
        assert_eq!(body["detail"]["reason"], "numerics");
    }
    assert_eq!(snapshot(&f.db).await, before, "a refusal stores nothing");
    let (status, workers) = call(s, "GET", "/v1/workers", Some(CAROL), None).await;
    assert_eq!(status, StatusCode::OK, "{workers}");
    let listed: Vec<&str> = workers["workers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["id"].as_str().unwrap())
        .collect();
    assert_eq!(listed, ["w"], "{workers}");
    let r = &workers["refused"];
    assert_eq!(r.as_array().unwrap().len(), 1, "{workers}");
    let r = &r[0];
    assert_eq!(
        (
            &r["id"],
            &r["host"],
            &r["build"],
            &r["numerics"],
            &r["reason"],
            &r["refusals"]
        ),
        (
            &json!("stale-1"),
            &json!("old-node"),
            &json!("old-build"),
            &json!(odd),
            &json!("numerics"),
            &json!(2)
        ),
        "{r}"
    );
    assert!(r["first_refused_ms"].as_i64().unwrap() <= r["last_refused_ms"].as_i64().unwrap());
}
