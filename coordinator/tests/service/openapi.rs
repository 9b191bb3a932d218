//! `GET /v1/openapi.json` (docs/api.md, "The OpenAPI document"): a valid OpenAPI 3.1
//! document (openapi-spec-validator), the same bytes on every call, open without a
//! token; every route of the router in it and every path of it served; every example
//! job valid against its job spec schema (Python's jsonschema, 2020-12); and where the
//! schema refuses a spec, the server refuses it too, naming the same field. Each check
//! has its control: a broken document, mutated examples, a route the document lacks.
//!
//! The Python packages (openapi-spec-validator 0.9.0, which brings jsonschema) are
//! installed by .ci/run; without them the tests that need them are skipped, and fail
//! under `CI=true`.

use crate::common;

use axum::http::StatusCode;
use serde_json::{Value, json};

use common::{TINY, TempDir, call, fixture};
use coordinator::Settings;

/// The document as a client without a token gets it (the coordinator has tokens).
async fn fetched() -> (String, Value) {
    let settings = Settings {
        client_token: Some("client-secret".into()),
        worker_token: Some("worker-secret".into()),
        ..Settings::default()
    };
    let f = fixture(settings).await;
    let req = axum::http::Request::builder()
        .uri("/v1/openapi.json")
        .body(axum::body::Body::empty())
        .unwrap();
    let response = common::respond(&f.state, req).await;
    assert_eq!(response.status(), StatusCode::OK);
    assert_eq!(
        response.headers()["content-type"].to_str().unwrap(),
        "application/json"
    );
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    let text = String::from_utf8(bytes.to_vec()).unwrap();
    let value: Value = serde_json::from_str(&text).unwrap();
    (text, value)
}

/// Whether python3 imports `modules`; a failure under `CI=true` (.ci/run installs them).
fn python_has(modules: &str) -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true and python3 cannot import {modules} (python3 -m pip install openapi-spec-validator==0.9.0)"
        );
        eprintln!("openapi test skipped: python3 cannot import {modules}");
    }
    ok
}

