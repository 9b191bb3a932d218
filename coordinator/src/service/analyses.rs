//! Reanalysis (docs/api.md, "Reanalysis"): a done job's stored realizations analysed
//! again under another `analysis` block, with no simulation. The job keeps every
//! analysis, each with its own spec, result and figures; number 0 is the job's own, the
//! default one (`GET /v1/jobs/{id}/result`), and the others are 1, 2, … in the order
//! they were asked. Because the stored realizations are exactly those a new job with the
//! revised spec would simulate, the result of a reanalysis is that job's result, byte for
//! byte.

use std::sync::Arc;
use std::time::Instant;

use serde_json::Value;
use shared::job::PreparedJob;

use super::jobs::no_job;
use super::{AnalysisRequest, Computed, Service, ServiceError};
use crate::access::User;
use crate::lifecycle::{JobEvent, JobState, next_state, refusal};
use crate::scheduler::{PrepareError, Scheduler, SpecError};
use crate::store::{AnalysisRow, JobRow, ResultLookup, StoreError};

/// One analysis of a job, as the API shows it.
#[derive(Clone, Debug)]
pub struct AnalysisEntry {
    /// 0 for the job's own, then 1, 2, … in the order they were asked.
    pub number: i64,
    /// Analyzing, done or failed (for number 0, the job's state).
    pub state: JobState,
    /// The `analysis` block it ran, every default written out.
    pub analysis: Value,
    /// Who asked for it (for number 0, the job's owner).
    pub requested_by: String,
    /// The summary of its result (as the job view's `result`), once done.
    pub summary: Option<Value>,
    /// Why it failed.
    pub error: Option<String>,
    /// When it was asked (for number 0, when the job was submitted).
    pub created_at: String,
    /// When it last changed.
    pub updated_at: String,
}

/// The analyses of the jobs of a [`Service`].
pub struct Analyses<'a>(pub(super) &'a Service);

