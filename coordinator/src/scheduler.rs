//! What the coordinator accepts and keeps at hand: a submitted body parsed and
//! validated into a prepared job, the memory bound of its analysis, whether uploaded
//! outputs fit their batch, and the cache of prepared jobs (building the model takes a
//! moment; every upload needs it). No SQL and no HTTP. What a job's δ need next is the
//! lifecycle's ([`crate::lifecycle::Planner`], held here).

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};

use shared::identification::{FIGURE_DECIMATION, Task};
use shared::job::{JobError, JobSpec, PreparedJob, Reject};
use shared::protocol::{TaskKind, TaskOutput, WireOutput};

use crate::lifecycle::Planner;
use crate::store::{BatchRow, Store, StoreError};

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
    /// The store could not be read.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The admission policy and the cache of prepared jobs.
pub struct Scheduler {
    /// Prepared jobs by row id (building the model takes a moment; every upload needs it).
    prepared: Mutex<HashMap<i64, Arc<PreparedJob>>>,
    /// The planning policy (the prefix rule with `--lookahead-batches`).
    planner: Planner,
    /// The most memory one job's analysis may take, bytes (None: no bound).
    max_analysis_memory: Option<u64>,
}

impl Scheduler {
    /// A scheduler that enqueues `lookahead_batches` batches beyond what the rule needs,
    /// and admits jobs whose analysis fits in `max_analysis_memory` bytes (None: any).
    pub fn new(lookahead_batches: usize, max_analysis_memory: Option<u64>) -> Scheduler {
        Scheduler {
            prepared: Mutex::new(HashMap::new()),
            planner: Planner::new(lookahead_batches),
            max_analysis_memory,
        }
    }

