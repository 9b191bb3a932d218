//! The pages (docs/api.md, "Pages") in a real browser: the system's headless Chromium,
//! driven over the DevTools protocol (`devtools.rs`), against a real `coordinator
//! serve` and real `worker` processes on loopback.
//!
//! What they check: the list shows a submitted job; the job page shows the progress of a
//! running job, goes to done without a reload and then shows δ_opt, every figure and the
//! links to its result and spectra; a queued job's page shows its standing in the queue
//! (position, ETA, priority, why it waits) and its owner changes its priority there; with
//! tokens, the page asks for the client token, a wrong one shows an error and no data, and
//! no token reaches a URL, the page or the coordinator's log; the console has no errors;
//! nothing is fetched from outside the coordinator; and the Content-Security-Policy blocks
//! other origins, measured in the browser (a fetch and an image to another origin are
//! refused, with the directive that refused them).
//!
//! Screenshots of both pages at 1280×800 and at 390 px wide are written under
//! `target/browser-screenshots/` (whole pages, and the first screen of a phone).
//! Without chromium the tests say so and pass; with `CI=true` a missing chromium fails
//! them.

use std::cell::RefCell;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use drillid_tests::{Coordinator, FakeWorker, TempDir, Worker, batch_parts, simulate};
use serde_json::{Value, json};
use shared::job::JobSpec;

use crate::devtools::Chromium;
use crate::service::bins;

/// A small job: three δ, 10 realizations each at dt = 1e-3 over 40 s, a calibration on
/// every germ (a few milliseconds a realization; the analysis well under a second).
const JOB: &str = r#"{
  "name": "browser check",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 10, "window": 1},
  "analysis": {"t_window": [20.0, 40.0], "n_t": 2000}
}"#;

const DESKTOP: (u32, u32, bool) = (1280, 800, false);
const PHONE: (u32, u32, bool) = (390, 844, true);

/// The system's chromium, or None (the test then says it skips) — unless `CI=true`,
/// where a missing chromium fails the test.
fn chromium() -> Option<PathBuf> {
    let candidates = std::env::var_os("DRILLID_CHROMIUM")
        .map(PathBuf::from)
        .into_iter()
        .chain(
            [
                "/usr/bin/chromium",
                "/usr/bin/chromium-browser",
                "/usr/bin/google-chrome",
            ]
            .map(PathBuf::from),
        );
    let found = candidates.into_iter().find(|p| p.is_file());
    if found.is_none() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true and no chromium (apt-get install -y chromium, or DRILLID_CHROMIUM=PATH)"
        );
        eprintln!(
            "browser tests skipped: no chromium (apt-get install -y chromium, or DRILLID_CHROMIUM=PATH)"
        );
    }
    found
}

/// Where the screenshots go: `$CARGO_TARGET_DIR/browser-screenshots`, else the target
/// directory this test binary was built in.
fn screenshot_dir() -> PathBuf {
    let target = match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => {
            let dir = PathBuf::from(dir);
            if dir.is_absolute() {
                dir
            } else {
                PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                    .join("..")
                    .join(dir)
            }
        }
        // target/release/deps/integration-HASH
        None => std::env::current_exe()
            .ok()
            .and_then(|exe| exe.ancestors().nth(3).map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target")),
    };
    let dir = target.join("browser-screenshots");
    std::fs::create_dir_all(&dir).expect("the screenshot directory");
    dir
}

/// What the browser did, from the DevTools events: every request's URL, the response
/// headers of every document, and every console error or uncaught exception.
#[derive(Default)]
struct Seen {
    requests: Vec<String>,
    documents: Vec<(String, Value)>,
    errors: Vec<String>,
}

/// A headless chromium with one page whose events are recorded in `seen`.
struct Session {
    chromium: RefCell<Chromium>,
    seen: RefCell<Seen>,
}

/// Record one DevTools event of the page in `seen`.
fn record(seen: &mut Seen, method: &str, params: &Value) {
    let text = |v: &Value| v.as_str().unwrap_or_default().to_string();
    match method {
        "Network.requestWillBeSent" => seen.requests.push(text(&params["request"]["url"])),
        "Network.responseReceived" if params["type"] == "Document" => seen.documents.push((
            text(&params["response"]["url"]),
            params["response"]["headers"].clone(),
        )),
        "Runtime.consoleAPICalled" if params["type"] == "error" || params["type"] == "assert" => {
            let args: Vec<String> = params["args"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|a| {
                    a["description"]
                        .as_str()
                        .map(str::to_string)
                        .or_else(|| a.get("value").map(Value::to_string))
                        .unwrap_or_default()
                })
                .collect();
            seen.errors.push(format!("console: {}", args.join(" ")));
        }
        "Runtime.exceptionThrown" => {
            let d = &params["exceptionDetails"];
            let what = d["exception"]["description"]
                .as_str()
                .map_or_else(|| text(&d["text"]), str::to_string);
            seen.errors.push(format!("exception: {what}"));
        }
        "Log.entryAdded" if params["entry"]["level"] == "error" => {
            let e = &params["entry"];
            seen.errors.push(format!(
                "log ({}): {} {}",
                text(&e["source"]),
                text(&e["text"]),
                text(&e["url"])
            ));
        }
        _ => {}
    }
}

