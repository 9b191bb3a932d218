//! The analyses: a job's own, once every δ has converged, and the reanalyses of a done
//! job's stored realizations under another `analysis` block (docs/api.md,
//! "Reanalysis"). Each reads the converged prefix of realizations of every δ (failed and
//! rejected ones included) and the experiments back from the store, runs
//! `shared::identification::analyze` (the very function the in-process `identify` ends
//! with) on a blocking thread, and hands the result to the service, which stores it.
//!
//! An adaptive grid's or a racing job's analysis may instead ask for a next stage
//! (docs/api.md, "Adaptive grids", "Racing"): the service then grows the job by the
//! added δ, or lets the kept δ sample on, and queues it again.
//!
//! Analyses run one at a time, in the order they were asked. One still `analyzing` when
//! the coordinator stops runs again at the next start.

use std::sync::Arc;
use std::time::{Duration, Instant};

use shared::identification::{Conclusion, NumericsRecord, analyze, conclude};
use shared::job::PreparedJob;

use crate::service::{Analysed, AnalysisRequest, Computed, Service};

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
        let _open = service.hold_analyses().await;
        let started = Instant::now();
        match request {
            AnalysisRequest::Job(job_id) => match compute(&service, job_id).await {
                Ok(Analysed::Stage(spec)) => {
                    service.jobs().next_stage(job_id, *spec, started).await;
                }
                Ok(Analysed::Result(c)) => service.analysis_finished(job_id, Ok(c), started).await,
                Err(e) => service.analysis_finished(job_id, Err(e), started).await,
            },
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
/// test checks that the stored rows still give a done job's result), or the next stage
/// of its adaptive grid.
pub async fn compute(service: &Service, job_id: i64) -> anyhow::Result<Analysed> {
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
    match compute_with(service, job_id, job).await? {
        Analysed::Result(c) => Ok(c),
        // `JobSpec::reanalysed` refuses an adaptive grid.
        Analysed::Stage(_) => anyhow::bail!("a reanalysis asked for a stage of an adaptive grid"),
    }
}

/// `job` (the job's spec, or one of its reanalyses') analysed over the stored outputs of
/// job `job_id`, and concluded as the in-process `identify` concludes it.
async fn compute_with(
    service: &Service,
    job_id: i64,
    job: Arc<PreparedJob>,
) -> anyhow::Result<Analysed> {
    let inputs = service.store().analysis_inputs(job_id).await?;
    let numerics = NumericsRecord {
        fingerprint: service.numerics().own.clone(),
        contributors: inputs.contributors.clone(),
    };
    tokio::task::spawn_blocking(move || -> anyhow::Result<Analysed> {
        let (det_out, det_rec) = &inputs.deterministic;
        let result = analyze(
            &job,
            &inputs.samples,
            (det_out, det_rec),
            &inputs.experiments,
            numerics,
        )?;
        Ok(match conclude(&job, result) {
            Conclusion::Final(result) => Analysed::Result(Computed::new(&result)?),
            Conclusion::Stage(spec) => Analysed::Stage(spec),
        })
    })
    .await?
}
