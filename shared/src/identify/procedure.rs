//! The whole identification, end to end (docs/method.md §1–§5): the tasks a job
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

use super::calibration::{
    CalibrationRow, ConfidenceSet, DeltaSamples, LikelihoodSettings, pseudo_optima, summarize,
};
use super::convergence::{Verdict, conv_history, verdict};
use super::density::densities;
use super::likelihood::{AnalysisError, DeltaAnalysis, optimum};
use crate::job::{Experiment, JobError, JobSpec, PreparedJob, Reject};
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
    /// Synthetic experiment `index` (of the job's list of experiments), from the
    /// experiment's own stream.
    Experiment { index: usize },
    /// Realization `index` of candidate `delta_index`.
    Sample { delta_index: usize, index: u64 },
}

/// What a simulated task returns, and all that the analysis needs of it.
///
/// A realization the solver could not finish even at the finest step it was allowed
/// (`max_refinements` halvings of Δt) has `failure` set, an empty spectrum and
/// conv = 0: it is reported and skipped, never a reason to fail the job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealizationOutput {
    pub spectrum: Vec<f64>,
    pub conv: f64,
    /// ω_bit on every FIGURE_DECIMATION-th window sample.
    pub omega_decimated: Vec<f64>,
    pub g: GMatrix,
    /// Solver work of every attempt, summed.
    pub stats: SolverStats,
    /// The step the history was integrated with, when the model's own Δt failed and the
    /// realization was re-run from t = 0 at Δt/2, Δt/4, …; None at the model's Δt.
    #[serde(default)]
    pub refined_dt: Option<f64>,
    /// ω_bit ≤ 0 somewhere in the window (the bit sticks or turns backwards).
    #[serde(default)]
    pub stick: bool,
    /// Why the solver failed at every step tried; None for a finished realization.
    #[serde(default)]
    pub failure: Option<String>,
}

impl RealizationOutput {
    /// Whether the Monte Carlo uses this realization under the job's `sampling.reject`.
    pub fn usable(&self, reject: Reject) -> bool {
        Drawn::of(self).usable(reject)
    }
}

