//! Per-user client tokens and token files with the real binaries (docs/api.md,
//! "Tokens"): `coordinator serve --client-tokens FILE --worker-token-file FILE` and
//! `worker --token-file FILE` run a job to done; the users read each other's jobs, only
//! the owner cancels; and no token is in either process's command line, environment or
//! log. A worker whose file holds a wrong token exits non-zero saying so.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use drillid_tests::{Coordinator, TempDir, Worker, wait_exit, wait_for};
use serde_json::Value;

use crate::service::{LONG, SMALL, bins};

const ALICE: &str = "alice-it-token-6c2f9a41d0";
const BOB: &str = "bob-it-token-93e1b7c255";
const WORKER: &str = "worker-it-token-d41a0c7e";
const WRONG: &str = "wrong-it-token-0b5e3f9a";

/// A token file only its owner may read (a looser mode is warned about).
fn secret_file(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

/// One request with a bearer token: status and body (JSON, or the text as a string).
fn call(
    base: &str,
    method: reqwest::Method,
    path: &str,
    token: &str,
    body: Option<&str>,
) -> (u16, Value) {
    let client = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap();
    let mut request = client
        .request(method, format!("{base}{path}"))
        .bearer_auth(token);
    if let Some(body) = body {
        request = request
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(body.to_string());
    }
    let response = request.send().unwrap();
    let status = response.status().as_u16();
    let text = response.text().unwrap();
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// `/proc/PID/cmdline` and `/proc/PID/environ` as text (NULs kept).
fn proc_texts(pid: u32) -> [(String, String); 2] {
    ["cmdline", "environ"].map(|what| {
        let bytes = std::fs::read(format!("/proc/{pid}/{what}"))
            .unwrap_or_else(|e| panic!("/proc/{pid}/{what}: {e}"));
        (
            what.to_string(),
            String::from_utf8_lossy(&bytes).into_owned(),
        )
    })
}

#[test]
fn token_files_run_a_job_and_no_token_is_in_a_command_line_environment_or_log() {
    let b = bins();
    let dir = TempDir::new("tokens");
    let clients = dir.path().join("client-tokens");
    let worker_file = dir.path().join("worker-token");
    secret_file(
        &clients,
        &format!("# the users of this test\nalice {ALICE}\n\nbob {BOB}\n"),
    );
    secret_file(&worker_file, &format!("{WORKER}\n"));
    let mut c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[
            "--client-tokens",
            clients.to_str().unwrap(),
            "--worker-token-file",
            worker_file.to_str().unwrap(),
        ],
    );
    let base = c.url.clone();
    // The files are in force: no token, no access.
    assert_eq!(c.client().get("/v1/jobs").status, 401);

    let (status, created) = call(&base, reqwest::Method::POST, "/v1/jobs", ALICE, Some(SMALL));
    assert_eq!(status, 201, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    let path = format!("/v1/jobs/{id}");
    let (status, view) = call(&base, reqwest::Method::GET, &path, BOB, None);
    assert_eq!(status, 200, "{view}");
    assert_eq!(view["owner"], "alice", "{view}");
    let (status, body) = call(&base, reqwest::Method::DELETE, &path, BOB, None);
    assert_eq!(status, 403, "{body}");
    assert_eq!(body["detail"]["owner"], "alice", "{body}");

    let mut w = Worker::start(
        &b.worker,
        &base,
        2,
        dir.path(),
        "w1",
        &["--token-file", worker_file.to_str().unwrap()],
    );
    let done = wait_for(LONG, Duration::from_millis(100), || {
        let (_, view) = call(&base, reqwest::Method::GET, &path, BOB, None);
        let state = view["state"].as_str().unwrap_or_default().to_string();
        assert!(
            !["failed", "cancelled"].contains(&state.as_str()),
            "{view}\n{}",
            w.log()
        );
        (state == "done").then_some(view)
    })
    .unwrap_or_else(|| panic!("the job is not done; worker log:\n{}", w.log()));
    assert_eq!(done["owner"], "alice");
    assert!(done["result"]["delta_opt"].is_number(), "{done}");
    let (status, list) = call(&base, reqwest::Method::GET, "/v1/jobs", ALICE, None);
    assert_eq!(status, 200, "{list}");
    assert_eq!(list["jobs"][0]["owner"], "alice", "{list}");
    // The job has ended: the owner's cancel is the usual 409.
    let (status, _) = call(&base, reqwest::Method::DELETE, &path, ALICE, None);
    assert_eq!(status, 409);

    // While both still run: their command lines and environments hold no token.
    let coordinator_pid = c.child().id();
    let worker_pid = w.child.id();
    assert!(
        w.child.try_wait().unwrap().is_none(),
        "the worker exited:\n{}",
        w.log()
    );
    for (who, pid) in [("coordinator", coordinator_pid), ("worker", worker_pid)] {
        let texts = proc_texts(pid);
        assert!(
            texts[0].1.contains("-token"),
            "{who}: its command line names the token file flag"
        );
        for (what, text) in &texts {
            for token in [ALICE, BOB, WORKER] {
                assert!(
                    !text.contains(token),
                    "{who} {pid}: a token in /proc/{pid}/{what}"
                );
            }
        }
    }

    // Nor do their logs, which did record the work.
    let worker_log = {
        assert!(
            w.terminate(Duration::from_secs(20)).is_some(),
            "the worker did not stop"
        );
        w.log()
    };
    assert!(c.terminate().is_some(), "the coordinator did not stop");
    let coordinator_log = c.log();
    assert!(
        coordinator_log.contains("job submitted") && coordinator_log.contains("alice"),
        "{coordinator_log}"
    );
    assert!(
        coordinator_log.contains("cancel refused"),
        "{coordinator_log}"
    );
    assert!(!worker_log.is_empty(), "the worker logged nothing");
    for (who, log) in [("coordinator", &coordinator_log), ("worker", &worker_log)] {
        for token in [ALICE, BOB, WORKER] {
            assert!(!log.contains(token), "{who}: a token is in the log:\n{log}");
        }
        assert!(
            !log.contains("accessible to group or others"),
            "{who}: 0600 files are fine: {log}"
        );
    }
}

#[test]
fn a_worker_with_a_wrong_token_in_its_file_exits_non_zero_saying_so() {
    let b = bins();
    let dir = TempDir::new("tokens-wrong");
    let clients = dir.path().join("client-tokens");
    let worker_file = dir.path().join("worker-token");
    let wrong_file = dir.path().join("wrong-token");
    secret_file(&clients, &format!("alice {ALICE}\n"));
    secret_file(&worker_file, WORKER);
    secret_file(&wrong_file, &format!("\n{WRONG}\n\n"));
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[
            "--client-tokens",
            clients.to_str().unwrap(),
            "--worker-token-file",
            worker_file.to_str().unwrap(),
        ],
    );
    let mut w = Worker::start(
        &b.worker,
        &c.url,
        1,
        dir.path(),
        "wrong",
        &["--token-file", wrong_file.to_str().unwrap()],
    );
    let status = wait_exit(&mut w.child, Duration::from_secs(60))
        .unwrap_or_else(|| panic!("the worker with a wrong token still runs:\n{}", w.log()));
    let log = w.log();
    assert!(!status.success(), "exit {status}: {log}");
    assert!(
        log.contains("refused (401)") && log.contains("the bearer token is not valid"),
        "{log}"
    );
    assert!(
        !log.contains(WRONG) && !log.contains(WORKER),
        "a token in the log: {log}"
    );

    // The file and the variable at once: refused before any request, naming both.
    let out = Command::new(&b.worker)
        .args(["--coordinator", &c.url, "--token-file"])
        .arg(&worker_file)
        .env("DRILLID_WORKER_TOKEN", WORKER)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("--token-file") && err.contains("--token (DRILLID_WORKER_TOKEN)"),
        "{err}"
    );
    assert!(!err.contains(WORKER), "a token in {err}");
}

