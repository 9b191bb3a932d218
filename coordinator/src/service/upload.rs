//! The upload of a batch's outputs: checked, stored in one transaction with what the
//! lifecycle decides for its δ and its job, and accounted for in the metrics.
//!
//! - a stale attempt changes nothing (409); if the batch is done its outputs are still
//!   compared with the stored copies, so a late duplicate is verified;
//! - outputs that do not fit the batch are refused and count as a failed attempt: the
//!   batch is offered again at once (or the job fails after `MAX_FAILURES`);
//! - a repeat of an accepted upload is compared with what it stored: identical, it is
//!   acknowledged again; different, it is a mismatch (the stored copy is kept).

use std::time::{Duration, Instant};

use shared::job::PreparedJob;
use shared::protocol::UploadRequest;

use super::work::Work;
use super::{Refused, ServiceError};
use crate::lifecycle::{DeltaDecision, DeltaProgress, JobEvent, conv_mean, next_state};
use crate::scheduler::validate_outputs;
use crate::store::codec::{self, EncodedOutput};
use crate::store::{BatchRow, BatchState, NotHeld, UploadTx};

/// The result of a stored upload.
#[derive(Clone, Debug)]
pub struct UploadReport {
    /// Rows inserted.
    pub stored: usize,
    /// Outputs stored before (by an earlier attempt or batch).
    pub duplicates: usize,
    /// Duplicates whose bytes differ from the stored copy.
    pub mismatches: usize,
    /// A repeat of this attempt's accepted upload.
    pub already_accepted: bool,
    /// Time spent in the store's write transaction.
    pub write_time: Duration,
}

/// What an upload's transaction ended with, for the service to act on.
#[derive(Default)]
struct Ending {
    /// The job failed with this error (a δ ran out of usable realizations).
    job_failed: Option<String>,
    /// Every δ converged: the job is `analyzing`.
    analysis_ready: bool,
}