impl PreparedJob {
    /// Simulate one task. A pure function of (job spec, task).
    ///
    /// A history whose solve fails is re-run from t = 0 at Δt/2, Δt/4, … up to
    /// `max_refinements` times (the same sequence on every worker, so the result stays a
    /// pure function of the spec). A Monte Carlo sample that fails at every step comes back
    /// as an output with `failure` set; the deterministic run and an experiment that fail
    /// are errors (the job cannot do without them).
    pub fn run(&self, task: Task) -> TaskOutcome {
        let g = match task {
            Task::Deterministic => GMatrix::IDENTITY,
            Task::Experiment { index } => match self.experiments.get(index) {
                Some(Experiment::Synthetic { delta, seed, germ }) => {
                    realization_matrix(*delta, Domain::Experiment, *seed, *germ)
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
        let (sim, refined_dt) = match self.model.simulate_refined(g, &self.window) {
            Ok(done) => done,
            Err(SimulationError::Unfinished { reason, dt })
                if matches!(task, Task::Sample { .. }) =>
            {
                return Ok((
                    RealizationOutput {
                        spectrum: Vec::new(),
                        conv: 0.0,
                        omega_decimated: Vec::new(),
                        g,
                        stats: SolverStats::default(),
                        refined_dt: Some(dt),
                        stick: false,
                        failure: Some(reason),
                    },
                    Record::default(),
                ));
            }
            Err(e) => return Err(e),
        };
        let stats = sim.stats;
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
        let stick = sim.record.sticks();
        Ok((
            RealizationOutput {
                spectrum,
                conv: sim.conv,
                omega_decimated,
                g,
                stats,
                refined_dt,
                stick,
                failure: None,
            },
            sim.record,
        ))
    }

    /// The tasks the job always needs besides the Monte Carlo samples: the deterministic
    /// run and each synthetic experiment.
    pub fn fixed_tasks(&self) -> Vec<Task> {
        let mut tasks = vec![Task::Deterministic];
        for (index, e) in self.experiments.iter().enumerate() {
            if matches!(e, Experiment::Synthetic { .. }) {
                tasks.push(Task::Experiment { index });
            }
        }
        tasks
    }

    /// The experimental spectra, one per experiment: simulated (synthetic; `simulated`
    /// holds the outputs of the `Task::Experiment` tasks by index), computed from a
    /// series, or given.
    pub fn experiment_spectra(
        &self,
        simulated: &BTreeMap<usize, RealizationOutput>,
    ) -> Result<Vec<Vec<f64>>, AnalysisError> {
        self.experiments
            .iter()
            .enumerate()
            .map(|(e, x)| match x {
                Experiment::Synthetic { .. } => simulated
                    .get(&e)
                    .map(|o| o.spectrum.clone())
                    .ok_or(AnalysisError::BadGrid(format!(
                        "synthetic experiment {e} has not been simulated"
                    ))),
                Experiment::Series { omega_bit } => self.plan.modulus(omega_bit),
                Experiment::Spectrum { values } => Ok(values.clone()),
            })
            .collect()
    }
}

/// What the Monte Carlo rule needs to know of one drawn realization.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drawn {
    pub conv: f64,
    pub failed: bool,
    pub stick: bool,
}

impl Drawn {
    pub fn of(o: &RealizationOutput) -> Drawn {
        Drawn {
            conv: o.conv,
            failed: o.failure.is_some(),
            stick: o.stick,
        }
    }

    /// Whether the prefix rule counts it under `sampling.reject`.
    pub fn usable(&self, reject: Reject) -> bool {
        !(self.failed || (reject == Reject::Stick && self.stick))
    }
}

/// Where the Monte Carlo of one δ stands, from realizations 0 … k − 1 of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Plan {
    /// The analysis uses the first `n_s` usable realizations, all among indices
    /// 0 … consumed − 1.
    Converged { n_s: usize, consumed: usize },
    /// Nothing can be decided before realizations 0 … up_to − 1 are all available.
    NeedMore { up_to: usize },
    /// Realizations 0 … drawn − 1 (the cap, [`max_drawn`]) hold fewer usable ones than
    /// `min_realizations`: the δ cannot be analysed.
    Exhausted { usable: usize, drawn: usize },
}

/// How many realizations of one δ may be drawn in all, usable or not: twice
/// `max_realizations` (a δ whose realizations fail or are rejected more often than
/// that is reported, not sampled forever).
pub fn max_drawn(job: &PreparedJob) -> usize {
    job.rule.max_realizations.saturating_mul(2)
}

/// The prefix rule of docs/method.md §2 over the usable realizations: failed ones, and
/// with `sampling.reject = "stick"` sticking ones, are skipped and replaced by the next
/// germs. `drawn` are realizations 0 … k − 1 in index order. A pure function of them,
/// whatever order they were simulated in.
pub fn plan(job: &PreparedJob, drawn: &[Drawn]) -> Plan {
    let reject = job.spec.sampling.reject;
    let cap = max_drawn(job);
    let drawn = &drawn[..drawn.len().min(cap)];
    let usable: Vec<(usize, f64)> = drawn
        .iter()
        .enumerate()
        .filter(|(_, d)| d.usable(reject))
        .map(|(i, d)| (i, d.conv))
        .collect();
    let conv: Vec<f64> = usable.iter().map(|&(_, c)| c).collect();
    match verdict(&conv, &job.rule) {
        Verdict::Converged { n_s } => Plan::Converged {
            n_s,
            consumed: usable[n_s - 1].0 + 1,
        },
        Verdict::NeedMore { up_to } => {
            if drawn.len() >= cap {
                if usable.len() >= job.rule.min_realizations {
                    // The cap stops the sampling: analyse what is there.
                    Plan::Converged {
                        n_s: usable.len(),
                        consumed: usable.last().map_or(0, |u| u.0 + 1),
                    }
                } else {
                    Plan::Exhausted {
                        usable: usable.len(),
                        drawn: drawn.len(),
                    }
                }
            } else {
                Plan::NeedMore {
                    up_to: (drawn.len() + up_to - conv.len()).min(cap),
                }
            }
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

/// A realization re-run at a finer step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Refined {
    pub index: u64,
    pub dt: f64,
}

/// A realization the solver could not finish at any step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Failed {
    pub index: u64,
    pub reason: String,
}

/// The result for one candidate δ (docs/method.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeltaResult {
    #[serde(flatten)]
    pub analysis: DeltaAnalysis,
    /// Realizations 0 … drawn − 1 were looked at to find the n_s usable ones.
    pub drawn: usize,
    /// Among them: re-run at a finer step (and finished),
    pub refined_dt: Vec<Refined>,
    /// not finished at any step (left out),
    pub failed: Vec<Failed>,
    /// with ω_bit ≤ 0 in the window,
    pub stick: usize,
    /// left out by `sampling.reject`.
    pub rejected: usize,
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

/// The whole result of a job (docs/method.md §5). A pure function of the spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentificationResult {
    pub name: String,
    pub delta_opt: f64,
    pub on_grid_edge: bool,
    pub curve: Vec<CurvePoint>,
    pub deltas: Vec<DeltaResult>,
    pub frequencies_hz: Vec<f64>,
    /// The spectrum of the first experiment.
    pub experiment_spectrum: Vec<f64>,
    /// G_b of the first experiment, if synthetic.
    pub experiment_g: Option<GMatrix>,
    /// Every experiment's spectrum and G_b (synthetic ones), in the order of the spec.
    pub experiment_spectra: Vec<Vec<f64>>,
    pub experiment_gs: Vec<Option<GMatrix>>,
    /// The Neyman confidence set of δ_opt and the calibration behind it (None when
    /// `analysis.calibration` is false).
    pub confidence_set: Option<ConfidenceSet>,
    pub calibration: Option<Vec<CalibrationRow>>,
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

/// What the sampling of one δ left for its [`DeltaResult`], besides the analysis.
struct Sampled {
    drawn: usize,
    refined_dt: Vec<Refined>,
    failed: Vec<Failed>,
    stick: usize,
    rejected: usize,
    solver: SolverStats,
    conv_history: Vec<f64>,
    converged_by_tol: bool,
}

/// The analysis of a job from its outputs: `samples[d]` holds realizations 0 … k − 1 of
/// δ_d in index order (at least up to where [`plan`] says the δ converged; any beyond are
/// ignored), `experiments` the outputs of the `Task::Experiment` tasks by index.
pub fn analyze(
    job: &PreparedJob,
    samples: &[Vec<RealizationOutput>],
    deterministic: (&RealizationOutput, &Record),
    experiments: &BTreeMap<usize, RealizationOutput>,
) -> Result<IdentificationResult, AnalysisError> {
    let a = &job.spec.analysis;
    let reject = job.spec.sampling.reject;
    let experiment_spectra = job.experiment_spectra(experiments)?;
    let experiment_gs: Vec<Option<GMatrix>> = (0..job.experiments.len())
        .map(|e| experiments.get(&e).map(|o| o.g))
        .collect();

    // Per δ: the usable realizations the prefix rule chose, and what was left out.
    let mut used: Vec<Vec<&RealizationOutput>> = Vec::with_capacity(samples.len());
    let mut germs: Vec<Vec<u64>> = Vec::with_capacity(samples.len());
    let mut partial = Vec::with_capacity(samples.len());
    for (d, outputs) in samples.iter().enumerate() {
        let delta = job.deltas[d].value();
        let drawn: Vec<Drawn> = outputs.iter().map(Drawn::of).collect();
        let consumed = match plan(job, &drawn) {
            Plan::Converged { consumed, .. } => consumed,
            other => {
                return Err(AnalysisError::InvalidParameter(format!(
                    "delta {delta}: the Monte Carlo has not converged ({other:?})"
                )));
            }
        };
        let mut u = Vec::new();
        let mut g = Vec::new();
        let mut refined_dt = Vec::new();
        let mut failed = Vec::new();
        let (mut stick, mut rejected) = (0, 0);
        let mut solver = SolverStats::default();
        for (i, o) in outputs[..consumed].iter().enumerate() {
            if let Some(dt) = o.refined_dt.filter(|_| o.failure.is_none()) {
                refined_dt.push(Refined {
                    index: i as u64,
                    dt,
                });
            }
            if let Some(reason) = &o.failure {
                failed.push(Failed {
                    index: i as u64,
                    reason: reason.clone(),
                });
            }
            stick += usize::from(o.stick);
            if o.failure.is_none() && !o.usable(reject) {
                rejected += 1;
            }
            if o.usable(reject) {
                solver.add(&o.stats);
                u.push(o);
                g.push(i as u64);
            }
        }
        let conv: Vec<f64> = u.iter().map(|o| o.conv).collect();
        let converged_by_tol = matches!(verdict(&conv, &job.rule), Verdict::Converged { n_s } if n_s < job.rule.max_realizations);
        partial.push(Sampled {
            drawn: consumed,
            refined_dt,
            failed,
            stick,
            rejected,
            solver,
            conv_history: conv_history(&conv),
            converged_by_tol,
        });
        used.push(u);
        germs.push(g);
    }

    let spectra: Vec<Vec<Vec<f64>>> = used
        .iter()
        .map(|u| u.iter().map(|o| o.spectrum.clone()).collect())
        .collect();
    let refs: Vec<&[Vec<f64>]> = spectra.iter().map(Vec::as_slice).collect();
    let grid: Vec<f64> = job.deltas.iter().map(|d| d.value()).collect();
    let dens = densities(&grid, &refs, a.likelihood, a.pca_eps, a.n_red, a.bandwidth)?;
    let analyses: Vec<DeltaAnalysis> = dens
        .iter()
        .map(|d| d.analysis(&experiment_spectra))
        .collect::<Result<_, _>>()?;
    let opt = optimum(&analyses)?;

    let (calibration, confidence_set) = match &a.calibration {
        None => (None, None),
        Some(c) => {
            let m = experiment_spectra.len();
            let cap = c
                .pseudo_experiments
                .map_or(usize::MAX, |n| n.div_ceil(grid.len()));
            let delta_samples: Vec<DeltaSamples> = refs
                .iter()
                .zip(&germs)
                .map(|(s, g)| DeltaSamples {
                    spectra: s,
                    germs: g,
                })
                .collect();
            let optima = pseudo_optima(
                &grid,
                &delta_samples,
                &dens,
                m,
                cap,
                c.method,
                LikelihoodSettings {
                    likelihood: a.likelihood,
                    eps: a.pca_eps,
                    n_red: a.n_red,
                    bandwidth: a.bandwidth,
                },
            )?;
            let (rows, set) = summarize(&grid, &optima, opt.index, c.level, m, c.method);
            (Some(rows), Some(set))
        }
    };

    let mut deltas = Vec::with_capacity(samples.len());
    for (analysis, p) in analyses.iter().cloned().zip(partial) {
        deltas.push(DeltaResult {
            analysis,
            drawn: p.drawn,
            refined_dt: p.refined_dt,
            failed: p.failed,
            stick: p.stick,
            rejected: p.rejected,
            conv_history: p.conv_history,
            converged_by_tol: p.converged_by_tol,
            solver: p.solver,
        });
    }
    let curve = deltas
        .iter()
        .map(|d| CurvePoint {
            delta: d.analysis.delta,
            log_likelihood: d.analysis.log_likelihood,
            n_red: d.analysis.n_red,
            n_s: d.analysis.n_s,
        })
        .collect();
    let figures = figures(job, &used[opt.index], deterministic);
    Ok(IdentificationResult {
        name: job.spec.name.clone(),
        delta_opt: opt.delta_opt,
        on_grid_edge: opt.on_grid_edge,
        curve,
        deltas,
        frequencies_hz: job.plan.frequencies().to_vec(),
        experiment_spectrum: experiment_spectra[0].clone(),
        experiment_g: experiment_gs[0],
        experiment_spectra,
        experiment_gs,
        confidence_set,
        calibration,
        spec: job.spec.clone(),
        model_params: job.model.params.to_map(),
        n_modes: job.model.n_modes(),
        versions: versions(),
        figures,
    })
}

fn figures(
    job: &PreparedJob,
    at_opt: &[&RealizationOutput],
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
    #[error(
        "delta {delta}: only {usable} of the first {drawn} realizations are usable (the others failed or were rejected)"
    )]
    Exhausted {
        delta: f64,
        usable: usize,
        drawn: usize,
    },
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
    let mut deterministic = None;
    let mut experiments = BTreeMap::new();
    for (task, out) in fixed.iter().zip(run_tasks(&job, &fixed, threads)) {
        let out = out.map_err(|error| IdentifyError::Simulation { task: *task, error })?;
        match task {
            Task::Experiment { index } => {
                experiments.insert(*index, out.0);
            }
            _ => deterministic = Some(out),
        }
    }
    let deterministic = deterministic.expect("the fixed tasks hold the deterministic run");