/// A blocking client whose connections leave from `local` (another loopback address is
/// another peer for the coordinator).
fn client_from(local: &str) -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(60))
        .local_address(local.parse::<std::net::IpAddr>().unwrap())
        .build()
        .unwrap()
}

/// SIGHUP re-reads the token files: a user added to the file gets in and a removed one
/// gets 401, with no restart; a broken file is refused with a log line naming
/// `FILE:LINE`, and the tokens before it stay in force (the worker token's file too).
#[test]
fn sighup_reloads_the_token_files_and_a_broken_file_keeps_the_old_tokens() {
    const CAROL: &str = "carol-it-token-5aa7e01c93";
    const WORKER_2: &str = "worker-it-token-2-77c1b0f3";
    let b = bins();
    let dir = TempDir::new("tokens-reload");
    let clients = dir.path().join("client-tokens");
    let worker_file = dir.path().join("worker-token");
    secret_file(&clients, &format!("alice {ALICE}\nbob {BOB}\n"));
    secret_file(&worker_file, WORKER);
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[
            "--client-tokens",
            clients.to_str().unwrap(),
            "--worker-token-file",
            worker_file.to_str().unwrap(),
        ],
    );
    let base = c.url.clone();
    let status = |token: &str| call(&base, reqwest::Method::GET, "/v1/jobs", token, None).0;
    let worker_status = |token: &str| {
        let body = r#"{"worker_id":"reload","host":"h","build":"b","threads":1,"protocol":1}"#;
        call(
            &base,
            reqwest::Method::POST,
            "/v1/work/claim",
            token,
            Some(body),
        )
        .0
    };
    let hangup = |log_mark: &str| {
        let before = c.log().matches(log_mark).count();
        Command::new("kill")
            .args(["-HUP", &c.pid().to_string()])
            .status()
            .unwrap();
        wait_for(Duration::from_secs(20), Duration::from_millis(20), || {
            (c.log().matches(log_mark).count() > before).then_some(())
        })
        .unwrap_or_else(|| panic!("no {log_mark:?} after SIGHUP:\n{}", c.log()));
    };
    assert_eq!((status(ALICE), status(BOB), status(CAROL)), (200, 200, 401));
    assert_ne!(worker_status(WORKER), 401);

    // Bob leaves, carol comes, the worker token changes.
    secret_file(&clients, &format!("alice {ALICE}\ncarol {CAROL}\n"));
    secret_file(&worker_file, WORKER_2);
    hangup("the token files were read again");
    assert_eq!((status(ALICE), status(BOB), status(CAROL)), (200, 401, 200));
    assert_eq!(worker_status(WORKER), 401);
    assert_ne!(worker_status(WORKER_2), 401);

    // A broken file (line 2 has no token): refused, and what was in force stays.
    secret_file(&clients, &format!("alice {ALICE}\ndave\n"));
    hangup("were not reloaded");
    let log = c.log();
    let line = log
        .lines()
        .find(|l| l.contains("were not reloaded"))
        .unwrap();
    assert!(
        line.contains(&format!("{}:2", clients.display())),
        "the refusal names FILE:LINE: {line}"
    );
    assert_eq!((status(ALICE), status(BOB), status(CAROL)), (200, 401, 200));
    assert_ne!(worker_status(WORKER_2), 401);
    for token in [ALICE, BOB, CAROL, WORKER, WORKER_2] {
        assert!(!log.contains(token), "a token in the log:\n{log}");
    }
}