impl Session {
    fn start(chromium: PathBuf) -> Session {
        Session::start_with(chromium, &[])
    }

    /// [`Session::start`] with more command-line flags.
    fn start_with(chromium: PathBuf, extra: &[&str]) -> Session {
        let session = Session {
            chromium: RefCell::new(Chromium::start(&chromium, (DESKTOP.0, DESKTOP.1), extra)),
            seen: RefCell::new(Seen::default()),
        };
        for domain in [
            "Network.enable",
            "Log.enable",
            "Runtime.enable",
            "Page.enable",
        ] {
            session.call(domain, json!({}));
        }
        session
    }

    /// One DevTools command of the page; its events recorded.
    fn call(&self, method: &str, params: Value) -> Value {
        let mut seen = self.seen.borrow_mut();
        self.chromium
            .borrow_mut()
            .call(method, params, &mut |m, p| record(&mut seen, m, p))
    }

    fn seen<T>(&self, f: impl FnOnce(&Seen) -> T) -> T {
        // The events sent before now: any command's answer comes after them.
        self.eval("0");
        f(&self.seen.borrow())
    }

    /// Go to `url` and wait until its document has loaded.
    fn open(&self, url: &str) {
        let nav = self.call("Page.navigate", json!({"url": url}));
        if let Some(e) = nav["errorText"].as_str() {
            panic!("open {url}: {e}");
        }
        self.wait(
            &format!("{url} to load"),
            &format!(
                "document.readyState === 'complete' && location.href === {}",
                Value::String(url.to_string())
            ),
            Duration::from_secs(30),
        );
    }

