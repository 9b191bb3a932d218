//! Jobs that grow (docs/api.md, "Jobs that grow"): a done job given more realizations
//! per δ or more δ candidates runs again for the new work only, then is analysed again.
//! Realization i of δ uses the same germs whatever the grid (common random numbers), and
//! each δ's prefix rule is a pure function of its prefix, so the grown job stores and
//! reads exactly the realizations a job submitted with the final spec would, and its
//! result is that job's, byte for byte.

use std::sync::Arc;
use std::time::Instant;

use super::jobs::Jobs;
use super::{ServiceError, analyses::Analyses};
use crate::access::User;
use crate::lifecycle::{
    DeltaDecision, DeltaProgress, JobEvent, JobState, conv_mean, next_state, refusal,
};
use crate::scheduler::SpecError;
use crate::store::JobRow;
use shared::job::{JobSpec, PreparedJob};

/// What a job grows by (`PATCH /v1/jobs/{id}`).
#[derive(Clone, Debug, Default)]
pub struct Growth {
    /// `sampling.max_realizations`, at least the job's.
    pub max_realizations: Option<usize>,
    /// The whole new δ grid, every δ of the job in it.
    pub deltas: Option<Vec<f64>>,
}

/// What a growth did.
#[derive(Clone, Debug)]
pub struct Grown {
    /// The job's state now: queued (new work), analyzing (none needed) or failed (a δ ran
    /// out of usable realizations).
    pub state: JobState,
    /// Its δ candidates now.
    pub deltas: usize,
    /// Its realizations per δ at most now.
    pub max_realizations: usize,
    /// Batches offered for the new work.
    pub batches: u64,
}

