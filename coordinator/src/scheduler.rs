//! Scheduling: a job spec becomes batches, uploads advance the Monte Carlo of each δ
//! under the prefix convergence rule (docs/method.md §2), and a job whose every δ
//! has converged goes to the analysis.
//!
//! The policy lives here; the SQL lives in [`crate::store`]. Which realizations a δ
//! needs is decided by `shared::identify::procedure::plan` on the contiguous prefix
//! of stored realizations only (failed and rejected ones included, in index order), so
//! n_s — and with it the result — does not depend on how many workers ran, how fast, or
//! in which order their batches arrived.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasher, Hasher};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use shared::identify::procedure::{Drawn, FIGURE_DECIMATION, Plan, Task, max_drawn, plan};
use shared::job::{JobError, JobSpec, PreparedJob};

use crate::protocol::{MAX_FAILURES, TaskOutput};
use crate::store::work::sample_batches;
use crate::store::{
    self, BatchRow, EncodedOutput, FailOutcome, JobRow, NewBatch, NewJob, Store, StoreError,
    UploadOutcome,
};

/// Why a submitted job was refused.
#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    /// The body is not a job spec (syntax, unknown field, wrong type): 400.
    #[error("{0}")]
    Parse(JobError),
    /// The spec is well-formed but not valid: 422.
    #[error("{0}")]
    Invalid(JobError),
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// What became of a batch whose upload was refused as invalid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Refused {
    /// Back in the queue at once (this attempt counted as one failure of the batch).
    OfferedAgain { failures: i64 },
    /// That was the batch's last allowed failure: its job is `failed`.
    JobFailed,
    /// The uploading attempt does not hold the batch (done, cancelled or re-leased):
    /// nothing changed.
    NotHeld,
}

impl Refused {
    pub fn as_str(&self) -> &'static str {
        match self {
            Refused::OfferedAgain { .. } => "offered_again",
            Refused::JobFailed => "job_failed",
            Refused::NotHeld => "not_held",
        }
    }
}

/// Why an upload was refused before it reached the store.
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    #[error("no batch {0}")]
    NotFound(i64),
    /// `mismatches`: the batch is done, and this late upload was compared with the stored
    /// copies (a non-zero count is recorded as a mismatch of its worker).
    #[error("batch {batch}: attempt {attempt} is not the current attempt")]
    Stale {
        batch: i64,
        attempt: i64,
        mismatches: usize,
    },
    #[error("batch {0} is no longer needed (its job was cancelled or failed, or it converged)")]
    Gone(i64),
    /// The outputs do not fit the batch (`field` names the part of the body at fault).
    #[error("batch {batch}: {message}")]
    Invalid {
        batch: i64,
        field: String,
        message: String,
        then: Refused,
    },
    /// A repeat of an accepted upload whose bytes differ from the stored copies (kept).
    #[error(
        "batch {batch}: {mismatches} of the re-uploaded realizations differ from the stored copies \
         (the stored copies are kept)"
    )]
    Mismatch { batch: i64, mismatches: usize },
    #[error("the job of batch {batch} cannot be prepared: {message}")]
    Job { batch: i64, message: String },
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The result of a stored upload.
#[derive(Clone, Debug)]
pub struct UploadReport {
    pub stored: usize,
    pub duplicates: usize,
    pub mismatches: usize,
    pub already_accepted: bool,
    /// Time spent in the store's write transaction.
    pub write_time: Duration,
}

pub struct Scheduler {
    store: Store,
    /// Prepared jobs by row id (building the model takes a moment; every upload needs it).
    prepared: Mutex<HashMap<i64, Arc<PreparedJob>>>,
    /// Job ids ready for analysis.
    analysis: tokio::sync::mpsc::UnboundedSender<i64>,
    /// Extra batches enqueued beyond what the rule needs now (0: none).
    lookahead_batches: usize,
    pub lease: Duration,
}

/// A fresh public job id: milliseconds since the epoch and 32 random bits, in hex.
fn new_uid() -> String {
    let random = std::collections::hash_map::RandomState::new()
        .build_hasher()
        .finish();
    format!("{:011x}{:08x}", store::now_ms(), random as u32)
}

