//! Reanalysis and growth (docs/api.md, "Reanalysis", "Jobs that grow"): a done job's
//! stored realizations analysed again under another `analysis` block with nothing
//! simulated, and a done job grown; each result equal, byte for byte, to that of a job
//! submitted with the final spec and simulated from scratch.

use crate::common;

use axum::http::StatusCode;
use common::{TINY, call, fixture, get_bytes, snapshot, submit};
use coordinator::Settings;
use serde_json::{Value, json};

/// Three δ around a synthetic record at 0.06, small enough to simulate in seconds. The
/// tolerance never stops a δ early, so n_s is max_realizations (a growth moves it).
fn three_deltas(deltas: &[f64], max: usize) -> String {
    json!({"name": "again",
      "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
      "deltas": deltas,
      "experiment": {"synthetic": {"delta": 0.06, "seed": 11, "count": 2}},
      "sampling": {"batch_size": 4, "min_realizations": 8, "max_realizations": max,
                   "window": 1, "tol": 1e-12},
      "analysis": {"t_window": [20.0, 40.0], "n_t": 2000, "n_freq": 8,
                   "likelihood": "seed", "calibration": {"level": 0.9, "folds": 2}}})
    .to_string()
}

/// The spec with its analysis block merged with `patch` (what a user would submit).
fn with_analysis(spec: &str, patch: Value) -> String {
    let mut v: Value = serde_json::from_str(spec).unwrap();
    for (k, x) in patch.as_object().unwrap() {
        v["analysis"][k] = x.clone();
    }
    v.to_string()
}

async fn result_bytes(s: &coordinator::AppState, path: &str) -> Vec<u8> {
    let (status, _, body) = get_bytes(s, path).await;
    assert_eq!(status, StatusCode::OK, "{}", String::from_utf8_lossy(&body));
    body
}

/// Claims so far (every claim increments its batch's attempt).
async fn claims(db: &std::path::Path) -> i64 {
    sqlx::query_scalar("SELECT COALESCE(SUM(attempt), 0) FROM batches")
        .fetch_one(&mut common::read_only(db).await)
        .await
        .unwrap()
}

