//! A headless Chromium driven over its DevTools protocol: the few commands the browser
//! tests send (`Page.navigate`, `Runtime.evaluate`, `Input.*`, `Emulation.*`,
//! `Page.captureScreenshot`) as JSON over one WebSocket to the page, and the events it
//! answers with handed to the caller as they arrive.
//!
//! A client of its own rather than a crate of the protocol's generated types: those are
//! thousands of types whose build (with a second TLS stack for its build script) cost more
//! than a minute of the two cores CI has, for the handful of commands used here.
//! Chromium's protocol is documented at <https://chromedevtools.github.io/devtools-protocol/>.

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine;
use serde_json::{Value, json};
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

use drillid_tests::TempDir;

/// How long one command may take to be answered.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(60);

/// A headless Chromium with one page, ended (killed) on drop.
pub struct Chromium {
    child: Child,
    socket: WebSocket<MaybeTlsStream<TcpStream>>,
    next_id: u64,
    _profile: TempDir,
}

impl Chromium {
    /// Start `binary` headless on a blank page of `width × height`, with `flags` besides
    /// those of a quiet, sandbox-less test browser.
    pub fn start(binary: &Path, (width, height): (u32, u32), flags: &[&str]) -> Chromium {
        let profile = TempDir::new("chromium-profile");
        let mut child = Command::new(binary)
            .args([
                "--headless",
                "--remote-debugging-port=0",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-dev-shm-usage",
                "--hide-scrollbars",
                "--mute-audio",
            ])
            .arg(format!("--window-size={width},{height}"))
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .args(flags)
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("start {}: {e}", binary.display()));
        // "DevTools listening on ws://127.0.0.1:PORT/devtools/browser/ID" on stderr.
        let stderr = child.stderr.take().expect("chromium's stderr");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut sent = false;
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if !sent && let Some(at) = line.find("ws://") {
                    sent = tx.send(line[at..].trim().to_string()).is_ok();
                }
            }
        });
        let browser_url = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("chromium printed its DevTools address within 30 s");
        let host = browser_url
            .trim_start_matches("ws://")
            .split('/')
            .next()
            .expect("host:port")
            .to_string();
        // The page chromium opened, and the WebSocket of that page.
        let deadline = Instant::now() + Duration::from_secs(30);
        let page_url = loop {
            let pages: Value = reqwest::blocking::get(format!("http://{host}/json/list"))
                .and_then(|r| r.json())
                .unwrap_or(Value::Null);
            if let Some(url) = pages.as_array().and_then(|p| {
                p.iter()
                    .find(|t| t["type"] == "page")
                    .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(str::to_string))
            }) {
                break url;
            }
            assert!(
                Instant::now() < deadline,
                "chromium opened no page: {pages}"
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        let (socket, _) = tungstenite::connect(&page_url)
            .unwrap_or_else(|e| panic!("the DevTools socket {page_url}: {e}"));
        if let MaybeTlsStream::Plain(s) = socket.get_ref() {
            s.set_read_timeout(Some(Duration::from_millis(500)))
                .expect("a read timeout");
        }
        Chromium {
            child,
            socket,
            next_id: 0,
            _profile: profile,
        }
    }

    /// Send `method` with `params` and wait for its answer's `result`; every event that
    /// arrives meanwhile goes to `on_event` (its `method` and `params`). A protocol error
    /// panics, naming the command.
    pub fn call(
        &mut self,
        method: &str,
        params: Value,
        on_event: &mut dyn FnMut(&str, &Value),
    ) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let text = json!({"id": id, "method": method, "params": params}).to_string();
        self.socket
            .send(Message::text(text))
            .unwrap_or_else(|e| panic!("{method}: sending: {e}"));
        let deadline = Instant::now() + COMMAND_TIMEOUT;
        loop {
            let message = match self.socket.read() {
                Ok(m) => m,
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    assert!(
                        Instant::now() < deadline,
                        "{method}: no answer within {COMMAND_TIMEOUT:?}"
                    );
                    continue;
                }
                Err(e) => panic!("{method}: reading: {e}"),
            };
            let Message::Text(text) = message else {
                continue;
            };
            let value: Value = serde_json::from_str(text.as_str()).expect("DevTools sends JSON");
            if value["id"].as_u64() == Some(id) {
                if let Some(error) = value.get("error") {
                    panic!("{method}: {error}");
                }
                return value["result"].clone();
            }
            if let Some(event) = value["method"].as_str() {
                on_event(event, &value["params"]);
            }
        }
    }

    /// A PNG of what the viewport shows.
    pub fn screenshot(&mut self, on_event: &mut dyn FnMut(&str, &Value)) -> Vec<u8> {
        let shot = self.call(
            "Page.captureScreenshot",
            json!({"format": "png", "fromSurface": true}),
            on_event,
        );
        base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().expect("the screenshot's data"))
            .expect("base64")
    }
}

impl Drop for Chromium {
    fn drop(&mut self) {
        let _ = self.socket.close(None);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