impl Scheduler {
    pub fn new(
        store: Store,
        analysis: tokio::sync::mpsc::UnboundedSender<i64>,
        lease: Duration,
        lookahead_batches: usize,
    ) -> Scheduler {
        Scheduler {
            store,
            prepared: Mutex::new(HashMap::new()),
            analysis,
            lookahead_batches,
            lease,
        }
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Validate and store a job with its first batches: the fixed tasks, then for every δ
    /// the realizations the convergence rule needs before it can decide anything.
    pub async fn submit(&self, body: &str) -> Result<JobRow, SubmitError> {
        let body = body.to_string();
        // Parsing a long series and building the model are CPU work: off the async threads.
        let job = tokio::task::spawn_blocking(move || {
            let spec = JobSpec::from_json(&body).map_err(SubmitError::Parse)?;
            spec.prepare().map_err(SubmitError::Invalid)
        })
        .await
        .map_err(|e| StoreError::Corrupt(format!("preparing a job: {e}")))??;
        let spec_json = serde_json::to_string(&job.spec).map_err(|e| {
            SubmitError::Invalid(JobError {
                field: "body".into(),
                message: e.to_string(),
            })
        })?;
        let mut batches: Vec<NewBatch> = job
            .fixed_tasks()
            .into_iter()
            .map(|t| {
                let (kind, delta_index, first) = store::codec::task_key(t);
                NewBatch {
                    kind,
                    delta_index,
                    first,
                    count: 1,
                }
            })
            .collect();
        let mut planned = Vec::with_capacity(job.deltas.len());
        for d in 0..job.deltas.len() {
            let up_to = self.plan_up_to(&job, &[]).unwrap_or(0);
            batches.extend(sample_batches(d, 0, up_to, job.rule.batch_size));
            planned.push(up_to);
        }
        let row = self
            .store
            .create_job(&NewJob {
                uid: new_uid(),
                name: job.spec.name.clone(),
                spec_json,
                deltas: job.deltas.iter().map(|d| d.value()).collect(),
                planned,
                batches,
            })
            .await?;
        self.prepared
            .lock()
            .expect("cache lock")
            .insert(row.id, Arc::new(job));
        Ok(row)
    }

    /// How far realizations should be enqueued for a δ with this prefix (None: nothing
    /// more to draw, converged or exhausted).
    fn plan_up_to(&self, job: &PreparedJob, drawn: &[Drawn]) -> Option<usize> {
        match self.plan_ahead(job, drawn) {
            Plan::NeedMore { up_to } => Some(up_to),
            Plan::Converged { .. } | Plan::Exhausted { .. } => None,
        }
    }

    /// The prefix rule with this scheduler's lookahead: `lookahead_batches` batches beyond
    /// what the rule needs now, never past the index cap [`max_drawn`].
    fn plan_ahead(&self, job: &PreparedJob, drawn: &[Drawn]) -> Plan {
        match plan(job, drawn) {
            Plan::NeedMore { up_to } => Plan::NeedMore {
                up_to: (up_to + self.lookahead_batches * job.rule.batch_size).min(max_drawn(job)),
            },
            other => other,
        }
    }

    /// The prepared job of a row id, from the cache or from the stored spec.
    pub async fn prepared(&self, job_id: i64) -> Result<Arc<PreparedJob>, UploadError> {
        if let Some(job) = self.prepared.lock().expect("cache lock").get(&job_id) {
            return Ok(job.clone());
        }
        let Some((_, spec)) = self.store.job_spec(job_id).await? else {
            return Err(StoreError::Corrupt(format!("job {job_id} vanished")).into());
        };
        let job = tokio::task::spawn_blocking(move || {
            JobSpec::from_json(&spec).and_then(|s| s.prepare())
        })
        .await
        .map_err(|e| StoreError::Corrupt(format!("preparing job {job_id}: {e}")))?
        .map_err(|e| UploadError::Job {
            batch: -1,
            message: e.to_string(),
        })?;
        let job = Arc::new(job);
        self.prepared
            .lock()
            .expect("cache lock")
            .insert(job_id, job.clone());
        Ok(job)
    }

    /// Drop a finished job from the cache.
    pub fn forget(&self, job_id: i64) {
        self.prepared.lock().expect("cache lock").remove(&job_id);
    }

    /// Check, store and account for the outputs of `(batch, attempt)`.
    ///
    /// - a stale attempt changes nothing (409); if the batch is done its outputs are
    ///   still compared with the stored copies, so a late duplicate is verified;
    /// - outputs that do not fit the batch are refused and count as a failed attempt: the
    ///   batch is offered again at once (or the job fails, see [`Scheduler::fail`]);
    /// - a repeat of an accepted upload is compared with what it stored: identical, it is
    ///   acknowledged again; different, it is a mismatch (the stored copy is kept).
    pub async fn upload(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        outputs: &[TaskOutput],
    ) -> Result<UploadReport, UploadError> {
        // Cheap checks first, outside the writer: a cancelled batch costs no decoding.
        let batch = self
            .store
            .batch(batch_id)
            .await?
            .ok_or(UploadError::NotFound(batch_id))?;
        let held = batch.attempt == attempt;
        if held && batch.state == "cancelled" {
            return Err(UploadError::Gone(batch_id));
        }
        if !held && batch.state != "done" {
            return Err(UploadError::Stale {
                batch: batch_id,
                attempt,
                mismatches: 0,
            });
        }
        let job = self.prepared(batch.job_id).await.map_err(|e| match e {
            UploadError::Job { message, .. } => UploadError::Job {
                batch: batch_id,
                message,
            },
            e => e,
        })?;
        if let Err((field, message)) = validate_outputs(&job, &batch, outputs) {
            let then = if held {
                self.refuse(&batch, attempt, worker_id, &message).await?
            } else {
                Refused::NotHeld
            };
            return Err(UploadError::Invalid {
                batch: batch_id,
                field,
                message,
                then,
            });
        }
        let encoded: Vec<EncodedOutput> = outputs
            .iter()
            .map(|o| store::codec::encode(o.task, &o.output, o.record.as_ref()))
            .collect::<Result<_, _>>()?;
        if batch.state == "done" {
            // A late duplicate (stale) or a repeat (held) of a done batch: verify it
            // against the stored copies, store nothing.
            return self
                .verify_repeat(&batch, attempt, worker_id, &encoded)
                .await;
        }
        let decide_job = job.clone();
        let decide = move |_d: usize, drawn: &[Drawn]| self.plan_ahead(&decide_job, drawn);
        let write_started = std::time::Instant::now();
        let outcome = self
            .store
            .upload(
                batch_id,
                attempt,
                worker_id,
                &encoded,
                &decide,
                job.rule.batch_size,
            )
            .await?;
        match outcome {
            UploadOutcome::Stored {
                job_id,
                stored,
                duplicates,
                mismatches,
                analysis_ready,
                job_failed,
            } => {
                self.log_mismatches(batch_id, attempt, worker_id, mismatches);
                if let Some(error) = job_failed {
                    tracing::error!(job = job_id, batch = batch_id, error = %error, "job failed");
                    self.forget(job_id);
                }
                if analysis_ready {
                    tracing::info!(job = job_id, "every δ has converged; analysing");
                    self.start_analysis(job_id);
                }
                Ok(UploadReport {
                    stored,
                    duplicates,
                    mismatches,
                    already_accepted: false,
                    write_time: write_started.elapsed(),
                })
            }
            UploadOutcome::AlreadyAccepted => {
                self.verify_repeat(&batch, attempt, worker_id, &encoded)
                    .await
            }
            UploadOutcome::Stale => Err(UploadError::Stale {
                batch: batch_id,
                attempt,
                mismatches: 0,
            }),
            UploadOutcome::Gone => Err(UploadError::Gone(batch_id)),
            UploadOutcome::NotFound => Err(UploadError::NotFound(batch_id)),
        }
    }

    /// The batch is done: compare an upload of it with the stored copies.
    async fn verify_repeat(
        &self,
        batch: &BatchRow,
        attempt: i64,
        worker_id: &str,
        encoded: &[EncodedOutput],
    ) -> Result<UploadReport, UploadError> {
        let mismatches = self.store.compare_stored(batch.job_id, encoded).await?;
        self.log_mismatches(batch.id, attempt, worker_id, mismatches);
        if batch.attempt != attempt {
            Err(UploadError::Stale {
                batch: batch.id,
                attempt,
                mismatches,
            })
        } else if mismatches > 0 {
            Err(UploadError::Mismatch {
                batch: batch.id,
                mismatches,
            })
        } else {
            Ok(UploadReport {
                stored: 0,
                duplicates: encoded.len(),
                mismatches: 0,
                already_accepted: true,
                write_time: Duration::ZERO,
            })
        }
    }

    fn log_mismatches(&self, batch_id: i64, attempt: i64, worker_id: &str, mismatches: usize) {
        if mismatches > 0 {
            tracing::error!(
                batch = batch_id,
                attempt,
                worker = worker_id,
                mismatches,
                "an upload differs from the stored copy of the same realizations (kept the stored copy): \
                 workers of different builds, or a faulty worker?"
            );
        }
    }

    /// An attempt of a batch failed (`fail` from its worker, or its upload refused):
    /// offer the batch again, or fail the job after [`MAX_FAILURES`] failures.
    pub async fn fail(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        error: &str,
    ) -> Result<FailOutcome, StoreError> {
        let outcome = self
            .store
            .fail_batch(batch_id, attempt, worker_id, error, MAX_FAILURES)
            .await?;
        match &outcome {
            FailOutcome::Requeued { failures } => tracing::warn!(
                batch = batch_id,
                attempt,
                worker = worker_id,
                failures,
                error,
                "a batch attempt failed; the batch is offered again"
            ),
            FailOutcome::JobFailed { job_id, error } => {
                tracing::error!(job = job_id, batch = batch_id, error = %error, "job failed");
                self.forget(*job_id);
            }
            FailOutcome::Stale | FailOutcome::NotFound => {}
        }
        Ok(outcome)
    }

    /// A refused upload of the attempt holding `batch` is a failure of that attempt.
    async fn refuse(
        &self,
        batch: &BatchRow,
        attempt: i64,
        worker_id: &str,
        message: &str,
    ) -> Result<Refused, StoreError> {
        Ok(
            match self
                .fail(
                    batch.id,
                    attempt,
                    worker_id,
                    &format!("upload refused: {message}"),
                )
                .await?
            {
                FailOutcome::Requeued { failures } => Refused::OfferedAgain { failures },
                FailOutcome::JobFailed { .. } => Refused::JobFailed,
                FailOutcome::Stale | FailOutcome::NotFound => Refused::NotHeld,
            },
        )
    }

    /// An upload body that does not parse but names its attempt: refused like invalid
    /// outputs (the batch is offered again at once).
    pub async fn refuse_unreadable(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        message: &str,
    ) -> Result<Refused, StoreError> {
        match self.store.batch(batch_id).await? {
            Some(batch) if batch.attempt == attempt => {
                self.refuse(&batch, attempt, worker_id, message).await
            }
            _ => Ok(Refused::NotHeld),
        }
    }

    /// Queue a job for analysis.
    pub fn start_analysis(&self, job_id: i64) {
        // The receiver lives as long as the service; a send error means it is shutting down
        // and the job, still `analyzing`, is analysed again at the next start.
        let _ = self.analysis.send(job_id);
    }
}

/// Longest failure text of an uploaded output (the library's are a line).
const MAX_FAILURE_BYTES: usize = 4096;

/// The outputs must be exactly the batch's tasks, each with the sizes of the job (none
/// for a failed sample) and finite values. Err: (the field at fault, e.g.
/// `outputs[2].output.spectrum`, message).
fn validate_outputs(
    job: &PreparedJob,
    batch: &BatchRow,
    outputs: &[TaskOutput],
) -> Result<(), (String, String)> {
    let expected =
        store::codec::batch_tasks(&batch.kind, batch.delta_index, batch.first, batch.count)
            .map_err(|e| ("outputs".to_string(), e.to_string()))?;
    if outputs.len() != expected.len() {
        return Err((
            "outputs".into(),
            format!(
                "{} outputs for a batch of {} tasks",
                outputs.len(),
                expected.len()
            ),
        ));
    }
    let expected: HashSet<Task> = expected.into_iter().collect();
    let mut seen = HashSet::new();
    let n_freq = job.plan.frequencies().len();
    let n_omega = job.window.n_t.div_ceil(FIGURE_DECIMATION);
    for (k, o) in outputs.iter().enumerate() {
        let at = |field: &str| format!("outputs[{k}]{field}");
        if !expected.contains(&o.task) {
            return Err((
                at(".task"),
                format!("task {:?} is not in this batch", o.task),
            ));
        }
        if !seen.insert(o.task) {
            return Err((at(".task"), format!("task {:?} is listed twice", o.task)));
        }
        let out = &o.output;
        if let Some(failure) = &out.failure {
            // A sample the solver could not finish: stored (and skipped by the prefix
            // rule) with empty blobs. The fixed tasks cannot do without their output: their
            // failure is a `fail` of the batch.
            if !matches!(o.task, Task::Sample { .. }) {
                return Err((
                    at(".output.failure"),
                    format!(
                        "{:?}: only a sample can be uploaded as failed (report it with /fail)",
                        o.task
                    ),
                ));
            }
            if failure.len() > MAX_FAILURE_BYTES {
                return Err((
                    at(".output.failure"),
                    format!(
                        "{:?}: a failure text of {} bytes (at most {MAX_FAILURE_BYTES})",
                        o.task,
                        failure.len()
                    ),
                ));
            }
            for (field, len) in [
                ("spectrum", out.spectrum.len()),
                ("omega_decimated", out.omega_decimated.len()),
            ] {
                if len != 0 {
                    return Err((
                        at(&format!(".output.{field}")),
                        format!(
                            "{:?}: a failed realization has {len} {field} values, not 0",
                            o.task
                        ),
                    ));
                }
            }
        } else if out.spectrum.len() != n_freq {
            return Err((
                at(".output.spectrum"),
                format!(
                    "{:?}: {} spectrum values, the job has n_freq = {n_freq}",
                    o.task,
                    out.spectrum.len()
                ),
            ));
        }
        if out.failure.is_none() && out.omega_decimated.len() != n_omega {
            return Err((
                at(".output.omega_decimated"),
                format!(
                    "{:?}: {} decimated ω_bit values, the job's window gives {n_omega}",
                    o.task,
                    out.omega_decimated.len()
                ),
            ));
        }
        let non_finite = [
            ("conv", out.conv.is_finite()),
            (
                "g",
                out.g.g11.is_finite() && out.g.g12.is_finite() && out.g.g22.is_finite(),
            ),
            ("spectrum", out.spectrum.all_finite()),
            ("omega_decimated", out.omega_decimated.all_finite()),
            (
                "refined_dt",
                out.refined_dt.is_none_or(|dt| dt.is_finite() && dt > 0.0),
            ),
        ]
        .into_iter()
        .find(|(_, finite)| !finite);
        if let Some((field, _)) = non_finite {
            return Err((
                at(&format!(".output.{field}")),
                if field == "refined_dt" {
                    format!("{:?}: refined_dt must be a finite step > 0", o.task)
                } else {
                    format!("{:?}: non-finite values in {field}", o.task)
                },
            ));
        }
        match (o.task, &o.record) {
            (Task::Deterministic, None) => {
                return Err((
                    at(".record"),
                    "the deterministic task needs its record".into(),
                ));
            }
            (Task::Deterministic, Some(r)) if r.omega_bit.len() != job.window.n_t => {
                return Err((
                    at(".record.omega_bit"),
                    format!(
                        "the deterministic record has {} samples, the window has {}",
                        r.omega_bit.len(),
                        job.window.n_t
                    ),
                ));
            }
            _ => {}
        }
    }
    Ok(())
}