async fn wait_analysis(s: &coordinator::AppState, id: &str, number: i64) -> Value {
    for _ in 0..600 {
        let (status, a) = call(
            s,
            "GET",
            &format!("/v1/jobs/{id}/analyses/{number}"),
            None,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{a}");
        if a["state"] != "analyzing" {
            return a;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    panic!("analysis {number} of {id} did not end");
}

#[tokio::test]
async fn a_reanalysis_is_the_result_of_a_new_job_with_its_spec_and_simulates_nothing() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let spec = three_deltas(&[0.03, 0.06, 0.09], 8);
    let id = submit(s, &spec).await;
    common::finish(s, &id, &spec).await;
    let own = result_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    let claimed = claims(&f.db).await;
    let realizations = common::rows(&snapshot(&f.db).await, "realizations").to_vec();

    let patches = [
        json!({"likelihood": "common_basis"}),
        json!({"calibration": {"level": 0.8, "folds": 2}}),
    ];
    for (k, patch) in patches.iter().enumerate() {
        let number = k as i64 + 1;
        let (status, asked) = call(
            s,
            "POST",
            &format!("/v1/jobs/{id}/analyses"),
            None,
            Some(json!({"analysis": patch}).to_string()),
        )
        .await;
        assert_eq!(status, StatusCode::ACCEPTED, "{asked}");
        assert_eq!(asked["number"], number, "{asked}");
        let done = wait_analysis(s, &id, number).await;
        assert_eq!(done["state"], "done", "{done}");
        assert_eq!(done["requested_by"], "default");
        assert!(done["result"]["delta_opt"].is_number(), "{done}");
    }
    // Nothing was simulated, claimed or stored beside the analyses.
    assert_eq!(claims(&f.db).await, claimed);
    assert_eq!(
        common::rows(&snapshot(&f.db).await, "realizations"),
        realizations
    );
    // The job's own analysis is still the default one.
    assert_eq!(result_bytes(s, &format!("/v1/jobs/{id}/result")).await, own);
    assert_eq!(
        result_bytes(s, &format!("/v1/jobs/{id}/analyses/0/result")).await,
        own
    );
    let (_, list) = call(s, "GET", &format!("/v1/jobs/{id}/analyses"), None, None).await;
    let numbers: Vec<i64> = list["analyses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["number"].as_i64().unwrap())
        .collect();
    assert_eq!(numbers, [0, 1, 2], "{list}");
    assert_eq!(
        list["analyses"][1]["analysis"]["likelihood"],
        "common_basis"
    );
    assert_eq!(list["analyses"][2]["analysis"]["calibration"]["level"], 0.8);

    // Each equals, byte for byte, a job submitted with that spec and simulated anew, and
    // so do its figures.
    // (A database of its own: here the new job would read this one's realizations.)
    let g = fixture(Settings::default()).await;
    for (k, patch) in patches.iter().enumerate() {
        let number = k + 1;
        let fresh_spec = with_analysis(&spec, patch.clone());
        let fresh = submit(&g.state, &fresh_spec).await;
        common::finish(&g.state, &fresh, &fresh_spec).await;
        let again = result_bytes(s, &format!("/v1/jobs/{id}/analyses/{number}/result")).await;
        let new = result_bytes(&g.state, &format!("/v1/jobs/{fresh}/result")).await;
        assert!(
            again == new,
            "analysis {number} differs from a new job with its spec"
        );
        assert!(again != own, "analysis {number} is the job's own result");
        let (_, figures) = call(
            s,
            "GET",
            &format!("/v1/jobs/{id}/analyses/{number}/figures"),
            None,
            None,
        )
        .await;
        let first = figures["figures"][0]["name"].as_str().unwrap().to_string();
        let ours = result_bytes(
            s,
            &format!("/v1/jobs/{id}/analyses/{number}/figures/{first}.svg"),
        )
        .await;
        let theirs = result_bytes(&g.state, &format!("/v1/jobs/{fresh}/figures/{first}.svg")).await;
        assert!(ours == theirs, "figure {first} of analysis {number}");
    }
    common::assert_tally_matches_rows(s).await;
}

#[tokio::test]
async fn a_reanalysis_that_cannot_be_is_refused_naming_why_and_stores_nothing() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let running = submit(s, TINY).await;
    let post = |id: &str, body: &str| {
        let (id, body) = (id.to_string(), body.to_string());
        async move {
            call(
                s,
                "POST",
                &format!("/v1/jobs/{id}/analyses"),
                None,
                Some(body),
            )
            .await
        }
    };
    let ok = r#"{"analysis": {"pca_eps": 0.001}}"#;
    let (status, answer) = post(&running, ok).await;
    assert_eq!(status, StatusCode::CONFLICT, "{answer}");
    assert_eq!(answer["detail"]["state"], "queued", "{answer}");
    common::finish(s, &running, TINY).await;
    let id = running;
    let before = snapshot(&f.db).await;
    for (body, status, field) in [
        (
            r#"{"analysis": {"t_window": [10.0, 40.0]}}"#,
            422,
            "analysis.t_window",
        ),
        (r#"{"analysis": {"n_freq": 9}}"#, 422, "analysis.n_freq"),
        (
            r#"{"analysis": {"calibration": {"level": 2}}}"#,
            422,
            "analysis.calibration.level",
        ),
        (
            r#"{"analysis": {"likelihood": "best"}}"#,
            422,
            "analysis.likelihood",
        ),
        (r#"{"analysis": 3}"#, 422, "analysis"),
        (r#"{"likelihood": "seed"}"#, 400, "likelihood"),
        (r#"{"analysis": {}"#, 400, "body"),
    ] {
        let (got, answer) = post(&id, body).await;
        assert_eq!(got.as_u16(), status, "{body}: {answer}");
        assert_eq!(answer["detail"]["field"], field, "{body}: {answer}");
    }
    for (path, status) in [
        (format!("/v1/jobs/{id}/analyses/7"), 404),
        (format!("/v1/jobs/{id}/analyses/7/result"), 404),
        (format!("/v1/jobs/{id}/analyses/x"), 400),
        (format!("/v1/jobs/{id}/analyses/-1/figures"), 400),
        ("/v1/jobs/nope/analyses".to_string(), 404),
    ] {
        let (got, answer) = call(s, "GET", &path, None, None).await;
        assert_eq!(got.as_u16(), status, "{path}: {answer}");
    }
    assert_eq!(snapshot(&f.db).await, before, "a refusal stored something");

    // Purged (its result kept): there is nothing to analyse again.
    let (status, _) = common::delete_job(s, &id, "purge=true&keep_results=true").await;
    assert_eq!(status, StatusCode::OK);
    let (status, answer) = post(&id, ok).await;
    assert_eq!(status, StatusCode::CONFLICT, "{answer}");
    assert_eq!(answer["detail"]["reason"], "not_stored", "{answer}");
    assert!(
        answer["error"].as_str().unwrap().contains("purged"),
        "{answer}"
    );
}

#[tokio::test]
async fn a_grown_job_is_the_job_submitted_with_the_final_spec() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let small = three_deltas(&[0.03, 0.09], 8);
    let id = submit(s, &small).await;
    common::finish(s, &id, &small).await;
    let first = result_bytes(s, &format!("/v1/jobs/{id}/result")).await;

    let patch = |body: Value| {
        let id = id.clone();
        async move {
            call(
                s,
                "PATCH",
                &format!("/v1/jobs/{id}"),
                None,
                Some(body.to_string()),
            )
            .await
        }
    };
    // Refusals first: nothing changes.
    let before = snapshot(&f.db).await;
    for (body, status, field) in [
        (
            json!({"sampling": {"max_realizations": 4}}),
            422,
            "sampling.max_realizations",
        ),
        (json!({"deltas": [0.03, 0.06]}), 422, "deltas"),
        (json!({"deltas": [0.09, 0.03]}), 422, "deltas"),
        (
            json!({"sampling": {"min_realizations": 4}}),
            400,
            "sampling.min_realizations",
        ),
        (
            json!({"priority": 3, "deltas": [0.03, 0.09]}),
            400,
            "priority",
        ),
        (json!({}), 400, "body"),
        (json!({"priority": 3}), 409, ""),
    ] {
        let (got, answer) = patch(body.clone()).await;
        assert_eq!(got.as_u16(), status, "{body}: {answer}");
        let named = answer["detail"]["field"].as_str().unwrap_or_default();
        assert!(named.starts_with(field), "{body}: {answer}");
    }
    assert_eq!(
        snapshot(&f.db).await,
        before,
        "a refused growth stored something"
    );

    // 2 → 3 δ (one between the others: the grid is renumbered) and 8 → 12 realizations.
    let grown = three_deltas(&[0.03, 0.06, 0.09], 12);
    let (status, answer) =
        patch(json!({"sampling": {"max_realizations": 12}, "deltas": [0.03, 0.06, 0.09]})).await;
    assert_eq!(status, StatusCode::OK, "{answer}");
    assert_eq!(answer["state"], "queued", "{answer}");
    assert_eq!(answer["grown"]["deltas"], 3, "{answer}");
    let (status, _) = call(s, "GET", &format!("/v1/jobs/{id}/result"), None, None).await;
    assert_eq!(
        status,
        StatusCode::CONFLICT,
        "the old result is no longer served"
    );
    let claimed_before = claims(&f.db).await;
    common::finish(s, &id, &grown).await;
    let claimed_growth = claims(&f.db).await - claimed_before;
    let grown_result = result_bytes(s, &format!("/v1/jobs/{id}/result")).await;
    assert!(grown_result != first);

    // The job submitted with the final spec, simulated from scratch (a database of its
    // own: here it would read the grown job's realizations).
    let g = fixture(Settings::default()).await;
    let fresh = submit(&g.state, &grown).await;
    common::finish(&g.state, &fresh, &grown).await;
    let claimed_fresh = claims(&g.db).await;
    let fresh_result = result_bytes(&g.state, &format!("/v1/jobs/{fresh}/result")).await;
    let (g, n): (Value, Value) = (
        serde_json::from_slice(&grown_result).unwrap(),
        serde_json::from_slice(&fresh_result).unwrap(),
    );
    assert_eq!(g["curve"], n["curve"]);
    assert!(
        grown_result == fresh_result,
        "the grown job's result differs from the new job's"
    );
    // The growth simulated only what was missing: the new δ's 12 and 4 more of each old
    // δ (a batch of 4 each), against the new job's everything.
    assert!(
        claimed_growth < claimed_fresh,
        "growth {claimed_growth} claims, new job {claimed_fresh}"
    );
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    let n_s: Vec<i64> = job["deltas"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["n_s"].as_i64().unwrap())
        .collect();
    assert_eq!(n_s, [12, 12, 12], "{job}");
    common::assert_tally_matches_rows(s).await;
}

/// Realizations shared between jobs (docs/api.md, "Reuse across jobs"): a job whose
/// streams another job already filled simulates nothing, whoever owns either; a seed
/// changed shares nothing; and purging the first job keeps what the second reads.
#[tokio::test]
async fn a_second_owner_of_the_same_spec_simulates_nothing_and_a_purge_keeps_its_rows() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let spec = three_deltas(&[0.03, 0.06, 0.09], 8);
    let first = submit(s, &spec).await;
    common::finish(s, &first, &spec).await;
    let claimed = claims(&f.db).await;
    let rows = common::rows(&snapshot(&f.db).await, "realizations").len();
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{first}"), None, None).await;
    assert_eq!(job["progress"]["reused"], 0, "{job}");

    // The same spec again, by another owner: done with no claim, the same bytes.
    let bob = coordinator::access::User("bob".into());
    let second = s.service.jobs().submit(&spec, &bob).await.unwrap().uid;
    common::wait_for_state(s, &second, "done").await;
    assert_eq!(
        claims(&f.db).await,
        claimed,
        "the second job claimed a batch"
    );
    assert_eq!(
        common::rows(&snapshot(&f.db).await, "realizations").len(),
        rows
    );
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{second}"), None, None).await;
    assert_eq!(job["progress"]["reused"], rows as i64, "{job}");
    assert_eq!(job["owner"], "bob", "{job}");
    assert!(
        result_bytes(s, &format!("/v1/jobs/{first}/result")).await
            == result_bytes(s, &format!("/v1/jobs/{second}/result")).await,
        "the second owner's result differs"
    );
    // With another name (not part of any stream) too: done with no claim.
    let renamed = spec.replace(r#""name":"again""#, r#""name":"again, by another""#);
    assert_ne!(renamed, spec);
    let fourth = submit(s, &renamed).await;
    common::wait_for_state(s, &fourth, "done").await;
    assert_eq!(claims(&f.db).await, claimed);

    // Another sampling seed: the deterministic run and the experiments are the same
    // streams, the samples are not.
    let reseeded = spec.replace(r#""batch_size":4"#, r#""batch_size":4,"seed":2"#);
    assert_ne!(reseeded, spec);
    let third = submit(s, &reseeded).await;
    let (_, job) = call(s, "GET", &format!("/v1/jobs/{third}"), None, None).await;
    assert_eq!(job["progress"]["reused"], 3, "only the fixed tasks: {job}");
    common::finish(s, &third, &reseeded).await;

    // Purging the first job keeps every row the second reads, and its result is still
    // what the rows give.
    let (status, purged) = common::delete_job(s, &first, "purge=true").await;
    assert_eq!(status, StatusCode::OK, "{purged}");
    assert_eq!(purged["realizations_removed"], 0, "{purged}");
    let again = common::recomputed(s, &second).await;
    assert!(
        again.as_bytes()
            == result_bytes(s, &format!("/v1/jobs/{second}/result"))
                .await
                .as_slice(),
        "the second job's rows changed with the purge of the first"
    );
    // Purging the second and the third removes every row, stream and reference.
    s.service.jobs().purge(&second, &bob, false).await.unwrap();
    for id in [&third, &fourth] {
        let (status, _) = common::delete_job(s, id, "purge=true").await;
        assert_eq!(status, StatusCode::OK);
    }
    let after = snapshot(&f.db).await;
    for table in ["realizations", "streams", "job_streams", "jobs"] {
        assert!(
            common::rows(&after, table).is_empty(),
            "{table} left: {:?}",
            common::rows(&after, table)
        );
    }
    common::assert_tally_matches_rows(s).await;
}
