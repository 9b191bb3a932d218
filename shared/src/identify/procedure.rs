//! The whole identification, end to end (identification.md §1–§5): the tasks a job
//! needs simulated, the result of the analysis of their outputs, and [`identify`], the
//! in-process driver that runs every task on local threads.
//!
//! The coordinator service runs the same tasks on remote workers, stores their
//! [`RealizationOutput`]s and calls the same [`analyze`]: the in-process run and the
//! service share every number-producing line, which is what makes their results
//! bit-identical.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::convergence::{Verdict, conv_history, verdict};
use super::likelihood::{AnalysisError, DeltaAnalysis, analyze_delta, optimum};
use crate::job::{Experiment, JobError, JobSpec, PreparedJob};
use crate::model::bit_rock::GMatrix;
use crate::model::newmark::SolverStats;
use crate::model::realization::{Record, SimulationError, realization_matrix};
use crate::random::streams::Domain;

/// Every how many window samples the time series kept for the figures are taken
/// (10 Hz with the seed's 100 Hz window: ample for a 0.23 Hz torsional motion).
pub const FIGURE_DECIMATION: usize = 10;

/// Something to simulate for a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// The deterministic model (G = I), for the figures.
    Deterministic,
    /// The synthetic experiment, from the experiment's own stream.
    Experiment,
    /// Realization `index` of candidate `delta_index`.
    Sample { delta_index: usize, index: u64 },
}

/// What a simulated task returns, and all that the analysis needs of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealizationOutput {
    pub spectrum: Vec<f64>,
    pub conv: f64,
    /// ω_bit on every FIGURE_DECIMATION-th window sample.
    pub omega_decimated: Vec<f64>,
    pub g: GMatrix,
    pub stats: SolverStats,
}

impl PreparedJob {
    /// Simulate one task. A pure function of (job spec, task).
    pub fn run(&self, task: Task) -> TaskOutcome {
        let g = match task {
            Task::Deterministic => GMatrix::IDENTITY,
            Task::Experiment => match self.experiment {
                Experiment::Synthetic { delta, seed } => {
                    realization_matrix(delta, Domain::Experiment, seed, 0)
                }
                _ => GMatrix::IDENTITY,
            },
            Task::Sample { delta_index, index } => realization_matrix(
                Some(self.deltas[delta_index]),
                Domain::Simulation,
                self.spec.sampling.seed,
                index,
            ),
        };
        let sim = self.model.simulate(g, &self.window)?;
        let spectrum = self
            .plan
            .modulus(&sim.record.omega_bit)
            .map_err(|e| SimulationError::Window(e.to_string()))?;
        let omega_decimated = sim
            .record
            .omega_bit
            .iter()
            .step_by(FIGURE_DECIMATION)
            .copied()
            .collect();
        Ok((
            RealizationOutput {
                spectrum,
                conv: sim.conv,
                omega_decimated,
                g,
                stats: sim.stats,
            },
            sim.record,
        ))
    }

    /// The tasks the job always needs besides the Monte Carlo samples.
    pub fn fixed_tasks(&self) -> Vec<Task> {
        match self.experiment {
            Experiment::Synthetic { .. } => vec![Task::Deterministic, Task::Experiment],
            _ => vec![Task::Deterministic],
        }
    }

    /// The experimental spectrum: simulated (synthetic), computed from the series, or given.
    pub fn experiment_spectrum(
        &self,
        synthetic: Option<&RealizationOutput>,
    ) -> Result<Vec<f64>, AnalysisError> {
        match &self.experiment {
            Experiment::Synthetic { .. } => {
                synthetic
                    .map(|o| o.spectrum.clone())
                    .ok_or(AnalysisError::BadGrid(
                        "the synthetic experiment has not been simulated".into(),
                    ))
            }
            Experiment::Series { omega_bit } => self.plan.modulus(omega_bit),
            Experiment::Spectrum { values } => Ok(values.clone()),
        }
    }
}

/// One point of L(δ).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub delta: f64,
    pub log_likelihood: f64,
    pub n_red: usize,
    pub n_s: usize,
}

