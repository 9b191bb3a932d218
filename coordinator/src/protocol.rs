//! The worker protocol: the JSON that the coordinator and its workers exchange under
//! `/v1/work/…`. This file is the one definition of those messages; the worker
//! compiles the same file (`worker/src/client.rs` includes it by path), so the two
//! sides cannot drift. It depends on serde and `shared` only.
//!
//! ```text
//! POST /v1/work/claim                  ClaimRequest     → 200 ClaimResponse (batch or none)
//! POST /v1/work/batches/{id}/heartbeat LeaseRequest     → 200 HeartbeatResponse | 409 stale attempt
//! POST /v1/work/batches/{id}/result    UploadRequest    → 200 UploadResponse    | 409 stale attempt
//! POST /v1/work/batches/{id}/release   LeaseRequest     → 200 ReleaseResponse   (hand back, unstarted)
//! POST /v1/work/batches/{id}/fail      FailRequest      → 200 ReleaseResponse   (simulation error)
//! ```
//!
//! Every write after a claim carries `(batch id, attempt)`: the attempt is the fencing
//! token. A batch whose lease expired and was claimed again has a higher attempt, and
//! the old holder's writes are answered 409 and change nothing.

use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use shared::identify::procedure::{RealizationOutput, Task};
use shared::model::realization::Record;

/// Bumped when a message changes incompatibly; sent with every claim.
pub const PROTOCOL_VERSION: u32 = 1;

/// `POST /v1/work/claim`: "give me a batch".
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClaimRequest {
    pub worker_id: String,
    pub host: String,
    /// The worker's build (crate versions); recorded with the worker.
    pub build: String,
    /// Realizations the worker runs at once.
    pub threads: usize,
    pub protocol: u32,
    /// Jobs whose spec the worker already holds: the reply omits their spec.
    #[serde(default)]
    pub known_jobs: Vec<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClaimResponse {
    /// None: nothing to do right now.
    pub batch: Option<Batch>,
    /// When there is no batch: how long to wait before asking again.
    pub retry_after_ms: u64,
    /// Jobs still queued, running or analyzing. 0 with no batch: no work is left at all
    /// (`worker --exit-when-idle` exits then).
    pub active_jobs: u64,
}

/// A leased batch of tasks of one job.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Batch {
    pub batch_id: i64,
    /// The fencing token: send it back with every heartbeat, upload, release.
    pub attempt: i64,
    pub job_id: String,
    /// The job spec (JSON of `shared::job::JobSpec`), unless the claim listed the job as known.
    pub spec: Option<Box<RawValue>>,
    /// The tasks, in the order the upload should list them (any order is accepted).
    pub tasks: Vec<Task>,
    /// Unix ms at which the lease ends unless extended by a heartbeat.
    pub lease_expires_at_ms: i64,
    /// How often to heartbeat.
    pub heartbeat_ms: u64,
}

/// Heartbeat and release: who holds which attempt.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LeaseRequest {
    pub worker_id: String,
    pub attempt: i64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Keep going; the lease now ends at `lease_expires_at_ms`.
    Continue,
    /// Abandon the batch: its job was cancelled or failed, or the batch is no longer needed.
    Stop,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeartbeatResponse {
    pub action: Action,
    pub lease_expires_at_ms: i64,
}

/// The outputs of every task of a batch.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct UploadRequest {
    pub worker_id: String,
    pub attempt: i64,
    pub outputs: Vec<TaskOutput>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskOutput {
    pub task: Task,
    pub output: RealizationOutput,
    /// The full record of the deterministic task (the figures need it); None otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<Record>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct UploadResponse {
    /// Realizations newly stored.
    pub stored: usize,
    /// Realizations that were already stored (verified equal).
    pub duplicates: usize,
    /// This exact upload had already been accepted (a retried request).
    pub already_accepted: bool,
}

/// A task that could not be simulated: the batch is offered again, and after
/// `MAX_FAILURES` failures the job fails with this error.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FailRequest {
    pub worker_id: String,
    pub attempt: i64,
    pub task: Option<Task>,
    pub error: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReleaseResponse {
    /// Whether the batch went back to the queue (false: it was no longer held by this attempt).
    pub released: bool,
}

/// Failures of one batch after which its job fails (poison work).
pub const MAX_FAILURES: i64 = 3;
