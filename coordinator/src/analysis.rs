//! The analysis of a job whose every δ has converged: read the converged prefix of
//! realizations of every δ (failed and rejected ones included) and the experiments
//! back from the store, run `shared::identify::procedure::analyze` (the very
//! function the in-process `identify` ends with) on a blocking thread, store the result.
//!
//! Jobs are analysed one at a time, in the order they became ready. A job still
//! `analyzing` when the coordinator stops is analysed again at the next start.

use std::time::Instant;

use shared::identify::procedure::{IdentificationResult, analyze};

use crate::AppState;
use crate::metrics::Metrics;

/// The summary of a result shown in `GET /v1/jobs/{id}` (docs/api.md).
pub fn summary(result: &IdentificationResult) -> serde_json::Value {
    serde_json::json!({
        "delta_opt": result.delta_opt,
        "curve": result.curve,
        "on_grid_edge": result.on_grid_edge,
        "confidence_set": result.confidence_set,
    })
}

/// Analyse the jobs sent on `rx`, one after the other.
pub async fn run_queue(state: AppState, mut rx: tokio::sync::mpsc::UnboundedReceiver<i64>) {
    while let Some(job_id) = rx.recv().await {
        if !state.settings.analysis_delay.is_zero() {
            tokio::time::sleep(state.settings.analysis_delay).await;
        }
        let started = Instant::now();
        match analyze_job(&state, job_id).await {
            Ok(true) => tracing::info!(
                job = job_id,
                seconds = started.elapsed().as_secs_f64(),
                "job done"
            ),
            Ok(false) => tracing::info!(
                job = job_id,
                "analysis finished after the job was cancelled; dropped"
            ),
            Err(e) => {
                tracing::error!(job = job_id, error = %e, "analysis failed");
                if let Err(e2) = state
                    .store()
                    .fail_job(job_id, &format!("analysis: {e}"))
                    .await
                {
                    tracing::error!(job = job_id, error = %e2, "could not mark the job failed");
                }
            }
        }
        state.metrics.analysis_seconds.observe(started.elapsed());
        Metrics::add(&state.metrics.analyses, 1);
        state.scheduler.forget(job_id);
    }
}

/// A result as stored: the whole result and its summary (JSON), (N_red, L) per δ.
struct Computed {
    result: String,
    summary: String,
    per_delta: Vec<(i64, f64)>,
}

/// Ok(true): stored and done; Ok(false): the job was no longer analyzing.
async fn analyze_job(state: &AppState, job_id: i64) -> anyhow::Result<bool> {
    let job = state.scheduler.prepared(job_id).await?;
    let inputs = state.store().analysis_inputs(job_id).await?;
    let computed = tokio::task::spawn_blocking(move || -> anyhow::Result<Computed> {
        let (det_out, det_rec) = &inputs.deterministic;
        let result = analyze(
            &job,
            &inputs.samples,
            (det_out, det_rec),
            &inputs.experiments,
        )?;
        let per_delta = result
            .curve
            .iter()
            .map(|p| (p.n_red as i64, p.log_likelihood))
            .collect();
        Ok(Computed {
            result: serde_json::to_string(&result)?,
            summary: summary(&result).to_string(),
            per_delta,
        })
    })
    .await??;
    Ok(state
        .store()
        .finish_job(
            job_id,
            &computed.summary,
            &computed.result,
            &computed.per_delta,
        )
        .await?)
}
