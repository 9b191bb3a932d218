//! The worker protocol: the JSON that the coordinator and its workers exchange under
//! `/v1/work/…`. This file is the one definition of those messages, used by both
//! sides, so they cannot drift.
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

use crate::job::schema;
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use crate::codec;
use crate::job::{RealizationOutput, Task};
use crate::model::newmark::SolverStats;
use crate::model::realization::Record;
use crate::random::GMatrix;
use crate::stats::channels::Channels;

/// Bumped when a message changes incompatibly; sent with every claim.
pub const PROTOCOL_VERSION: u32 = 3;

/// The longest duration a timing flag accepts (`--lease-seconds`,
/// `--request-timeout-seconds`, `--worker-death-timeout-seconds`, the worker's
/// `--death-timeout`): 30 days. Longer ones mean "never" in practice, and a deadline far
/// beyond it would overflow the clock arithmetic of a lease (`Instant + Duration`, and
/// the millisecond timestamps of the database).
pub const MAX_SECONDS: f64 = 30.0 * 24.0 * 3600.0;

/// The shortest: one millisecond, the resolution of the stored lease deadlines.
pub const MIN_SECONDS: f64 = 1e-3;

/// A timing flag's value as a [`std::time::Duration`], checked: a finite number of
/// seconds in [`MIN_SECONDS`, `MAX_SECONDS`]. The error says what was wrong with the
/// value; the caller names the flag.
pub fn checked_seconds(seconds: f64) -> Result<std::time::Duration, String> {
    if !(seconds.is_finite() && (MIN_SECONDS..=MAX_SECONDS).contains(&seconds)) {
        return Err(format!(
            "expected a number of seconds from {MIN_SECONDS} to {MAX_SECONDS} (30 days), got {seconds:?}"
        ));
    }
    Ok(std::time::Duration::from_secs_f64(seconds))
}

/// The kind of a [`Task`], named as serde names the variants of `Task` on the wire
/// (`rename_all = "snake_case"`): `"deterministic"`, `"experiment"`, `"sample"`. The
/// coordinator stores these names in the `kind` column of its batches and
/// realizations, so they never change.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// [`Task::Deterministic`].
    Deterministic,
    /// [`Task::Experiment`].
    Experiment,
    /// [`Task::Sample`].
    Sample,
}

impl TaskKind {
    /// Every kind, in the order of the variants.
    pub const ALL: [TaskKind; 3] = [
        TaskKind::Deterministic,
        TaskKind::Experiment,
        TaskKind::Sample,
    ];

    /// The kind of `task`.
    pub fn of(task: Task) -> TaskKind {
        match task {
            Task::Deterministic => TaskKind::Deterministic,
            Task::Experiment { .. } => TaskKind::Experiment,
            Task::Sample { .. } => TaskKind::Sample,
        }
    }

