//! The worker's side of the worker protocol: one HTTP client that retries while the
//! coordinator is unreachable (exponential backoff with jitter) and gives up after the
//! death timeout without any contact.
//!
//! The messages are `shared::protocol`, the one definition both sides use.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde::Serialize;
use serde::de::DeserializeOwned;

pub use shared::protocol;

use protocol::{
    ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest, ReleaseResponse,
    UploadRequest, UploadResponse,
};

/// Why a call did not succeed.
#[derive(Debug)]
pub enum CallError {
    /// 409: this attempt no longer holds the batch, or the batch is no longer needed.
    Conflict(String),
    /// Another 4xx: retrying the same request cannot help (auth, a bad request).
    Rejected { status: u16, message: String },
    /// No answer from the coordinator for longer than the death timeout.
    Unreachable(String),
}

impl std::fmt::Display for CallError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CallError::Conflict(m) => write!(f, "conflict: {m}"),
            CallError::Rejected { status, message } => write!(f, "refused ({status}): {message}"),
            CallError::Unreachable(m) => write!(f, "the coordinator is unreachable: {m}"),
        }
    }
}

impl std::error::Error for CallError {}

/// First and largest pause between retries.
const BACKOFF_FIRST: Duration = Duration::from_millis(250);
const BACKOFF_MAX: Duration = Duration::from_secs(10);

pub struct Client {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
    death_timeout: Duration,
    last_contact: Mutex<Instant>,
    rng: Mutex<u64>,
}

impl Client {
    pub fn new(
        base: &str,
        token: Option<String>,
        death_timeout: Duration,
    ) -> anyhow::Result<Client> {
        let base = base.trim_end_matches('/').to_string();
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            anyhow::bail!("--coordinator must be an http:// URL, got '{base}'");
        }
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(120))
            .build()?;
        Ok(Client {
            http,
            base,
            token: token.filter(|t| !t.trim().is_empty()),
            death_timeout,
            last_contact: Mutex::new(Instant::now()),
            rng: Mutex::new(seed()),
        })
    }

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

    /// A uniform number in [0, 1) (xorshift64*: jitter only).
    pub fn random(&self) -> f64 {
        let mut s = self.rng.lock().expect("rng lock");
        *s ^= *s >> 12;
        *s ^= *s << 25;
        *s ^= *s >> 27;
        (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// `d` scaled by a random factor in [0.5, 1.5).
    pub fn jitter(&self, d: Duration) -> Duration {
        d.mul_f64(0.5 + self.random())
    }

    /// POST `body` as JSON to `path`; retry on no answer, 5xx, 408 and 429 until the
    /// death timeout has passed without contact.
    pub async fn post<T: Serialize, R: DeserializeOwned>(
        &self,
        path: &str,
        body: &T,
    ) -> Result<R, CallError> {
        let url = format!("{}{path}", self.base);
        let bytes = serde_json::to_vec(body).map_err(|e| CallError::Rejected {
            status: 0,
            message: format!("encoding the request: {e}"),
        })?;
        let mut retries = 0u32;
        loop {
            let mut request = self
                .http
                .post(&url)
                .header(reqwest::header::CONTENT_TYPE, "application/json")
                .body(bytes.clone());
            if let Some(t) = &self.token {
                request = request.bearer_auth(t);
            }
            let failure = match request.send().await {
                Ok(response) => {
                    let status = response.status();
                    let text = response.bytes().await;
                    self.touch();
                    match (status.as_u16(), text) {
                        (200..=299, Ok(b)) => {
                            return serde_json::from_slice(&b).map_err(|e| CallError::Rejected {
                                status: status.as_u16(),
                                message: format!("unreadable answer: {e}"),
                            });
                        }
                        (409, Ok(b)) => {
                            return Err(CallError::Conflict(
                                String::from_utf8_lossy(&b).into_owned(),
                            ));
                        }
                        (408 | 429 | 500..=599, Ok(b)) => {
                            format!("{status}: {}", String::from_utf8_lossy(&b))
                        }
                        (code @ 400..=499, Ok(b)) => {
                            return Err(CallError::Rejected {
                                status: code,
                                message: String::from_utf8_lossy(&b).into_owned(),
                            });
                        }
                        (_, Ok(_)) => format!("unexpected status {status}"),
                        (_, Err(e)) => format!("reading the answer: {e}"),
                    }
                }
                Err(e) => format!("{e}"),
            };
            let since = self.since_contact();
            if since >= self.death_timeout {
                return Err(CallError::Unreachable(format!(
                    "no contact for {:.0} s (last error: {failure})",
                    since.as_secs_f64()
                )));
            }
            let pause = BACKOFF_FIRST
                .saturating_mul(1u32 << retries.min(16))
                .min(BACKOFF_MAX);
            let pause = self
                .jitter(pause)
                .min(self.death_timeout - since + Duration::from_millis(50));
            if retries == 0 || retries.is_multiple_of(5) {
                tracing::warn!(url = %url, error = %failure, retry_in_ms = pause.as_millis() as u64, "coordinator call failed; retrying");
            }
            retries += 1;
            tokio::time::sleep(pause).await;
        }
    }

    pub async fn claim(&self, req: &ClaimRequest) -> Result<ClaimResponse, CallError> {
        self.post("/v1/work/claim", req).await
    }

    pub async fn heartbeat(
        &self,
        batch_id: i64,
        req: &LeaseRequest,
    ) -> Result<HeartbeatResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/heartbeat"), req)
            .await
    }

    pub async fn upload(
        &self,
        batch_id: i64,
        req: &UploadRequest,
    ) -> Result<UploadResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/result"), req)
            .await
    }

    pub async fn release(
        &self,
        batch_id: i64,
        req: &LeaseRequest,
    ) -> Result<ReleaseResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/release"), req)
            .await
    }

    pub async fn fail(
        &self,
        batch_id: i64,
        req: &FailRequest,
    ) -> Result<ReleaseResponse, CallError> {
        self.post(&format!("/v1/work/batches/{batch_id}/fail"), req)
            .await
    }
}

/// A seed for the jitter that differs between processes started together.
fn seed() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.finish() | 1
}