    /// The value of a JavaScript expression (promises awaited).
    fn eval(&self, expression: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expression, "silent": true, "returnByValue": true,
                   "userGesture": true, "awaitPromise": true}),
        );
        if let Some(d) = r.get("exceptionDetails") {
            panic!("evaluate {expression}: {}", d["text"]);
        }
        r["result"]["value"].clone()
    }

    /// Poll a JavaScript expression every 100 ms until it is truthy; its value.
    fn wait(&self, what: &str, expression: &str, timeout: Duration) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            let v = self.eval(expression);
            let truthy = match &v {
                Value::Null => false,
                Value::Bool(b) => *b,
                Value::Number(n) => n.as_f64() != Some(0.0),
                Value::String(s) => !s.is_empty(),
                _ => true,
            };
            if truthy {
                return v;
            }
            if Instant::now() >= deadline {
                let text = self.eval("document.body ? document.body.innerText : ''");
                panic!("timed out waiting for {what} ({expression}); the page shows:\n{text}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A click of the mouse in the middle of the element `selector`, once it is shown.
    fn click(&self, selector: &str) {
        let quoted = Value::String(selector.to_string());
        let at = self.wait(
            &format!("{selector} to be shown"),
            &format!(
                "(() => {{ const e = document.querySelector({quoted}); if (!e) return null; \
                 e.scrollIntoView({{block: 'center'}}); const r = e.getBoundingClientRect(); \
                 return r.width > 0 && r.height > 0 ? [r.x + r.width / 2, r.y + r.height / 2] : null; }})()"
            ),
            Duration::from_secs(30),
        );
        let (x, y) = (at[0].as_f64().unwrap(), at[1].as_f64().unwrap());
        for kind in ["mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1}),
            );
        }
    }

    /// Type `text` where the focus is, as a keyboard would.
    fn type_text(&self, text: &str) {
        self.call("Input.insertText", json!({"text": text}));
    }

    /// Press and release Enter.
    fn press_enter(&self) {
        for kind in ["keyDown", "keyUp"] {
            self.call(
                "Input.dispatchKeyEvent",
                json!({"type": kind, "key": "Enter", "code": "Enter",
                       "windowsVirtualKeyCode": 13, "nativeVirtualKeyCode": 13,
                       "text": if kind == "keyDown" { "\r" } else { "" }}),
            );
        }
    }

    fn viewport(&self, (width, height, mobile): (u32, u32, bool)) {
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": 1.0, "mobile": mobile}),
        );
        // Let the layout settle.
        std::thread::sleep(Duration::from_millis(300));
    }

    fn screenshot(&self) -> Vec<u8> {
        let mut seen = self.seen.borrow_mut();
        self.chromium
            .borrow_mut()
            .screenshot(&mut |m, p| record(&mut seen, m, p))
    }

    /// A PNG of the whole page at each size, as NAME-desktop.png and NAME-phone.png: the
    /// viewport laid out at the size, then stretched to the page's height for the
    /// capture. The tab is left at the desktop size.
    fn screenshots(&self, name: &str) {
        for (size, suffix) in [(PHONE, "phone"), (DESKTOP, "desktop")] {
            self.viewport(size);
            if suffix == "phone" {
                // What a phone shows first, at its own scale.
                let png = self.screenshot();
                let path = screenshot_dir().join(format!("{name}-phone-first-screen.png"));
                std::fs::write(&path, png).expect("write a screenshot");
            }
            let height = self
                .eval("document.documentElement.scrollHeight")
                .as_u64()
                .map_or(size.1, |h| (h as u32).clamp(size.1, 8000));
            self.viewport((size.0, height, size.2));
            let png = self.screenshot();
            let path = screenshot_dir().join(format!("{name}-{suffix}.png"));
            std::fs::write(&path, png).expect("write a screenshot");
            eprintln!("screenshot: {}", path.display());
        }
        self.viewport(DESKTOP);
    }

    /// Every request went to `origin` (or to a `blob:` URL of it).
    fn assert_only_origin(&self, origin: &str) {
        let blob = format!("blob:{origin}/");
        let foreign: Vec<String> = self.seen(|s| {
            s.requests
                .iter()
                .filter(|u| !(u.starts_with(&format!("{origin}/")) || u.starts_with(&blob)))
                .cloned()
                .collect()
        });
        assert!(
            foreign.is_empty(),
            "fetched from outside {origin}: {foreign:?}"
        );
        assert!(self.seen(|s| s.requests.len()) > 0, "no request recorded");
    }

    /// Every document came with a Content-Security-Policy that allows this origin only
    /// (and blob: images), and with nosniff.
    fn assert_document_headers(&self) {
        let documents = self.seen(|s| s.documents.clone());
        assert!(!documents.is_empty(), "no document recorded");
        for (url, headers) in documents {
            let header = |name: &str| {
                headers
                    .as_object()
                    .and_then(|h| h.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)))
                    .and_then(|(_, v)| v.as_str())
                    .unwrap_or_default()
                    .to_string()
            };
            let csp = header("content-security-policy");
            assert!(csp.contains("default-src 'self'"), "{url}: CSP {csp:?}");
            for directive in csp.split(';') {
                for source in directive.split_whitespace().skip(1) {
                    assert!(
                        ["'self'", "'none'", "blob:"].contains(&source),
                        "{url}: CSP allows {source:?}: {csp:?}"
                    );
                }
            }
            assert_eq!(header("x-content-type-options"), "nosniff", "{url}");
            assert!(header("content-type").starts_with("text/html"), "{url}");
        }
    }

    /// In the page: a fetch and an image to another origin are refused by the CSP. The
    /// directives that refused them.
    fn csp_refusals(&self) -> Value {
        self.eval(
            r#"new Promise((resolve) => {
                const seen = [];
                document.addEventListener('securitypolicyviolation', (e) => {
                    if (e.blockedURI.startsWith('http://192.0.2.1')) seen.push(e.effectiveDirective);
                    if (seen.length === 2) resolve(seen.sort());
                });
                fetch('http://192.0.2.1/probe').catch(() => {});
                const img = new Image();
                img.src = 'http://192.0.2.1/probe.png';
                setTimeout(() => resolve(seen.sort()), 3000);
            })"#,
        )
    }

    fn errors(&self) -> Vec<String> {
        self.seen(|s| s.errors.clone())
    }
}

/// `GET path` with a bearer token, as a user's script would; (status, body).
fn get_with_token(url: &str, token: Option<&str>) -> (u16, Value) {
    let client = reqwest::blocking::Client::new();
    let mut request = client.get(url);
    if let Some(t) = token {
        request = request.bearer_auth(t);
    }
    let r = request.send().expect("a request");
    let status = r.status().as_u16();
    (status, r.json().unwrap_or(Value::Null))
}

