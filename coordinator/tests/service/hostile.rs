//! Hostile input: malformed requests on every endpoint, each refused
//! with a 4xx whose JSON message names the field at fault, and the database unchanged
//! afterwards (every row of every table compared); then random job bodies (proptest):
//! never a 5xx, never a panic.
//!
//! The router is driven without a socket (`tower::ServiceExt::oneshot`) over a real
//! SQLite file, with both tokens set so that every request also passes authentication.

use crate::common;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::{Value, json};

use common::{TINY, assert_tally_matches_rows, call, fixture, rows, send, snapshot};
use coordinator::Settings;

const CLIENT: &str = "hostile-client-token";
const WORKER: &str = "hostile-worker-token";
/// The body limit of these tests (a measured series of 10 000 001 samples fits).
const MAX_BODY: usize = 32 << 20;

fn settings() -> Settings {
    Settings {
        client_token: Some(CLIENT.into()),
        worker_token: Some(WORKER.into()),
        max_body_bytes: MAX_BODY,
        lease: std::time::Duration::from_secs(600),
        ..Settings::default()
    }
}

/// TINY with one top-level field replaced (or added).
fn tiny_with(key: &str, value: Value) -> String {
    let mut v: Value = serde_json::from_str(TINY).unwrap();
    v[key] = value;
    v.to_string()
}

/// TINY with the field at a JSON pointer set (replaced, or added to its object).
fn tiny_at(pointer: &str, value: Value) -> String {
    let mut v: Value = serde_json::from_str(TINY).unwrap();
    let (parent, last) = pointer.rsplit_once('/').unwrap();
    match v.pointer_mut(parent) {
        Some(Value::Object(m)) => {
            m.insert(last.to_string(), value);
        }
        Some(Value::Array(a)) => a[last.parse::<usize>().unwrap()] = value,
        _ => panic!("no {parent} in TINY"),
    }
    v.to_string()
}

/// TINY as text with one literal piece of text replaced (for what `Value` cannot hold).
fn tiny_text(from: &str, to: &str) -> String {
    assert!(TINY.contains(from), "{from}");
    TINY.replacen(from, to, 1)
}

/// One malformed request and what it must get.
struct Case {
    name: &'static str,
    method: &'static str,
    path: String,
    content_type: Option<&'static str>,
    /// An `Origin` header, as a browser sends on a cross-site write.
    origin: Option<&'static str>,
    /// A `Host` header (default: the coordinator's own address).
    host: Option<&'static str>,
    body: Vec<u8>,
    status: u16,
    /// Must appear in the error message (and is the field at fault).
    field: &'static str,
}

fn job(name: &'static str, body: String, status: u16, field: &'static str) -> Case {
    Case {
        name,
        method: "POST",
        path: "/v1/jobs".into(),
        content_type: Some("application/json"),
        origin: None,
        host: None,
        body: body.into_bytes(),
        status,
        field,
    }
}

fn get(
    name: &'static str,
    method: &'static str,
    path: String,
    status: u16,
    field: &'static str,
) -> Case {
    Case {
        name,
        method,
        path,
        content_type: None,
        origin: None,
        host: None,
        body: Vec::new(),
        status,
        field,
    }
}

fn work(name: &'static str, path: String, body: String, status: u16, field: &'static str) -> Case {
    Case {
        name,
        method: "POST",
        path,
        content_type: Some("application/json"),
        origin: None,
        host: None,
        body: body.into_bytes(),
        status,
        field,
    }
}