/// Run a Python script with `args`; its exit status and stdout.
fn python(script: &str, args: &[&str]) -> (bool, String) {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("run python3");
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !stderr.trim().is_empty() {
        eprintln!("{stderr}");
    }
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

const VALIDATE_DOCUMENT: &str = r#"
import json, sys
from openapi_spec_validator import validate
with open(sys.argv[1]) as f:
    doc = json.load(f)
try:
    validate(doc)
except Exception as e:
    print("invalid:", str(e).splitlines()[0])
    sys.exit(1)
print("valid")
"#;

#[tokio::test]
async fn the_document_is_valid_openapi_the_same_bytes_and_open() {
    let (first, doc) = fetched().await;
    let (second, _) = fetched().await;
    assert_eq!(first, second, "the document differs between two calls");
    assert_eq!(doc["openapi"], "3.1.0");
    if !python_has("openapi_spec_validator") {
        return;
    }
    let dir = TempDir::new("openapi");
    let path = dir.0.join("openapi.json");
    std::fs::write(&path, &first).unwrap();
    let (ok, out) = python(VALIDATE_DOCUMENT, &[path.to_str().unwrap()]);
    assert!(ok, "openapi-spec-validator refused the document: {out}");
    // Control: a reference to a schema the document does not have.
    let mut broken = doc.clone();
    broken["components"]["schemas"]["JobSpec"]["properties"]["sampling"] =
        json!({"$ref": "#/components/schemas/NoSuchSchema"});
    let broken_path = dir.0.join("broken.json");
    std::fs::write(&broken_path, broken.to_string()).unwrap();
    let (ok, out) = python(VALIDATE_DOCUMENT, &[broken_path.to_str().unwrap()]);
    assert!(!ok, "a $ref to a missing schema was accepted: {out}");
    // Control: a response without its required description.
    let mut broken = doc;
    broken["paths"]["/healthz"]["get"]["responses"]["200"]
        .as_object_mut()
        .unwrap()
        .remove("description");
    std::fs::write(&broken_path, broken.to_string()).unwrap();
    let (ok, out) = python(VALIDATE_DOCUMENT, &[broken_path.to_str().unwrap()]);
    assert!(!ok, "a response without a description was accepted: {out}");
}

/// Every `METHOD PATH` of the router's source (`http/mod.rs`): each `.route(` call, over
/// as many lines as it takes, its quoted path and the methods of its handlers.
fn router_routes() -> Vec<(String, String)> {
    let router = include_str!("../../src/http/mod.rs");
    let mut routes = Vec::new();
    for (at, _) in router.match_indices(".route(") {
        // The call's text, to its closing parenthesis.
        let call = &router[at + ".route(".len()..];
        let mut depth = 1;
        let end = call
            .char_indices()
            .find(|&(_, c)| {
                depth += match c {
                    '(' => 1,
                    ')' => -1,
                    _ => 0,
                };
                depth == 0
            })
            .map(|(i, _)| i)
            .expect("a closed .route( call");
        let call = &call[..end];
        let (path, handlers) = call
            .trim_start()
            .strip_prefix('"')
            .and_then(|rest| rest.split_once('"'))
            .expect("a quoted path");
        let handlers: String = handlers.split_whitespace().collect();
        for method in ["get", "post", "put", "delete", "patch"] {
            if handlers.starts_with(&format!(",{method}("))
                || handlers.contains(&format!(".{method}("))
            {
                routes.push((method.to_string(), path.to_string()));
            }
        }
    }
    routes
}

/// The routes of `routes` that `doc` lacks.
fn missing_from(doc: &Value, routes: &[(String, String)]) -> Vec<String> {
    routes
        .iter()
        .filter(|(method, path)| doc["paths"][path.as_str()][method.as_str()].is_null())
        .map(|(method, path)| format!("{} {path}", method.to_uppercase()))
        .collect()
}

#[tokio::test]
async fn every_route_of_the_router_is_in_the_document_and_every_path_is_served() {
    let (_, doc) = fetched().await;
    let routes = router_routes();
    assert!(routes.len() >= 30, "too few routes parsed: {routes:?}");
    let missing = missing_from(&doc, &routes);
    assert!(
        missing.is_empty(),
        "routes missing from the document: {missing:?}"
    );
    // Control: a route the document does not have is found missing.
    let extra = vec![("get".to_string(), "/v1/not-a-route".to_string())];
    assert_eq!(missing_from(&doc, &extra), ["GET /v1/not-a-route"]);

    // The other way: each operation of the document reaches a route of the router (not
    // the fallback's 404 naming `path`, not a 405).
    let f = fixture(Settings::default()).await;
    let mut operations = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys() {
            let concrete = path
                .replace("/v1/work/batches/{id}", "/v1/work/batches/1")
                .replace("{id}", "no-such-job")
                .replace("{number}", "0")
                .replace("{file}", "fig1a-bit-displacement.svg")
                .replace("{name}", "app.js");
            let body = matches!(method.as_str(), "post" | "patch").then(|| "{}".to_string());
            let (status, answer) =
                call(&f.state, &method.to_uppercase(), &concrete, None, body).await;
            let fallback = status == StatusCode::NOT_FOUND && answer["detail"]["field"] == "path";
            assert!(
                !fallback && status != StatusCode::METHOD_NOT_ALLOWED,
                "{method} {path} is in the document but not served: {status} {answer}"
            );
            operations += 1;
        }
    }
    assert_eq!(
        operations,
        routes.len(),
        "the document has operations the router lacks"
    );
    // Control: the probe tells a path the router does not serve.
    let (status, answer) = call(&f.state, "GET", "/v1/not-a-route", None, None).await;
    assert_eq!(
        (status, &answer["detail"]["field"]),
        (StatusCode::NOT_FOUND, &json!("path"))
    );
}

/// Validates each spec of argv[2:] (JSON texts) against the document's JobSpec schema
/// and prints, per spec, `ok` or the JSON path of the deepest error (`sampling.tol`,
/// `deltas[1]`; for an unknown field, the path of that field).
const VALIDATE_SPECS: &str = r##"
import json, sys
from jsonschema import Draft202012Validator
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012
with open(sys.argv[1]) as f:
    doc = json.load(f)
uri = "urn:drillid:openapi"
registry = Registry().with_resource(uri, Resource.from_contents(doc, default_specification=DRAFT202012))
validator = Draft202012Validator({"$ref": uri + "#/components/schemas/JobSpec"}, registry=registry)

def leaves(errors):
    for e in errors:
        if e.context:
            yield from leaves(e.context)
        else:
            yield e

def path_of(e):
    parts = list(e.absolute_path)
    if e.validator == "additionalProperties":
        schema = e.schema
        extra = sorted(set(e.instance) - set(schema.get("properties", {})))
        parts.append(extra[0])
    text = ""
    for p in parts:
        text += "[%d]" % p if isinstance(p, int) else ("." if text else "") + p
    return text

for spec in sys.argv[2:]:
    errors = list(leaves(validator.iter_errors(json.loads(spec))))
    if not errors:
        print("ok")
        continue
    deepest = max(errors, key=lambda e: (len(e.absolute_path), e.validator == "additionalProperties"))
    print(path_of(deepest), "|", deepest.message[:120])
"##;

/// The document in a file, and the schema verdict on each of `specs`.
fn schema_verdicts(document: &str, specs: &[String]) -> Vec<String> {
    let dir = TempDir::new("openapi-specs");
    let path = dir.0.join("openapi.json");
    std::fs::write(&path, document).unwrap();
    let mut args = vec![path.to_str().unwrap().to_string()];
    args.extend(specs.iter().cloned());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, out) = python(VALIDATE_SPECS, &args);
    assert!(ok, "the schema check did not run: {out}");
    let verdicts: Vec<String> = out.lines().map(str::to_string).collect();
    assert_eq!(verdicts.len(), specs.len(), "{out}");
    verdicts
}

