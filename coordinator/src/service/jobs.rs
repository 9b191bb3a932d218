//! The client API's operations (docs/api.md): submit, list, status, result, cancel, and
//! the workers seen.

use std::sync::Arc;

use shared::identification::{Drawn, Task};
use shared::job::JobError;
use shared::protocol::TaskKind;

use super::{Service, ServiceError};
use crate::access::User;
use crate::lifecycle::{
    DeltaDecision, JobEvent, JobState, StoredWork, conv_mean, next_state, refusal,
};
use crate::scheduler::{Scheduler, SpecError};
use crate::store::{
    JobFilter, JobPage, JobRow, JobView, NewDelta, NewJob, NewStream, OwnerStanding,
    PriorityOutcome, QueueStanding, ResultLookup, StoreError, StreamRow, WorkerRow,
};

/// A fresh public job id: a UUID v7 (RFC 9562: milliseconds since the epoch, then 74
/// random bits), so ids sort by creation time. Ids are opaque to clients (docs/api.md);
/// those of earlier versions (19 hex digits) stay valid.
pub fn new_job_id() -> String {
    uuid::Uuid::now_v7().to_string()
}

/// The client API of a [`Service`].
pub struct Jobs<'a>(pub(super) &'a Service);

impl Service {
    /// The client API.
    pub fn jobs(&self) -> Jobs<'_> {
        Jobs(self)
    }
}

