//! The tasks a prepared job simulates and what each gives back (docs/method.md §1):
//! the deterministic run, each synthetic experiment, and realization i of each
//! candidate δ.
//!
//! Why this is part of the job and not of the analysis: [`PreparedJob::run`] is a pure
//! function of (job spec, task), the one place a task becomes numbers. `identify()` runs
//! it on local threads ([`run_tasks`]), the workers run it remotely, and the analysis
//! only reads the [`RealizationOutput`]s, wherever they were computed.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::prepare::{Experiment, PreparedJob};
use super::spec::Reject;
use crate::model::SimulationError;
use crate::model::newmark::SolverStats;
use crate::model::realization::Record;
use crate::random::streams::Domain;
use crate::random::{GMatrix, realization_matrix};
use crate::stats::channels::Channels;
use crate::stats::error::AnalysisError;

/// Every how many window samples the time series kept for the figures are taken
/// (10 Hz with the seed's 100 Hz window: ample for a 0.23 Hz torsional motion).
pub const FIGURE_DECIMATION: usize = 10;

/// Something to simulate for a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// The deterministic model (G = I), for the figures.
    Deterministic,
    /// Synthetic experiment `index` (of the job's list of experiments), from the
    /// experiment's own stream.
    Experiment {
        /// Its place in the job's list of experiments.
        index: usize,
    },
    /// Realization `index` of candidate `delta_index`.
    Sample {
        /// The candidate δ's place in the job's grid.
        delta_index: usize,
        /// The realization's index, its germ (docs/method.md §1, "Random numbers").
        index: u64,
    },
}

/// What a simulated task returns, and all that the analysis needs of it.
///
/// A realization the solver could not finish even at the finest step it was allowed
/// (`max_refinements` halvings of Δt) has `failure` set, an empty spectrum and
/// conv = 0: it is reported and skipped, never a reason to fail the job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealizationOutput {
    /// The spectrum W of ω_bit on the job's frequency grid (docs/method.md §1, step 4).
    pub spectrum: Vec<f64>,
    /// conv_i = ∫ ‖U‖² dt over the window (docs/method.md §1, step 5).
    pub conv: f64,
    /// ω_bit on every FIGURE_DECIMATION-th window sample.
    pub omega_decimated: Vec<f64>,
    /// The realization's G_b.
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
    /// The window moments of ROP, TOB and WOB (None for a failed realization, and for one
    /// stored before the channels were kept).
    #[serde(default)]
    pub channels: Option<Channels>,
}

impl RealizationOutput {
    /// Whether the Monte Carlo uses this realization under the job's `sampling.reject`.
    pub fn usable(&self, reject: Reject) -> bool {
        reject.keeps(self.failure.is_some(), self.stick)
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
                        channels: None,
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
        let channels = Some(Channels::of(&sim.record));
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
                channels,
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
                Experiment::Synthetic { .. } => {
                    simulated_experiment(simulated, e).map(|o| o.spectrum.clone())
                }
                Experiment::Series { omega_bit, .. } => self.plan.modulus(omega_bit),
                Experiment::Spectrum { values } => Ok(values.clone()),
            })
            .collect()
    }

    /// The channel features of each experiment (mean and sd of each of
    /// [`PreparedJob::channels`], [`Channels::features_into`]): from the simulation of a
    /// synthetic one, from the logged series of a measured one; empty vectors when the
    /// job reads ω_bit alone.
    pub fn experiment_features(
        &self,
        simulated: &BTreeMap<usize, RealizationOutput>,
    ) -> Result<Vec<Vec<f64>>, AnalysisError> {
        self.experiments
            .iter()
            .enumerate()
            .map(|(e, x)| {
                let mut features = Vec::new();
                if self.channels.is_empty() {
                    return Ok(features);
                }
                let channels = match x {
                    Experiment::Synthetic { .. } => simulated_experiment(simulated, e)?
                        .channels
                        .ok_or(AnalysisError::BadGrid(format!(
                            "synthetic experiment {e} has no channels stored"
                        )))?,
                    Experiment::Series { channels, .. } => *channels,
                    Experiment::Spectrum { .. } => {
                        return Err(AnalysisError::BadGrid(format!(
                            "experiment {e} is a spectrum and carries no channels"
                        )));
                    }
                };
                channels.features_into(&self.channels, &mut features);
                Ok(features)
            })
            .collect()
    }
}

/// The output of synthetic experiment `e` among the simulated ones.
fn simulated_experiment(
    simulated: &BTreeMap<usize, RealizationOutput>,
    e: usize,
) -> Result<&RealizationOutput, AnalysisError> {
    simulated.get(&e).ok_or(AnalysisError::BadGrid(format!(
        "synthetic experiment {e} has not been simulated"
    )))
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
