//! The worker's side of the worker protocol (docs/api.md): one HTTP client that retries
//! while the coordinator is unreachable (exponential backoff with jitter) and gives up
//! after the death timeout without any contact.
//!
//! The messages are `shared::protocol`, the one definition both sides use.
//!
//! HTTPS (docs/api.md, "Transport"): rustls, trusting the system's roots and the CA of
//! `--ca-cert`. A TLS failure is a configuration error, not an outage: a certificate the
//! worker does not trust, or a URL whose scheme does not match the port, fails the call
//! at once ([`CallError::Tls`]) instead of being retried until the death timeout.

use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rand::RngExt;
use reqwest::StatusCode;
use serde::Serialize;
use serde::de::DeserializeOwned;

pub use drillid_client::SetupError;
use drillid_client::{rustls_error, tls_message};
pub use shared::protocol;

/// Whether `base` is an http(s) URL the worker can use: the check of `--coordinator`.
pub fn check_base(base: &str) -> Result<String, SetupError> {
    drillid_client::check_base("--coordinator", base)
}

use protocol::{
    ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest, ReleaseResponse,
    UploadRequest, UploadResponse,
};

/// Why a call did not succeed.
///
/// The messages carry the coordinator's answer (or the last transport error) in their
/// text, so that a log line shows it; none has a `source()`.
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    /// 409: this attempt no longer holds the batch, or the batch is no longer needed.
    #[error("conflict: {0}")]
    Conflict(String),
    /// Another 4xx: retrying the same request cannot help (auth, a bad request).
    #[error("refused ({status}): {message}")]
    Rejected {
        /// The HTTP status of the answer.
        status: u16,
        /// The body of the answer.
        message: String,
    },
    /// A 2xx whose body is not the message the protocol promises (a different build?).
    #[error("refused ({status}): unreadable answer: {error}")]
    Unreadable {
        /// The HTTP status of the answer.
        status: u16,
        /// Why the body could not be decoded.
        error: serde_json::Error,
    },
    /// The request could not be encoded as JSON (a bug of this worker).
    #[error("encoding the request: {0}")]
    Encode(serde_json::Error),
    /// The TLS handshake failed: retrying cannot help (the message says what to change).
    #[error("{0}")]
    Tls(String),
    /// No answer from the coordinator for longer than the death timeout.
    #[error(
        "the coordinator is unreachable: no contact for {:.0} s (last error: {last_error})",
        .since.as_secs_f64()
    )]
    Unreachable {
        /// The time since the last answer of the coordinator.
        since: Duration,
        /// The failure of the last try.
        last_error: Transient,
    },
}

/// Why one try of a call failed in a way that retrying may cure.
#[derive(Debug, thiserror::Error)]
pub enum Transient {
    /// 408, 429 or 5xx, with the body of the answer.
    #[error("{status}: {body}")]
    Status {
        /// The HTTP status of the answer.
        status: StatusCode,
        /// The body of the answer.
        body: String,
    },
    /// A status the protocol does not use (1xx, 3xx).
    #[error("unexpected status {0}")]
    Unexpected(StatusCode),
    /// The answer's head arrived, its body did not.
    #[error("reading the answer: {0}")]
    Read(reqwest::Error),
    /// No answer: refused, reset, timed out.
    #[error("{0}")]
    Send(reqwest::Error),
}

/// The first pause between retries, before jitter.
pub const BACKOFF_FIRST: Duration = Duration::from_millis(250);
/// The largest pause between retries, before jitter.
pub const BACKOFF_MAX: Duration = Duration::from_secs(10);

/// The pause before retry number `retries` (0, 1, …), before jitter: doubling from
/// [`BACKOFF_FIRST`] up to [`BACKOFF_MAX`].
pub fn backoff(retries: u32) -> Duration {
    BACKOFF_FIRST
        .saturating_mul(1u32 << retries.min(16))
        .min(BACKOFF_MAX)
}

/// `d` scaled by a random factor in [0.5, 1.5), so that workers started together do not
/// call together (the thread's generator, seeded by the OS: jitter only, no result
/// depends on it).
pub fn jitter(d: Duration) -> Duration {
    d.mul_f64(rand::rng().random_range(0.5..1.5))
}

/// What one try of a call ended with.
enum Try<R> {
    Done(Result<R, CallError>),
    Retry(Transient),
}

/// The worker's HTTP client of one coordinator: its base URL, the worker token and the
/// death timeout, measured from the last answer of any call.
pub struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
    death_timeout: Duration,
    last_contact: Mutex<Instant>,
}