/// The result for one candidate δ (identification.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeltaResult {
    #[serde(flatten)]
    pub analysis: DeltaAnalysis,
    /// conv(n) for n = 1 … n_s (seed figure 3a).
    pub conv_history: Vec<f64>,
    /// Whether the tolerance was met before max_realizations.
    pub converged_by_tol: bool,
    /// Solver work summed over the n_s realizations.
    pub solver: SolverStats,
}

/// What the seed's figures 1–5 need.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    /// The deterministic run on the window, every FIGURE_DECIMATION-th sample
    /// (figures 1 and 2a).
    pub deterministic: Record,
    /// Spectrum of the deterministic bit speed (figures 2b and 5).
    pub deterministic_spectrum: Vec<f64>,
    /// At δ_opt: the first realizations of ω_bit(t) (figure 4a), on `time_decimated`.
    pub time_decimated: Vec<f64>,
    pub sample_omega: Vec<Vec<f64>>,
    /// At δ_opt: δ_W(t) = σ_W(t)/μ_W(t) over the n_s realizations (figure 4b).
    pub coefficient_of_variation: Vec<f64>,
    /// At δ_opt: the 5 % and 95 % quantiles and the mean of the spectrum (figure 5).
    pub spectrum_q05: Vec<f64>,
    pub spectrum_q95: Vec<f64>,
    pub spectrum_mean: Vec<f64>,
}

/// The whole result of a job (identification.md §5). A pure function of the spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentificationResult {
    pub name: String,
    pub delta_opt: f64,
    pub on_grid_edge: bool,
    pub curve: Vec<CurvePoint>,
    pub deltas: Vec<DeltaResult>,
    pub frequencies_hz: Vec<f64>,
    pub experiment_spectrum: Vec<f64>,
    /// G_b of the synthetic experiment, if any.
    pub experiment_g: Option<GMatrix>,
    /// The spec as given, and the model parameters with every default resolved.
    pub spec: JobSpec,
    pub model_params: BTreeMap<String, f64>,
    pub n_modes: usize,
    pub versions: BTreeMap<String, String>,
    pub figures: Figures,
}

/// The versions of the code that computed a result.
pub fn versions() -> BTreeMap<String, String> {
    let mut v = BTreeMap::new();
    v.insert("shared".to_string(), env!("CARGO_PKG_VERSION").to_string());
    for item in env!("DRILLID_DEP_VERSIONS")
        .split(',')
        .filter(|s| !s.is_empty())
    {
        if let Some((name, ver)) = item.split_once('=') {
            v.insert(name.to_string(), ver.to_string());
        }
    }
    v
}

/// How many realizations of each δ the analysis uses: the convergence verdict on the
/// prefix of conv_i, or None if more are needed.
pub fn needed(job: &PreparedJob, conv_prefix: &[f64]) -> Verdict {
    verdict(conv_prefix, &job.rule)
}