impl Service {
    /// Reanalysis: the analyses of done jobs.
    pub fn analyses(&self) -> Analyses<'_> {
        Analyses(self)
    }

    /// The prepared spec of analysis `number` (≥ 1) of job `job_id`, from its stored
    /// spec (not cached: a reanalysis runs once).
    pub async fn reanalysis_job(
        &self,
        job_id: i64,
        number: i64,
    ) -> Result<Arc<PreparedJob>, PrepareError> {
        let row = self
            .store()
            .analysis(job_id, number)
            .await?
            .ok_or_else(|| {
                StoreError::Corrupt(format!("job {job_id}: analysis {number} vanished"))
            })?;
        let job = crate::cpu::run(move || {
            shared::job::JobSpec::from_json(&row.spec).and_then(|s| s.prepare())
        })
        .await
        .map_err(|e| PrepareError::Job(e.to_string()))?;
        Ok(Arc::new(job))
    }

    /// A reanalysis ended (`outcome`, after `elapsed`): store its result, or why it
    /// failed. The job does not move.
    pub async fn reanalysis_finished(
        &self,
        job_id: i64,
        number: i64,
        outcome: anyhow::Result<Computed>,
        started: Instant,
    ) {
        let text;
        let stored = match &outcome {
            Ok(c) => Ok((c.summary.as_str(), c.result.as_str())),
            Err(e) => {
                text = format!("analysis: {e}");
                Err(text.as_str())
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        match self.store().finish_analysis(job_id, number, stored).await {
            Ok(()) if outcome.is_ok() => {
                tracing::info!(job = job_id, number, seconds, "reanalysis done")
            }
            Ok(()) => {
                tracing::warn!(job = job_id, number, error = ?outcome.err(), "reanalysis failed")
            }
            // Left analyzing: it runs again at the next start.
            Err(e) => {
                tracing::error!(job = job_id, number, error = %e, "storing a reanalysis failed")
            }
        }
        self.metrics().analysis_seconds.observe(seconds);
        self.metrics().analyses.inc();
    }
}

impl Analyses<'_> {
    /// Ask for another analysis of job `id` by its owner `by`, with the body
    /// `{"analysis": {…}}` (a merge patch of the job's analysis block). The job must be
    /// done with its realizations stored (409); the body must parse (400) and give a
    /// valid spec that keeps what the realizations were simulated for (422). Stores the
    /// analysis as `analyzing` and queues it; nothing is stored on a refusal.
    pub async fn request(
        &self,
        id: &str,
        body: &str,
        by: &User,
    ) -> Result<AnalysisEntry, ServiceError> {
        let job = self.0.jobs().owned(id, by, "reanalyze it").await?;
        let Some(state) = next_state(job.state, JobEvent::Reanalyse) else {
            let message = refusal(id, job.state, JobEvent::Reanalyse);
            return Err(ServiceError::job_state(job.state, message));
        };
        self.check_stored(&job).await?;
        let base = self.0.prepared(job.id).await?.spec.clone();
        let body = body.to_string();
        let revised = crate::cpu::run(move || Scheduler::reanalysis(&base, &body)).await?;
        self.0
            .scheduler()
            .admit(&revised)
            .map_err(SpecError::Invalid)?;
        let spec = serde_json::to_string(&revised.spec)
            .map_err(|e| ServiceError::Internal(e.to_string()))?;
        let number = self
            .0
            .store()
            .create_analysis(job.id, state, &spec, by.as_str())
            .await?
            .ok_or_else(|| ServiceError::NotStored {
                message: format!("job {id} changed meanwhile (purged, or growing): ask again"),
            })?;
        tracing::info!(job = job.id, id = %id, number, by = %by, "reanalysis asked");
        self.0.queue_analysis(AnalysisRequest::Again {
            job_id: job.id,
            number,
        });
        self.get(id, number).await
    }

    /// Refuse (409) a job whose stored realizations cannot give a new analysis: purged,
    /// or with series trimmed by an earlier version.
    pub(super) async fn check_stored(&self, job: &JobRow) -> Result<(), ServiceError> {
        let id = &job.uid;
        if job.realizations_purged {
            return Err(ServiceError::NotStored {
                message: format!(
                    "job {id}: its realizations were purged, and a new analysis needs them \
                     (submit the job again)"
                ),
            });
        }
        if self.0.store().series_trimmed(job.id).await? {
            return Err(ServiceError::NotStored {
                message: format!(
                    "job {id}: an earlier version kept the decimated ω_bit of δ_opt only, and \
                     a new analysis needs every δ's for its figures (submit the job again)"
                ),
            });
        }
        Ok(())
    }

    /// Every analysis of job `id`: its own (number 0) first.
    pub async fn list(&self, id: &str) -> Result<Vec<AnalysisEntry>, ServiceError> {
        let job = self.job(id).await?;
        let mut entries = vec![self.own(&job).await?];
        for row in self.0.store().analyses(job.id).await? {
            entries.push(entry(row)?);
        }
        Ok(entries)
    }

    /// Analysis `number` of job `id`.
    pub async fn get(&self, id: &str, number: i64) -> Result<AnalysisEntry, ServiceError> {
        let job = self.job(id).await?;
        if number == 0 {
            return self.own(&job).await;
        }
        let row = self
            .0
            .store()
            .analysis(job.id, number)
            .await?
            .ok_or_else(|| no_analysis(id, number))?;
        entry(row)
    }

    /// The whole result (JSON, as stored) of analysis `number` of job `id`; 409 until it
    /// is done.
    pub async fn result(&self, id: &str, number: i64) -> Result<String, ServiceError> {
        if number == 0 {
            return self.0.jobs().result(id).await;
        }
        let job = self.job(id).await?;
        if let Some(text) = self.0.store().analysis_result(job.id, number).await? {
            return Ok(text);
        }
        let row = self
            .0
            .store()
            .analysis(job.id, number)
            .await?
            .ok_or_else(|| no_analysis(id, number))?;
        Err(ServiceError::AnalysisState {
            state: row.state,
            message: format!(
                "analysis {number} of job {id} is {}: its result exists once it is done",
                row.state.as_str()
            ),
        })
    }

    /// The stored result of analysis `number`, or why there is none, as the figures read
    /// it.
    pub(super) async fn lookup(&self, id: &str, number: i64) -> Result<ResultLookup, ServiceError> {
        match self.result(id, number).await {
            Ok(text) => Ok(ResultLookup::Ready(text)),
            Err(ServiceError::JobState { state, .. }) => Ok(ResultLookup::NotReady(state)),
            Err(e) => Err(e),
        }
    }

    async fn job(&self, id: &str) -> Result<JobRow, ServiceError> {
        self.0
            .store()
            .job_by_uid(id)
            .await?
            .ok_or_else(|| no_job(id))
    }

    /// Analysis 0: the job's own, from its row, spec and result summary.
    async fn own(&self, job: &JobRow) -> Result<AnalysisEntry, ServiceError> {
        let (_, spec) = self
            .0
            .store()
            .job_spec(job.id)
            .await?
            .ok_or_else(|| no_job(&job.uid))?;
        let summary = self
            .0
            .store()
            .job_view(&job.uid)
            .await?
            .and_then(|v| v.summary);
        Ok(AnalysisEntry {
            number: 0,
            state: job.state,
            analysis: analysis_block(&spec)?,
            requested_by: job.owner.clone(),
            summary: summary.as_deref().map(parse).transpose()?,
            error: job.error.clone(),
            created_at: job.created_at.clone(),
            updated_at: job.updated_at.clone(),
        })
    }
}

fn no_analysis(id: &str, number: i64) -> ServiceError {
    ServiceError::NoAnalysis {
        id: id.to_string(),
        number,
    }
}

fn parse(text: &str) -> Result<Value, ServiceError> {
    serde_json::from_str(text)
        .map_err(|e| StoreError::Corrupt(format!("a stored analysis does not parse: {e}")).into())
}

/// The `analysis` block of a stored spec.
fn analysis_block(spec: &str) -> Result<Value, ServiceError> {
    Ok(parse(spec)?.get("analysis").cloned().unwrap_or(Value::Null))
}

fn entry(row: AnalysisRow) -> Result<AnalysisEntry, ServiceError> {
    Ok(AnalysisEntry {
        number: row.number,
        state: row.state,
        analysis: analysis_block(&row.spec)?,
        requested_by: row.requested_by,
        summary: row.summary.as_deref().map(parse).transpose()?,
        error: row.error,
        created_at: row.created_at,
        updated_at: row.updated_at,
    })
}