impl Jobs<'_> {
    /// Grow done job `id`, by its owner `by` only: the grown spec validated (422, naming
    /// the field), the δ placed on the new grid, each δ planned again on its stored
    /// prefix, the batches of the new work offered, and the job queued (or analysed at
    /// once when nothing is missing). Nothing changes on a refusal.
    pub async fn grow(&self, id: &str, by: &User, growth: &Growth) -> Result<Grown, ServiceError> {
        let s = self.0;
        let job = self.owned(id, by, "grow it").await?;
        let Some(queued) = next_state(job.state, JobEvent::Grow) else {
            let message = refusal(id, job.state, JobEvent::Grow);
            return Err(ServiceError::job_state(job.state, message));
        };
        Analyses(s).check_stored(&job).await?;
        let old = s.prepared(job.id).await?;
        let spec = old
            .spec
            .grown(growth.max_realizations, growth.deltas.as_deref())
            .map_err(SpecError::Invalid)?;
        let grown = self.regrow(&job, &old, spec, queued).await?;
        tracing::info!(job = job.id, id = %id, by = %by, deltas = grown.deltas,
            max_realizations = grown.max_realizations, batches = grown.batches,
            state = grown.state.as_str(), "job grown");
        Ok(grown)
    }

    /// The next stage of job `job_id` (docs/api.md, "Adaptive grids", "Racing"): its
    /// analysis asked for `spec`, with the δ an adaptive grid added or the δ racing
    /// stopped. The job moves from analyzing to queued for the work it needs, as a growth
    /// would; it fails when the grown grid is beyond this coordinator's analysis memory.
    pub async fn adapt(&self, job_id: i64, spec: JobSpec) -> Result<Grown, ServiceError> {
        let s = self.0;
        let job = s
            .store()
            .job_by_id(job_id)
            .await?
            .ok_or_else(|| ServiceError::Internal(format!("job {job_id} is gone")))?;
        let Some(queued) = next_state(job.state, JobEvent::Adapt) else {
            return Err(ServiceError::job_state(
                job.state,
                refusal(&job.uid, job.state, JobEvent::Adapt),
            ));
        };
        let old = s.prepared(job.id).await?;
        let grown = self.regrow(&job, &old, spec, queued).await?;
        tracing::info!(job = job.id, id = %job.uid, deltas = grown.deltas, batches = grown.batches,
            state = grown.state.as_str(), "the next stage (adaptive grid or racing)");
        Ok(grown)
    }

    /// The analysis of job `job_id` (started at `started`) asked for its next stage,
    /// `spec`: [`Jobs::adapt`], and the job failed with a message for its owner when that
    /// cannot start (dropped when the job was cancelled meanwhile).
    pub async fn next_stage(&self, job_id: i64, spec: JobSpec, started: Instant) {
        let s = self.0;
        s.count_analysis(started);
        match self.adapt(job_id, spec).await {
            Ok(grown) if grown.state == JobState::Failed => s.job_ended(job_id),
            Ok(_) => {}
            Err(ServiceError::NotStored { message }) => {
                tracing::info!(job = job_id, %message, "next stage dropped");
                s.job_ended(job_id);
            }
            Err(e) => {
                tracing::error!(job = job_id, error = %e, "the next stage failed");
                // A spec refusal (the analysis memory bound) is the owner's to read;
                // anything else stays in the log.
                let why = match &e {
                    ServiceError::Spec(spec) => spec.to_string(),
                    _ => "an internal error (the coordinator's log has it)".to_string(),
                };
                s.analysis_failed(job_id, &format!("the next stage could not start: {why}"))
                    .await;
                s.job_ended(job_id);
            }
        }
    }

    /// Job `job` (prepared as `old`) onto the grid and sizes of `spec`: the spec
    /// validated (422, naming the field) and admitted, then in one transaction its δ
    /// placed on the new grid, each δ planned again on its stored prefix, the batches of
    /// the new work offered, the spec stored, and the job moved to `queued` (then on to
    /// analyzing when nothing is missing, or failed).
    async fn regrow(
        &self,
        job: &JobRow,
        old: &PreparedJob,
        spec: JobSpec,
        queued: JobState,
    ) -> Result<Grown, ServiceError> {
        let s = self.0;
        let new = crate::cpu::run(move || spec.prepare())
            .await
            .map_err(SpecError::Invalid)?;
        s.scheduler().admit(&new).map_err(SpecError::Invalid)?;
        let id = &job.uid;
        let spec_json =
            serde_json::to_string(&new.spec).map_err(|e| ServiceError::Internal(e.to_string()))?;
        let bits = |v: f64| v.to_bits();
        let places: Vec<usize> = old
            .deltas
            .iter()
            .map(|d| {
                new.deltas
                    .iter()
                    .position(|n| bits(n.value()) == bits(d.value()))
                    .ok_or_else(|| ServiceError::Internal(format!("δ {} left the grid", d.value())))
            })
            .collect::<Result<_, _>>()?;
        let keys = new.stream_keys(&job.numerics);
        let added: Vec<(usize, f64, String)> = (0..new.deltas.len())
            .filter(|i| !places.contains(i))
            .map(|i| (i, new.deltas[i].value(), keys.samples[i].clone()))
            .collect();

        let mut tx = s
            .store()
            .begin_growth(job.id, job.state)
            .await?
            .ok_or_else(|| ServiceError::NotStored {
                message: format!(
                    "job {id} changed meanwhile, or a reanalysis of it runs: ask again once it \
                     is done"
                ),
            })?;
        tx.regrid(&places, &added).await?;
        let (mut batches, mut open, mut failed) = (0, false, None);
        for d in 0..new.deltas.len() {
            let p = tx.stored_prefix(d).await?;
            // A new δ's stream may hold realizations of other jobs: its batches start
            // after them.
            let progress = DeltaProgress {
                delta: p.delta,
                planned: p.planned.max(p.drawn.len()),
                drawn: &p.drawn,
            };
            let decision = s.scheduler().planner().plan_delta(&new, d, &progress);
            batches += tx
                .apply_delta(d, &p, conv_mean(&p.drawn), &decision)
                .await?;
            match decision {
                DeltaDecision::Enqueue { .. } => open = true,
                DeltaDecision::Exhausted { message } => {
                    failed.get_or_insert(message);
                }
                DeltaDecision::Converged { .. } => {}
            }
        }
        if open && batches == 0 && failed.is_none() {
            return Err(ServiceError::Internal(format!(
                "job {id}: a δ needs realizations that no batch covers"
            )));
        }
        tx.store_spec(&spec_json).await?;
        if !tx.move_job(job.state, queued, None).await? {
            return Err(ServiceError::job_state(
                job.state,
                format!("job {id} changed meanwhile"),
            ));
        }
        let (event, error) = match &failed {
            Some(message) => (Some(JobEvent::Failed), Some(message.as_str())),
            None if !open => (Some(JobEvent::Converged), None),
            None => (None, None),
        };
        let mut state = queued;
        if let Some(to) = event.and_then(|e| next_state(queued, e)) {
            tx.move_job(queued, to, error).await?;
            state = to;
        }
        tx.commit().await?;
        let max_realizations = new.spec.sampling.max_realizations;
        let deltas = new.deltas.len();
        s.scheduler().forget(job.id);
        match state {
            JobState::Analyzing => {
                s.scheduler().remember(job.id, Arc::new(new));
                s.start_analysis(job.id);
            }
            JobState::Failed => s.job_ended(job.id),
            _ => s.scheduler().remember(job.id, Arc::new(new)),
        }
        Ok(Grown {
            state,
            deltas,
            max_realizations,
            batches,
        })
    }
}