    /// The serde name (a test checks this table against serde, for `TaskKind` and for
    /// the variants of `Task`).
    pub const fn as_str(self) -> &'static str {
        match self {
            TaskKind::Deterministic => "deterministic",
            TaskKind::Experiment => "experiment",
            TaskKind::Sample => "sample",
        }
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is not a [`TaskKind`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown task kind '{0}'")]
pub struct UnknownTaskKind(pub String);

impl std::str::FromStr for TaskKind {
    type Err = UnknownTaskKind;
    fn from_str(s: &str) -> Result<TaskKind, UnknownTaskKind> {
        TaskKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownTaskKind(s.to_string()))
    }
}

/// `POST /v1/work/claim`: "give me a batch".
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ClaimRequest {
    /// The worker's id (`--worker-id`, or host, process id and a random suffix).
    pub worker_id: String,
    /// The worker's host name.
    pub host: String,
    /// The worker's build (commit and crate versions); recorded with the worker.
    pub build: String,
    /// The worker's numerics fingerprint ([`crate::numerics`]): a claim whose fingerprint
    /// the coordinator does not admit is refused (409, reason `numerics`).
    pub numerics: String,
    /// Realizations the worker runs at once.
    pub threads: usize,
    /// The worker's [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// Jobs whose spec the worker already holds: the reply omits their spec.
    #[serde(default)]
    pub known_jobs: Vec<String>,
}

/// The answer to a claim: a batch, or when to ask again.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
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
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Batch {
    /// The batch's id, in the paths of the writes that follow.
    pub batch_id: i64,
    /// The fencing token: send it back with every heartbeat, upload, release.
    pub attempt: i64,
    /// The job the tasks belong to, as a worker caches its spec: its public id, followed
    /// by `~rN` once the job has grown N times (a new spec, docs/api.md "Jobs that
    /// grow").
    pub job_id: String,
    /// The job spec (JSON of `shared::job::JobSpec`), unless the claim listed the job as known.
    #[schemars(with = "Option<crate::job::JobSpec>")]
    pub spec: Option<Box<RawValue>>,
    /// The tasks, in the order the upload should list them (any order is accepted).
    pub tasks: Vec<Task>,
    /// Unix ms at which the lease ends unless extended by a heartbeat.
    pub lease_expires_at_ms: i64,
    /// How often to heartbeat.
    pub heartbeat_ms: u64,
}

/// Heartbeat and release: who holds which attempt.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LeaseRequest {
    /// The worker's id, as in its claim.
    pub worker_id: String,
    /// The attempt of the claim ([`Batch::attempt`]).
    pub attempt: i64,
}

/// What a heartbeat tells the worker to do with its batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Keep going; the lease now ends at `lease_expires_at_ms`.
    Continue,
    /// Abandon the batch: its job was cancelled or failed, or the batch is no longer needed.
    Stop,
}

/// The answer to a heartbeat.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct HeartbeatResponse {
    /// Go on or stop.
    pub action: Action,
    /// Unix ms at which the extended lease ends (0 with [`Action::Stop`]).
    pub lease_expires_at_ms: i64,
}

/// The outputs of every task of a batch.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct UploadRequest {
    /// The worker's id, as in its claim.
    pub worker_id: String,
    /// The attempt of the claim ([`Batch::attempt`]).
    pub attempt: i64,
    /// One output per task of the batch.
    pub outputs: Vec<TaskOutput>,
}

/// One task's output in an upload.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TaskOutput {
    /// The task.
    pub task: Task,
    /// What its simulation gave.
    pub output: WireOutput,
    /// The full record of the deterministic task (the figures need it); None otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<schema::ResultPart<schema::RecordPart>>")]
    pub record: Option<Record>,
}

/// The answer to an upload.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct UploadResponse {
    /// Realizations newly stored.
    pub stored: usize,
    /// Realizations that were already stored (verified equal).
    pub duplicates: usize,
    /// This exact upload had already been accepted (a retried request).
    pub already_accepted: bool,
}

/// A [`RealizationOutput`] on the wire. The long vectors travel as base64 of their
/// little-endian f64 bytes — the very bytes the coordinator stores — which is exact by
/// construction and costs the coordinator no float parsing; the scalars are JSON numbers
/// (exact with serde_json's `float_roundtrip`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct WireOutput {
    /// [`RealizationOutput::conv`].
    pub conv: f64,
    /// [`RealizationOutput::g`].
    pub g: GMatrix,
    /// [`RealizationOutput::stats`].
    pub stats: SolverStats,
    /// [`RealizationOutput::spectrum`], as bytes.
    #[schemars(with = "schema::Base64F64s")]
    pub spectrum: F64s,
    /// [`RealizationOutput::omega_decimated`], as bytes.
    #[schemars(with = "schema::Base64F64s")]
    pub omega_decimated: F64s,
    /// The step of a re-run at a finer Δt (None: the model's Δt).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refined_dt: Option<f64>,
    /// ω_bit ≤ 0 in the window.
    #[serde(default)]
    pub stick: bool,
    /// The solver could not finish the history at any step; spectrum and ω_bit are empty.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
    /// The window moments of ROP, TOB and WOB ([`Channels::to_values`]); empty for a
    /// failed realization (and from a worker that predates them).
    #[serde(default)]
    #[schemars(with = "schema::Base64F64s")]
    pub channels: F64s,
}

