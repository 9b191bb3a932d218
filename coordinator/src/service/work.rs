//! The worker protocol's operations (messages in `shared::protocol`): claim, heartbeat,
//! upload, release, fail. Every write after a claim is fenced by `(batch, attempt)`.

use std::time::{Duration, Instant};

use serde_json::value::RawValue;

use shared::protocol::{
    Batch, ClaimRequest, ClaimResponse, FailRequest, LeaseRequest, MAX_FAILURES, PROTOCOL_VERSION,
    UploadRequest,
};

use super::Service;
use crate::scheduler::{PrepareError, validate_outputs};
use crate::store::codec::{self, EncodedOutput};
use crate::store::{
    BatchRow, BatchState, FailOutcome, HeartbeatOutcome, StoreError, UploadOutcome, WorkerInfo,
};

/// How long a worker with nothing to do waits before asking again.
const IDLE_RETRY_MS: u64 = 1000;

/// Why a claim was refused.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    #[error("worker protocol {0} but this coordinator speaks {PROTOCOL_VERSION}")]
    Protocol(u32),
    /// The worker's numerics fingerprint is not one the coordinator admits: its
    /// realizations would not have the bits of this coordinator's results.
    #[error(
        "worker {worker} (build '{build}') computes with numerics fingerprint {worker_numerics}, \
         this coordinator with {coordinator_numerics}{accepted}: its realizations would not have \
         the bits of this coordinator's results, so it gets no work. Run the worker from the \
         coordinator's build, or admit its fingerprint knowingly with `coordinator serve \
         --accept-numerics {worker_numerics}`",
        accepted = accepted.as_ref().map(|a| format!(" (and admits {a})")).unwrap_or_default()
    )]
    Numerics {
        worker: String,
        build: String,
        worker_numerics: String,
        coordinator_numerics: String,
        accepted: Option<String>,
    },
    #[error("the stored spec of job {job} is not JSON: {message}")]
    Spec { job: String, message: String },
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

/// Why an upload was refused.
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

impl UploadError {
    /// Duplicates of this refused upload that differ from the stored copies.
    fn mismatches(&self) -> usize {
        match self {
            UploadError::Stale { mismatches, .. } | UploadError::Mismatch { mismatches, .. } => {
                *mismatches
            }
            _ => 0,
        }
    }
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

/// The worker protocol of a [`Service`].
pub struct Work<'a>(pub(super) &'a Service);

