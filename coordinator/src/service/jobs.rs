//! The client API's operations (docs/api.md): submit, list, status, result, cancel, and
//! the workers seen.

use std::sync::Arc;

use shared::job::JobError;

use super::Service;
use crate::access::User;
use crate::scheduler::{Scheduler, SpecError};
use crate::store::{
    CancelOutcome, JobPage, JobRow, JobView, NewJob, OwnerStanding, PriorityOutcome, PurgeOutcome,
    QueueStanding, ResultLookup, StoreError, WorkerRow,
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

impl From<SpecError> for SubmitError {
    fn from(e: SpecError) -> SubmitError {
        match e {
            SpecError::Parse(e) => SubmitError::Parse(e),
            SpecError::Invalid(e) => SubmitError::Invalid(e),
        }
    }
}

/// A fresh public job id: a UUID v7 (RFC 9562: milliseconds since the epoch, then 74
/// random bits), so ids sort by creation time. Ids are opaque to clients (docs/api.md);
/// those of earlier versions (19 hex digits) stay valid.
pub fn new_job_id() -> String {
    uuid::Uuid::now_v7().to_string()
}

/// The client API of a [`Service`].
pub struct Jobs<'a>(pub(super) &'a Service);

impl Jobs<'_> {
    /// Validate and store a job with its first batches, owned by `owner`. An invalid
    /// body stores nothing.
    pub async fn submit(&self, body: &str, owner: &User) -> Result<JobRow, SubmitError> {
        let body = body.to_string();
        // Parsing a long series and building the model are CPU work: off the async threads.
        let job = crate::cpu::run(move || Scheduler::prepare(&body)).await?;
        let spec_json = serde_json::to_string(&job.spec).map_err(|e| {
            SubmitError::Invalid(JobError {
                field: "body".into(),
                message: e.to_string(),
            })
        })?;
        self.0
            .scheduler()
            .admit(&job)
            .map_err(SubmitError::Invalid)?;
        let (batches, planned) = self.0.scheduler().first_batches(&job);
        let row = self
            .0
            .store()
            .create_job(&NewJob {
                uid: new_job_id(),
                name: job.spec.name.clone(),
                owner: owner.as_str().to_string(),
                priority: job.spec.priority.unwrap_or(1),
                numerics: self.0.numerics().own.clone(),
                spec_json,
                deltas: job.deltas.iter().map(|d| d.value()).collect(),
                planned,
                batches,
            })
            .await?;
        self.0.scheduler().remember(row.id, Arc::new(job));
        tracing::info!(job = row.id, id = %row.uid, name = %row.name, owner = %row.owner, "job submitted");
        Ok(row)
    }

    /// A page of jobs, oldest first: at most `limit` after the job `after`. None when
    /// `after` names no job.
    pub async fn list(
        &self,
        after: Option<&str>,
        limit: usize,
    ) -> Result<Option<JobPage>, StoreError> {
        self.0.store().list_jobs_page(after, limit).await
    }

    /// A job and where it stands; None for an unknown id.
    pub async fn status(&self, id: &str) -> Result<Option<JobView>, StoreError> {
        self.0.store().job_view(id).await
    }

    /// The whole result of a job (JSON), or why there is none.
    pub async fn result(&self, id: &str) -> Result<ResultLookup, StoreError> {
        self.0.store().result(id).await
    }

    /// Cancel a job that is still active, if `by` owns it (docs/api.md: anyone may read
    /// a job, only its owner may cancel it; another user's request changes nothing):
    /// its open batches are cancelled (their holders are told to stop at their next
    /// heartbeat) and its prepared form dropped.
    pub async fn cancel(&self, id: &str, by: &User) -> Result<CancelOutcome, StoreError> {
        // A job's owner is written once, with the job, and never changes: reading it
        // before the cancelling transaction leaves no window for another outcome.
        let Some(job) = self.0.store().job_by_uid(id).await? else {
            return Ok(CancelOutcome::NotFound);
        };
        if job.owner != by.as_str() {
            tracing::info!(job = job.id, id = %id, owner = %job.owner, by = %by, "cancel refused: not the owner");
            return Ok(CancelOutcome::NotOwner { owner: job.owner });
        }
        let outcome = self.0.store().cancel_job(id).await?;
        if let CancelOutcome::Cancelled { id: job_id } = outcome {
            tracing::info!(job = job_id, id = %id, by = %by, "job cancelled");
            self.0.job_ended(job_id);
        }
        Ok(outcome)
    }

    /// Purge a finished job (`DELETE /v1/jobs/{id}?purge=true`), by its owner only; with
    /// `keep_result` its result stays. The freed pages go back to the file system at once.
    pub async fn purge(
        &self,
        id: &str,
        by: &User,
        keep_result: bool,
    ) -> Result<PurgeOutcome, StoreError> {
        let Some(job) = self.0.store().job_by_uid(id).await? else {
            return Ok(PurgeOutcome::NotFound);
        };
        if job.owner != by.as_str() {
            tracing::info!(job = job.id, id = %id, owner = %job.owner, by = %by, "purge refused: not the owner");
            return Ok(PurgeOutcome::NotOwner { owner: job.owner });
        }
        let outcome = self.0.store().purge_job(id, keep_result).await?;
        if self.0.purged(id, &outcome, by.as_str()) {
            self.0.reclaim("a purge").await;
        }
        Ok(outcome)
    }

    /// Where jobs stand in the queue (position, share, rate, what is left, priority).
    pub async fn standings(
        &self,
        job_ids: &[i64],
    ) -> Result<std::collections::BTreeMap<i64, QueueStanding>, StoreError> {
        self.0.store().queue_standings(job_ids).await
    }

    /// Per owner: active jobs and realizations claimed over the last minute; and the
    /// total claimed.
    pub async fn queue(&self) -> Result<(Vec<OwnerStanding>, i64), StoreError> {
        self.0.store().owner_standings().await
    }

    /// Set the priority of an active job, by its owner only (docs/api.md, "Fair
    /// shares"); `priority` is checked by the caller against `PRIORITIES`.
    pub async fn set_priority(
        &self,
        id: &str,
        by: &User,
        priority: i64,
    ) -> Result<PriorityOutcome, StoreError> {
        let outcome = self
            .0
            .store()
            .set_priority(id, by.as_str(), priority)
            .await?;
        match &outcome {
            PriorityOutcome::Changed { previous } => {
                tracing::info!(id = %id, by = %by, previous, priority, "priority changed")
            }
            PriorityOutcome::NotOwner { owner } => {
                tracing::info!(id = %id, owner = %owner, by = %by, "priority change refused: not the owner")
            }
            _ => {}
        }
        Ok(outcome)
    }

    /// The workers seen, most recent first.
    pub async fn workers(&self) -> Result<Vec<WorkerRow>, StoreError> {
        self.0.store().workers().await
    }
}