impl Client {
    /// A client of the coordinator at `base`; `ca_cert`: a PEM file of CA certificates
    /// trusted besides the system's roots (`--ca-cert`).
    pub fn new(
        base: &str,
        token: Option<String>,
        death_timeout: Duration,
        ca_cert: Option<&Path>,
    ) -> Result<Client, SetupError> {
        let base = check_base(base)?;
        let http =
            drillid_client::http_client(Duration::from_secs(5), Duration::from_secs(120), ca_cert)?;
        Ok(Client {
            http,
            base,
            token: token.filter(|t| !t.trim().is_empty()),
            death_timeout,
            last_contact: Mutex::new(Instant::now()),
        })
    }

    /// The coordinator's base URL, without its trailing `/`.
    pub fn base(&self) -> &str {
        &self.base
    }

    /// Time since the last answer of the coordinator (any status).
    pub fn since_contact(&self) -> Duration {
        self.last_contact.lock().expect("contact lock").elapsed()
    }

    fn touch(&self) {
        *self.last_contact.lock().expect("contact lock") = Instant::now();
    }

    /// POST `body` as JSON to `path`; retry on no answer, 5xx, 408 and 429 until the
    /// death timeout has passed without contact.
    pub async fn post<T: Serialize, R: DeserializeOwned>(
        &self,
        path: &str,
        body: &T,
    ) -> Result<R, CallError> {
        let url = format!("{}{path}", self.base);
        let bytes = serde_json::to_vec(body).map_err(CallError::Encode)?;
        let mut retries = 0u32;
        loop {
            let failure = match self.try_once(&url, &bytes).await {
                Try::Done(result) => return result,
                Try::Retry(failure) => failure,
            };
            let since = self.since_contact();
            if since >= self.death_timeout {
                return Err(CallError::Unreachable {
                    since,
                    last_error: failure,
                });
            }
            let pause = jitter(backoff(retries))
                .min(self.death_timeout - since + Duration::from_millis(50));
            if retries == 0 || retries.is_multiple_of(5) {
                tracing::warn!(url = %url, error = %failure, retry_in_ms = pause.as_millis() as u64, "coordinator call failed; retrying");
            }
            retries += 1;
            tokio::time::sleep(pause).await;
        }
    }

    /// One POST and what its answer means: a result, or a reason to retry.
    async fn try_once<R: DeserializeOwned>(&self, url: &str, bytes: &[u8]) -> Try<R> {
        let mut request = self
            .http
            .post(url)
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(bytes.to_vec());
        if let Some(t) = &self.token {
            request = request.bearer_auth(t);
        }
        let response = match request.send().await {
            Ok(response) => response,
            Err(e) => {
                return match rustls_error(&e) {
                    Some(tls) => Try::Done(Err(CallError::Tls(tls_message(
                        &self.base,
                        "--coordinator",
                        tls,
                    )))),
                    None => Try::Retry(Transient::Send(e)),
                };
            }
        };
        let status = response.status();
        let body = response.bytes().await;
        self.touch();
        match body {
            Ok(body) => classify(status, &body),
            Err(e) => Try::Retry(Transient::Read(e)),
        }
    }

    /// `POST /v1/work/claim`: ask for a batch.
    pub async fn claim(&self, req: &ClaimRequest) -> Result<ClaimResponse, CallError> {
        self.post("/v1/work/claim", req).await
    }

    /// `POST /v1/work/batches/{batch_id}/heartbeat`: extend the lease of a held batch.
    pub async fn heartbeat(
        &self,
        batch_id: i64,
        req: &LeaseRequest,
    ) -> Result<HeartbeatResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/heartbeat"), req)
            .await
    }

    /// `POST /v1/work/batches/{batch_id}/result`: upload the outputs of every task.
    pub async fn upload(
        &self,
        batch_id: i64,
        req: &UploadRequest,
    ) -> Result<UploadResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/result"), req)
            .await
    }

    /// `POST /v1/work/batches/{batch_id}/release`: hand a held batch back.
    pub async fn release(
        &self,
        batch_id: i64,
        req: &LeaseRequest,
    ) -> Result<ReleaseResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/release"), req)
            .await
    }

    /// `POST /v1/work/batches/{batch_id}/fail`: report a task that could not be simulated.
    pub async fn fail(
        &self,
        batch_id: i64,
        req: &FailRequest,
    ) -> Result<ReleaseResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/fail"), req)
            .await
    }
}