    /// The planning policy: what a δ needs next, at submit and after every upload.
    pub fn planner(&self) -> &Planner {
        &self.planner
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

    /// A reanalysis of a job that ran `base` (docs/api.md, "Reanalysis"): the body
    /// `{"analysis": {…}}` read (400 when it does not parse), its block merged into the
    /// job's and the spec validated (422, naming the field).
    pub fn reanalysis(base: &JobSpec, body: &str) -> Result<PreparedJob, SpecError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Body {
            analysis: serde_json::Value,
        }
        let body: Body = shared::job::parse_json(body).map_err(SpecError::Parse)?;
        base.reanalysed(&body.analysis)
            .and_then(|spec| spec.prepare())
            .map_err(SpecError::Invalid)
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
pub type Misfit = JobError;

fn misfit(field: String, message: String) -> Misfit {
    JobError { field, message }
}

/// The most realizations a job stores: every δ at `max_realizations` (twice that with
/// `sampling.reject = "stick"`, whose rejected realizations are replaced by the next
/// germs and stay stored), its experiments and the deterministic run.
pub fn job_realizations(job: &PreparedJob) -> u64 {
    let s = &job.spec.sampling;
    let per_delta = s.max_realizations as u64 * if s.reject == Reject::Stick { 2 } else { 1 };
    job.deltas.len() as u64 * per_delta + job.experiments.len() as u64 + 1
}

/// Time steps of the deterministic run over which [`dry_run`] measures a step's cost.
pub const DRY_RUN_STEPS: u64 = 20_000;

/// What `POST /v1/jobs?dry_run=true` answers (docs/api.md): the job as it would run,
/// nothing stored. Its fields are in alphabetical order, the order of the `json!` object
/// it replaced (serde_json sorts an object's keys), so the answer keeps its bytes.
#[derive(serde::Serialize, schemars::JsonSchema)]
pub struct DryRun {
    /// The memory bound of its analysis at its largest, bytes.
    pub analysis_memory_bytes: u64,
    /// A time step's cost timed here, times the steps.
    pub cpu_seconds: DryRunCpu,
    /// Per δ.
    pub deltas: Vec<DryRunDelta>,
    /// Always `true`: nothing was stored.
    pub dry_run: bool,
    /// The realizations of the fixed tasks, of the first batches, at most.
    pub realizations: DryRunRealizations,
    /// The job as it would be stored, every default resolved (a JSON value: its keys
    /// sorted, as the answer always wrote them).
    #[schemars(with = "JobSpec")]
    pub spec: serde_json::Value,
    /// t_end / dt.
    pub time_steps_per_realization: u64,
}

/// The dry run's `cpu_seconds` (null where the deterministic run fails).
#[derive(serde::Serialize, schemars::JsonSchema)]
pub struct DryRunCpu {
    /// For the realizations at most.
    pub at_most: Option<f64>,
    /// For the first realizations.
    pub first: Option<f64>,
    /// The steps timed.
    pub measured_steps: u64,
    /// For one realization.
    pub per_realization: Option<f64>,
}

/// One δ of the dry run.
#[derive(serde::Serialize, schemars::JsonSchema)]
pub struct DryRunDelta {
    /// 2 × `max_realizations`.
    pub at_most: u64,
    /// The candidate δ.
    pub delta: f64,
    /// `sampling.max_realizations`.
    pub max_realizations: usize,
    /// Racing's cap included.
    pub min_realizations: usize,
    /// The realizations of its first batches.
    pub planned_first: usize,
}

/// The dry run's `realizations`.
#[derive(serde::Serialize, schemars::JsonSchema)]
pub struct DryRunRealizations {
    /// Every realization it may draw.
    pub at_most: u64,
    /// The fixed tasks and every δ's first batches.
    pub first: u64,
    /// The deterministic run and the synthetic records.
    pub fixed: u64,
}

/// [`DryRun`] of `job`.
pub fn dry_run(planner: &Planner, job: &PreparedJob) -> DryRun {
    let (_, planned) = planner.first_batches(job);
    let s = &job.spec.sampling;
    let at_most_per_delta = 2 * s.max_realizations as u64;
    let p = &job.model.params;
    let steps = (p.t_end / p.dt).round() as u64;
    let (measured_steps, seconds_per_step) = step_cost(job);
    let fixed = job.fixed_tasks().len() as u64;
    let first: u64 = planned.iter().map(|&n| n as u64).sum::<u64>() + fixed;
    let at_most = job.deltas.len() as u64 * at_most_per_delta + fixed;
    let per_realization = seconds_per_step.map(|t| t * steps as f64);
    DryRun {
        analysis_memory_bytes: analysis_peak_bytes(job),
        cpu_seconds: DryRunCpu {
            at_most: per_realization.map(|t| t * at_most as f64),
            first: per_realization.map(|t| t * first as f64),
            measured_steps,
            per_realization,
        },
        deltas: job
            .deltas
            .iter()
            .zip(&planned)
            .enumerate()
            .map(|(i, (d, n))| DryRunDelta {
                at_most: at_most_per_delta,
                delta: d.value(),
                max_realizations: s.max_realizations,
                min_realizations: job.rule_of(i).min_realizations,
                planned_first: *n,
            })
            .collect(),
        dry_run: true,
        realizations: DryRunRealizations {
            at_most,
            first,
            fixed,
        },
        spec: serde_json::to_value(&job.spec).unwrap_or(serde_json::Value::Null),
        time_steps_per_realization: steps,
    }
}

/// The seconds of one time step of `job`'s model on this machine: the first
/// [`DRY_RUN_STEPS`] steps (or all, if fewer) of the deterministic run, timed; with how
/// many steps were timed. None if that run fails.
fn step_cost(job: &PreparedJob) -> (u64, Option<f64>) {
    let p = &job.model.params;
    let all = (p.t_end / p.dt).floor() as u64;
    let steps = all.clamp(16, DRY_RUN_STEPS);
    // A window of the last 16 steps of the timed span, one sample a step (its interval
    // is (t_end − t_start) / n_t).
    let window = shared::model::window::Window {
        t_start: (steps - 16) as f64 * p.dt,
        t_end: steps as f64 * p.dt,
        n_t: 16,
    };
    let started = std::time::Instant::now();
    let run = job
        .model
        .simulate(shared::random::g_matrix::GMatrix::IDENTITY, &window);
    let seconds = started.elapsed().as_secs_f64();
    (steps, run.ok().map(|_| seconds / steps as f64))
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
    let expected = batch
        .tasks()
        .map_err(|e| misfit("outputs".into(), e.to_string()))?;
    if outputs.len() != expected.len() {
        return Err(misfit(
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
            return Err(misfit(
                at(".task"),
                format!("task {:?} is not in this batch", o.task),
            ));
        }
        if !seen.insert(o.task) {
            return Err(misfit(
                at(".task"),
                format!("task {:?} is listed twice", o.task),
            ));
        }
        sizes
            .check(o)
            .and_then(|()| check_finite(o.task, &o.output))
            .and_then(|()| sizes.check_record(o))
            .map_err(|e| misfit(at(&e.field), e.message))?;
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
            return Err(misfit(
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
            return Err(misfit(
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
            (Task::Deterministic, None) => Err(misfit(
                ".record".into(),
                "the deterministic task needs its record".into(),
            )),
            (Task::Deterministic, Some(r)) if r.omega_bit.len() != self.n_t => Err(misfit(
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
        return Err(misfit(
            ".output.failure".into(),
            format!("{task:?}: only a sample can be uploaded as failed (report it with /fail)"),
        ));
    }
    if failure.len() > MAX_FAILURE_BYTES {
        return Err(misfit(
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
            return Err(misfit(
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
        Some((field, _)) => Err(misfit(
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
