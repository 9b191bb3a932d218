//! Access and limits on a real socket: the `coordinator serve`
//! binary refuses a non-loopback address without both tokens; on a socket a missing
//! token is 401 and the other kind's token 403; no token ever reaches the log, even at
//! `RUST_LOG=trace`; a body that arrives too slowly gets the JSON 408 of the request
//! timeout, and a declared length over the limit the JSON 413.
//!
//! Ordinary requests go through `reqwest`; only the two requests that are malformed on
//! purpose (a body that stops arriving, a declared length over the limit) are written
//! by hand on a `TcpStream`.

use crate::common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

use common::{TINY, TempDir};
use coordinator::store::Store;
use coordinator::{AppState, Settings, app};

const BIN: &str = env!("CARGO_BIN_EXE_coordinator");

/// `coordinator serve …` with no token in its environment.
fn serve(dir: &TempDir, args: &[&str]) -> Command {
    let mut cmd = Command::new(BIN);
    cmd.arg("serve")
        .arg("--db")
        .arg(dir.0.join("db.sqlite"))
        .args(args)
        .env_remove("DRILLID_CLIENT_TOKEN")
        .env_remove("DRILLID_WORKER_TOKEN")
        .stdin(Stdio::null());
    cmd
}

/// Run to the end (at most 60 s): exit status and stderr.
fn run_to_end(mut cmd: Command) -> (std::process::ExitStatus, String) {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            return (status, err);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("`coordinator serve` still running after 60 s: it should have refused");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn serve_refuses_a_non_loopback_address_without_both_tokens() {
    let dir = TempDir::new("access-bind");
    let (status, err) = run_to_end(serve(&dir, &["--listen", "0.0.0.0:0"]));
    assert!(!status.success(), "exit {status}: {err}");
    assert!(
        err.contains("refusing to listen on 0.0.0.0:0")
            && err.contains("--client-token")
            && err.contains("--worker-token"),
        "{err}"
    );
    assert!(
        !dir.0.join("db.sqlite").exists(),
        "refused before opening the database"
    );

    // One token is not enough; the missing one is named.
    let mut cmd = serve(&dir, &["--listen", "[::]:0"]);
    cmd.env("DRILLID_CLIENT_TOKEN", "only-the-client-token");
    let (status, err) = run_to_end(cmd);
    assert!(!status.success(), "exit {status}: {err}");
    assert!(
        err.contains("--worker-token") && !err.contains("--client-token ("),
        "{err}"
    );
    assert!(!err.contains("only-the-client-token"), "{err}");

    // The same token for both kinds is refused.
    let mut cmd = serve(&dir, &["--listen", "127.0.0.1:0"]);
    cmd.env("DRILLID_CLIENT_TOKEN", "same-token-twice")
        .env("DRILLID_WORKER_TOKEN", "same-token-twice");
    let (status, err) = run_to_end(cmd);
    assert!(!status.success(), "exit {status}: {err}");
    assert!(err.contains("are the same"), "{err}");
    assert!(!err.contains("same-token-twice"), "{err}");
}

#[test]
fn help_does_not_show_the_tokens_of_the_environment() {
    let out = Command::new(BIN)
        .args(["serve", "--help"])
        .env("DRILLID_CLIENT_TOKEN", "help-client-9c1e")
        .env("DRILLID_WORKER_TOKEN", "help-worker-77ad")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("DRILLID_CLIENT_TOKEN"), "{text}");
    assert!(
        !text.contains("help-client-9c1e") && !text.contains("help-worker-77ad"),
        "{text}"
    );
}

/// One request with `reqwest`: status and body (JSON, or the text as a JSON string).
async fn http(
    client: &reqwest::Client,
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: &str,
) -> (u16, Value) {
    let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
    let mut req = client
        .request(method, format!("http://{addr}{path}"))
        .header("content-type", "application/json")
        .body(body.to_string());
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let response = req.send().await.unwrap();
    let status = response.status().as_u16();
    let text = response.text().await.unwrap();
    let value = serde_json::from_str(&text).unwrap_or(Value::String(text));
    (status, value)
}

/// The answer to a request written by hand: status and body.
fn read_response(s: &mut TcpStream) -> (u16, Value) {
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let text = String::from_utf8_lossy(&raw);
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("not HTTP: {text}"));
    let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    let value = serde_json::from_str(body).unwrap_or(Value::String(body.to_string()));
    (status, value)
}