/// 100 failed authentications in about a second from one address: the first
/// `--auth-failure-burst` (20) get 401, the rest 429 with `Retry-After`, a good token
/// from that address too (its token is not even looked at); a good token from another
/// address is unaffected; `/metrics` counts both kinds.
#[test]
fn failed_authentications_from_one_address_are_rate_limited_and_others_are_not() {
    let b = bins();
    let dir = TempDir::new("tokens-limit");
    let clients = dir.path().join("client-tokens");
    secret_file(&clients, &format!("alice {ALICE}\n"));
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &["--client-tokens", clients.to_str().unwrap()],
    );
    let url = format!("{}/v1/jobs", c.url);
    let attacker = client_from("127.0.0.2");
    let started = std::time::Instant::now();
    let mut statuses = Vec::new();
    let mut retry_after = None;
    for _ in 0..100 {
        let r = attacker.get(&url).bearer_auth(WRONG).send().unwrap();
        if r.status() == 429 {
            retry_after = r.headers().get("retry-after").cloned();
        }
        statuses.push(r.status().as_u16());
    }
    let elapsed = started.elapsed();
    let first_429 = statuses.iter().position(|&s| s == 429);
    println!(
        "100 failures in {:.2} s: {} × 401 then {} × 429",
        elapsed.as_secs_f64(),
        statuses.iter().filter(|&&s| s == 401).count(),
        statuses.iter().filter(|&&s| s == 429).count()
    );
    // Within the second most of them were sent in, at most one more failure is allowed
    // per second (60 a minute) after the burst.
    let allowed = 20 + elapsed.as_secs() as usize + 1;
    let n401 = statuses.iter().filter(|&&s| s == 401).count();
    assert!(
        (20..=allowed).contains(&n401) && first_429 == Some(20),
        "{statuses:?}"
    );
    assert!(statuses[..20].iter().all(|&s| s == 401), "{statuses:?}");
    let wait: u64 = retry_after.unwrap().to_str().unwrap().parse().unwrap();
    assert!((1..=60).contains(&wait), "Retry-After {wait}");
    // The blocked address: even a good token waits.
    let r = attacker.get(&url).bearer_auth(ALICE).send().unwrap();
    assert_eq!(r.status(), 429);
    // Another address: in.
    let r = client_from("127.0.0.3")
        .get(&url)
        .bearer_auth(ALICE)
        .send()
        .unwrap();
    assert_eq!(r.status(), 200, "{}", r.text().unwrap());
    let metrics = reqwest::blocking::get(format!("{}/metrics", c.url))
        .unwrap()
        .text()
        .unwrap();
    let value = |name: &str| -> f64 {
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{name} ")))
            .unwrap_or_else(|| panic!("no {name}:\n{metrics}"))
            .trim()
            .parse()
            .unwrap()
    };
    assert_eq!(value("drillid_auth_failures_total"), n401 as f64);
    assert_eq!(
        value("drillid_auth_rate_limited_total"),
        (100 - n401 + 1) as f64
    );
}
