//! The analysis of a job whose every δ has converged: read the converged prefix of
//! realizations of every δ (failed and rejected ones included) and the experiments
//! back from the store, run `shared::identification::analyze` (the very
//! function the in-process `identify` ends with) on a blocking thread, and hand the
//! result to the service, which stores it (or fails the job) and lets the job go.
//!
//! Jobs are analysed one at a time, in the order they became ready. A job still
//! `analyzing` when the coordinator stops is analysed again at the next start.

use std::time::{Duration, Instant};

use shared::identification::{NumericsRecord, analyze};

use crate::service::{Computed, Service};

/// Analyse the jobs sent on `rx`, one after the other, each after `delay` (a test hook;
/// zero in production).
pub async fn run_queue(
    service: Service,
    mut rx: tokio::sync::mpsc::UnboundedReceiver<i64>,
    delay: Duration,
) {
    while let Some(job_id) = rx.recv().await {
        if !delay.is_zero() {
            tokio::time::sleep(delay).await;
        }
        let started = Instant::now();
        let outcome = compute(&service, job_id).await;
        service.analysis_finished(job_id, outcome, started).await;
    }
}

/// The result of a job, computed from its stored outputs (also how a test checks that
/// the stored rows still give a done job's result).
pub async fn compute(service: &Service, job_id: i64) -> anyhow::Result<Computed> {
    let (job, inputs) = service.analysis_inputs(job_id).await?;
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