/// The analysis of a job from its outputs: `samples[d]` holds realizations 0 … n_s−1
/// of δ_d in index order, exactly the prefix the convergence rule chose.
pub fn analyze(
    job: &PreparedJob,
    samples: &[Vec<RealizationOutput>],
    deterministic: (&RealizationOutput, &Record),
    experiment_spectrum: Vec<f64>,
    experiment_g: Option<GMatrix>,
) -> Result<IdentificationResult, AnalysisError> {
    let a = &job.spec.analysis;
    let mut deltas = Vec::with_capacity(samples.len());
    for (d, outputs) in samples.iter().enumerate() {
        let delta = job.deltas[d].value();
        let spectra: Vec<Vec<f64>> = outputs.iter().map(|o| o.spectrum.clone()).collect();
        let conv: Vec<f64> = outputs.iter().map(|o| o.conv).collect();
        let analysis = analyze_delta(
            delta,
            &spectra,
            &experiment_spectrum,
            a.pca_eps,
            a.bandwidth,
        )?;
        let converged_by_tol = matches!(verdict(&conv, &job.rule), Verdict::Converged { n_s } if n_s < job.rule.max_realizations);
        let mut solver = SolverStats::default();
        for o in outputs {
            solver.n_steps += o.stats.n_steps;
            solver.n_halvings += o.stats.n_halvings;
            solver.newton_iterations += o.stats.newton_iterations;
            solver.fixed_point_iterations += o.stats.fixed_point_iterations;
            solver.fixed_point_failures += o.stats.fixed_point_failures;
        }
        deltas.push(DeltaResult {
            analysis,
            conv_history: conv_history(&conv),
            converged_by_tol,
            solver,
        });
    }
    let analyses: Vec<DeltaAnalysis> = deltas.iter().map(|d| d.analysis.clone()).collect();
    let opt = optimum(&analyses)?;
    let curve = deltas
        .iter()
        .map(|d| CurvePoint {
            delta: d.analysis.delta,
            log_likelihood: d.analysis.log_likelihood,
            n_red: d.analysis.n_red,
            n_s: d.analysis.n_s,
        })
        .collect();
    let figures = figures(job, &samples[opt.index], deterministic);
    Ok(IdentificationResult {
        name: job.spec.name.clone(),
        delta_opt: opt.delta_opt,
        on_grid_edge: opt.on_grid_edge,
        curve,
        deltas,
        frequencies_hz: job.plan.frequencies().to_vec(),
        experiment_spectrum,
        experiment_g,
        spec: job.spec.clone(),
        model_params: job.model.params.to_map(),
        n_modes: job.model.n_modes(),
        versions: versions(),
        figures,
    })
}

fn figures(
    job: &PreparedJob,
    at_opt: &[RealizationOutput],
    det: (&RealizationOutput, &Record),
) -> Figures {
    let (det_out, det_rec) = det;
    let dec = |v: &Vec<f64>| {
        v.iter()
            .step_by(FIGURE_DECIMATION)
            .copied()
            .collect::<Vec<f64>>()
    };
    let r = det_rec;
    let deterministic = Record {
        time: dec(&r.time),
        omega_bit: dec(&r.omega_bit),
        theta_bit: dec(&r.theta_bit),
        bit_displacement: dec(&r.bit_displacement),
        bit_speed: dec(&r.bit_speed),
        speed_at_observe: dec(&r.speed_at_observe),
        wob: dec(&r.wob),
        tob: dec(&r.tob),
        rop: dec(&r.rop),
    };
    let n_time = at_opt.first().map_or(0, |o| o.omega_decimated.len());
    let n = at_opt.len() as f64;
    let coefficient_of_variation = (0..n_time)
        .map(|k| {
            let mean = at_opt.iter().map(|o| o.omega_decimated[k]).sum::<f64>() / n;
            let var = at_opt
                .iter()
                .map(|o| (o.omega_decimated[k] - mean).powi(2))
                .sum::<f64>()
                / (n - 1.0);
            var.sqrt() / mean
        })
        .collect();
    let n_freq = job.plan.frequencies().len();
    let mut q05 = Vec::with_capacity(n_freq);
    let mut q95 = Vec::with_capacity(n_freq);
    let mut mean = Vec::with_capacity(n_freq);
    let mut column = Vec::with_capacity(at_opt.len());
    for k in 0..n_freq {
        column.clear();
        column.extend(at_opt.iter().map(|o| o.spectrum[k]));
        mean.push(column.iter().sum::<f64>() / n);
        column.sort_by(f64::total_cmp);
        q05.push(quantile(&column, 0.05));
        q95.push(quantile(&column, 0.95));
    }
    Figures {
        deterministic,
        deterministic_spectrum: det_out.spectrum.clone(),
        time_decimated: (0..n_time)
            .map(|k| {
                job.window.t_start + (k * FIGURE_DECIMATION) as f64 * job.window.sample_interval()
            })
            .collect(),
        sample_omega: at_opt
            .iter()
            .take(5)
            .map(|o| o.omega_decimated.clone())
            .collect(),
        coefficient_of_variation,
        spectrum_q05: q05,
        spectrum_q95: q95,
        spectrum_mean: mean,
    }
}