impl WireOutput {
    /// The wire form of an output: every value kept bit for bit.
    pub fn from_output(o: &RealizationOutput) -> WireOutput {
        WireOutput {
            conv: o.conv,
            g: o.g,
            stats: o.stats,
            spectrum: F64s::from_values(&o.spectrum),
            omega_decimated: F64s::from_values(&o.omega_decimated),
            refined_dt: o.refined_dt,
            stick: o.stick,
            failure: o.failure.clone(),
            channels: F64s::from_values(&o.channels.map_or(Vec::new(), |c| c.to_values().to_vec())),
        }
    }

    /// Channels of any length other than [`Channels::LEN`] read as none.
    pub fn to_output(&self) -> RealizationOutput {
        RealizationOutput {
            spectrum: self.spectrum.values(),
            conv: self.conv,
            omega_decimated: self.omega_decimated.values(),
            g: self.g,
            stats: self.stats,
            refined_dt: self.refined_dt,
            stick: self.stick,
            failure: self.failure.clone(),
            channels: Channels::from_values(&self.channels.values()),
        }
    }
}

/// f64 values as their little-endian bytes ([`crate::codec`]); serialized as a base64
/// string.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct F64s(Vec<u8>);

impl F64s {
    /// The bytes of `values`.
    pub fn from_values(values: &[f64]) -> F64s {
        F64s(codec::f64s_to_bytes(values))
    }

    /// The number of values.
    pub fn len(&self) -> usize {
        self.0.len() / 8
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The little-endian bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.0
    }

    /// The little-endian bytes, owned.
    pub fn into_bytes(self) -> Vec<u8> {
        self.0
    }

    /// The values.
    pub fn values(&self) -> Vec<f64> {
        codec::values(&self.0).collect()
    }

    /// Whether every value is finite (no NaN, no infinity).
    pub fn all_finite(&self) -> bool {
        codec::all_finite(&self.0)
    }
}

impl Serialize for F64s {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&base64_encode(&self.0))
    }
}

impl<'de> Deserialize<'de> for F64s {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<F64s, D::Error> {
        let text = <std::borrow::Cow<'de, str>>::deserialize(d)?;
        let bytes = base64_decode(&text).map_err(serde::de::Error::custom)?;
        codec::check_whole(&bytes).map_err(serde::de::Error::custom)?;
        Ok(F64s(bytes))
    }
}

/// Standard base64 with padding (RFC 4648 §4), by the `base64` crate.
pub fn base64_encode(bytes: &[u8]) -> String {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// The bytes of standard base64 with padding; the error says what is wrong.
pub fn base64_decode(text: &str) -> Result<Vec<u8>, String> {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD
        .decode(text)
        .map_err(|e| format!("bad base64: {e}"))
}

/// A task that could not be simulated: the batch is offered again, and after
/// `MAX_FAILURES` failures the job fails with this error.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FailRequest {
    /// The worker's id, as in its claim.
    pub worker_id: String,
    /// The attempt of the claim ([`Batch::attempt`]).
    pub attempt: i64,
    /// The task that failed (None: the batch as a whole, e.g. its job does not prepare).
    pub task: Option<Task>,
    /// What went wrong.
    pub error: String,
}

/// The answer to a release or a fail.
#[derive(Clone, Debug, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ReleaseResponse {
    /// Whether the batch went back to the queue (false: it was no longer held by this attempt).
    pub released: bool,
}