/// Wait for the "listening on http://ADDR" line of a log file.
fn listening_address(log: &std::path::Path) -> SocketAddr {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(rest) = text.split("listening on http://").nth(1) {
            let addr: String = rest
                .chars()
                .take_while(|c| !c.is_whitespace() && *c != '"')
                .collect();
            return addr.parse().unwrap();
        }
        assert!(Instant::now() < deadline, "no address in the log: {text}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_on_a_socket_401_403_and_never_in_the_log() {
    let requests = reqwest::Client::new();
    let dir = TempDir::new("access-log");
    let client = format!("client-{:x}-secret", std::process::id() as u64 * 7919);
    let worker = format!("worker-{:x}-secret", std::process::id() as u64 * 104_729);
    let log = dir.0.join("coordinator.log");
    for format in ["text", "json"] {
        let mut child = serve(&dir, &["--listen", "127.0.0.1:0", "--log-format", format])
            .env("DRILLID_CLIENT_TOKEN", &client)
            .env("DRILLID_WORKER_TOKEN", &worker)
            // Everything any crate logs, the HTTP layer's spans included.
            .env("RUST_LOG", "trace")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let addr = tokio::task::block_in_place(|| listening_address(&log));

        let claim = format!(
            r#"{{"worker_id": "w", "host": "h", "build": "b", "threads": 1, "protocol": {}, "numerics": "{}"}}"#,
            coordinator::protocol::PROTOCOL_VERSION,
            shared::numerics::fingerprint()
        );
        let checks = [
            ("GET", "/v1/jobs", None, "", 401),
            ("GET", "/v1/jobs", Some(worker.as_str()), "", 403),
            ("GET", "/v1/jobs", Some("guessed-token"), "", 401),
            ("GET", "/v1/jobs", Some(client.as_str()), "", 200),
            ("GET", "/v1/workers", Some(worker.as_str()), "", 403),
            ("POST", "/v1/jobs", Some(worker.as_str()), TINY, 403),
            ("POST", "/v1/jobs", Some(client.as_str()), TINY, 201),
            ("POST", "/v1/work/claim", None, claim.as_str(), 401),
            (
                "POST",
                "/v1/work/claim",
                Some(client.as_str()),
                claim.as_str(),
                403,
            ),
            (
                "POST",
                "/v1/work/claim",
                Some(worker.as_str()),
                claim.as_str(),
                200,
            ),
            (
                "POST",
                "/v1/work/batches/1/heartbeat",
                Some(client.as_str()),
                "{}",
                403,
            ),
            ("GET", "/healthz", None, "", 200),
        ];
        for (method, path, token, body, expected) in checks {
            let (status, answer) = http(&requests, addr, method, path, token, body).await;
            assert_eq!(status, expected, "{format}: {method} {path}: {answer}");
            if status >= 400 {
                assert_eq!(answer["detail"]["field"], "authorization", "{answer}");
                let text = answer.to_string();
                assert!(!text.contains(&client) && !text.contains(&worker), "{text}");
            }
        }

        // SIGTERM (a graceful stop flushes the log), to the process this test started.
        stop_gracefully(&mut child).await;

        let text = std::fs::read_to_string(&log).unwrap();
        // The log did record the requests (so the test can see a leak)…
        assert!(
            text.contains("/v1/work/claim") && text.contains("403"),
            "{format}: the requests are not in the log:\n{text}"
        );
        // … and neither token, nor the header that carries them.
        assert!(
            !text.contains(&client) && !text.contains(&worker),
            "{format}: a token is in the log"
        );
        assert!(
            !text.to_ascii_lowercase().contains("bearer "),
            "{format}: an Authorization header is in the log"
        );
    }
}

/// The request timeout and the body limit, on a socket, with their JSON bodies.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_body_gets_408_and_a_declared_oversize_body_413() {
    let dir = TempDir::new("access-limits");
    let store = Store::open(&dir.0.join("db.sqlite")).await.unwrap();
    let state = AppState::start(
        store,
        Settings {
            request_timeout: Duration::from_millis(300),
            max_body_bytes: 1 << 20,
            ..Settings::default()
        },
    )
    .await
    .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(listener, app(state)).await });

    let (status, body, elapsed) = tokio::task::spawn_blocking(move || {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let started = Instant::now();
        // 1000 bytes announced, 10 sent, and then silence.
        write!(
            s,
            "POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\
             Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n{{\"model\":"
        )
        .unwrap();
        let (status, body) = read_response(&mut s);
        (status, body, started.elapsed())
    })
    .await
    .unwrap();
    assert_eq!(status, 408, "{body}");
    assert!(body["error"].as_str().unwrap().contains("300 ms"), "{body}");
    assert_eq!(body["detail"]["limit_ms"], 300);
    assert!(elapsed < Duration::from_secs(10), "{elapsed:?}");

    let (status, body) = tokio::task::spawn_blocking(move || {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        // The declared length alone is refused: nothing of the body is read.
        write!(
            s,
            "POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\
             Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
            (1 << 20) + 1
        )
        .unwrap();
        read_response(&mut s)
    })
    .await
    .unwrap();
    assert_eq!(status, 413, "{body}");
    assert_eq!(body["detail"]["field"], "body");
    assert_eq!(body["detail"]["limit_bytes"], 1 << 20);
}

