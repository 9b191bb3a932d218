//! The analyses: a job's own, once every δ has converged, and the reanalyses of a done
//! job's stored realizations under another `analysis` block (docs/api.md,
//! "Reanalysis"). Each reads the converged prefix of realizations of every δ (failed and
//! rejected ones included) and the experiments back from the store, runs
//! `shared::identification::analyze` (the very function the in-process `identify` ends
//! with) on a blocking thread, and hands the result to the service, which stores it.
//!
//! Analyses run one at a time, in the order they were asked. One still `analyzing` when
//! the coordinator stops runs again at the next start.

use std::sync::Arc;
use std::time::{Duration, Instant};

use shared::identification::{NumericsRecord, analyze};
use shared::job::PreparedJob;

use crate::service::{AnalysisRequest, Computed, Service};

/// Run the analyses sent on `rx`, one after the other, each after `delay` (a test hook;
/// zero in production).
pub async fn run_queue(
    service: Service,
    mut rx: tokio::sync::mpsc::UnboundedReceiver<AnalysisRequest>,
    delay: Duration,
) {
    while let Some(request) = rx.recv().await {
        if !delay.is_zero() {
            tokio::time::sleep(delay).await;
        }
        let started = Instant::now();
        match request {
            AnalysisRequest::Job(job_id) => {
                let outcome = compute(&service, job_id).await;
                service.analysis_finished(job_id, outcome, started).await;
            }
            AnalysisRequest::Again { job_id, number } => {
                let outcome = compute_again(&service, job_id, number).await;
                service
                    .reanalysis_finished(job_id, number, outcome, started)
                    .await;
            }
        }
    }
}

/// The result of a job's own analysis, computed from its stored outputs (also how a
/// test checks that the stored rows still give a done job's result).
pub async fn compute(service: &Service, job_id: i64) -> anyhow::Result<Computed> {
    let job = service.prepared_job(job_id).await?;
    compute_with(service, job_id, job).await
}

/// The result of analysis `number` of a done job: its stored spec prepared, over the
/// job's stored outputs.
pub async fn compute_again(
    service: &Service,
    job_id: i64,
    number: i64,
) -> anyhow::Result<Computed> {
    let job = service.reanalysis_job(job_id, number).await?;
    compute_with(service, job_id, job).await
}

/// `job` (the job's spec, or one of its reanalyses') analysed over the stored outputs of
/// job `job_id`.
async fn compute_with(
    service: &Service,
    job_id: i64,
    job: Arc<PreparedJob>,
) -> anyhow::Result<Computed> {
    let inputs = service.store().analysis_inputs(job_id).await?;
    let numerics = NumericsRecord {
        fingerprint: service.numerics().own.clone(),
        contributors: inputs.contributors.clone(),
    };
    tokio::task::spawn_blocking(move || -> anyhow::Result<Computed> {
        let (det_out, det_rec) = &inputs.deterministic;
        let result = analyze(
            &job,
            &inputs.samples,
            (det_out, det_rec),
            &inputs.experiments,
            numerics,
        )?;
        Ok(Computed::new(&result)?)
    })
    .await?
}