/// Failures of one batch after which its job fails (poison work).
pub const MAX_FAILURES: i64 = 3;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::channels::Moments;

    /// Huge, tiny, negative and non-finite values are errors, never a panic of
    /// `Duration::from_secs_f64`; the bounds themselves are accepted.
    #[test]
    fn timing_flags_are_checked_not_panicking() {
        for bad in [
            0.0,
            -1.0,
            1e-4,
            MAX_SECONDS * 1.0001,
            1e20,
            1e300,
            f64::MAX,
            f64::INFINITY,
            f64::NAN,
        ] {
            let err = checked_seconds(bad).unwrap_err();
            assert!(err.contains("30 days"), "{bad}: {err}");
        }
        assert_eq!(checked_seconds(MIN_SECONDS).unwrap().as_millis(), 1);
        assert_eq!(checked_seconds(MAX_SECONDS).unwrap().as_secs(), 2_592_000);
        assert_eq!(checked_seconds(1.5).unwrap().as_millis(), 1500);
        // The longest lease still fits the clock arithmetic that uses it.
        let far = std::time::Instant::now().checked_add(checked_seconds(MAX_SECONDS).unwrap());
        assert!(far.is_some());
    }

    #[test]
    fn base64_round_trips_every_length() {
        for n in 0..20usize {
            let bytes: Vec<u8> = (0..n).map(|i| (i * 37 + 11) as u8).collect();
            let text = base64_encode(&bytes);
            assert_eq!(text.len() % 4, 0);
            assert_eq!(base64_decode(&text).unwrap(), bytes, "length {n}");
        }
        assert_eq!(base64_encode(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64_encode(b"fo"), "Zm8=");
        assert!(base64_decode("Zm8").is_err());
        assert!(base64_decode("Z!8=").is_err());
    }

    #[test]
    fn task_kinds_are_the_serde_names_of_the_tasks() {
        let tasks = [
            Task::Deterministic,
            Task::Experiment { index: 3 },
            Task::Sample {
                delta_index: 1,
                index: 7,
            },
        ];
        for task in tasks {
            let kind = TaskKind::of(task);
            // A unit variant is its name; the others an object with the name as only key.
            let tag = match serde_json::to_value(task).unwrap() {
                serde_json::Value::String(s) => s,
                serde_json::Value::Object(m) => {
                    assert_eq!(m.len(), 1, "{m:?}");
                    m.keys().next().unwrap().clone()
                }
                other => panic!("{other}"),
            };
            assert_eq!(kind.as_str(), tag);
            assert_eq!(serde_json::to_value(kind).unwrap(), kind.as_str());
            assert_eq!(kind.as_str().parse::<TaskKind>().unwrap(), kind);
        }
        assert_eq!(
            TaskKind::ALL.map(TaskKind::as_str),
            ["deterministic", "experiment", "sample"],
            "stored in the coordinator's database: never renamed"
        );
        assert!("realization".parse::<TaskKind>().is_err());
    }

    #[test]
    fn wire_outputs_keep_every_bit() {
        let o = RealizationOutput {
            spectrum: vec![0.1, -0.0, 1e-300, f64::MAX],
            conv: 12345.678901234567,
            omega_decimated: vec![2.5, 0.30000000000000004],
            g: GMatrix {
                g11: 1.0000000000000002,
                g12: -3.3e-17,
                g22: 0.9,
            },
            stats: SolverStats {
                n_steps: 7,
                n_halvings: 1,
                newton_iterations: 30,
                ..SolverStats::default()
            },
            refined_dt: Some(2.5e-4),
            stick: true,
            failure: None,
            channels: Some(Channels {
                rop: Moments {
                    mean: 0.001,
                    sd: 1e-4,
                },
                ..Channels::default()
            }),
        };
        let text = serde_json::to_string(&WireOutput::from_output(&o)).unwrap();
        let back: WireOutput = serde_json::from_str(&text).unwrap();
        let back = back.to_output();
        assert_eq!(
            serde_json::to_string(&back).unwrap(),
            serde_json::to_string(&o).unwrap()
        );
        for (a, b) in o.spectrum.iter().zip(&back.spectrum) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert_eq!(o.g.g12.to_bits(), back.g.g12.to_bits());
    }
}
