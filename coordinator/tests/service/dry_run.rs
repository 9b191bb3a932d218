//! `POST /v1/jobs?dry_run=true` (docs/api.md): what a job would do, nothing stored. The
//! planned realizations are those a real submit of the same body plans, the bounds
//! follow from the spec, the step is timed; a bad spec is the submit's own 422, a bad
//! query a 400 naming its parameter; the database is unchanged by any of them.

use crate::common;

use axum::http::StatusCode;
use serde_json::json;

use common::{call, fixture, snapshot};
use coordinator::Settings;

fn job() -> serde_json::Value {
    json!({
        "name": "dry",
        "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
        "deltas": [0.03, 0.06, 0.09],
        "experiment": {"synthetic": {"delta": 0.06, "seed": 5, "count": 2}},
        "sampling": {"batch_size": 5, "min_realizations": 10, "max_realizations": 30},
        "analysis": {"t_window": [20.0, 40.0], "n_t": 2000}
    })
}

#[tokio::test]
async fn a_dry_run_answers_the_plan_and_stores_nothing() {
    let f = fixture(Settings::default()).await;
    let before = snapshot(&f.db).await;
    let body = job().to_string();
    let (status, plan) = call(
        &f.state,
        "POST",
        "/v1/jobs?dry_run=true",
        None,
        Some(body.clone()),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{plan}");
    assert_eq!(plan["dry_run"], true);
    // The spec resolved: every default filled in.
    assert_eq!(plan["spec"]["sampling"]["seed"], 1, "{plan}");
    assert_eq!(plan["spec"]["analysis"]["n_freq"], 250, "{plan}");
    let deltas = plan["deltas"].as_array().unwrap();
    assert_eq!(deltas.len(), 3);
    for d in deltas {
        assert_eq!(d["max_realizations"], 30, "{d}");
        assert_eq!(d["at_most"], 60, "{d}");
    }
    // The deterministic run and two synthetic records; every δ at most 2 × 30.
    assert_eq!(plan["realizations"]["fixed"], 3, "{plan}");
    assert_eq!(plan["realizations"]["at_most"], 3 * 60 + 3, "{plan}");
    assert_eq!(plan["time_steps_per_realization"], 40_000, "{plan}");
    let per = plan["cpu_seconds"]["per_realization"].as_f64().unwrap();
    assert!(per.is_finite() && per > 0.0, "{plan}");
    let at_most = plan["cpu_seconds"]["at_most"].as_f64().unwrap();
    assert!((at_most - per * 183.0).abs() <= 1e-9 * at_most, "{plan}");
    assert_eq!(plan["cpu_seconds"]["measured_steps"], 20_000, "{plan}");
    assert!(
        plan["analysis_memory_bytes"].as_u64().unwrap() > 35_000_000,
        "{plan}"
    );
    assert_eq!(snapshot(&f.db).await, before, "a dry run stores nothing");

    // A real submit of the same body plans what the dry run said.
    let (status, created) = call(&f.state, "POST", "/v1/jobs", None, Some(body)).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap();
    let (_, view) = call(&f.state, "GET", &format!("/v1/jobs/{id}"), None, None).await;
    assert_eq!(
        view["progress"]["realizations_planned"], plan["realizations"]["first"],
        "{view}\n{plan}"
    );
    for (d, p) in view["deltas"].as_array().unwrap().iter().zip(deltas) {
        assert_eq!(d["planned"], p["planned_first"], "{d} {p}");
    }
}

#[tokio::test]
async fn a_bad_dry_run_is_refused_as_a_submit_is_and_stores_nothing() {
    let f = fixture(Settings::default()).await;
    let before = snapshot(&f.db).await;
    let mut bad = job();
    bad["sampling"]["batch_size"] = json!(0);
    let (status, dry) = call(
        &f.state,
        "POST",
        "/v1/jobs?dry_run=true",
        None,
        Some(bad.to_string()),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{dry}");
    let (status, real) = call(&f.state, "POST", "/v1/jobs", None, Some(bad.to_string())).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{real}");
    assert_eq!(dry, real, "the dry run's refusal is the submit's");
    assert_eq!(dry["detail"]["field"], "sampling.batch_size", "{dry}");
    for (query, field) in [("dry_run=maybe", "dry_run"), ("dry=true", "dry")] {
        let (status, body) = call(
            &f.state,
            "POST",
            &format!("/v1/jobs?{query}"),
            None,
            Some(job().to_string()),
        )
        .await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{query}: {body}");
        assert_eq!(body["detail"]["field"], field, "{query}: {body}");
    }
    let (status, _) = call(
        &f.state,
        "POST",
        "/v1/jobs?dry_run=false",
        None,
        Some(job().to_string()),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "dry_run=false submits");
    let after = snapshot(&f.db).await;
    assert_ne!(after, before, "the one real submit is stored");
}