/// A job run through `coordinator serve`: the list shows it; its page shows it running
/// (one batch uploaded and one held by a scripted worker), then, once two real workers
/// finish it, done without a reload, with δ_opt, the curve and every figure. No console
/// error, nothing from another origin, and the CSP measured in the page.
#[test]
fn the_pages_follow_a_job_to_done_with_its_figures() {
    let Some(chromium) = chromium() else { return };
    let started = Instant::now();
    let bins = bins();
    let dir = TempDir::new("browser");
    let c = Coordinator::start(
        &bins.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[],
    );
    let http = c.client();
    let id = http.submit(JOB);
    let job = JobSpec::from_json(JOB).unwrap().prepare().unwrap();

    // A scripted worker makes the job run: batches uploaded (real outputs) until a δ has
    // realizations (the deterministic run and the experiment come first), the next one
    // held, so the page sees `running` with progress for as long as the test needs.
    let scripted = FakeWorker::new(&http, "scripted");
    let realizations = |http: &drillid_tests::Http| -> i64 {
        http.job(&id)["deltas"].as_array().map_or(0, |d| {
            d.iter().filter_map(|d| d["realizations"].as_i64()).sum()
        })
    };
    while realizations(&http) == 0 {
        let batch = scripted.claim_batch().expect("a batch");
        let (batch, attempt, tasks) = batch_parts(&batch);
        let r = scripted.upload(batch, attempt, &simulate(&job, &tasks));
        assert_eq!(r.status, 200, "{}", r.text());
    }
    let held = scripted.claim_batch().expect("a second batch");
    let (held_id, held_attempt, _) = batch_parts(&held);
    assert_eq!(http.job(&id)["state"], "running");

    let s = Session::start(chromium);
    // The list.
    s.open(&format!("{}/", c.url));
    s.wait(
        "the job in the list",
        &format!("document.querySelector('tr[data-job=\"{id}\"] .state')?.textContent"),
        Duration::from_secs(20),
    );
    let row = s.eval(&format!(
        "document.querySelector('tr[data-job=\"{id}\"]').innerText"
    ));
    let row = row.as_str().unwrap_or_default();
    assert!(
        row.contains("browser check") && row.contains("running"),
        "{row}"
    );
    assert!(row.contains("default"), "owner: {row}");
    s.screenshots("list");

    // The job page while it runs.
    s.open(&format!("{}/jobs/{id}", c.url));
    s.wait(
        "per-δ progress",
        "document.body.dataset.state === 'running' && document.querySelectorAll('#deltas tbody tr').length === 3",
        Duration::from_secs(20),
    );
    let table = s.eval("document.querySelector('#deltas').innerText");
    assert!(
        table.as_str().unwrap_or_default().contains("0.06"),
        "{table}"
    );
    assert_eq!(s.eval("document.getElementById('cancel').hidden"), false);
    s.screenshots("job-running");
    // A reload would drop this.
    s.eval("window.drillidSamePage = true");

    // Two real workers finish the job; the page follows without a reload.
    let r = scripted.release(held_id, held_attempt);
    assert_eq!(r.status, 200, "{}", r.text());
    let _workers: Vec<Worker> = (0..2)
        .map(|k| {
            Worker::start(
                &bins.worker,
                &c.url,
                1,
                dir.path(),
                &format!("worker-{k}"),
                &[],
            )
        })
        .collect();
    let mut states = vec!["running".to_string()];
    let deadline = Instant::now() + Duration::from_secs(90);
    while states.last().map(String::as_str) != Some("done") {
        assert!(
            Instant::now() < deadline,
            "the page never showed done: {states:?}"
        );
        let state = s.eval("document.body.dataset.state");
        let state = state.as_str().unwrap_or_default().to_string();
        if states.last() != Some(&state) {
            states.push(state);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        s.eval("window.drillidSamePage === true"),
        true,
        "the page was reloaded"
    );
    assert!(
        states
            .iter()
            .all(|s| ["running", "analyzing", "done"].contains(&s.as_str())),
        "{states:?}"
    );

    // δ_opt and the confidence set, as the API says.
    let status = http.job(&id);
    let result = &status["result"];
    let shown = s.wait(
        "δ_opt",
        "!document.getElementById('result').hidden && document.getElementById('delta-opt').textContent",
        Duration::from_secs(10),
    );
    let delta_opt = result["delta_opt"].as_f64().expect("delta_opt");
    assert_eq!(
        shown.as_str().and_then(|t| t.parse::<f64>().ok()),
        Some(delta_opt)
    );
    let confidence = s.eval("document.getElementById('confidence').textContent");
    assert!(
        confidence.as_str().unwrap_or_default().contains("90 % set"),
        "{confidence}"
    );
    assert_eq!(
        s.eval("document.querySelectorAll('#curve svg circle').length"),
        3,
        "one point per δ"
    );

    // Every figure, loaded from a blob: URL.
    let figures = http.get(&format!("/v1/jobs/{id}/figures"));
    assert_eq!(figures.status, 200, "{}", figures.text());
    let names: Vec<String> = figures.json()["figures"]
        .as_array()
        .expect("figures")
        .iter()
        .map(|f| f["name"].as_str().expect("name").to_string())
        .collect();
    assert!(!names.is_empty());
    s.wait(
        "every figure",
        &format!(
            "document.querySelectorAll('#figures img[data-loaded]').length === {}",
            names.len()
        ),
        Duration::from_secs(20),
    );
    let loaded = s.eval(
        "[...document.querySelectorAll('#figures img')].map(i => [i.dataset.figure, i.naturalWidth > 0, i.src.startsWith('blob:')])",
    );
    for (k, name) in names.iter().enumerate() {
        assert_eq!(loaded[k], serde_json::json!([name, true, true]), "{loaded}");
    }
    assert_eq!(s.eval("document.getElementById('cancel').hidden"), true);
    assert_eq!(s.eval("document.getElementById('queue').hidden"), true);
    let links = s.eval(
        "document.getElementById('downloads').hidden ? null : [...document.querySelectorAll('#downloads a')].map(a => a.getAttribute('href'))",
    );
    assert_eq!(
        links,
        serde_json::json!([
            format!("/v1/jobs/{id}/result"),
            format!("/v1/jobs/{id}/result.csv"),
            format!("/v1/jobs/{id}/spectra.npz")
        ]),
        "the downloads of a done job"
    );
    s.screenshots("job-done");

    let errors = s.errors();
    assert!(errors.is_empty(), "console errors: {errors:?}");
    s.assert_only_origin(&c.url);
    s.assert_document_headers();
    let refused = s.csp_refusals();
    assert_eq!(
        refused,
        serde_json::json!(["connect-src", "img-src"]),
        "the CSP lets another origin through"
    );
    eprintln!(
        "browser: job page test in {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

/// With tokens: the pages ask for the client token, refuse a wrong one with an error
/// and no data, open with the right one (asked once per tab), and the token is in no
/// URL, no page and not in the coordinator's log. The cancel button cancels the user's
/// own job; on another user's job it shows the owner rule's 403 and keeps the token.
#[test]
fn the_pages_ask_for_the_token_once_and_show_no_data_for_a_wrong_one() {
    let Some(chromium) = chromium() else { return };
    let started = Instant::now();
    let bins = bins();
    let dir = TempDir::new("browser-token");
    let client = "client-secret-5f1c2a";
    let other = "other-user-secret-77d0e3";
    let tokens = dir.path().join("client-tokens");
    std::fs::write(&tokens, format!("alice {client}\nbob {other}\n")).unwrap();
    std::fs::set_permissions(&tokens, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let c = Coordinator::start(
        &bins.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[
            "--client-tokens",
            tokens.to_str().unwrap(),
            "--worker-token",
            "worker-secret-9b7e4d",
        ],
    );
    let submit_as = |token: &str| {
        let submitted = reqwest::blocking::Client::new()
            .post(format!("{}/v1/jobs", c.url))
            .bearer_auth(token)
            .header("content-type", "application/json")
            .body(JOB)
            .send()
            .expect("submit");
        assert_eq!(submitted.status().as_u16(), 201);
        submitted.json::<Value>().unwrap()["id"]
            .as_str()
            .unwrap()
            .to_string()
    };
    let id = submit_as(client);
    let bobs = submit_as(other);
    assert_eq!(get_with_token(&format!("{}/v1/jobs", c.url), None).0, 401);

    let s = Session::start(chromium);
    s.open(&format!("{}/", c.url));
    s.wait(
        "the token form",
        "!document.getElementById('auth').hidden",
        Duration::from_secs(20),
    );
    assert_eq!(s.eval("document.getElementById('content').hidden"), true);

    // A wrong token: an error, and nothing of the job.
    let type_token = |token: &str| {
        s.click("#token");
        s.type_text(token);
        s.press_enter();
    };
    type_token("not-the-token");
    let error = s.wait(
        "the error of a wrong token",
        "!document.getElementById('auth-error').hidden && document.getElementById('auth-error').textContent",
        Duration::from_secs(20),
    );
    assert!(
        error.as_str().unwrap_or_default().contains("401"),
        "{error}"
    );
    let body = s.eval("document.documentElement.outerHTML");
    let body = body.as_str().unwrap_or_default();
    assert!(
        !body.contains(&id) && !body.contains("browser check"),
        "data shown with a wrong token"
    );
    assert_eq!(s.eval("document.getElementById('content').hidden"), true);
    assert_eq!(
        s.eval("sessionStorage.length"),
        0,
        "a refused token is kept"
    );
    s.screenshots("token-refused");

    // The right one: the list, and the token kept for the tab only.
    type_token(client);
    s.wait(
        "the job in the list",
        &format!("document.querySelector('tr[data-job=\"{id}\"]')"),
        Duration::from_secs(20),
    );
    assert_eq!(
        s.eval("[...document.querySelectorAll('#jobs tbody tr')].map(r => r.dataset.job)"),
        serde_json::json!([bobs, id]),
        "the list shows the newest first"
    );
    assert_eq!(s.eval("document.getElementById('auth').hidden"), true);

    // The job page in the same tab: no second question.
    s.open(&format!("{}/jobs/{id}", c.url));
    s.wait(
        "the job page",
        "document.body.dataset.state === 'queued'",
        Duration::from_secs(20),
    );
    assert_eq!(s.eval("document.getElementById('auth').hidden"), true);

    // Its standing in the queue: no worker runs, so it waits for one; its owner may
    // change its priority from the page.
    let (_, view) = get_with_token(&format!("{}/v1/jobs/{id}", c.url), Some(client));
    let reasons = s.wait(
        "the queue standing",
        "!document.getElementById('queue').hidden && [...document.querySelectorAll('#waiting li[data-reason]')].map(l => l.dataset.reason).join(',')",
        Duration::from_secs(20),
    );
    assert_eq!(reasons, "no_active_worker", "{view}");
    let shown = s.eval(
        "[document.getElementById('queue-position').textContent, document.getElementById('queue-priority').textContent, document.getElementById('queue-eta').textContent, document.getElementById('priority-form').hidden]",
    );
    assert_eq!(
        shown[0].as_str(),
        Some(view["queue"]["position"].to_string().as_str()),
        "{shown} {view}"
    );
    assert_eq!(shown[1], "1", "{shown}");
    assert!(
        shown[2].as_str().unwrap_or_default().contains("not known"),
        "{shown}"
    );
    assert_eq!(shown[3], false, "the owner sees the priority form");
    s.eval(
        "document.getElementById('priority-input').value = '5'; document.querySelector('#priority-form button').click()",
    );
    s.wait(
        "the new priority",
        "document.getElementById('queue-priority').textContent === '5' && document.getElementById('message').textContent.includes('Priority set to 5')",
        Duration::from_secs(20),
    );
    let (_, view) = get_with_token(&format!("{}/v1/jobs/{id}", c.url), Some(client));
    assert_eq!(view["priority"], 5, "{view}");
    s.screenshots("job-queued");

    // Another user's job: cancel (two clicks) is refused with the owner named; the token
    // stays (no token form) and the job stays queued.
    // Open a queued job's page and click its cancel button twice (arm, then confirm).
    let cancel_on_page = |job: &str| {
        s.open(&format!("{}/jobs/{job}", c.url));
        s.wait(
            "the job page",
            "document.body.dataset.state === 'queued'",
            Duration::from_secs(20),
        );
        for _ in 0..2 {
            s.click("#cancel");
        }
    };
    cancel_on_page(&bobs);
    assert_eq!(
        s.eval("document.getElementById('priority-form').hidden"),
        true,
        "another user's job offers no priority form"
    );
    let refusal = s.wait(
        "the owner rule's message",
        "document.body.innerText.includes('belongs to bob') && document.body.innerText",
        Duration::from_secs(20),
    );
    assert!(
        refusal.as_str().unwrap_or_default().contains("403")
            || refusal
                .as_str()
                .unwrap_or_default()
                .contains("only its owner"),
        "{refusal}"
    );
    assert_eq!(s.eval("document.getElementById('auth').hidden"), true);
    assert_eq!(s.eval("sessionStorage.length"), 1, "the token was dropped");
    // The answer stays on the page across the next polls of the job.
    std::thread::sleep(Duration::from_millis(2500));
    assert_eq!(
        s.eval("!document.getElementById('message').hidden && document.getElementById('message').textContent.includes('belongs to bob')"),
        true,
        "the refusal went away"
    );
    let (status, view) = get_with_token(&format!("{}/v1/jobs/{bobs}", c.url), Some(client));
    assert_eq!((status, view["state"].as_str()), (200, Some("queued")));
    s.screenshots("cancel-refused-owner");

    // The user's own job: cancel (two clicks) shows the cancelled state and its message.
    cancel_on_page(&id);
    s.wait(
        "the cancelled job",
        "document.body.dataset.state === 'cancelled' && !document.getElementById('job-error').hidden",
        Duration::from_secs(20),
    );
    let (status, view) = get_with_token(&format!("{}/v1/jobs/{id}", c.url), Some(client));
    assert_eq!((status, view["state"].as_str()), (200, Some("cancelled")));

    // The token: in no URL, no page, no log line.
    let html = s.eval("document.documentElement.outerHTML");
    assert!(!html.as_str().unwrap_or_default().contains(client));
    for url in s.seen(|s| s.requests.clone()) {
        assert!(!url.contains(client), "{url}");
    }
    let log = c.log();
    assert!(
        !log.contains(client) && !log.contains(other) && !log.contains("not-the-token"),
        "a token in the log"
    );

    // The only errors are the refusals of the API (the browser logs a 401 or 403).
    let errors = s.errors();
    assert!(
        errors
            .iter()
            .all(|e| e.contains("401") || e.contains("403")),
        "console errors: {errors:?}"
    );
    s.assert_only_origin(&c.url);
    s.assert_document_headers();
    eprintln!(
        "browser: token test in {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

/// A small job as one line, its last field `name`: the form attack below cuts it there.
const ATTACK_JOB: &str = concat!(
    r#"{"model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 40}}, "#,
    r#""deltas": [0.03, 0.06], "experiment": {"synthetic": {"delta": 0.06, "seed": 1}}, "#,
    r#""sampling": {"seed": 7, "batch_size": 5, "min_realizations": 10, "max_realizations": 10, "window": 1}, "#,
    r#""analysis": {"t_window": [20.0, 40.0], "n_t": 2000}, "name": "attack"}"#
);

/// The coordinator's router served in this process on a loopback port, over a real
/// SQLite file: the same router `coordinator serve` runs, with its cross-site checks on
/// or (the control) off. Beside it, on a second port, the attacker's page.
struct Served {
    addr: std::net::SocketAddr,
    attacker: std::net::SocketAddr,
    db: PathBuf,
    _runtime: tokio::runtime::Runtime,
    _dir: TempDir,
}

impl Served {
    fn start(cross_site_checks: bool) -> Served {
        let dir = TempDir::new("hostile-browser");
        let db = dir.path().join("db.sqlite");
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let (addr, attacker) = runtime.block_on(async {
            let store = coordinator::store::Store::open(&db).await.unwrap();
            let settings = coordinator::Settings {
                cross_site_checks,
                ..coordinator::Settings::default()
            };
            let state = coordinator::AppState::start(store, settings).await.unwrap();
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            let addr = listener.local_addr().unwrap();
            tokio::spawn(async move {
                axum::serve(listener, coordinator::app(state))
                    .await
                    .unwrap();
            });
            let page = attack_page(&format!("http://{addr}"));
            let evil = axum::Router::new().route(
                "/",
                axum::routing::get(move || async move { axum::response::Html(page) }),
            );
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            let attacker = listener.local_addr().unwrap();
            tokio::spawn(async move {
                axum::serve(listener, evil).await.unwrap();
            });
            (addr, attacker)
        });
        Served {
            addr,
            attacker,
            db,
            _runtime: runtime,
            _dir: dir,
        }
    }

    /// (jobs, batches, leased batches), read from the SQLite file.
    fn counts(&self) -> Counts {
        let row = &drillid_tests::query(
            &self.db,
            "SELECT (SELECT count(*) FROM jobs), (SELECT count(*) FROM batches), \
             (SELECT count(*) FROM batches WHERE state = 'leased')",
        )[0];
        (row[0].int(), row[1].int(), row[2].int())
    }
}

/// (jobs, batches, leased batches).
type Counts = (i64, i64, i64);

/// The attacker's page: each attack is a function that resolves once its request was
/// answered (the answer itself is opaque to the page).
fn attack_page(target: &str) -> String {
    let spec = serde_json::to_string(ATTACK_JOB).unwrap();
    // A `text/plain` form sends `NAME=VALUE`: the job up to its last string's closing
    // quote as the name, that quote and the brace as the value, makes a JSON body.
    let cut = ATTACK_JOB.rfind('"').unwrap();
    let (name, value) = (&ATTACK_JOB[..cut], &ATTACK_JOB[cut..]);
    let attr = |s: &str| s.replace('&', "&amp;").replace('"', "&quot;");
    format!(
        r#"<!doctype html><html><head><title>not a coordinator</title></head><body>
<iframe name="sink" id="sink"></iframe>
<form id="form" method="POST" action="{target}/v1/jobs" enctype="text/plain" target="sink">
<input type="hidden" name="{name}" value="{value}"></form>
<script>
const target = "{target}";
const spec = {spec};
window.attacks = {{
  noCorsFormType: () => fetch(target + "/v1/jobs", {{method: "POST", mode: "no-cors",
      headers: {{"Content-Type": "application/x-www-form-urlencoded"}}, body: spec}})
    .then(() => "answered", (e) => "refused: " + e),
  noCorsNoType: () => fetch(target + "/v1/jobs", {{method: "POST", mode: "no-cors",
      body: new Blob([spec])}})
    .then(() => "answered", (e) => "refused: " + e),
  form: () => new Promise((resolve) => {{
    const sink = document.getElementById("sink");
    sink.addEventListener("load", () => resolve("answered"), {{once: true}});
    document.getElementById("form").submit();
    setTimeout(() => resolve("no load event"), 10000);
  }}),
}};
</script></body></html>"#,
        name = attr(name),
        value = attr(value),
    )
}

/// What a page of another site achieves against a coordinator on loopback with no
/// tokens (what `coordinator local` runs): two `no-cors` fetches (a form type, and no
/// type), a `text/plain` form whose body is a job, and — after DNS rebinding, emulated
/// by Chromium's resolver rules (`rebind.test` → 127.0.0.1) — a same-origin submit and
/// a claim. Returns (jobs, batches, leases) after each step, and what the rebound page
/// read back.
fn attack(s: &Session, served: &Served) -> (Vec<(&'static str, Counts)>, Vec<Value>) {
    let mut after = vec![("before", served.counts())];
    s.open(&format!("http://{}/", served.attacker));
    for (name, call) in [
        (
            "no-cors fetch, form type",
            "window.attacks.noCorsFormType()",
        ),
        ("no-cors fetch, no type", "window.attacks.noCorsNoType()"),
        ("text/plain form", "window.attacks.form()"),
    ] {
        let outcome = s.eval(call);
        assert_eq!(outcome, "answered", "{name}: the request was not even sent");
        after.push((name, served.counts()));
    }
    // Rebinding: the page's own name now resolves to the coordinator, so the browser
    // sends the page's requests there as same-origin and lets it read the answers.
    s.open(&format!("http://rebind.test:{}/", served.addr.port()));
    let claim = serde_json::json!({
        "worker_id": "rebound", "host": "h", "build": "b", "threads": 1,
        "protocol": shared::protocol::PROTOCOL_VERSION,
        "numerics": shared::numerics::fingerprint(),
    });
    let read = |path: &str, body: &str| {
        s.eval(&format!(
            r#"fetch("{path}", {{method: "POST", headers: {{"Content-Type": "application/json"}},
                body: {body}}}).then(async (r) => ({{status: r.status, body: await r.text()}}))"#,
            body = serde_json::to_string(body).unwrap()
        ))
    };
    let submitted = read("/v1/jobs", ATTACK_JOB);
    after.push(("rebound submit", served.counts()));
    let claimed = read("/v1/work/claim", &claim.to_string());
    after.push(("rebound claim", served.counts()));
    (after, vec![submitted, claimed])
}

/// A hostile page in Chromium changes nothing: after every attack the job count, the
/// batches and the leases are those before, and the rebound page reads only 421s. The
/// control — the same attacks on the same router with its cross-site checks off —
/// creates a job with each and leases a batch, so the test can fail.
#[test]
fn a_page_of_another_site_changes_nothing_and_would_without_the_checks() {
    let Some(chromium) = chromium() else { return };
    let s = Session::start_with(
        chromium,
        &[
            "--host-resolver-rules=MAP rebind.test 127.0.0.1",
            "--disable-features=HttpsUpgrades",
        ],
    );
    let legit = |served: &Served| {
        let r = reqwest::blocking::Client::new()
            .post(format!("http://{}/v1/jobs", served.addr))
            .header("content-type", "application/json")
            .body(JOB)
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 201);
    };

    let guarded = Served::start(true);
    legit(&guarded);
    let (after, read) = attack(&s, &guarded);
    println!("guarded: {after:?}\n  the rebound page read: {read:?}");
    let before = after[0].1;
    assert!(before.0 == 1 && before.1 > 0, "{before:?}");
    for (step, counts) in &after {
        assert_eq!(*counts, before, "{step} changed the database");
    }
    for answer in &read {
        assert_eq!(answer["status"], 421, "{answer}");
        assert!(
            answer["body"]
                .as_str()
                .unwrap()
                .contains("host: this coordinator does not answer"),
            "{answer}"
        );
    }

    let control = Served::start(false);
    legit(&control);
    let (after, read) = attack(&s, &control);
    println!("control (checks off): {after:?}\n  the rebound page read: {read:?}");
    let jobs: Vec<i64> = after.iter().map(|(_, c)| c.0).collect();
    assert_eq!(
        jobs,
        [1, 2, 3, 4, 5, 5],
        "each attack creates a job: {after:?}"
    );
    assert_eq!(
        after[4].1.2,
        after[5].1.2 - 1,
        "the claim leased a batch: {after:?}"
    );
    assert_eq!(read[0]["status"], 201, "{:?}", read[0]);
    assert_eq!(read[1]["status"], 200, "{:?}", read[1]);
    assert!(
        read[1]["body"].as_str().unwrap().contains("\"tasks\""),
        "the rebound page read a batch's tasks: {:?}",
        read[1]
    );
}
