//! The scheduling policy: which batches a job starts with, how far each δ's Monte Carlo
//! is enqueued under the prefix convergence rule (docs/method.md §2), whether uploaded
//! outputs fit their batch, and the cache of prepared jobs. No SQL and no HTTP: the
//! service ([`crate::service`]) applies this policy through the store.
//!
//! Which realizations a δ needs is decided by `shared::identification::plan` on the
//! contiguous prefix of stored realizations only (failed and rejected ones included, in
//! index order), so n_s — and with it the result — does not depend on how many workers
//! ran, how fast, or in which order their batches arrived.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};

use shared::identification::{Drawn, FIGURE_DECIMATION, Plan, Task, max_drawn, plan};
use shared::job::{JobError, JobSpec, PreparedJob, Reject};
use shared::protocol::{TaskKind, TaskOutput, WireOutput};

use crate::store::codec::{batch_tasks, task_key};
use crate::store::work::sample_batches;
use crate::store::{BatchRow, NewBatch, Store, StoreError};

/// Why a submitted body is not a job that can run.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The body is not a job spec (syntax, unknown field, wrong type): 400.
    #[error("{0}")]
    Parse(JobError),
    /// The spec is well-formed but not valid: 422.
    #[error("{0}")]
    Invalid(JobError),
}

/// Why the prepared job of a stored job could not be had.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    /// The stored spec no longer prepares (it was stored by another build).
    #[error("{0}")]
    Job(String),
    #[error(transparent)]
    Store(#[from] StoreError),
}

pub struct Scheduler {
    /// Prepared jobs by row id (building the model takes a moment; every upload needs it).
    prepared: Mutex<HashMap<i64, Arc<PreparedJob>>>,
    /// Extra batches enqueued beyond what the rule needs now (0: none).
    lookahead_batches: usize,
    /// The most memory one job's analysis may take, bytes (None: no bound).
    max_analysis_memory: Option<u64>,
}

impl Scheduler {
    pub fn new(lookahead_batches: usize, max_analysis_memory: Option<u64>) -> Scheduler {
        Scheduler {
            prepared: Mutex::new(HashMap::new()),
            lookahead_batches,
            max_analysis_memory,
        }
    }

    /// Whether this coordinator can analyse `job` at its largest within its memory
    /// bound (`--max-analysis-memory-mib`). The error names the fields that size it.
    pub fn admit(&self, job: &PreparedJob) -> Result<(), JobError> {
        let Some(budget) = self.max_analysis_memory else {
            return Ok(());
        };
        let need = analysis_peak_bytes(job);
        if need <= budget {
            return Ok(());
        }
        let s = &job.spec;
        Err(JobError {
            field: "sampling.max_realizations".into(),
            message: format!(
                "the analysis of this job may need {} MiB ({} realizations at most, each a \
                 spectrum of analysis.n_freq = {} and ω_bit at n_t/{} = {} samples; \
                 docs/deploy.md, \"Memory of the coordinator\"), more than this coordinator's \
                 --max-analysis-memory-mib {}: lower sampling.max_realizations, analysis.n_freq \
                 or analysis.n_t, or run it on a coordinator with more memory",
                need.div_ceil(1 << 20),
                job_realizations(job),
                s.analysis.n_freq,
                FIGURE_DECIMATION,
                s.analysis.n_t.div_ceil(FIGURE_DECIMATION),
                budget >> 20,
            ),
        })
    }

    /// Parse and validate a submitted body, and build its model. CPU work (a long series,
    /// the model): run it off the async threads.
    pub fn prepare(body: &str) -> Result<PreparedJob, SpecError> {
        let spec = JobSpec::from_json(body).map_err(SpecError::Parse)?;
        spec.prepare().map_err(SpecError::Invalid)
    }

    /// The first batches of a job — the fixed tasks, then for every δ the realizations
    /// the convergence rule needs before it can decide anything — and per δ how many
    /// realizations that plans.
    pub fn first_batches(&self, job: &PreparedJob) -> (Vec<NewBatch>, Vec<usize>) {
        let mut batches: Vec<NewBatch> = job
            .fixed_tasks()
            .into_iter()
            .map(|t| {
                let (kind, delta_index, first) = task_key(t);
                NewBatch {
                    kind,
                    delta_index,
                    first,
                    count: 1,
                }
            })
            .collect();
        let mut planned = Vec::with_capacity(job.deltas.len());
        for d in 0..job.deltas.len() {
            let up_to = match self.plan_ahead(job, &[]) {
                Plan::NeedMore { up_to } => up_to,
                Plan::Converged { .. } | Plan::Exhausted { .. } => 0,
            };
            batches.extend(sample_batches(d, 0, up_to, job.rule.batch_size));
            planned.push(up_to);
        }
        (batches, planned)
    }