/// The p-quantile of sorted data, linear between order statistics (Hyndman–Fan type 7).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = (sorted.len() - 1) as f64 * p;
    let (lo, w) = (h.floor() as usize, h - h.floor());
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + w * (sorted[hi] - sorted[lo])
}

/// Errors of an in-process identification.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error(transparent)]
    Job(#[from] JobError),
    #[error("simulating {task:?}: {error}")]
    Simulation { task: Task, error: SimulationError },
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
}

/// Progress of an in-process identification, reported after every round of tasks.
#[derive(Clone, Debug)]
pub struct Progress {
    pub realizations_done: usize,
    /// Per δ: realizations simulated so far and whether the δ has converged.
    pub per_delta: Vec<(f64, usize, bool)>,
}

/// What simulating one task gives: its output and the full window record.
pub type TaskOutcome = Result<(RealizationOutput, Record), SimulationError>;

/// Run the tasks on `threads` threads; outputs come back in the order of `tasks`.
pub fn run_tasks(job: &PreparedJob, tasks: &[Task], threads: usize) -> Vec<TaskOutcome> {
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<TaskOutcome>>> = tasks.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, tasks.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= tasks.len() {
                        break;
                    }
                    let out = job.run(tasks[k]);
                    *slots[k].lock().unwrap_or_else(|p| p.into_inner()) = Some(out);
                }
            });
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|p| p.into_inner())
                .expect("every task slot is filled by the scope above")
        })
        .collect()
}

/// A whole identification in this process: the deterministic run, the experiment,
/// then rounds of Monte Carlo realizations until every δ has converged by the prefix
/// rule, then the analysis. `threads` realizations run at once.
pub fn identify(
    spec: &JobSpec,
    threads: usize,
    progress: &mut dyn FnMut(&Progress),
) -> Result<IdentificationResult, IdentifyError> {
    let job = spec.prepare()?;
    let fixed = job.fixed_tasks();
    let mut fixed_out = Vec::new();
    for (task, out) in fixed.iter().zip(run_tasks(&job, &fixed, threads)) {
        fixed_out.push(out.map_err(|error| IdentifyError::Simulation { task: *task, error })?);
    }
    let experiment_out = fixed
        .iter()
        .position(|t| *t == Task::Experiment)
        .map(|k| &fixed_out[k].0);
    let experiment_spectrum = job.experiment_spectrum(experiment_out)?;
    let experiment_g = experiment_out.map(|o| o.g);

    let n_delta = job.deltas.len();
    let mut samples: Vec<Vec<RealizationOutput>> = vec![Vec::new(); n_delta];
    let mut done: Vec<Option<usize>> = vec![None; n_delta];
    loop {
        let mut tasks = Vec::new();
        for d in 0..n_delta {
            if done[d].is_some() {
                continue;
            }
            let conv: Vec<f64> = samples[d].iter().map(|o| o.conv).collect();
            match needed(&job, &conv) {
                Verdict::Converged { n_s } => done[d] = Some(n_s),
                Verdict::NeedMore { up_to } => {
                    for i in samples[d].len()..up_to {
                        tasks.push(Task::Sample {
                            delta_index: d,
                            index: i as u64,
                        });
                    }
                }
            }
        }
        if tasks.is_empty() {
            break;
        }
        for (task, out) in tasks.iter().zip(run_tasks(&job, &tasks, threads)) {
            let (o, _) = out.map_err(|error| IdentifyError::Simulation { task: *task, error })?;
            if let Task::Sample { delta_index, .. } = task {
                samples[*delta_index].push(o);
            }
        }
        progress(&Progress {
            realizations_done: samples.iter().map(Vec::len).sum(),
            per_delta: (0..n_delta)
                .map(|d| (job.deltas[d].value(), samples[d].len(), done[d].is_some()))
                .collect(),
        });
    }
    for (d, s) in samples.iter_mut().enumerate() {
        s.truncate(done[d].unwrap_or(s.len()));
    }
    let det = &fixed_out[0];
    Ok(analyze(
        &job,
        &samples,
        (&det.0, &det.1),
        experiment_spectrum,
        experiment_g,
    )?)
}