/// The meaning of an answer (docs/api.md, worker protocol): 2xx the message, 409 a lost
/// lease or a batch no longer needed, 408/429/5xx try again, another 4xx final.
fn classify<R: DeserializeOwned>(status: StatusCode, body: &[u8]) -> Try<R> {
    let text = || String::from_utf8_lossy(body).into_owned();
    match status.as_u16() {
        200..=299 => {
            Try::Done(
                serde_json::from_slice(body).map_err(|error| CallError::Unreadable {
                    status: status.as_u16(),
                    error,
                }),
            )
        }
        409 => Try::Done(Err(CallError::Conflict(text()))),
        408 | 429 | 500..=599 => Try::Retry(Transient::Status {
            status,
            body: text(),
        }),
        code @ 400..=499 => Try::Done(Err(CallError::Rejected {
            status: code,
            message: text(),
        })),
        _ => Try::Retry(Transient::Unexpected(status)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_its_cap_and_jitter_stays_within_half() {
        assert_eq!(backoff(0), Duration::from_millis(250));
        assert_eq!(backoff(1), Duration::from_millis(500));
        assert_eq!(backoff(5), Duration::from_secs(8));
        assert_eq!(backoff(6), BACKOFF_MAX);
        assert_eq!(backoff(u32::MAX), BACKOFF_MAX);
        let d = Duration::from_millis(1000);
        let draws: Vec<Duration> = (0..1000).map(|_| jitter(d)).collect();
        assert!(draws.iter().all(|j| *j >= d / 2 && *j < d.mul_f64(1.5)));
        // Not a constant: the draws spread over the interval.
        let (lo, hi) = (draws.iter().min().unwrap(), draws.iter().max().unwrap());
        assert!(*hi - *lo > Duration::from_millis(500), "{lo:?} … {hi:?}");
    }

    #[test]
    fn answers_are_classified_by_status() {
        let ok: Try<serde_json::Value> = classify(StatusCode::OK, br#"{"a":1}"#);
        assert!(matches!(ok, Try::Done(Ok(v)) if v["a"] == 1));
        let garbled: Try<serde_json::Value> = classify(StatusCode::OK, b"<html>");
        assert!(matches!(
            garbled,
            Try::Done(Err(CallError::Unreadable { status: 200, .. }))
        ));
        let conflict: Try<()> = classify(StatusCode::CONFLICT, b"stale attempt");
        match conflict {
            Try::Done(Err(e @ CallError::Conflict(_))) => {
                assert_eq!(e.to_string(), "conflict: stale attempt")
            }
            _ => panic!("409 is a conflict"),
        }
        let refused: Try<()> = classify(StatusCode::UNAUTHORIZED, b"no token");
        match refused {
            Try::Done(Err(e @ CallError::Rejected { status: 401, .. })) => {
                assert_eq!(e.to_string(), "refused (401): no token")
            }
            _ => panic!("401 is final"),
        }
        for status in [
            StatusCode::REQUEST_TIMEOUT,
            StatusCode::TOO_MANY_REQUESTS,
            StatusCode::SERVICE_UNAVAILABLE,
        ] {
            let t: Try<()> = classify(status, b"busy");
            match t {
                Try::Retry(reason) => assert_eq!(reason.to_string(), format!("{status}: busy")),
                Try::Done(_) => panic!("{status} is retried"),
            }
        }
        let moved: Try<()> = classify(StatusCode::MOVED_PERMANENTLY, b"");
        assert!(matches!(moved, Try::Retry(Transient::Unexpected(_))));
    }

    /// Against a port nobody listens on, a call retries until the death timeout and then
    /// names how long it went without contact and its last error.
    #[tokio::test]
    async fn a_silent_coordinator_is_unreachable_after_the_death_timeout() {
        let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = free.local_addr().unwrap();
        drop(free);
        let client = Client::new(
            &format!("http://{addr}"),
            None,
            Duration::from_millis(600),
            None,
        )
        .unwrap();
        let started = Instant::now();
        let e = client
            .post::<_, serde_json::Value>("/v1/work/claim", &serde_json::json!({}))
            .await
            .unwrap_err();
        assert!(started.elapsed() >= Duration::from_millis(600));
        assert!(
            matches!(
                e,
                CallError::Unreachable {
                    last_error: Transient::Send(_),
                    ..
                }
            ),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(
            text.starts_with("the coordinator is unreachable: no contact for ")
                && text.contains(" s (last error: "),
            "{text}"
        );
    }
}