    /// The prefix rule with this scheduler's lookahead: `lookahead_batches` batches beyond
    /// what the rule needs now, never past the index cap [`max_drawn`].
    pub fn plan_ahead(&self, job: &PreparedJob, drawn: &[Drawn]) -> Plan {
        match plan(job, drawn) {
            Plan::NeedMore { up_to } => Plan::NeedMore {
                up_to: (up_to + self.lookahead_batches * job.rule.batch_size).min(max_drawn(job)),
            },
            other => other,
        }
    }

    /// Keep the prepared job of a stored job.
    pub fn remember(&self, job_id: i64, job: Arc<PreparedJob>) {
        self.cache().insert(job_id, job);
    }

    /// The prepared job of a row id, from the cache or from the stored spec.
    pub async fn prepared(
        &self,
        store: &Store,
        job_id: i64,
    ) -> Result<Arc<PreparedJob>, PrepareError> {
        if let Some(job) = self.cache().get(&job_id) {
            return Ok(job.clone());
        }
        let Some((_, spec)) = store.job_spec(job_id).await? else {
            return Err(StoreError::Corrupt(format!("job {job_id} vanished")).into());
        };
        let job = crate::cpu::run(move || JobSpec::from_json(&spec).and_then(|s| s.prepare()))
            .await
            .map_err(|e| PrepareError::Job(e.to_string()))?;
        let job = Arc::new(job);
        self.remember(job_id, job.clone());
        Ok(job)
    }

    /// Drop a job that has ended from the cache.
    pub fn forget(&self, job_id: i64) {
        self.cache().remove(&job_id);
    }

    /// Whether a job's prepared form is cached (for tests).
    pub fn is_cached(&self, job_id: i64) -> bool {
        self.cache().contains_key(&job_id)
    }

