//! The worker protocol's operations (messages in `shared::protocol`): claim, heartbeat,
//! upload, release, fail. Every write after a claim is fenced by `(batch, attempt)`.

use serde_json::value::RawValue;

use shared::protocol::{
    Action, Batch, ClaimRequest, ClaimResponse, FailRequest, HeartbeatResponse, LeaseRequest,
    MAX_FAILURES, PROTOCOL_VERSION,
};

use super::refused::RefusalReason;
use super::{Refused, Service, ServiceError};
use crate::lifecycle::{JobEvent, after_failure, next_state};
use crate::store::{HeartbeatOutcome, NotFailed, WorkerInfo, now_ms};

/// How long a worker with nothing to do waits before asking again.
const IDLE_RETRY_MS: u64 = 1000;

/// The worker protocol of a [`Service`].
pub struct Work<'a>(pub(super) &'a Service);

impl Service {
    /// The worker protocol.
    pub fn work(&self) -> Work<'_> {
        Work(self)
    }
}

impl Work<'_> {
    /// Lease the next batch to a worker (none: when to ask again, and whether any job is
    /// left at all).
    pub async fn claim(&self, req: &ClaimRequest) -> Result<ClaimResponse, ServiceError> {
        let s = self.0;
        let who = (
            req.worker_id.as_str(),
            req.host.as_str(),
            req.build.as_str(),
            req.numerics.as_str(),
        );
        if req.protocol != PROTOCOL_VERSION {
            let reason = RefusalReason::Protocol(req.protocol);
            s.0.refusals.record(who, reason, now_ms());
            return Err(ServiceError::Protocol(req.protocol));
        }
        let admitted = s.numerics();
        if !admitted.admits(&req.numerics) {
            s.0.refusals.record(who, RefusalReason::Numerics, now_ms());
            tracing::warn!(
                worker = %req.worker_id, build = %req.build, numerics = %req.numerics,
                own = %admitted.own, "claim refused: numerics fingerprint not admitted"
            );
            return Err(ServiceError::Numerics {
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
        let tasks = b.tasks()?;
        let spec = c.spec.map(RawValue::from_string).transpose().map_err(|e| {
            ServiceError::Internal(format!(
                "the stored spec of job {} is not JSON: {e}",
                c.job_uid
            ))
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
    ) -> Result<HeartbeatResponse, ServiceError> {
        self.0.metrics().saw_worker(&req.worker_id);
        let lease_ms = self.0.0.lease.as_millis() as i64;
        let outcome = self
            .0
            .store()
            .heartbeat(batch_id, req.attempt, &req.worker_id, lease_ms)
            .await?;
        match outcome {
            HeartbeatOutcome::Continue { lease_expires_at } => Ok(HeartbeatResponse {
                action: Action::Continue,
                lease_expires_at_ms: lease_expires_at,
            }),
            HeartbeatOutcome::Stop => Ok(HeartbeatResponse {
                action: Action::Stop,
                lease_expires_at_ms: 0,
            }),
            HeartbeatOutcome::Stale => Err(stale(batch_id, req.attempt)),
            HeartbeatOutcome::NotFound => Err(ServiceError::NoBatch { batch: batch_id }),
        }
    }

    /// Hand back a batch not (fully) worked on: it is offered again at once.
    pub async fn release(&self, batch_id: i64, req: &LeaseRequest) -> Result<bool, ServiceError> {
        self.0.metrics().saw_worker(&req.worker_id);
        let released = self.0.store().release(batch_id, req.attempt).await?;
        if released {
            tracing::info!(batch = batch_id, worker = %req.worker_id, "batch handed back");
        }
        Ok(released)
    }

    /// A task of the batch could not be simulated (`fail` from its worker).
    pub async fn fail(&self, batch_id: i64, req: &FailRequest) -> Result<(), ServiceError> {
        self.0.metrics().saw_worker(&req.worker_id);
        self.0.metrics().batch_failures.inc();
        let error = match req.task {
            Some(task) => format!("{task:?}: {}", req.error),
            None => req.error.clone(),
        };
        match self
            .fail_attempt(batch_id, req.attempt, &req.worker_id, &error)
            .await?
        {
            Ok(_) => Ok(()),
            Err(NotFailed::Stale) => Err(stale(batch_id, req.attempt)),
            Err(NotFailed::NotFound) => Err(ServiceError::NoBatch { batch: batch_id }),
        }
    }

    /// An attempt of a batch failed (`fail` from its worker, or its upload refused):
    /// offer the batch again, or fail the job after [`MAX_FAILURES`] failures (the
    /// lifecycle's [`after_failure`]): what became of the batch, or why the attempt
    /// could not fail it (it does not hold the batch, or there is none).
    pub(super) async fn fail_attempt(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        error: &str,
    ) -> Result<Result<Refused, NotFailed>, ServiceError> {
        let tx = match self.0.store().begin_failure(batch_id, attempt).await? {
            Ok(tx) => tx,
            Err(not) => return Ok(Err(not)),
        };
        let b = &tx.batch;
        let decision = after_failure(&b.attempt(attempt, worker_id, error), MAX_FAILURES);
        let job_to = decision
            .job_fails
            .as_ref()
            .and_then(|_| next_state(b.job_state, JobEvent::Failed));
        let job_id = b.job_id;
        tx.apply(&decision, job_to).await?;
        Ok(Ok(match &decision.job_fails {
            None => {
                tracing::warn!(
                    batch = batch_id,
                    attempt,
                    worker = worker_id,
                    failures = decision.failures,
                    error,
                    "a batch attempt failed; the batch is offered again"
                );
                Refused::OfferedAgain {
                    failures: decision.failures,
                }
            }
            Some(failure) => {
                tracing::error!(job = job_id, batch = batch_id, error = %failure.error, "job failed");
                self.0.job_ended(job_id);
                Refused::JobFailed
            }
        }))
    }

    /// A refused upload of the attempt holding `batch_id` is a failure of that attempt.
    pub(super) async fn refuse(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        message: &str,
    ) -> Result<Refused, ServiceError> {
        let error = format!("upload refused: {message}");
        Ok(self
            .fail_attempt(batch_id, attempt, worker_id, &error)
            .await?
            .unwrap_or(Refused::NotHeld))
    }
}

/// The refusal of a stale attempt.
pub(super) fn stale(batch: i64, attempt: i64) -> ServiceError {
    ServiceError::Stale {
        batch,
        attempt,
        mismatches: None,
    }
}