/// `--client-tokens` and `--worker-token-file` that cannot be used: the coordinator
/// exits before opening the database, naming the file and the line (never the token).
#[test]
fn bad_token_files_are_refused_naming_the_file_and_the_line() {
    let dir = TempDir::new("access-token-files");
    let tokens = dir.0.join("client-tokens");
    let worker = dir.0.join("worker-token");
    std::fs::write(&worker, "worker-file-token-0a1b2c3d\n").unwrap();
    let good = "alice alice-file-token-9f8e7d\n";
    let cases: [(&str, &str, &str); 8] = [
        ("# users\nalice\n", ":2: ", "expected `NAME TOKEN`"),
        (
            "\n\nal/ice alice-file-token-9f8e7d\n",
            ":3: ",
            "the name must be",
        ),
        ("alice tooshort-77\n", ":1: ", "shorter than 16 characters"),
        (
            "alice alice-file-token-9f8e7d\nalice other-file-token-5a5a5a\n",
            ":2: ",
            "duplicate name alice (first on line 1)",
        ),
        (
            "alice alice-file-token-9f8e7d\nbob alice-file-token-9f8e7d\n",
            ":2: ",
            "the token of line 1",
        ),
        (
            "alice worker-file-token-0a1b2c3d\n",
            ":1: ",
            "the worker token",
        ),
        (
            "default default-file-token-42ab\n",
            ":1: ",
            "the user of --client-token",
        ),
        ("# nobody\n\n", "", "no `NAME TOKEN` line"),
    ];
    for (text, line, what) in cases {
        std::fs::write(&tokens, text).unwrap();
        let mut cmd = serve(&dir, &["--listen", "127.0.0.1:0"]);
        cmd.arg("--client-tokens")
            .arg(&tokens)
            .arg("--worker-token-file")
            .arg(&worker)
            .env("DRILLID_CLIENT_TOKEN", "legacy-client-token-31");
        let (status, err) = run_to_end(cmd);
        assert!(!status.success(), "{text:?}: exit {status}: {err}");
        let named = format!("--client-tokens {}{line}", tokens.display());
        assert!(
            err.contains(&named) && err.contains(what),
            "{text:?}: {err}"
        );
        for secret in ["-file-token-", "tooshort-77", "legacy-client-token-31"] {
            assert!(!err.contains(secret), "{text:?}: a token in {err}");
        }
        assert!(
            !dir.0.join("db.sqlite").exists(),
            "refused before opening the database"
        );
    }

    // A worker token from both the file and the environment; an empty file; no file.
    std::fs::write(&tokens, good).unwrap();
    let mut cmd = serve(&dir, &["--listen", "127.0.0.1:0", "--worker-token-file"]);
    cmd.arg(&worker)
        .env("DRILLID_WORKER_TOKEN", "env-worker-token-5c5c");
    let (status, err) = run_to_end(cmd);
    assert!(!status.success(), "exit {status}: {err}");
    assert!(
        err.contains("--worker-token-file")
            && err.contains("--worker-token (DRILLID_WORKER_TOKEN)"),
        "{err}"
    );
    assert!(
        !err.contains("env-worker-token-5c5c") && !err.contains("worker-file-token"),
        "{err}"
    );
    let empty = dir.0.join("empty");
    std::fs::write(&empty, "\n  \n").unwrap();
    for (file, what) in [
        (&empty, "the file is empty"),
        (&dir.0.join("missing"), "missing"),
    ] {
        let mut cmd = serve(&dir, &["--listen", "127.0.0.1:0", "--worker-token-file"]);
        cmd.arg(file);
        let (status, err) = run_to_end(cmd);
        assert!(!status.success(), "exit {status}: {err}");
        assert!(
            err.contains(&format!("--worker-token-file {}", file.display())) && err.contains(what),
            "{err}"
        );
    }
}

/// "Client token set" for the loopback rule means any client token: a tokens file and
/// a worker token file let the coordinator listen beyond loopback.
#[test]
fn a_tokens_file_counts_as_the_client_token_for_the_listen_rule() {
    use coordinator::serve::check_listen;
    let everywhere: SocketAddr = "0.0.0.0:8080".parse().unwrap();
    let file_only = Settings {
        client_tokens: vec![coordinator::access::ClientToken::new(
            "alice",
            "alice-token-0123456789",
        )],
        worker_token: Some("worker-token-0123456789".into()),
        ..Settings::default()
    };
    check_listen(everywhere, &file_only.credentials()).unwrap();
    let err = check_listen(
        everywhere,
        &Settings {
            worker_token: None,
            ..file_only.clone()
        }
        .credentials(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("--worker-token-file") && !err.contains("--client-tokens"),
        "{err}"
    );
    let err = check_listen(everywhere, &Settings::default().credentials())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--client-tokens FILE") && err.contains("--worker-token-file FILE"),
        "{err}"
    );
    // The Debug form of the settings names the users, never their tokens.
    let shown = format!("{file_only:?}");
    assert!(
        shown.contains("alice") && !shown.contains("token-0123456789"),
        "{shown}"
    );
}