    fn cache(&self) -> std::sync::MutexGuard<'_, HashMap<i64, Arc<PreparedJob>>> {
        self.prepared.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Longest failure text of an uploaded output (the library's are a line).
const MAX_FAILURE_BYTES: usize = 4096;

/// Why uploaded outputs do not fit their batch: the field at fault (e.g.
/// `outputs[2].output.spectrum`) and a message.
pub type Misfit = (String, String);

/// The most realizations a job stores: every δ at `max_realizations` (twice that with
/// `sampling.reject = "stick"`, whose rejected realizations are replaced by the next
/// germs and stay stored), its experiments and the deterministic run.
pub fn job_realizations(job: &PreparedJob) -> u64 {
    let s = &job.spec.sampling;
    let per_delta = s.max_realizations as u64 * if s.reject == Reject::Stick { 2 } else { 1 };
    job.deltas.len() as u64 * per_delta + job.experiments.len() as u64 + 1
}

/// The coordinator's peak memory while it analyses `job` at its largest, bytes: the
/// model measured in docs/deploy.md ("Memory of the coordinator"),
/// 35 MB + R × 8 B × (7.5 n_freq + 2 n_t/10), rounded up so as to lie at or above each
/// measured peak (it holds the spectra twice and their PCA, and the decimated ω_bit).
pub fn analysis_peak_bytes(job: &PreparedJob) -> u64 {
    let a = &job.spec.analysis;
    peak_bytes(job_realizations(job), a.n_freq, a.n_t)
}

/// [`analysis_peak_bytes`] of `realizations` with spectra of `n_freq` and windows of
/// `n_t` samples.
pub fn peak_bytes(realizations: u64, n_freq: usize, n_t: usize) -> u64 {
    let per_realization =
        8.0 * (7.5 * n_freq as f64 + 2.0 * n_t.div_ceil(FIGURE_DECIMATION) as f64);
    (35e6 + realizations as f64 * per_realization).ceil() as u64
}

/// The outputs must be exactly the batch's tasks, each with the sizes of the job (none
/// for a failed sample) and finite values.
pub fn validate_outputs(
    job: &PreparedJob,
    batch: &BatchRow,
    outputs: &[TaskOutput],
) -> Result<(), Misfit> {
    let expected = batch_tasks(batch.kind, batch.delta_index, batch.first, batch.count)
        .map_err(|e| ("outputs".to_string(), e.to_string()))?;
    if outputs.len() != expected.len() {
        return Err((
            "outputs".into(),
            format!(
                "{} outputs for a batch of {} tasks",
                outputs.len(),
                expected.len()
            ),
        ));
    }
    let expected: HashSet<Task> = expected.into_iter().collect();
    let mut seen = HashSet::new();
    let sizes = Sizes {
        n_freq: job.plan.frequencies().len(),
        n_omega: job.window.n_t.div_ceil(FIGURE_DECIMATION),
        n_t: job.window.n_t,
    };
    for (k, o) in outputs.iter().enumerate() {
        let at = |field: &str| format!("outputs[{k}]{field}");
        if !expected.contains(&o.task) {
            return Err((
                at(".task"),
                format!("task {:?} is not in this batch", o.task),
            ));
        }
        if !seen.insert(o.task) {
            return Err((at(".task"), format!("task {:?} is listed twice", o.task)));
        }
        sizes
            .check(o)
            .and_then(|()| check_finite(o.task, &o.output))
            .and_then(|()| sizes.check_record(o))
            .map_err(|(field, message)| (at(&field), message))?;
    }
    Ok(())
}

/// The sizes of a job's outputs.
struct Sizes {
    n_freq: usize,
    n_omega: usize,
    n_t: usize,
}

impl Sizes {
    /// The vectors' lengths; a failed output's are 0. Err: (the field under the output,
    /// message).
    fn check(&self, o: &TaskOutput) -> Result<(), Misfit> {
        let out = &o.output;
        if let Some(failure) = &out.failure {
            return check_failed(o.task, failure, out);
        }
        if out.spectrum.len() != self.n_freq {
            return Err((
                ".output.spectrum".into(),
                format!(
                    "{:?}: {} spectrum values, the job has n_freq = {}",
                    o.task,
                    out.spectrum.len(),
                    self.n_freq
                ),
            ));
        }
        if out.omega_decimated.len() != self.n_omega {
            return Err((
                ".output.omega_decimated".into(),
                format!(
                    "{:?}: {} decimated ω_bit values, the job's window gives {}",
                    o.task,
                    out.omega_decimated.len(),
                    self.n_omega
                ),
            ));
        }
        Ok(())
    }

    /// The deterministic task comes with its whole record.
    fn check_record(&self, o: &TaskOutput) -> Result<(), Misfit> {
        match (o.task, &o.record) {
            (Task::Deterministic, None) => Err((
                ".record".into(),
                "the deterministic task needs its record".into(),
            )),
            (Task::Deterministic, Some(r)) if r.omega_bit.len() != self.n_t => Err((
                ".record.omega_bit".into(),
                format!(
                    "the deterministic record has {} samples, the window has {}",
                    r.omega_bit.len(),
                    self.n_t
                ),
            )),
            _ => Ok(()),
        }
    }
}

/// A sample the solver could not finish: stored (and skipped by the prefix rule) with
/// empty blobs. The fixed tasks cannot do without their output: their failure is a
/// `fail` of the batch.
fn check_failed(task: Task, failure: &str, out: &WireOutput) -> Result<(), Misfit> {
    if TaskKind::of(task) != TaskKind::Sample {
        return Err((
            ".output.failure".into(),
            format!("{task:?}: only a sample can be uploaded as failed (report it with /fail)"),
        ));
    }
    if failure.len() > MAX_FAILURE_BYTES {
        return Err((
            ".output.failure".into(),
            format!(
                "{task:?}: a failure text of {} bytes (at most {MAX_FAILURE_BYTES})",
                failure.len()
            ),
        ));
    }
    for (field, len) in [
        ("spectrum", out.spectrum.len()),
        ("omega_decimated", out.omega_decimated.len()),
    ] {
        if len != 0 {
            return Err((
                format!(".output.{field}"),
                format!("{task:?}: a failed realization has {len} {field} values, not 0"),
            ));
        }
    }
    Ok(())
}

/// Every number of an output is finite (and a refined step > 0).
fn check_finite(task: Task, out: &WireOutput) -> Result<(), Misfit> {
    let non_finite = [
        ("conv", out.conv.is_finite()),
        (
            "g",
            out.g.g11.is_finite() && out.g.g12.is_finite() && out.g.g22.is_finite(),
        ),
        ("spectrum", out.spectrum.all_finite()),
        ("omega_decimated", out.omega_decimated.all_finite()),
        (
            "refined_dt",
            out.refined_dt.is_none_or(|dt| dt.is_finite() && dt > 0.0),
        ),
    ]
    .into_iter()
    .find(|(_, finite)| !finite);
    match non_finite {
        None => Ok(()),
        Some((field, _)) => Err((
            format!(".output.{field}"),
            if field == "refined_dt" {
                format!("{task:?}: refined_dt must be a finite step > 0")
            } else {
                format!("{task:?}: non-finite values in {field}")
            },
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::peak_bytes;

    /// The estimate against the peaks measured in docs/deploy.md ("Memory of the
    /// coordinator": `VmHWM` of `coordinator local`, 10 δ, 10 experiments): never
    /// below a measured peak, at most 5 % above it.
    #[test]
    fn the_memory_estimate_bounds_the_measured_peaks_closely() {
        for (realizations, n_freq, n_t, measured_mb) in [
            (211, 256, 10_000, 40.1),
            (2_011, 256, 2_000, 69.1),
            (2_011, 256, 10_000, 93.4),
            (2_011, 4_096, 10_000, 552.8),
        ] {
            let estimate = peak_bytes(realizations, n_freq, n_t) as f64 / 1e6;
            assert!(
                estimate >= measured_mb && estimate <= 1.05 * measured_mb,
                "R = {realizations}, n_freq = {n_freq}, n_t = {n_t}: estimate {estimate:.1} MB, \
                 measured {measured_mb} MB"
            );
        }
    }
}
