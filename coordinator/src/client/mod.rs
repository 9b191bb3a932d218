//! The client commands of the command line: `coordinator submit | status | wait | result |
//! cancel | purge | list | whoami`, and `coordinator figures ID`. Each is one or a few
//! calls of the client API (docs/api.md) against a running coordinator, configured by
//! flags or the environment (`DRILLID_URL`, `DRILLID_TOKEN_FILE`, `DRILLID_CA_CERT`), so
//! that a script on a login node needs neither curl nor jq.
//!
//! They live in the coordinator's binary, not in a program of their own, because they
//! speak its API and show a job as `coordinator local` does (one [`progress`] display for
//! both); what they share with the worker (the URL, TLS trust and its errors, token
//! files) is the `drillid-client` crate.

pub mod commands;
pub mod progress;

use std::time::Duration;

use std::path::Path;

use anyhow::{Result, anyhow, bail};
use reqwest::{Method, StatusCode};
use serde_json::Value;

use crate::config::Connection;

/// A client of one coordinator's API: its URL, the user's token and the HTTP client.
pub struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
}

/// An answer of the coordinator: its status and body.
pub struct Answer {
    /// The HTTP status.
    pub status: StatusCode,
    /// The body, as received.
    pub body: Vec<u8>,
}

impl Answer {
    /// The body as JSON.
    pub fn json(&self) -> Result<Value> {
        serde_json::from_slice(&self.body).map_err(|e| {
            anyhow!(
                "the coordinator's answer ({}) is not JSON: {e}",
                self.status
            )
        })
    }

    /// The body if the status is 2xx; otherwise an error with the coordinator's message
    /// (its `error`, and the field at fault when it names one).
    pub fn ok(self) -> Result<Answer> {
        if self.status.is_success() {
            return Ok(self);
        }
        Err(anyhow!("{}", refusal(self.status, &self.body)))
    }
}

/// "refused (422): sampling.batch_size must be at least 1": the coordinator's own words,
/// or its raw body when it is not the API's error shape.
pub fn refusal(status: StatusCode, body: &[u8]) -> String {
    let message = serde_json::from_slice::<Value>(body)
        .ok()
        .and_then(|v| v["error"].as_str().map(str::to_string))
        .unwrap_or_else(|| String::from_utf8_lossy(body).trim().to_string());
    format!("refused ({}): {message}", status.as_u16())
}

impl Client {
    /// A client configured by `connection` (flags, or the environment behind them).
    pub fn new(connection: &Connection) -> Result<Client> {
        let base = drillid_client::check_base("--url (DRILLID_URL)", &connection.url)?;
        let http = drillid_client::http_client(
            Duration::from_secs(10),
            Duration::from_secs(300),
            connection.ca_cert.as_deref(),
        )?;
        let direct = connection
            .token
            .as_ref()
            .map(|t| t.0.trim().to_string())
            .filter(|t| !t.is_empty());
        let token = match &connection.token_file {
            Some(path) => {
                if direct.is_some() {
                    bail!(
                        "--token-file (DRILLID_TOKEN_FILE) {} and DRILLID_CLIENT_TOKEN are both \
                         given: give the client token one way",
                        path.display()
                    );
                }
                let file =
                    drillid_client::read_token_file("--token-file (DRILLID_TOKEN_FILE)", path)
                        .map_err(anyhow::Error::msg)?;
                if file.shared {
                    eprintln!(
                        "coordinator: warning: the token file {} is readable by group or \
                         others; `chmod 600` it",
                        path.display()
                    );
                }
                Some(file.token)
            }
            None => direct,
        };
        Ok(Client { http, base, token })
    }

    /// The coordinator's URL, without a trailing `/`.
    pub fn base(&self) -> &str {
        &self.base
    }

    /// One call: `method` on `path` (from `/v1/…`), with a JSON body if given. An answer
    /// of any status is `Ok`; a call that got no answer says why, a TLS failure by what
    /// to change.
    pub async fn call(&self, method: Method, path: &str, body: Option<Vec<u8>>) -> Result<Answer> {
        let url = format!("{}{path}", self.base);
        let mut request = self.http.request(method, &url);
        if let Some(token) = &self.token {
            request = request.bearer_auth(token);
        }
        if let Some(body) = body {
            request = request
                .header(reqwest::header::CONTENT_TYPE, "application/json")
                .body(body);
        }
        let response = match request.send().await {
            Ok(r) => r,
            Err(e) => {
                if let Some(tls) = drillid_client::rustls_error(&e) {
                    bail!(
                        "{}",
                        drillid_client::tls_message(&self.base, "--url (DRILLID_URL)", tls)
                    );
                }
                bail!("no answer from {url}: {}", chain(&e));
            }
        };
        let status = response.status();
        let body = response
            .bytes()
            .await
            .map_err(|e| anyhow!("reading the answer of {url}: {}", chain(&e)))?
            .to_vec();
        Ok(Answer { status, body })
    }

    /// `GET path`, refused unless 2xx.
    pub async fn get(&self, path: &str) -> Result<Answer> {
        self.call(Method::GET, path, None).await?.ok()
    }
}

/// The job file's text with each record entry's `"path"` replaced by the file's text
/// (`shared::job::record::inline_paths`, relative to the job file's directory): the service
/// reads no client's files. Text that is not JSON is returned as it is, for the parse to
/// name the fault.
pub fn inline_record_files(text: &str, job: &Path) -> Result<String> {
    let Ok(mut value) = serde_json::from_str::<Value>(text) else {
        return Ok(text.to_string());
    };
    let has_path = |e: &Value| e.get("record").and_then(|r| r.get("path")).is_some();
    let any = match value.get("experiment") {
        Some(Value::Array(list)) => list.iter().any(has_path),
        Some(one) => has_path(one),
        None => false,
    };
    if !any {
        return Ok(text.to_string());
    }
    let base = job.parent().unwrap_or(Path::new("."));
    shared::job::record::inline_paths(&mut value, base)
        .map_err(|e| anyhow!("{}: {e}", job.display()))?;
    Ok(value.to_string())
}

/// An error and its causes on one line: reqwest's own message is only "error sending
/// request".
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut parts = vec![e.to_string()];
    let mut next = e.source();
    while let Some(cause) = next {
        let text = cause.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
        next = cause.source();
    }
    parts.join(": ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A job file's record `path` is read relative to the job file and sent as `content`; a
    /// job without one is sent as written; a file that cannot be read is named with the
    /// job file and the entry.
    #[test]
    fn a_record_path_is_read_beside_the_job_file() {
        let dir = std::env::temp_dir().join(format!("drillid-local-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("r.csv"), "t,w\n0,1\n").unwrap();
        let job = dir.join("job.json");
        let text = r#"{"experiment": [{"synthetic": {"delta": 0.05, "seed": 1}},
                                      {"record": {"path": "r.csv", "time": "t"}}]}"#;
        let sent: Value = serde_json::from_str(&inline_record_files(text, &job).unwrap()).unwrap();
        assert_eq!(sent["experiment"][1]["record"]["content"], "t,w\n0,1\n");
        assert!(sent["experiment"][1]["record"].get("path").is_none());
        let plain = r#"{"experiment": {"synthetic": {"delta": 0.05, "seed": 1}}}"#;
        assert_eq!(inline_record_files(plain, &job).unwrap(), plain);
        let missing = r#"{"experiment": {"record": {"path": "gone.csv"}}}"#;
        let e = inline_record_files(missing, &job).unwrap_err().to_string();
        assert!(
            e.contains("job.json")
                && e.contains("experiment.record.path")
                && e.contains("gone.csv"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