impl Work<'_> {
    /// Lease the next batch to a worker (none: when to ask again, and whether any job is
    /// left at all).
    pub async fn claim(&self, req: &ClaimRequest) -> Result<ClaimResponse, ClaimError> {
        if req.protocol != PROTOCOL_VERSION {
            return Err(ClaimError::Protocol(req.protocol));
        }
        let s = self.0;
        let admitted = s.numerics();
        if !admitted.admits(&req.numerics) {
            tracing::warn!(
                worker = %req.worker_id, build = %req.build, numerics = %req.numerics,
                own = %admitted.own, "claim refused: numerics fingerprint not admitted"
            );
            return Err(ClaimError::Numerics {
                worker: req.worker_id.clone(),
                build: req.build.clone(),
                worker_numerics: req.numerics.clone(),
                coordinator_numerics: admitted.own.clone(),
                accepted: admitted.accepted.clone(),
            });
        }
        s.metrics().saw_worker(&req.worker_id);
        let worker = WorkerInfo {
            id: req.worker_id.clone(),
            host: req.host.clone(),
            build: req.build.clone(),
            numerics: req.numerics.clone(),
            threads: req.threads as i64,
        };
        let lease_ms = s.0.lease.as_millis() as i64;
        let (claimed, expired) = s
            .store()
            .claim(
                &worker,
                &req.known_jobs,
                lease_ms,
                s.max_share_per_owner(),
                admitted.json(),
            )
            .await?;
        if expired > 0 {
            tracing::info!(expired, "leases expired; their batches are offered again");
            s.metrics().lease_expiries.inc_by(expired);
        }
        let Some(c) = claimed else {
            s.metrics().claims_empty.inc();
            return Ok(ClaimResponse {
                batch: None,
                retry_after_ms: IDLE_RETRY_MS,
                active_jobs: s.store().tally().snapshot().active_jobs() as u64,
            });
        };
        let b = &c.batch;
        let tasks = codec::batch_tasks(b.kind, b.delta_index, b.first, b.count)?;
        let spec = c
            .spec
            .map(RawValue::from_string)
            .transpose()
            .map_err(|e| ClaimError::Spec {
                job: c.job_uid.clone(),
                message: e.to_string(),
            })?;
        tracing::debug!(batch = b.id, attempt = b.attempt, worker = %req.worker_id, "batch leased");
        s.metrics().claims_with_batch.inc();
        Ok(ClaimResponse {
            batch: Some(Batch {
                batch_id: b.id,
                attempt: b.attempt,
                job_id: c.job_uid,
                spec,
                tasks,
                lease_expires_at_ms: c.lease_expires_at,
                heartbeat_ms: (lease_ms / 3).max(100) as u64,
            }),
            retry_after_ms: 0,
            active_jobs: 1,
        })
    }

    /// Extend the lease of `(batch, attempt)`, or tell its holder to stop.
    pub async fn heartbeat(
        &self,
        batch_id: i64,
        req: &LeaseRequest,
    ) -> Result<HeartbeatOutcome, StoreError> {
        self.0.metrics().saw_worker(&req.worker_id);
        let lease_ms = self.0.0.lease.as_millis() as i64;
        self.0
            .store()
            .heartbeat(batch_id, req.attempt, &req.worker_id, lease_ms)
            .await
    }

    /// Hand back a batch not (fully) worked on: it is offered again at once.
    pub async fn release(&self, batch_id: i64, req: &LeaseRequest) -> Result<bool, StoreError> {
        self.0.metrics().saw_worker(&req.worker_id);
        let released = self.0.store().release(batch_id, req.attempt).await?;
        if released {
            tracing::info!(batch = batch_id, worker = %req.worker_id, "batch handed back");
        }
        Ok(released)
    }

    /// A task of the batch could not be simulated (`fail` from its worker).
    pub async fn fail(&self, batch_id: i64, req: &FailRequest) -> Result<FailOutcome, StoreError> {
        self.0.metrics().saw_worker(&req.worker_id);
        self.0.metrics().batch_failures.inc();
        let error = match req.task {
            Some(task) => format!("{task:?}: {}", req.error),
            None => req.error.clone(),
        };
        self.fail_attempt(batch_id, req.attempt, &req.worker_id, &error)
            .await
    }

    /// Check, store and account for the outputs of `(batch, attempt)`.
    ///
    /// - a stale attempt changes nothing (409); if the batch is done its outputs are
    ///   still compared with the stored copies, so a late duplicate is verified;
    /// - outputs that do not fit the batch are refused and count as a failed attempt: the
    ///   batch is offered again at once (or the job fails after [`MAX_FAILURES`]);
    /// - a repeat of an accepted upload is compared with what it stored: identical, it is
    ///   acknowledged again; different, it is a mismatch (the stored copy is kept).
    pub async fn upload(
        &self,
        batch_id: i64,
        req: &UploadRequest,
    ) -> Result<UploadReport, UploadError> {
        let m = self.0.metrics();
        m.saw_worker(&req.worker_id);
        let outcome = self.store_upload(batch_id, req).await;
        let mismatches = match &outcome {
            Ok(report) => report.mismatches,
            Err(e) => e.mismatches(),
        };
        if mismatches > 0 {
            m.record_mismatches(&req.worker_id, mismatches as u64);
        }
        match &outcome {
            Ok(report) => {
                m.upload_write_seconds
                    .observe(report.write_time.as_secs_f64());
                m.realizations_stored.inc_by(report.stored as u64);
                m.duplicates.inc_by(report.duplicates as u64);
            }
            Err(UploadError::Store(e)) if e.is_full() => {
                m.writes_refused_full.inc();
            }
            Err(e) => {
                m.uploads_rejected.inc();
                if let UploadError::Invalid {
                    batch,
                    field,
                    message,
                    then,
                } = e
                {
                    m.uploads_invalid.inc();
                    tracing::warn!(batch, attempt = req.attempt, worker = %req.worker_id, field = %field,
                        error = %message, batch_is = then.as_str(), "invalid upload refused");
                }
            }
        }
        outcome
    }

    /// An upload body that does not parse (`message`). If it names its attempt
    /// (`fencing`: attempt, worker), it is refused like invalid outputs: a failed attempt
    /// of the batch, which is offered again at once. None: it named no attempt.
    pub async fn upload_unreadable(
        &self,
        batch_id: i64,
        fencing: Option<(i64, &str)>,
        message: &str,
    ) -> Result<Option<Refused>, StoreError> {
        let m = self.0.metrics();
        m.uploads_rejected.inc();
        let Some((attempt, worker_id)) = fencing else {
            return Ok(None);
        };
        m.saw_worker(worker_id);
        m.uploads_invalid.inc();
        let then = match self.0.store().batch(batch_id).await? {
            Some(batch) if batch.attempt == attempt => {
                self.refuse(&batch, attempt, worker_id, message).await?
            }
            _ => Refused::NotHeld,
        };
        tracing::warn!(batch = batch_id, attempt, worker = %worker_id,
            error = %message, batch_is = then.as_str(), "unreadable upload refused");
        Ok(Some(then))
    }

    /// The checks and the write of [`Work::upload`], without the accounting.
    async fn store_upload(
        &self,
        batch_id: i64,
        req: &UploadRequest,
    ) -> Result<UploadReport, UploadError> {
        let (attempt, worker_id) = (req.attempt, req.worker_id.as_str());
        let s = self.0;
        // Cheap checks first, outside the writer: a cancelled batch costs no decoding.
        let batch = s
            .store()
            .batch(batch_id)
            .await?
            .ok_or(UploadError::NotFound(batch_id))?;
        let held = batch.attempt == attempt;
        if held && batch.state == BatchState::Cancelled {
            return Err(UploadError::Gone(batch_id));
        }
        if !held && batch.state != BatchState::Done {
            return Err(UploadError::Stale {
                batch: batch_id,
                attempt,
                mismatches: 0,
            });
        }
        let job = s.prepared(batch.job_id).await.map_err(|e| match e {
            PrepareError::Job(message) => UploadError::Job {
                batch: batch_id,
                message,
            },
            PrepareError::Store(e) => UploadError::Store(e),
        })?;
        if let Err((field, message)) = validate_outputs(&job, &batch, &req.outputs) {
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
        let encoded: Vec<EncodedOutput> = req
            .outputs
            .iter()
            .map(|o| codec::encode(o.task, &o.output, o.record.as_ref()))
            .collect::<Result<_, _>>()?;
        if batch.state == BatchState::Done {
            // A late duplicate (stale) or a repeat (held) of a done batch: verify it
            // against the stored copies, store nothing.
            return self
                .verify_repeat(&batch, attempt, worker_id, &encoded)
                .await;
        }
        let decide = |_d: usize, drawn: &[_]| s.scheduler().plan_ahead(&job, drawn);
        let write_started = Instant::now();
        let outcome = s
            .store()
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
                log_mismatches(batch_id, attempt, worker_id, mismatches);
                if let Some(error) = job_failed {
                    tracing::error!(job = job_id, batch = batch_id, error = %error, "job failed");
                    s.job_ended(job_id);
                }
                if analysis_ready {
                    tracing::info!(job = job_id, "every δ has converged; analysing");
                    s.start_analysis(job_id);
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
        let mismatches = self.0.store().compare_stored(batch.job_id, encoded).await?;
        log_mismatches(batch.id, attempt, worker_id, mismatches);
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

    /// An attempt of a batch failed (`fail` from its worker, or its upload refused):
    /// offer the batch again, or fail the job after [`MAX_FAILURES`] failures.
    async fn fail_attempt(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        error: &str,
    ) -> Result<FailOutcome, StoreError> {
        let outcome = self
            .0
            .store()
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
                self.0.job_ended(*job_id);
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
        let error = format!("upload refused: {message}");
        Ok(
            match self
                .fail_attempt(batch.id, attempt, worker_id, &error)
                .await?
            {
                FailOutcome::Requeued { failures } => Refused::OfferedAgain { failures },
                FailOutcome::JobFailed { .. } => Refused::JobFailed,
                FailOutcome::Stale | FailOutcome::NotFound => Refused::NotHeld,
            },
        )
    }
}

fn log_mismatches(batch_id: i64, attempt: i64, worker_id: &str, mismatches: usize) {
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
