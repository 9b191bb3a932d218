//! schemathesis against a live `coordinator serve` (real socket, client and worker
//! tokens), from the coordinator's own `GET /v1/openapi.json` (docs/api.md, "The OpenAPI
//! document"): the requests it generates from the document — valid and invalid bodies,
//! parameters, queries — get no 5xx, only statuses the document lists, and bodies that
//! match its schemas. The client API and the open routes run with the client token, the
//! worker protocol with the worker token. Its control: the same run against a copy of
//! the document that leaves out a status the coordinator answers (404) is a failure, so
//! the checks are live.
//!
//! Needs schemathesis (PyPI, pinned in .ci/run); without it the test is skipped, and
//! fails under `CI=true`.

use std::process::Command;

use drillid_tests::{Coordinator, TempDir};
use serde_json::Value;

use crate::service::bins;

const CLIENT: &str = "openapi-it-client-token-5d1c";
const WORKER: &str = "openapi-it-worker-token-8e2a";

/// Whether the `schemathesis` command runs; a failure under `CI=true`.
fn has_schemathesis() -> bool {
    let ok = Command::new("schemathesis")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true and schemathesis is not installed (python3 -m pip install schemathesis==4.32.5)"
        );
        eprintln!("openapi test skipped: schemathesis is not installed");
    }
    ok
}

/// One schemathesis run of `document` against `url`, over the operations whose path
/// matches `paths` (a regex), with `token`; its exit status and output.
fn schemathesis(document: &std::path::Path, url: &str, paths: &str, token: &str) -> (bool, String) {
    let out = Command::new("schemathesis")
        .arg("run")
        .arg(document)
        .args(["--url", url])
        .args(["--include-path-regex", paths])
        .args([
            "--checks",
            "not_a_server_error,status_code_conformance,response_schema_conformance",
        ])
        .args(["--max-examples", "10", "--seed", "1", "--workers", "2"])
        // Not the coverage phase: schemathesis 4.32.5 stops in it with an internal error
        // of its own (a recursion check of Python's `ast`) on the worker protocol's bodies.
        .args(["--phases", "examples,fuzzing"])
        .args(["--generation-database", "none"])
        .args(["--suppress-health-check", "all"])
        .args(["--no-color", "--request-timeout", "30"])
        .args(["-H", &format!("Authorization: Bearer {token}")])
        .env("SCHEMATHESIS_HOOKS", "")
        // Its cache directory (`.schemathesis/`) goes beside the document, not into the
        // source tree.
        .current_dir(document.parent().expect("the document's directory"))
        .output()
        .expect("run schemathesis");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// The run's closing lines (its summary), for the test's output.
fn summary(output: &str) -> String {
    let lines: Vec<&str> = output.lines().collect();
    let from = lines
        .iter()
        .rposition(|l| l.contains("SUMMARY"))
        .unwrap_or(lines.len().saturating_sub(25));
    lines[from..].join("\n")
}

#[test]
fn schemathesis_finds_no_server_error_and_no_answer_off_the_document() {
    if !has_schemathesis() {
        return;
    }
    let dir = TempDir::new("openapi");
    let c = Coordinator::start(
        &bins().coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &["--client-token", CLIENT, "--worker-token", WORKER],
    );
    let response = c.client().get("/v1/openapi.json");
    assert_eq!(response.status, 200);
    let text = response.text();
    let document = dir.path().join("openapi.json");
    std::fs::write(&document, &text).unwrap();

    // Everything but the worker protocol and the routes that stream files (the
    // pages, the figures' SVG, the CSV and the .npz: no JSON to check), then the
    // worker protocol with its own token.
    let client_paths = "^/(v1/(jobs|workers|whoami|queue|openapi)|healthz|readyz)";
    let (ok, out) = schemathesis(&document, &c.url, client_paths, CLIENT);
    eprintln!("schemathesis, client API:\n{}", summary(&out));
    assert!(
        ok,
        "schemathesis found failures (client API):\n{out}\n{}",
        c.log()
    );
    let (ok, out) = schemathesis(&document, &c.url, "^/v1/work/", WORKER);
    eprintln!("schemathesis, worker protocol:\n{}", summary(&out));
    assert!(
        ok,
        "schemathesis found failures (worker protocol):\n{out}\n{}",
        c.log()
    );

    // Control: a document without the 404 of `GET /v1/jobs/{id}`, which an unknown id
    // gets, fails the status check.
    let mut broken: Value = serde_json::from_str(&text).unwrap();
    broken["paths"]["/v1/jobs/{id}"]["get"]["responses"]
        .as_object_mut()
        .unwrap()
        .remove("404");
    let broken_path = dir.path().join("broken.json");
    std::fs::write(&broken_path, broken.to_string()).unwrap();
    let (ok, out) = schemathesis(&broken_path, &c.url, "^/v1/jobs/\\{id\\}$", CLIENT);
    assert!(
        !ok,
        "a status missing from the document went unnoticed:\n{out}"
    );
    assert!(
        out.contains("Undocumented HTTP status code") || out.contains("404"),
        "{out}"
    );
}