impl Work<'_> {
    /// Check, store and account for the outputs of `(batch, attempt)` (the module doc).
    pub async fn upload(
        &self,
        batch_id: i64,
        req: &UploadRequest,
    ) -> Result<UploadReport, ServiceError> {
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
            Err(ServiceError::Store(e)) if e.is_full() => {
                m.writes_refused_full.inc();
            }
            Err(e) => {
                m.uploads_rejected.inc();
                if let ServiceError::Invalid {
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
    /// of the batch, which is offered again at once. Always an error: the refusal, with
    /// what became of the batch (None: the body named no attempt).
    pub async fn upload_unreadable(
        &self,
        batch_id: i64,
        fencing: Option<(i64, &str)>,
        message: &str,
    ) -> ServiceError {
        let m = self.0.metrics();
        m.uploads_rejected.inc();
        let unreadable = |then| ServiceError::Unreadable {
            batch: batch_id,
            message: message.to_string(),
            then,
        };
        let Some((attempt, worker_id)) = fencing else {
            return unreadable(None);
        };
        m.saw_worker(worker_id);
        m.uploads_invalid.inc();
        let then = match self.refuse(batch_id, attempt, worker_id, message).await {
            Ok(then) => then,
            Err(e) => return e,
        };
        tracing::warn!(batch = batch_id, attempt, worker = %worker_id,
            error = %message, batch_is = then.as_str(), "unreadable upload refused");
        unreadable(Some(then))
    }

    /// The checks and the write of [`Work::upload`], without the accounting.
    async fn store_upload(
        &self,
        batch_id: i64,
        req: &UploadRequest,
    ) -> Result<UploadReport, ServiceError> {
        let (attempt, worker_id) = (req.attempt, req.worker_id.as_str());
        let s = self.0;
        // Cheap checks first, outside the writer: a cancelled batch costs no decoding.
        let batch = s
            .store()
            .batch(batch_id)
            .await?
            .ok_or(ServiceError::NoBatch { batch: batch_id })?;
        let held = batch.attempt == attempt;
        if held && batch.state == BatchState::Cancelled {
            return Err(ServiceError::Gone { batch: batch_id });
        }
        if !held && batch.state != BatchState::Done {
            return Err(stale_upload(batch_id, attempt));
        }
        let job = s.prepared(batch.job_id).await?;
        if let Err(misfit) = validate_outputs(&job, &batch, &req.outputs) {
            let then = if held {
                self.refuse(batch_id, attempt, worker_id, &misfit.message)
                    .await?
            } else {
                Refused::NotHeld
            };
            return Err(ServiceError::Invalid {
                batch: batch_id,
                field: misfit.field,
                message: misfit.message,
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
        self.write_upload(&batch, &job, req, &encoded).await
    }

    /// The write of a held batch's outputs, with the lifecycle's decisions, in one
    /// transaction.
    async fn write_upload(
        &self,
        batch: &BatchRow,
        job: &PreparedJob,
        req: &UploadRequest,
        encoded: &[EncodedOutput],
    ) -> Result<UploadReport, ServiceError> {
        let (batch_id, attempt, worker_id) = (batch.id, req.attempt, req.worker_id.as_str());
        let s = self.0;
        let write_started = Instant::now();
        let mut tx = match s.store().begin_upload(batch_id, attempt).await? {
            Ok(tx) => tx,
            Err(NotHeld::AlreadyAccepted) => {
                return self.verify_repeat(batch, attempt, worker_id, encoded).await;
            }
            Err(NotHeld::Stale) => return Err(stale_upload(batch_id, attempt)),
            Err(NotHeld::Gone) => return Err(ServiceError::Gone { batch: batch_id }),
            Err(NotHeld::NotFound) => return Err(ServiceError::NoBatch { batch: batch_id }),
        };
        let stored = tx.store_outputs(worker_id, encoded).await?;
        let ending = self.decide(&mut tx, job, stored.stored).await?;
        let job_id = tx.batch().job_id;
        tx.commit().await?;
        log_mismatches(batch_id, attempt, worker_id, stored.mismatches);
        if let Some(error) = ending.job_failed {
            tracing::error!(job = job_id, batch = batch_id, error = %error, "job failed");
            s.job_ended(job_id);
        }
        if ending.analysis_ready {
            tracing::info!(job = job_id, "every δ has converged; analysing");
            s.start_analysis(job_id);
        }
        Ok(UploadReport {
            stored: stored.stored,
            duplicates: stored.duplicates,
            mismatches: stored.mismatches,
            already_accepted: false,
            write_time: write_started.elapsed(),
        })
    }

    /// Inside the upload's transaction: the lifecycle's decision for the batch's δ (if
    /// its prefix moved), then for the job — failed with an exhausted δ, or analysing
    /// once nothing is left to wait for.
    async fn decide(
        &self,
        tx: &mut UploadTx<'_>,
        job: &PreparedJob,
        newly_stored: usize,
    ) -> Result<Ending, ServiceError> {
        let mut ending = Ending::default();
        let batch = tx.batch();
        if batch.kind == shared::protocol::TaskKind::Sample {
            let delta_index = batch.delta_index as usize;
            if let Some(p) = tx.delta_progress(newly_stored).await? {
                let progress = DeltaProgress {
                    delta: p.delta,
                    planned: p.planned,
                    drawn: &p.drawn,
                };
                let decision = self
                    .0
                    .scheduler()
                    .planner()
                    .plan_delta(job, delta_index, &progress);
                tx.apply_delta(&p, conv_mean(&p.drawn), &decision).await?;
                if let DeltaDecision::Exhausted { message } = decision {
                    if let Some(to) = next_state(tx.job_state(), JobEvent::Failed) {
                        tx.move_job(to, Some(&message)).await?;
                    }
                    ending.job_failed = Some(message);
                    return Ok(ending);
                }
            }
        }
        if !tx.work_left().await?
            && let Some(to) = next_state(tx.job_state(), JobEvent::Converged)
        {
            ending.analysis_ready = tx.move_job(to, None).await?;
        }
        Ok(ending)
    }

    /// The batch is done: compare an upload of it with the stored copies.
    async fn verify_repeat(
        &self,
        batch: &BatchRow,
        attempt: i64,
        worker_id: &str,
        encoded: &[EncodedOutput],
    ) -> Result<UploadReport, ServiceError> {
        let mismatches = self.0.store().compare_stored(batch.job_id, encoded).await?;
        log_mismatches(batch.id, attempt, worker_id, mismatches);
        if batch.attempt != attempt {
            Err(ServiceError::Stale {
                batch: batch.id,
                attempt,
                mismatches: Some(mismatches),
            })
        } else if mismatches > 0 {
            Err(ServiceError::Mismatch {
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
}

/// The refusal of an upload by a stale attempt of a batch not done (nothing compared).
fn stale_upload(batch: i64, attempt: i64) -> ServiceError {
    ServiceError::Stale {
        batch,
        attempt,
        mismatches: Some(0),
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