impl Jobs<'_> {
    /// What the job of `body` would do (docs/api.md, `dry_run=true`): validated and
    /// admitted as a submit would, its first batches planned, a time step of its model
    /// timed on this machine; nothing stored.
    pub async fn dry_run(&self, body: &str) -> Result<crate::scheduler::DryRun, ServiceError> {
        let body = body.to_string();
        let job = crate::cpu::run(move || Scheduler::prepare(&body)).await?;
        self.0.scheduler().admit(&job).map_err(SpecError::Invalid)?;
        let planner = *self.0.scheduler().planner();
        Ok(crate::cpu::run(move || crate::scheduler::dry_run(&planner, &job)).await)
    }

    /// Validate and store a job with its first batches, owned by `owner`. An invalid
    /// body stores nothing.
    pub async fn submit(&self, body: &str, owner: &User) -> Result<JobRow, ServiceError> {
        let body = body.to_string();
        // Parsing a long series and building the model are CPU work: off the async threads.
        let job = crate::cpu::run(move || Scheduler::prepare(&body)).await?;
        let spec_json = serde_json::to_string(&job.spec).map_err(|e| {
            SpecError::Invalid(JobError {
                field: "body".into(),
                message: e.to_string(),
            })
        })?;
        self.0.scheduler().admit(&job).map_err(SpecError::Invalid)?;
        let numerics = self.0.numerics().own.clone();
        let keys = job.stream_keys(&numerics);
        let mut tx = self.0.store().begin_submit().await?;
        // What the job's streams already hold (docs/api.md, "Reuse across jobs").
        let mut rows = Vec::with_capacity(keys.samples.len());
        for key in &keys.samples {
            rows.push(tx.stream_rows(key).await?);
        }
        let deterministic = tx.stream_rows(&keys.deterministic).await?;
        let experiments = tx.stream_rows(&keys.experiments).await?;
        let fixed: Vec<Task> = job
            .fixed_tasks()
            .into_iter()
            .filter(|t| match *t {
                Task::Deterministic => !deterministic.is_empty(),
                Task::Experiment { index } => experiments.iter().any(|(i, _)| *i == index as i64),
                Task::Sample { .. } => false,
            })
            .collect();
        let prefixes: Vec<Vec<Drawn>> = rows.iter().map(|r| contiguous(r)).collect();
        let start = self.0.scheduler().planner().plan_start(
            &job,
            &StoredWork {
                prefixes: &prefixes,
                fixed: &fixed,
            },
        );
        let (state, error) = start.state();
        let reused = (rows.iter().map(Vec::len).sum::<usize>() + fixed.len()) as i64;
        let deltas = job
            .deltas
            .iter()
            .zip(&start.deltas)
            .zip(rows.iter().zip(&prefixes))
            .map(|((delta, s), (rows, prefix))| NewDelta {
                delta: delta.value(),
                planned: s.planned,
                stored: rows.len(),
                prefix: prefix.len(),
                conv: conv_mean(prefix),
                n_s: match s.decision {
                    DeltaDecision::Converged { n_s, .. } => Some(n_s),
                    _ => None,
                },
                error: match &s.decision {
                    DeltaDecision::Exhausted { message } => Some(message.clone()),
                    _ => None,
                },
            })
            .collect();
        let mut streams = vec![
            NewStream {
                kind: TaskKind::Deterministic,
                delta_index: -1,
                key: keys.deterministic.clone(),
            },
            NewStream {
                kind: TaskKind::Experiment,
                delta_index: -1,
                key: keys.experiments.clone(),
            },
        ];
        streams.extend(keys.samples.iter().enumerate().map(|(d, key)| NewStream {
            kind: TaskKind::Sample,
            delta_index: d as i64,
            key: key.clone(),
        }));
        let row = tx
            .insert(&NewJob {
                uid: new_job_id(),
                name: job.spec.name.clone(),
                owner: owner.as_str().to_string(),
                priority: job.spec.priority.unwrap_or(1),
                numerics,
                spec_json,
                state,
                error,
                reused,
                deltas,
                streams,
                batches: start.batches,
            })
            .await?;
        tx.commit().await?;
        tracing::info!(job = row.id, id = %row.uid, name = %row.name, owner = %row.owner,
            reused, state = state.as_str(), "job submitted");
        match state {
            JobState::Queued => self.0.scheduler().remember(row.id, Arc::new(job)),
            JobState::Analyzing => {
                self.0.scheduler().remember(row.id, Arc::new(job));
                self.0.start_analysis(row.id);
            }
            _ => {}
        }
        Ok(row)
    }

    /// A page of the jobs that pass `filter`, in its order: at most `limit` after the
    /// job `after`. None when `after` names no job.
    pub async fn list(
        &self,
        after: Option<&str>,
        limit: usize,
        filter: &JobFilter,
    ) -> Result<Option<JobPage>, StoreError> {
        self.0.store().list_jobs_page(after, limit, filter).await
    }

    /// A job and where it stands.
    pub async fn status(&self, id: &str) -> Result<JobView, ServiceError> {
        self.0.store().job_view(id).await?.ok_or_else(|| no_job(id))
    }

    /// The whole result of a job (JSON), once it is done (409 before).
    pub async fn result(&self, id: &str) -> Result<String, ServiceError> {
        match self.0.store().result(id).await? {
            ResultLookup::Ready(text) => Ok(text),
            ResultLookup::NotReady(state) => Err(ServiceError::job_state(
                state,
                format!(
                    "job {id} is {}: its result exists once it is done",
                    state.as_str()
                ),
            )),
            ResultLookup::NotFound => Err(no_job(id)),
        }
    }

    /// Job `id`, if `by` owns it (docs/api.md: anyone may read a job, only its owner may
    /// change it; `action` says what was refused). A job's owner is written once, with
    /// the job, and never changes: reading it before the changing transaction leaves no
    /// window for another outcome.
    pub(super) async fn owned(
        &self,
        id: &str,
        by: &User,
        action: &'static str,
    ) -> Result<JobRow, ServiceError> {
        let job = self
            .0
            .store()
            .job_by_uid(id)
            .await?
            .ok_or_else(|| no_job(id))?;
        if job.owner != by.as_str() {
            let verb = action.split(' ').next().unwrap_or(action);
            tracing::info!(job = job.id, id = %id, owner = %job.owner, by = %by, "{verb} refused: not the owner");
            return Err(ServiceError::NotOwner {
                id: id.to_string(),
                owner: job.owner,
                user: by.as_str().to_string(),
                action,
            });
        }
        Ok(job)
    }

    /// Cancel a job that is still active, if `by` owns it: its open batches are
    /// cancelled (their holders are told to stop at their next heartbeat) and its
    /// prepared form dropped.
    pub async fn cancel(&self, id: &str, by: &User) -> Result<(), ServiceError> {
        loop {
            let job = self.owned(id, by, "cancel it").await?;
            let to = next_state(job.state, JobEvent::Cancel).ok_or_else(|| {
                ServiceError::job_state(job.state, refusal(id, job.state, JobEvent::Cancel))
            })?;
            if self.0.store().move_job(job.id, job.state, to, None).await? {
                tracing::info!(job = job.id, id = %id, by = %by, "job cancelled");
                self.0.job_ended(job.id);
                return Ok(());
            }
            // It moved meanwhile (to analyzing, or it ended): decide again on its state.
        }
    }

    /// Purge a finished job (`DELETE /v1/jobs/{id}?purge=true`), by its owner only; with
    /// `keep_result` its result stays. Returns the realizations removed. The freed pages
    /// go back to the file system at once.
    pub async fn purge(&self, id: &str, by: &User, keep_result: bool) -> Result<u64, ServiceError> {
        let job = self.owned(id, by, "purge it").await?;
        if next_state(job.state, JobEvent::Purge).is_none() {
            let message = refusal(id, job.state, JobEvent::Purge);
            return Err(ServiceError::job_state(job.state, message));
        }
        // A finished job stays finished: only a concurrent purge can change it.
        let realizations = self
            .0
            .purge(&job, keep_result, by.as_str())
            .await?
            .ok_or_else(|| no_job(id))?;
        self.0.reclaim("a purge").await;
        Ok(realizations)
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
    ) -> Result<i64, ServiceError> {
        let outcome = self
            .0
            .store()
            .set_priority(id, by.as_str(), priority)
            .await?;
        match outcome {
            PriorityOutcome::Changed { previous } => {
                tracing::info!(id = %id, by = %by, previous, priority, "priority changed");
                Ok(previous)
            }
            PriorityOutcome::NotOwner { owner } => {
                tracing::info!(id = %id, owner = %owner, by = %by, "priority change refused: not the owner");
                Err(ServiceError::NotOwner {
                    id: id.to_string(),
                    owner,
                    user: by.as_str().to_string(),
                    action: "change its priority",
                })
            }
            PriorityOutcome::NotActive(state) => Err(ServiceError::job_state(
                state,
                refusal(id, state, JobEvent::Reprioritize),
            )),
            PriorityOutcome::NotFound => Err(no_job(id)),
        }
    }

    /// The workers seen, most recent first.
    pub async fn workers(&self) -> Result<Vec<WorkerRow>, StoreError> {
        self.0.store().workers().await
    }

    /// The workers whose claims were refused since the start, the most recent first.
    pub fn refused_workers(&self) -> Vec<super::RefusedWorker> {
        self.0.0.refusals.list()
    }
}

/// The contiguous prefix 0, 1, … of a stream's stored rows.
fn contiguous(rows: &[StreamRow]) -> Vec<Drawn> {
    rows.iter()
        .zip(0..)
        .take_while(|((idx, _), expected)| idx == expected)
        .map(|((_, drawn), _)| *drawn)
        .collect()
}

/// The refusal of a request naming no job.
pub(super) fn no_job(id: &str) -> ServiceError {
    ServiceError::NoJob { id: id.to_string() }
}