fn cases(batch: i64) -> Vec<Case> {
    let traversal = "..%2F..%2Fetc%2Fpasswd";
    let long_id = "a".repeat(10_000);
    let long_digits = "9".repeat(10_000);
    let hb = |attempt: Value| json!({"worker_id": "w", "attempt": attempt}).to_string();
    let sqrt_3_7 = (3.0f64 / 7.0).sqrt();
    let deltas_many: Vec<f64> = (1..=10_000).map(|k| k as f64 * 6e-5).collect();
    let series_huge = format!(
        r#"{{"sample_rate_hz": 1000, "t0_s": 0, "omega_bit": [{}0]}}"#,
        "0,".repeat(10_000_000)
    );
    let nested = format!("{}{}", "[".repeat(100_000), "]".repeat(100_000));
    vec![
        // Not JSON, or not a job.
        job(
            "syntax error",
            r#"{"model": {"preset": "axial-torsional"},"#.into(),
            400,
            "body",
        ),
        job("empty body", String::new(), 400, "body"),
        job("an array, not an object", "[1, 2]".into(), 400, "body"),
        job("a string, not an object", r#""job""#.into(), 400, "body"),
        job("trailing garbage", format!("{TINY} {{}}"), 400, "body"),
        Case {
            body: b"{\"name\": \"\xff\xfe\"}".to_vec(),
            ..job("invalid UTF-8", String::new(), 400, "body")
        },
        job("deep nesting", tiny_text(r#""tiny""#, &nested), 400, "name"),
        // Wrong types.
        job(
            "model is a number",
            tiny_with("model", json!(3)),
            400,
            "model",
        ),
        job(
            "deltas is a string",
            tiny_with("deltas", json!("0.1")),
            400,
            "deltas",
        ),
        job(
            "batch_size is a string",
            tiny_at("/sampling/batch_size", json!("10")),
            400,
            "sampling.batch_size",
        ),
        job(
            "batch_size is fractional",
            tiny_at("/sampling/batch_size", json!(1.5)),
            400,
            "sampling.batch_size",
        ),
        job(
            "seed is negative",
            tiny_with("sampling", json!({"seed": -1})),
            400,
            "sampling.seed",
        ),
        job(
            "t_window has one bound",
            tiny_at("/analysis/t_window", json!([20.0])),
            400,
            "analysis.t_window",
        ),
        job(
            "name is an object",
            tiny_with("name", json!({})),
            400,
            "name",
        ),
        // Unknown fields and kinds.
        // (The owner comes from the token, never from the body.)
        job(
            "unknown top-level field",
            tiny_with("owner", json!("mallory")),
            400,
            "owner",
        ),
        job(
            "priority a string",
            tiny_with("priority", json!("high")),
            400,
            "priority",
        ),
        job(
            "priority zero",
            tiny_with("priority", json!(0)),
            422,
            "priority",
        ),
        job(
            "unknown sampling field",
            tiny_at("/sampling", json!({"seeds": 1})),
            400,
            "seeds",
        ),
        job(
            "unknown experiment kind",
            tiny_with("experiment", json!({"simulated": {}})),
            400,
            "simulated",
        ),
        job(
            "missing experiment",
            r#"{"model": {"preset": "axial-torsional"}}"#.into(),
            400,
            "experiment",
        ),
        // NaN and infinity (JSON has neither).
        job(
            "delta 1e999",
            tiny_text("[0.05]", "[1e999]"),
            400,
            "deltas[0]",
        ),
        job(
            "delta \"NaN\"",
            tiny_with("deltas", json!(["NaN"])),
            400,
            "deltas[0]",
        ),
        job(
            "delta NaN literal",
            tiny_text("[0.05]", "[NaN]"),
            400,
            "deltas",
        ),
        job(
            "spectrum -1e999",
            tiny_text("[1.0, 1.0,", "[-1e999, 1.0,"),
            400,
            "experiment.spectrum.values[0]",
        ),
        job(
            "tol \"Infinity\"",
            tiny_at("/sampling/tol", json!("Infinity")),
            400,
            "sampling.tol",
        ),
        job(
            "param \"NaN\"",
            tiny_at("/model/params/dt", json!("NaN")),
            422,
            "model.params.dt",
        ),
        // δ outside (0, √(3/7)), and bad grids.
        job(
            "delta 0",
            tiny_with("deltas", json!([0.0])),
            422,
            "deltas[0]",
        ),
        job(
            "delta negative",
            tiny_with("deltas", json!([-0.01])),
            422,
            "deltas[0]",
        ),
        job(
            "delta sqrt(3/7)",
            tiny_with("deltas", json!([sqrt_3_7])),
            422,
            "deltas[0]",
        ),
        job(
            "delta 0.7",
            tiny_with("deltas", json!([0.05, 0.7])),
            422,
            "deltas[1]",
        ),
        job("empty grid", tiny_with("deltas", json!([])), 422, "deltas"),
        job(
            "unsorted grid",
            tiny_with("deltas", json!([0.05, 0.01])),
            422,
            "deltas[1]",
        ),
        job(
            "duplicate grid",
            tiny_with("deltas", json!([0.05, 0.05])),
            422,
            "deltas[1]",
        ),
        job(
            "experiment delta 0.9",
            tiny_with(
                "experiment",
                json!({"synthetic": {"delta": 0.9, "seed": 1}}),
            ),
            422,
            "experiment.synthetic.delta",
        ),
        // The window, the series, the spectrum.
        job(
            "window past t_end",
            tiny_at("/analysis/t_window", json!([20.0, 50.0])),
            422,
            "analysis.t_window",
        ),
        job(
            "window reversed",
            tiny_at("/analysis/t_window", json!([30.0, 20.0])),
            422,
            "analysis.t_window",
        ),
        job(
            "series too short",
            tiny_with(
                "experiment",
                json!({"series": {"sample_rate_hz": 100, "t0_s": 0, "omega_bit": [1, 2, 3]}}),
            ),
            422,
            "experiment.series.omega_bit",
        ),
        job(
            "series rate 0",
            tiny_with(
                "experiment",
                json!({"series": {"sample_rate_hz": 0, "t0_s": 0, "omega_bit": [1, 2, 3]}}),
            ),
            422,
            "experiment.series.sample_rate_hz",
        ),
        job(
            "spectrum of the wrong length",
            tiny_with("experiment", json!({"spectrum": {"values": [1.0, 2.0]}})),
            422,
            "experiment.spectrum.values",
        ),
        job(
            "spectrum negative",
            tiny_at("/experiment/spectrum/values/3", json!(-1.0)),
            422,
            "experiment.spectrum.values[3]",
        ),
        job(
            "band above Nyquist",
            tiny_at("/analysis/band_hz", json!([0.0, 80.0])),
            422,
            "analysis.band_hz",
        ),
        job(
            "band reversed",
            tiny_at("/analysis/band_hz", json!([1.0, 0.5])),
            422,
            "analysis.band_hz",
        ),
        job(
            "pca_eps 2",
            tiny_at("/analysis/pca_eps", json!(2.0)),
            422,
            "analysis.pca_eps",
        ),
        job(
            "n_t 8",
            tiny_at("/analysis/n_t", json!(8)),
            422,
            "analysis.n_t",
        ),
        // Caps.
        job(
            "10 000 deltas",
            tiny_with("deltas", json!(deltas_many)),
            422,
            "deltas",
        ),
        job(
            "10^7 realizations",
            tiny_at("/sampling/max_realizations", json!(10_000_000)),
            422,
            "sampling.max_realizations",
        ),
        job(
            "batch_size 0",
            tiny_at("/sampling/batch_size", json!(0)),
            422,
            "sampling.batch_size",
        ),
        job(
            "batch_size above max",
            tiny_at("/sampling/batch_size", json!(1_000_000_000_000u64)),
            422,
            "sampling.batch_size",
        ),
        job(
            "n_freq 10^5",
            tiny_at("/analysis/n_freq", json!(100_000)),
            422,
            "analysis.n_freq",
        ),
        job(
            "series of 10^7 + 1 samples",
            tiny_text(
                r#"{"spectrum": {"values": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]}}"#,
                &format!(r#"{{"series": {series_huge}}}"#),
            ),
            422,
            "experiment.series.omega_bit",
        ),
        job(
            "name of 300 characters",
            tiny_with("name", json!("n".repeat(300))),
            422,
            "name",
        ),
        job(
            "mesh of 16 000 elements",
            tiny_at("/model/params", json!({"element_length": 0.1})),
            422,
            "model.params.element_length",
        ),
        job(
            "10^12 time steps",
            tiny_at("/model/params", json!({"dt": 1e-9, "t_end": 1000.0})),
            422,
            "model.params.dt",
        ),
        job(
            "unknown preset",
            tiny_at("/model/preset", json!("cubic")),
            422,
            "model.preset",
        ),
        job(
            "unknown parameter",
            tiny_at("/model/params", json!({"f_cc": 1})),
            422,
            "model.params.f_cc",
        ),
        job(
            "negative parameter",
            tiny_at("/model/params", json!({"f_c": -1})),
            422,
            "model.params.f_c",
        ),
        Case {
            body: vec![b' '; MAX_BODY + 1],
            ..job("body over the limit", String::new(), 413, "body")
        },
        // Content types and methods.
        Case {
            content_type: Some("text/plain"),
            ..job("text/plain", TINY.into(), 415, "content-type")
        },
        Case {
            content_type: Some("multipart/form-data; boundary=x"),
            ..job("multipart", TINY.into(), 415, "content-type")
        },
        // What a page of another site can send without the browser asking first: a form
        // type or none, with a JSON body (fetch in no-cors mode).
        Case {
            content_type: Some("application/x-www-form-urlencoded"),
            ..job("form type, JSON body", TINY.into(), 415, "content-type")
        },
        Case {
            content_type: None,
            ..job("no type, JSON body", TINY.into(), 415, "content-type")
        },
        Case {
            origin: Some("http://evil.example.net"),
            ..job("a submit from another origin", TINY.into(), 403, "origin")
        },
        Case {
            origin: Some("null"),
            ..job("a submit from an opaque origin", TINY.into(), 403, "origin")
        },
        // DNS rebinding: a page whose own name now resolves to the coordinator.
        Case {
            host: Some("rebind.example.net:8080"),
            ..job("a submit to a foreign host name", TINY.into(), 421, "host")
        },
        Case {
            host: Some("rebind.example.net"),
            ..get(
                "a job list read by a foreign host name",
                "GET",
                "/v1/jobs".into(),
                421,
                "host",
            )
        },
        Case {
            host: Some("localhost.rebind.example.net:8080"),
            ..get(
                "a page by a foreign host name",
                "GET",
                "/".into(),
                421,
                "host",
            )
        },
        Case {
            host: Some("rebind.example.net:8080"),
            ..work(
                "a claim by a foreign host name",
                "/v1/work/claim".into(),
                json!({"worker_id": "w", "host": "h", "build": "b", "threads": 1, "protocol": 1})
                    .to_string(),
                421,
                "host",
            )
        },
        Case {
            origin: Some("http://127.0.0.1:9999"),
            ..work(
                "a claim from another loopback port",
                "/v1/work/claim".into(),
                "{}".into(),
                403,
                "origin",
            )
        },
        Case {
            content_type: None,
            ..work(
                "a claim without a type",
                "/v1/work/claim".into(),
                "{}".into(),
                415,
                "content-type",
            )
        },
        get("PUT on /v1/jobs", "PUT", "/v1/jobs".into(), 405, "method"),
        // Ids in the path of the client API.
        get(
            "traversal in a job id",
            "GET",
            format!("/v1/jobs/{traversal}"),
            400,
            "id",
        ),
        get(
            "traversal, DELETE",
            "DELETE",
            format!("/v1/jobs/{traversal}"),
            400,
            "id",
        ),
        get(
            "traversal, result",
            "GET",
            format!("/v1/jobs/{traversal}/result"),
            400,
            "id",
        ),
        get(
            "raw ../ in the path",
            "GET",
            "/v1/jobs/../../etc/passwd".into(),
            404,
            "path",
        ),
        get(
            "a job id of 10 000 characters",
            "GET",
            format!("/v1/jobs/{long_id}"),
            400,
            "id",
        ),
        get("NUL in a job id", "GET", "/v1/jobs/%00".into(), 400, "id"),
        get(
            "invalid UTF-8 in a job id",
            "GET",
            "/v1/jobs/%FF%FE".into(),
            400,
            "id",
        ),
        get(
            "space in a job id",
            "DELETE",
            "/v1/jobs/a%20b".into(),
            400,
            "id",
        ),
        get(
            "quote in a job id",
            "GET",
            "/v1/jobs/x'%20OR%20'1'='1/result".into(),
            400,
            "id",
        ),
        get(
            "unknown job",
            "GET",
            "/v1/jobs/0000000000000000000".into(),
            404,
            "id",
        ),
        get(
            "unknown job, DELETE",
            "DELETE",
            "/v1/jobs/no-such-job".into(),
            404,
            "id",
        ),
        get(
            "list limit not a number",
            "GET",
            "/v1/jobs?limit=abc".into(),
            400,
            "limit",
        ),
        get(
            "list after traversal",
            "GET",
            format!("/v1/jobs?after={traversal}"),
            400,
            "after",
        ),
        get(
            "list unknown parameter",
            "GET",
            "/v1/jobs?status=done".into(),
            400,
            "query",
        ),
        // Ids in the path of the work protocol.
        work(
            "batch id not a number",
            "/v1/work/batches/abc/heartbeat".into(),
            hb(json!(1)),
            400,
            "id",
        ),
        work(
            "batch id traversal",
            format!("/v1/work/batches/{traversal}/result"),
            "{}".into(),
            400,
            "id",
        ),
        work(
            "batch id negative",
            "/v1/work/batches/-1/release".into(),
            hb(json!(1)),
            400,
            "id",
        ),
        work(
            "batch id 0",
            "/v1/work/batches/0/fail".into(),
            "{}".into(),
            400,
            "id",
        ),
        work(
            "batch id overflows i64",
            "/v1/work/batches/99999999999999999999/heartbeat".into(),
            hb(json!(1)),
            400,
            "id",
        ),
        work(
            "batch id of 10 000 digits",
            format!("/v1/work/batches/{long_digits}/result"),
            "{}".into(),
            400,
            "id",
        ),
        work(
            "batch id with a sign",
            "/v1/work/batches/+1/heartbeat".into(),
            hb(json!(1)),
            400,
            "id",
        ),
        // Bodies of the work protocol (on a batch that exists and is leased). The bodies
        // of uploads are not here: an unreadable upload of the current attempt is
        // refused and its batch offered again, which is a change.
        work(
            "claim: not JSON",
            "/v1/work/claim".into(),
            "claim please".into(),
            400,
            "body",
        ),
        work(
            "claim: missing fields",
            "/v1/work/claim".into(),
            "{}".into(),
            400,
            "worker_id",
        ),
        work(
            "claim: threads negative",
            "/v1/work/claim".into(),
            json!({"worker_id": "w", "host": "h", "build": "b", "threads": -1, "protocol": 1})
                .to_string(),
            400,
            "threads",
        ),
        Case {
            content_type: Some("application/xml"),
            ..work(
                "claim: XML",
                "/v1/work/claim".into(),
                "<claim/>".into(),
                415,
                "content-type",
            )
        },
        work(
            "heartbeat: attempt a string",
            format!("/v1/work/batches/{batch}/heartbeat"),
            hb(json!("1")),
            400,
            "attempt",
        ),
        work(
            "heartbeat: empty body",
            format!("/v1/work/batches/{batch}/heartbeat"),
            String::new(),
            400,
            "body",
        ),
        work(
            "release: attempt 1e999",
            format!("/v1/work/batches/{batch}/release"),
            r#"{"worker_id": "w", "attempt": 1e999}"#.into(),
            400,
            "attempt",
        ),
        work(
            "fail: error a number",
            format!("/v1/work/batches/{batch}/fail"),
            json!({"worker_id": "w", "attempt": 1, "task": null, "error": 7}).to_string(),
            400,
            "error",
        ),
    ]
}

fn token_for(path: &str) -> &'static str {
    if path.starts_with("/v1/work") {
        WORKER
    } else {
        CLIENT
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_requests_get_a_4xx_naming_the_field_and_change_nothing() {
    let f = fixture(settings()).await;
    let s = &f.state;
    // Something to leave unchanged: a job, and its first batch leased to a worker.
    let (status, created) = call(s, "POST", "/v1/jobs", Some(CLIENT), Some(TINY.into())).await;
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    let claim = json!({"worker_id": "w", "host": "h", "build": "b", "threads": 1,
                       "protocol": coordinator::protocol::PROTOCOL_VERSION,
           "numerics": shared::numerics::fingerprint()})
    .to_string();
    let (status, claimed) = call(s, "POST", "/v1/work/claim", Some(WORKER), Some(claim)).await;
    assert_eq!(status, StatusCode::OK, "{claimed}");
    let batch = claimed["batch"]["batch_id"].as_i64().expect("a batch");
    let (_, job_before) = call(s, "GET", &format!("/v1/jobs/{id}"), Some(CLIENT), None).await;
    let before = snapshot(&f.db).await;
    assert_eq!(rows(&before, "jobs").len(), 1);
    assert!(!rows(&before, "batches").is_empty());

    let cases = cases(batch);
    assert!(cases.len() >= 30, "{} cases", cases.len());
    let mut failures = Vec::new();
    let mut table = Vec::new();
    for c in &cases {
        let mut req = Request::builder()
            .method(c.method)
            .uri(&c.path)
            .header("authorization", format!("Bearer {}", token_for(&c.path)));
        if let Some(ct) = c.content_type {
            req = req.header("content-type", ct);
        }
        if let Some(origin) = c.origin {
            req = req.header("origin", origin);
        }
        req = req.header("host", c.host.unwrap_or("127.0.0.1:8080"));
        let req = req.body(Body::from(c.body.clone())).unwrap();
        let (status, body) = send(s, req).await;
        let error = body["error"].as_str().unwrap_or("");
        let detail_field = body["detail"]["field"].as_str().unwrap_or("");
        let ok = status.as_u16() == c.status
            && status.is_client_error()
            && body.is_object()
            && error.contains(c.field)
            && error.len() < 2_000
            && !error.contains(CLIENT)
            && !error.contains(WORKER);
        table.push(format!(
            "{:4} {:3} {:40} field {:30} | {}",
            c.method,
            status.as_u16(),
            c.name,
            detail_field,
            error.chars().take(150).collect::<String>()
        ));
        if !ok {
            failures.push(format!(
                "{}: expected {} naming {:?}, got {status}: {}",
                c.name,
                c.status,
                c.field,
                body.to_string().chars().take(400).collect::<String>()
            ));
        }
    }
    println!("{}", table.join("\n"));
    assert!(failures.is_empty(), "{}", failures.join("\n"));

    let after = snapshot(&f.db).await;
    for ((t, a), (_, b)) in before.iter().zip(&after) {
        assert_eq!(a, b, "table {t} changed");
    }
    assert_eq!(before.len(), after.len());
    let (_, job_after) = call(s, "GET", &format!("/v1/jobs/{id}"), Some(CLIENT), None).await;
    // The view but its live estimates (the queue's rate and ETA, why it waits), which
    // follow the clock and the workers' last contact, not the stored rows.
    let stored_part = |mut view: Value| {
        for live in ["queue", "waiting"] {
            view.as_object_mut().unwrap().remove(live);
        }
        view
    };
    assert_eq!(stored_part(job_before), stored_part(job_after));

    // The comparison does see a change: a well-formed cancel changes the job's row.
    let (status, _) = call(s, "DELETE", &format!("/v1/jobs/{id}"), Some(CLIENT), None).await;
    assert_eq!(status, StatusCode::OK);
    assert_ne!(snapshot(&f.db).await, after);
    assert_tally_matches_rows(s).await;
}

/// Any string as the `{id}` of any route (every byte percent-encoded): never a 5xx;
/// a refusal is a 4xx with the JSON error body.
#[test]
fn random_ids_in_every_path_never_get_a_5xx() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let f = rt.block_on(fixture(settings()));
    let routes: &[(&str, &str, &str)] = &[
        ("GET", "/v1/jobs/", ""),
        ("DELETE", "/v1/jobs/", ""),
        ("GET", "/v1/jobs/", "/result"),
        ("POST", "/v1/work/batches/", "/heartbeat"),
        ("POST", "/v1/work/batches/", "/result"),
        ("POST", "/v1/work/batches/", "/release"),
        ("POST", "/v1/work/batches/", "/fail"),
    ];
    let ids = prop_oneof![
        prop::collection::vec(any::<u8>(), 1..80),
        "[0-9]{1,25}".prop_map(String::into_bytes),
        "-?[0-9a-f]{1,70}".prop_map(String::into_bytes),
    ];
    let mut runner = TestRunner::new(Config {
        cases: 256,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&(0..routes.len(), ids), |(r, id)| {
            let (method, prefix, suffix) = routes[r];
            let encoded: String = id.iter().map(|b| format!("%{b:02X}")).collect();
            let path = format!("{prefix}{encoded}{suffix}");
            let token = if prefix.starts_with("/v1/work") {
                WORKER
            } else {
                CLIENT
            };
            let (status, answer) = rt.block_on(call(
                &f.state,
                method,
                &path,
                Some(token),
                Some(r#"{"worker_id": "w", "attempt": 1}"#.into()),
            ));
            prop_assert!(
                !status.is_server_error(),
                "{status} for {method} {path}: {answer}"
            );
            // A well-formed id may name nothing and still be answered 200 (a release
            // of a batch not held: `released: false`).
            if !status.is_success() {
                prop_assert!(
                    status.is_client_error(),
                    "{status} for {method} {path}: {answer}"
                );
                prop_assert!(answer["error"].is_string(), "{answer}");
            }
            Ok(())
        })
        .unwrap();
}

/// A JSON value of any shape: the leaves include what breaks parsers (huge and tiny
/// numbers, negative zero, long strings, the names of real fields).
fn any_json() -> impl Strategy<Value = Value> {
    let keys = prop_oneof![
        Just("model".to_string()),
        Just("preset".to_string()),
        Just("params".to_string()),
        Just("deltas".to_string()),
        Just("experiment".to_string()),
        Just("synthetic".to_string()),
        Just("series".to_string()),
        Just("spectrum".to_string()),
        Just("sampling".to_string()),
        Just("analysis".to_string()),
        "[a-z_]{1,12}",
    ];
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        prop::num::f64::NORMAL.prop_map(Value::from),
        Just(json!(-0.0)),
        Just(json!(1e308)),
        Just(json!(5e-324)),
        Just(json!("axial-torsional")),
        Just(json!("all")),
        Just(json!("NaN")),
        ".{0,20}".prop_map(Value::from),
    ];
    leaf.prop_recursive(4, 48, 8, move |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..8).prop_map(Value::from),
            prop::collection::btree_map(keys.clone(), inner, 0..6)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// Where a valid job can be changed.
const POINTERS: &[&str] = &[
    "",
    "/name",
    "/model",
    "/model/preset",
    "/model/params",
    "/model/params/dt",
    "/model/params/t_end",
    "/deltas",
    "/deltas/0",
    "/experiment",
    "/experiment/spectrum",
    "/experiment/spectrum/values",
    "/experiment/spectrum/values/0",
    "/sampling",
    "/sampling/seed",
    "/sampling/batch_size",
    "/sampling/min_realizations",
    "/sampling/max_realizations",
    "/sampling/window",
    "/sampling/tol",
    "/analysis",
    "/analysis/t_window",
    "/analysis/t_window/1",
    "/analysis/n_t",
    "/analysis/band_hz",
    "/analysis/n_freq",
    "/analysis/pca_eps",
    "/analysis/bandwidth",
];

/// A valid job with one field replaced, removed, or a field added.
fn mutated_job() -> impl Strategy<Value = String> {
    (0..POINTERS.len(), 0..3u8, any_json(), "[a-z_]{1,10}").prop_map(|(p, how, value, key)| {
        let mut v: Value = serde_json::from_str(TINY).unwrap();
        let pointer = POINTERS[p];
        match how {
            0 => {
                if let Some(slot) = v.pointer_mut(pointer) {
                    *slot = value;
                }
            }
            1 => {
                let (parent, last) = pointer.rsplit_once('/').unwrap_or(("", ""));
                if let Some(Value::Object(m)) = v.pointer_mut(parent) {
                    m.remove(last);
                } else if let Some(Value::Array(a)) = v.pointer_mut(parent)
                    && let Ok(k) = last.parse::<usize>()
                    && k < a.len()
                {
                    a.remove(k);
                }
            }
            _ => {
                if let Some(Value::Object(m)) = v.pointer_mut(pointer) {
                    m.insert(key, value);
                }
            }
        }
        v.to_string()
    })
}

/// Random job bodies: random JSON trees, random mutations of a valid job, random bytes.
/// Whatever comes, the answer is not a 5xx, an error is the JSON error body, and
/// nothing panics.
#[test]
fn random_job_bodies_never_get_a_5xx() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let f = rt.block_on(fixture(settings()));
    let bodies = prop_oneof![
        3 => mutated_job().prop_map(String::into_bytes),
        2 => any_json().prop_map(|v| v.to_string().into_bytes()),
        1 => prop::collection::vec(any::<u8>(), 0..256),
    ];
    let mut runner = TestRunner::new(Config {
        cases: 256,
        failure_persistence: None,
        ..Config::default()
    });
    let statuses = std::sync::Mutex::new(std::collections::BTreeMap::<u16, usize>::new());
    runner
        .run(&bodies, |body| {
            let (status, answer) = rt.block_on(async {
                let req = Request::builder()
                    .method("POST")
                    .uri("/v1/jobs")
                    .header("authorization", format!("Bearer {CLIENT}"))
                    .header("content-type", "application/json")
                    .body(Body::from(body.clone()))
                    .unwrap();
                send(&f.state, req).await
            });
            *statuses.lock().unwrap().entry(status.as_u16()).or_default() += 1;
            let text = String::from_utf8_lossy(&body);
            prop_assert!(!status.is_server_error(), "{status} for {text}: {answer}");
            if status != StatusCode::CREATED {
                prop_assert!(status.is_client_error(), "{status} for {text}");
                prop_assert!(answer["error"].is_string(), "{answer}");
                prop_assert!(answer["detail"]["field"].is_string(), "{answer}");
            }
            Ok(())
        })
        .unwrap();
    let statuses = statuses.into_inner().unwrap();
    println!("statuses: {statuses:?}");
    rt.block_on(assert_tally_matches_rows(&f.state));
    // The mutations keep some jobs valid: the generator is not all noise.
    assert!(statuses.contains_key(&201), "{statuses:?}");
    assert!(
        statuses.contains_key(&400) && statuses.contains_key(&422),
        "{statuses:?}"
    );
}

/// A log sink the test reads back: every line the coordinator logs in this process.
#[derive(Clone, Default)]
struct Log(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for Log {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Log {
    /// Capture this process's logs (once per process; nextest runs each test in its own).
    fn capture() -> Log {
        let log = Log::default();
        let writer = log.clone();
        let _ = tracing_subscriber::fmt()
            .with_ansi(false)
            .with_writer(move || writer.clone())
            .try_init();
        log
    }

    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

/// Every answer has an `X-Request-Id` and `nosniff`. A handler that panics (a route
/// this test adds under the service's layers) and a query on a closed database are
/// both a JSON 500 that names the request id and nothing else; the log has the panic's
/// message and the SQL error, each under the same id.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panic_or_an_internal_error_is_a_500_that_tells_nothing_but_its_request_id() {
    use tower::ServiceExt;
    const SECRET_DETAIL: &str = "the secret detail of a panic: /var/lib/drillid row 42";
    let log = Log::capture();
    let f = fixture(settings()).await;
    let router = coordinator::http::with_layers(
        coordinator::http::routes(f.state.clone()).route(
            "/test/panic",
            axum::routing::get(|| async {
                panic!("{SECRET_DETAIL}");
                #[allow(unreachable_code)]
                ""
            }),
        ),
        f.state.clone(),
    );
    let get = |path: &str, token: Option<&str>| {
        let mut req = Request::builder()
            .uri(path)
            .header("host", "127.0.0.1:8080");
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        req.body(Body::empty()).unwrap()
    };
    let answer = |response: axum::response::Response| async move {
        let status = response.status();
        let headers = response.headers().clone();
        let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
            .await
            .unwrap();
        (
            status,
            headers,
            String::from_utf8_lossy(&bytes).into_owned(),
        )
    };

    // Every kind of answer carries the two headers, each request its own id.
    let mut ids = std::collections::HashSet::new();
    for (path, token, status) in [
        ("/healthz", None, 200),
        ("/v1/jobs", Some(CLIENT), 200),
        ("/v1/jobs", None, 401),
        ("/v1/nothing", Some(CLIENT), 404),
        ("/", None, 200),
    ] {
        let (got, headers, body) =
            answer(router.clone().oneshot(get(path, token)).await.unwrap()).await;
        assert_eq!(got.as_u16(), status, "{path}: {body}");
        assert_eq!(headers["x-content-type-options"], "nosniff", "{path}");
        let id = headers["x-request-id"].to_str().unwrap().to_string();
        assert_eq!(id.len(), 36, "{id}");
        assert!(ids.insert(id), "{path}: an id seen before");
        assert!(
            headers.get("strict-transport-security").is_none(),
            "plain HTTP: no HSTS"
        );
    }

    // A panic.
    let (status, headers, body) = answer(
        router
            .clone()
            .oneshot(get("/test/panic", None))
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR);
    assert_eq!(headers["content-type"], "application/json");
    let id = headers["x-request-id"].to_str().unwrap().to_string();
    let v: Value = serde_json::from_str(&body).expect("a JSON body");
    assert_eq!(v["detail"]["request_id"], id.as_str());
    assert_eq!(
        v["error"],
        format!(
            "internal error, request id {id} (the coordinator's log has the detail under this id)"
        )
    );
    assert!(
        !body.contains("secret") && !body.contains("panic"),
        "{body}"
    );
    let logged = log.text();
    let line = logged
        .lines()
        .find(|l| l.contains("a handler panicked"))
        .unwrap_or_else(|| panic!("no panic line in the log:\n{logged}"));
    assert!(line.contains(&id) && line.contains(SECRET_DETAIL), "{line}");
    let metrics = coordinator::metrics::Metrics::render(f.state.service.metrics());
    assert!(
        metrics.contains("drillid_handler_panics_total 1"),
        "{metrics}"
    );

    // An internal error: the database closed under the service.
    f.state.store().close().await;
    let (status, headers, body) = answer(
        router
            .clone()
            .oneshot(get("/v1/jobs", Some(CLIENT)))
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR, "{body}");
    let id = headers["x-request-id"].to_str().unwrap().to_string();
    let v: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["detail"], json!({"request_id": id}));
    for internal in ["pool", "closed", "sqlx", "database:"] {
        assert!(
            !body.to_lowercase().contains(internal),
            "{internal} in {body}"
        );
    }
    let logged = log.text();
    let line = logged
        .lines()
        .find(|l| l.contains("internal error") && l.contains(&id) && l.contains("closed"))
        .unwrap_or_else(|| panic!("no line with the SQL error under {id}:\n{logged}"));
    println!("{line}");
}

/// Random query strings (any bytes, percent-encoded or raw, keys known and unknown,
/// repeated) on the routes that read one: `GET /v1/jobs`, `DELETE /v1/jobs/{id}`,
/// `GET /v1/queue`. Never a 5xx; a refusal is a 4xx naming a field, with a message of
/// bounded length whatever the query's.
#[test]
fn random_query_strings_never_get_a_5xx() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let f = rt.block_on(fixture(settings()));
    let (status, created) = rt.block_on(call(
        &f.state,
        "POST",
        "/v1/jobs",
        Some(CLIENT),
        Some(TINY.into()),
    ));
    assert_eq!(status, StatusCode::CREATED, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    let key = prop_oneof![
        Just("limit".to_string()),
        Just("after".to_string()),
        Just("purge".to_string()),
        Just("keep_results".to_string()),
        "[a-z_]{0,8}",
        ".{0,20}",
    ];
    let value = prop_oneof![
        Just("true".to_string()),
        Just("false".to_string()),
        "[0-9]{1,25}",
        "-?[0-9a-f-]{0,40}",
        ".{0,30}",
        Just("x".repeat(5000)),
    ];
    let encoded = |s: &str, raw: bool| -> String {
        if raw {
            // What a URI's query may hold as it is (RFC 3986), a stray `%` included.
            s.chars()
                .filter(|c| c.is_ascii_alphanumeric() || "-._~!$'()*+,;:@/?%".contains(*c))
                .collect()
        } else {
            s.bytes().map(|b| format!("%{b:02X}")).collect()
        }
    };
    let query = prop::collection::vec((key, value, any::<bool>()), 0..4).prop_map(move |pairs| {
        pairs
            .iter()
            .map(|(k, v, raw)| format!("{}={}", encoded(k, *raw), encoded(v, *raw)))
            .collect::<Vec<_>>()
            .join("&")
    });
    let statuses = std::sync::Mutex::new(std::collections::BTreeMap::<u16, usize>::new());
    let mut runner = TestRunner::new(Config {
        cases: 1000,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&(0..3usize, query), |(route, query)| {
            let (method, path) = match route {
                0 => ("GET", format!("/v1/jobs?{query}")),
                1 => ("DELETE", format!("/v1/jobs/{id}?{query}")),
                _ => ("GET", format!("/v1/queue?{query}")),
            };
            let (status, answer) = rt.block_on(call(&f.state, method, &path, Some(CLIENT), None));
            *statuses.lock().unwrap().entry(status.as_u16()).or_default() += 1;
            prop_assert!(
                !status.is_server_error(),
                "{status} for {method} {path}: {answer}"
            );
            if !status.is_success() {
                prop_assert!(status.is_client_error(), "{status} for {method} {path}");
                let error = answer["error"].as_str().unwrap_or_default();
                prop_assert!(
                    !error.is_empty() && error.len() < 2_000,
                    "{method} {path}: {answer}"
                );
                prop_assert!(
                    answer["detail"]["field"].is_string() || status == StatusCode::CONFLICT,
                    "{method} {path}: {answer}"
                );
            }
            Ok(())
        })
        .unwrap();
    let statuses = statuses.into_inner().unwrap();
    println!("query strings: 1000 cases: {statuses:?}");
    assert!(
        statuses.contains_key(&200) && statuses.contains_key(&400),
        "{statuses:?}"
    );
}