/// `spec` with the JSON value at `path` (keys) set to `value`.
fn with(spec: &Value, path: &[&str], value: Value) -> Value {
    let mut spec = spec.clone();
    let mut at = &mut spec;
    for key in &path[..path.len() - 1] {
        at = at
            .as_object_mut()
            .unwrap()
            .entry(key.to_string())
            .or_insert(json!({}));
    }
    at[path[path.len() - 1]] = value;
    spec
}

#[tokio::test]
async fn every_example_job_validates_and_mutated_ones_do_not() {
    let (text, _) = fetched().await;
    if !python_has("jsonschema, referencing") {
        return;
    }
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples");
    let mut names = Vec::new();
    let mut specs = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") {
            names.push(path.file_name().unwrap().to_string_lossy().into_owned());
            specs.push(
                serde_json::from_str::<Value>(&std::fs::read_to_string(&path).unwrap()).unwrap(),
            );
        }
    }
    assert!(specs.len() >= 5, "too few examples: {names:?}");
    let texts: Vec<String> = specs.iter().map(Value::to_string).collect();
    for (name, verdict) in names.iter().zip(schema_verdicts(&text, &texts)) {
        assert_eq!(
            verdict, "ok",
            "{name} does not validate against the JobSpec schema"
        );
    }
    // Controls: each example with a field of the wrong type, a number past its limit,
    // an unknown field, is refused, at that field.
    let mutations: Vec<(Vec<&str>, Value, &str)> = vec![
        (
            vec!["sampling", "batch_size"],
            json!("ten"),
            "sampling.batch_size",
        ),
        (vec!["analysis", "n_freq"], json!(5000), "analysis.n_freq"),
        (vec!["analysis", "pca_eps"], json!(1.0), "analysis.pca_eps"),
        (vec!["sampling", "bogus"], json!(1), "sampling.bogus"),
        (vec!["name"], json!(7), "name"),
    ];
    let mut mutated = Vec::new();
    let mut expected = Vec::new();
    for spec in &specs {
        for (path, value, field) in &mutations {
            mutated.push(with(spec, path, value.clone()).to_string());
            expected.push(*field);
        }
    }
    for (verdict, field) in schema_verdicts(&text, &mutated).iter().zip(expected) {
        let named = verdict.split(" | ").next().unwrap();
        assert_eq!(named, field, "a mutated example: {verdict}");
    }
}

#[tokio::test]
async fn the_server_refuses_what_the_schema_refuses_naming_the_same_field() {
    let (text, _) = fetched().await;
    if !python_has("jsonschema, referencing") {
        return;
    }
    let tiny: Value = serde_json::from_str(TINY).unwrap();
    let cases: Vec<Value> = vec![
        // Wrong types.
        with(&tiny, &["sampling", "batch_size"], json!("two")),
        with(&tiny, &["analysis", "band_hz"], json!("wide")),
        // Past a limit.
        with(&tiny, &["analysis", "n_freq"], json!(5000)),
        with(&tiny, &["sampling", "tol"], json!(0)),
        with(&tiny, &["deltas"], json!([0.05, 0.9])),
        with(&tiny, &["analysis", "n_t"], json!(8)),
        // Unknown fields: the schema says additionalProperties false, and the server
        // refuses them.
        with(&tiny, &["analysis", "bogus"], json!(1)),
        with(&tiny, &["bogus"], json!(true)),
    ];
    let texts: Vec<String> = cases.iter().map(Value::to_string).collect();
    let verdicts = schema_verdicts(&text, &texts);
    let f = fixture(Settings::default()).await;
    for (spec, verdict) in texts.iter().zip(&verdicts) {
        let field = verdict.split(" | ").next().unwrap();
        assert_ne!(field, "ok", "the schema accepts {spec}");
        let (status, answer) = call(
            &f.state,
            "POST",
            "/v1/jobs?dry_run=true",
            None,
            Some(spec.clone()),
        )
        .await;
        assert!(
            matches!(
                status,
                StatusCode::BAD_REQUEST | StatusCode::UNPROCESSABLE_ENTITY
            ),
            "{status} {answer}"
        );
        assert_eq!(
            answer["detail"]["field"], field,
            "schema: {verdict}; server: {answer}"
        );
    }
    // Control: the unmutated spec passes both.
    assert_eq!(schema_verdicts(&text, &[TINY.to_string()]), ["ok"]);
    let (status, answer) = call(
        &f.state,
        "POST",
        "/v1/jobs?dry_run=true",
        None,
        Some(TINY.to_string()),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{answer}");
}