    let n_delta = job.deltas.len();
    let mut samples: Vec<Vec<RealizationOutput>> = vec![Vec::new(); n_delta];
    let mut done = vec![false; n_delta];
    loop {
        let mut tasks = Vec::new();
        for d in 0..n_delta {
            if done[d] {
                continue;
            }
            let drawn: Vec<Drawn> = samples[d].iter().map(Drawn::of).collect();
            match plan(&job, &drawn) {
                Plan::Converged { .. } => done[d] = true,
                Plan::NeedMore { up_to } => {
                    for i in samples[d].len()..up_to {
                        tasks.push(Task::Sample {
                            delta_index: d,
                            index: i as u64,
                        });
                    }
                }
                Plan::Exhausted { usable, drawn } => {
                    return Err(IdentifyError::Exhausted {
                        delta: job.deltas[d].value(),
                        usable,
                        drawn,
                    });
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
                .map(|d| (job.deltas[d].value(), samples[d].len(), done[d]))
                .collect(),
        });
    }
    Ok(analyze(
        &job,
        &samples,
        (&deterministic.0, &deterministic.1),
        &experiments,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(reject: &str, min: usize, max: usize) -> PreparedJob {
        JobSpec::from_json(&format!(
            r#"{{"model": {{"preset": "axial-torsional"}},
                "experiment": {{"synthetic": {{"delta": 0.06, "seed": 1}}}},
                "sampling": {{"batch_size": 5, "min_realizations": {min}, "max_realizations": {max},
                              "window": 1, "tol": 1e-6, "reject": "{reject}"}}}}"#
        ))
        .unwrap()
        .prepare()
        .unwrap()
    }

    /// Realizations 0 … n − 1 with a constant conv (converges at the first candidate),
    /// the ones in `failed` failed and the ones in `stick` sticking.
    fn drawn(n: usize, failed: &[usize], stick: &[usize]) -> Vec<Drawn> {
        (0..n)
            .map(|i| Drawn {
                conv: 1.0,
                failed: failed.contains(&i),
                stick: stick.contains(&i),
            })
            .collect()
    }

    /// Without rejection, sticking realizations count and failed ones are replaced by
    /// the next germs; with `reject = "stick"` sticking ones are replaced too.
    #[test]
    fn unusable_realizations_are_replaced_by_the_next_germs() {
        let keep = job("none", 10, 40);
        // Constant conv: converged at the first candidate, 10 usable.
        assert_eq!(
            plan(&keep, &drawn(10, &[], &[3])),
            Plan::Converged {
                n_s: 10,
                consumed: 10
            }
        );
        // One failure among the first 10: the 11th realization is needed.
        assert_eq!(
            plan(&keep, &drawn(10, &[4], &[3])),
            Plan::NeedMore { up_to: 11 }
        );
        assert_eq!(
            plan(&keep, &drawn(11, &[4], &[3])),
            Plan::Converged {
                n_s: 10,
                consumed: 11
            }
        );
        let reject = job("stick", 10, 40);
        assert_eq!(
            plan(&reject, &drawn(11, &[4], &[3])),
            Plan::NeedMore { up_to: 12 }
        );
        // Realizations beyond the decision do not change it.
        assert_eq!(
            plan(&reject, &drawn(30, &[4], &[3])),
            Plan::Converged {
                n_s: 10,
                consumed: 12
            }
        );
    }

    /// At most 2 × max_realizations are drawn: with enough usable ones the δ is analysed
    /// with what it has, with fewer than min_realizations it is exhausted.
    #[test]
    fn the_draws_are_capped() {
        let j = job("stick", 10, 20);
        assert_eq!(max_drawn(&j), 40);
        // 8 usable (every 5th) of 40: fewer than min_realizations.
        let stick: Vec<usize> = (0..40).filter(|i| i % 5 != 0).collect();
        assert_eq!(
            plan(&j, &drawn(40, &[], &stick)),
            Plan::Exhausted {
                usable: 8,
                drawn: 40
            }
        );
        // Never asks beyond the cap.
        assert_eq!(
            plan(&j, &drawn(38, &[], &stick)),
            Plan::NeedMore { up_to: 40 }
        );
        // 13 usable (every 3rd) whose conv never settles: the cap stops the sampling
        // and the δ is analysed with its 13.
        let mut d = drawn(40, &[], &(0..40).filter(|i| i % 3 != 0).collect::<Vec<_>>());
        for (i, x) in d.iter_mut().enumerate() {
            x.conv = if i % 2 == 0 { 1.0 } else { 100.0 };
        }
        assert_eq!(
            plan(&j, &d),
            Plan::Converged {
                n_s: 14,
                consumed: 40
            }
        );
    }
}