/// On a socket: users of a tokens file and the `--client-token` user `default`; another
/// user's cancel is 403; a file readable by others is warned about in the log, which
/// shows no token.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn users_of_a_tokens_file_on_a_socket() {
    use std::os::unix::fs::PermissionsExt;
    let requests = reqwest::Client::new();
    let dir = TempDir::new("access-users");
    let alice = "alice-socket-token-7d1e";
    let bob = "bob-socket-token-22c90f";
    let legacy = "legacy-socket-token-33";
    let worker = "worker-socket-token-44";
    let tokens = dir.0.join("client-tokens");
    std::fs::write(&tokens, format!("alice {alice}\n# bob\nbob {bob}\n")).unwrap();
    std::fs::set_permissions(&tokens, std::fs::Permissions::from_mode(0o644)).unwrap();
    let worker_file = dir.0.join("worker-token");
    std::fs::write(&worker_file, format!("  {worker}\n")).unwrap();
    std::fs::set_permissions(&worker_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let log = dir.0.join("coordinator.log");
    let mut cmd = serve(&dir, &["--listen", "127.0.0.1:0"]);
    cmd.arg("--client-tokens")
        .arg(&tokens)
        .arg("--worker-token-file")
        .arg(&worker_file)
        .env("DRILLID_CLIENT_TOKEN", legacy)
        .env("RUST_LOG", "trace")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
    let mut child = cmd.spawn().unwrap();
    let addr = tokio::task::block_in_place(|| listening_address(&log));

    let (status, created) = http(&requests, addr, "POST", "/v1/jobs", Some(alice), TINY).await;
    assert_eq!(status, 201, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    let (status, created) = http(&requests, addr, "POST", "/v1/jobs", Some(legacy), TINY).await;
    assert_eq!(status, 201, "{created}");
    let legacy_id = created["id"].as_str().unwrap().to_string();
    let path = format!("/v1/jobs/{id}");
    let (status, view) = http(&requests, addr, "GET", &path, Some(bob), "").await;
    assert_eq!(
        (status, &view["owner"]),
        (200, &Value::from("alice")),
        "{view}"
    );
    let (status, view) = http(
        &requests,
        addr,
        "GET",
        &format!("/v1/jobs/{legacy_id}"),
        Some(bob),
        "",
    )
    .await;
    assert_eq!(
        (status, &view["owner"]),
        (200, &Value::from("default")),
        "{view}"
    );
    let (status, body) = http(&requests, addr, "DELETE", &path, Some(bob), "").await;
    assert_eq!(status, 403, "{body}");
    assert_eq!(body["detail"]["owner"], "alice", "{body}");
    let (_, view) = http(&requests, addr, "GET", &path, Some(alice), "").await;
    assert_eq!(view["state"], "queued", "{view}");
    let (status, body) = http(&requests, addr, "DELETE", &path, Some(alice), "").await;
    assert_eq!(status, 200, "{body}");
    let claim = format!(
        r#"{{"worker_id": "w", "host": "h", "build": "b", "threads": 1, "protocol": {}, "numerics": "{}"}}"#,
        coordinator::protocol::PROTOCOL_VERSION,
        shared::numerics::fingerprint()
    );
    let (status, body) = http(
        &requests,
        addr,
        "POST",
        "/v1/work/claim",
        Some(worker),
        &claim,
    )
    .await;
    assert_eq!(
        status, 200,
        "the worker token of the file (trimmed): {body}"
    );
    let (status, _) = http(&requests, addr, "POST", "/v1/work/claim", Some(bob), &claim).await;
    assert_eq!(status, 403);

    stop_gracefully(&mut child).await;
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains("accessible to group or others")
            && text.contains(&tokens.display().to_string()),
        "no warning about the 0644 file:\n{text}"
    );
    assert!(
        !text.contains("--worker-token-file: the token file is accessible"),
        "the 0600 file is not warned about:\n{text}"
    );
    assert!(text.contains("cancel refused"), "{text}");
    for secret in [alice, bob, legacy, worker] {
        assert!(!text.contains(secret), "a token is in the log");
    }
}

/// SIGTERM to the coordinator this test started (a graceful stop flushes its log), then
/// wait for it, at most 30 s before a kill.
async fn stop_gracefully(child: &mut std::process::Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let _ = child.wait();
}
