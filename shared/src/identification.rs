//! The whole identification, end to end (docs/method.md §1–§5): which realizations of
//! each δ count (the prefix rule over the usable ones), the analysis of the outputs of a
//! job's tasks into its result, and [`identify`], the in-process driver that runs every
//! task on local threads.
//!
//! Why the analysis is one function of the stored outputs: the coordinator service runs
//! the same tasks on remote workers (`PreparedJob::run`, in `crate::job`), stores their
//! [`RealizationOutput`]s and calls the same [`analyze`], so the in-process run and the
//! service share every number-producing line, which is what makes their results
//! bit-identical.
//!
//! It sits above both `crate::stats` (the statistical kit, on plain spectra and
//! settings) and `crate::job` (which builds on `stats`), so that neither of them needs
//! it.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::job::schema;
use crate::job::{
    Deltas, JobError, JobSpec, Next, PreparedJob, RacingSpec, Reject, StageOutcome, StopReason,
};
/// The tasks and their outputs, defined with the job that runs them and named here too,
/// where the analysis reads them.
pub use crate::job::{FIGURE_DECIMATION, RealizationOutput, Task, TaskOutcome, run_tasks};
use crate::model::SimulationError;
use crate::model::lateral::LateralSummary;
use crate::model::newmark::SolverStats;
use crate::model::realization::Record;
use crate::random::GMatrix;
use crate::stats::calibration::{
    CalibrationRow, Candidate, ConfidenceSet, CrossFitSettings, DeltaSamples, FittedLikelihood,
    LikelihoodChoice, LikelihoodSettings, Method, Observed, Provenance, Pseudo, SetSettings,
    available_threads, cross_fit, kept_samples, mean_set_size, on_the_grid, pseudo_optima,
    summarize_pseudo,
};
use crate::stats::channels::Channels;
use crate::stats::convergence::{Verdict, conv_history, verdict};
use crate::stats::density::Likelihood;
use crate::stats::error::AnalysisError;
use crate::stats::floor::{Floor, floors, oracle_delta};
use crate::stats::grid::GridModel;
use crate::stats::likelihood::{DeltaAnalysis, optimum, refine};
use crate::stats::summary::SummaryReport;

/// The version of the layout of [`IdentificationResult`] (docs/result.md), its first
/// field `schema_version`. Raised when a field is removed or changes meaning; a result
/// without the field predates it and reads as 0.
pub const RESULT_SCHEMA_VERSION: u32 = 1;

/// What the Monte Carlo rule needs to know of one drawn realization.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drawn {
    /// conv_i of the realization (docs/method.md §1, step 5).
    pub conv: f64,
    /// Whether the solver could not finish it at any step.
    pub failed: bool,
    /// Whether its bit sticks in the window (ω_bit ≤ 0 at some sample).
    pub stick: bool,
}

impl Drawn {
    /// What the rule needs of a realization's output.
    pub fn of(o: &RealizationOutput) -> Drawn {
        Drawn {
            conv: o.conv,
            failed: o.failure.is_some(),
            stick: o.stick,
        }
    }

    /// Whether the prefix rule counts it under `sampling.reject`.
    pub fn usable(&self, reject: Reject) -> bool {
        reject.keeps(self.failed, self.stick)
    }
}

/// Where the Monte Carlo of one δ stands, from realizations 0 … k − 1 of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Plan {
    /// The analysis uses the first `n_s` usable realizations, all among indices
    /// 0 … consumed − 1.
    Converged {
        /// n_s, the usable realizations analysed.
        n_s: usize,
        /// The realizations looked at to find them, usable or not.
        consumed: usize,
    },
    /// Nothing can be decided before realizations 0 … up_to − 1 are all available.
    NeedMore {
        /// The number of realizations needed, usable or not.
        up_to: usize,
    },
    /// Realizations 0 … drawn − 1 (the cap, [`max_drawn`]) hold fewer usable ones than
    /// `min_realizations`: the δ cannot be analysed.
    Exhausted {
        /// The usable realizations among them.
        usable: usize,
        /// The realizations drawn.
        drawn: usize,
    },
}

/// How many realizations of δ #`d` may be drawn in all, usable or not: twice its
/// `max_realizations` ([`PreparedJob::rule_of`]; a δ whose realizations fail or are
/// rejected more often than that is reported, not sampled forever).
pub fn max_drawn(job: &PreparedJob, d: usize) -> usize {
    job.rule_of(d).max_realizations.saturating_mul(2)
}

/// The prefix rule of docs/method.md §2 over the usable realizations: failed ones, and
/// with `sampling.reject = "stick"` sticking ones, are skipped and replaced by the next
/// germs. `drawn` are realizations 0 … k − 1 of δ #`delta_index` in index order. A pure
/// function of them, whatever order they were simulated in.
pub fn plan(job: &PreparedJob, delta_index: usize, drawn: &[Drawn]) -> Plan {
    let reject = job.spec.sampling.reject;
    let rule = job.rule_of(delta_index);
    let cap = max_drawn(job, delta_index);
    let drawn = &drawn[..drawn.len().min(cap)];
    let usable: Vec<(usize, f64)> = drawn
        .iter()
        .enumerate()
        .filter(|(_, d)| d.usable(reject))
        .map(|(i, d)| (i, d.conv))
        .collect();
    let conv: Vec<f64> = usable.iter().map(|&(_, c)| c).collect();
    match verdict(&conv, &rule) {
        Verdict::Converged { n_s } => Plan::Converged {
            n_s,
            consumed: usable[n_s - 1].0 + 1,
        },
        Verdict::NeedMore { up_to } => {
            if drawn.len() >= cap {
                if usable.len() >= rule.min_realizations {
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CurvePoint {
    /// The grid δ.
    pub delta: f64,
    /// L(δ), log10 (docs/method.md §3.6).
    pub log_likelihood: f64,
    /// N_red(δ), the components of the density.
    pub n_red: usize,
    /// n_s(δ), the realizations analysed.
    pub n_s: usize,
}

/// A realization re-run at a finer step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Refined {
    /// Its realization index (germ).
    pub index: u64,
    /// The step it finished at, s.
    pub dt: f64,
}

/// A realization the solver could not finish at any step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Failed {
    /// Its realization index (germ).
    pub index: u64,
    /// The solver's error at the finest step tried.
    pub reason: String,
}

/// The result for one candidate δ (docs/method.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct DeltaResult {
    /// The likelihood analysis of this δ (its fields written flat, docs/result.md "Per δ").
    #[serde(flatten)]
    #[schemars(with = "schema::ResultPart<schema::DeltaAnalysisPart>")]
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Figures {
    /// The deterministic run on the window, every FIGURE_DECIMATION-th sample
    /// (figures 1 and 2a).
    #[schemars(with = "schema::ResultPart<schema::RecordPart>")]
    pub deterministic: Record,
    /// Spectrum of the deterministic bit speed (figures 2b and 5).
    pub deterministic_spectrum: Vec<f64>,
    /// At δ_opt: the first realizations of ω_bit(t) (figure 4a), on `time_decimated`.
    pub time_decimated: Vec<f64>,
    /// Those realizations' ω_bit(t), rad/s, one series each.
    pub sample_omega: Vec<Vec<f64>>,
    /// At δ_opt: δ_W(t) = σ_W(t)/μ_W(t) over the n_s realizations (figure 4b).
    pub coefficient_of_variation: Vec<f64>,
    /// At δ_opt: the 5 % quantile of the spectrum at each frequency (figure 5).
    pub spectrum_q05: Vec<f64>,
    /// At δ_opt: the 95 % quantile of the spectrum.
    pub spectrum_q95: Vec<f64>,
    /// At δ_opt: the mean spectrum.
    pub spectrum_mean: Vec<f64>,
    /// The lateral summary of the deterministic run, from its whole record (the
    /// `seed` preset; absent without lateral modes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<schema::ResultPart<schema::LateralSummaryPart>>")]
    pub lateral_summary: Option<LateralSummary>,
}

/// The whole result of a job (docs/method.md §5). A pure function of the spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct IdentificationResult {
    /// [`RESULT_SCHEMA_VERSION`] (0 when read from a result written before the field).
    #[serde(default)]
    pub schema_version: u32,
    /// The job's name.
    pub name: String,
    /// The δ of the largest L(δ) on the grid (ties go to the smaller δ).
    pub delta_opt: f64,
    /// Whether δ_opt is the first or last grid value.
    pub on_grid_edge: bool,
    /// The continuous δ̂: the vertex of L through δ_opt and its grid neighbours
    /// (`likelihood::refine`; absent from results written before the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_hat: Option<f64>,
    /// For each grid δ and the job's number of records m, the least sd an unbiased
    /// estimator can reach: seeing all of G_b, and seeing G₁₂ alone (docs/method.md §7).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schemars(with = "Vec<schema::ResultPart<schema::FloorPart>>")]
    pub floors: Vec<Floor>,
    /// The maximum-likelihood δ of the synthetic experiments' own G_b: what an oracle
    /// that saw the random matrices would answer (absent unless every experiment is
    /// synthetic).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle_delta: Option<f64>,
    /// The regression of the learned-summary likelihood (absent for the others).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<schema::ResultPart<schema::SummaryReportPart>>")]
    pub summary: Option<SummaryReport>,
    /// What `"likelihood": "auto"` chose and why (absent for a likelihood named in the
    /// spec).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "Option<schema::ResultPart<schema::LikelihoodChoicePart>>")]
    pub likelihood_choice: Option<LikelihoodChoice>,
    /// L(δ), N_red and n_s of every grid δ.
    pub curve: Vec<CurvePoint>,
    /// The whole analysis of every grid δ.
    pub deltas: Vec<DeltaResult>,
    /// The frequency grid f_k of the spectra, Hz.
    pub frequencies_hz: Vec<f64>,
    /// The spectrum of the first experiment.
    pub experiment_spectrum: Vec<f64>,
    /// G_b of the first experiment, if synthetic.
    pub experiment_g: Option<GMatrix>,
    /// Every experiment's spectrum, in the order of the spec.
    pub experiment_spectra: Vec<Vec<f64>>,
    /// Every experiment's G_b (None unless synthetic), in the order of the spec.
    pub experiment_gs: Vec<Option<GMatrix>>,
    /// The Neyman confidence set of δ_opt and the calibration behind it (None when
    /// `analysis.calibration` is false).
    #[schemars(with = "Option<schema::ResultPart<schema::ConfidenceSetPart>>")]
    pub confidence_set: Option<ConfidenceSet>,
    /// Per grid δ, where δ_opt falls when that δ is the truth (None when off).
    #[schemars(with = "Option<Vec<schema::ResultPart<schema::CalibrationRowPart>>>")]
    pub calibration: Option<Vec<CalibrationRow>>,
    /// How an adaptive grid ended (absent for a fixed grid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation: Option<Adaptation>,
    /// The spec as given, with every default written out.
    pub spec: JobSpec,
    /// Every model parameter by name, defaults resolved.
    pub model_params: BTreeMap<String, f64>,
    /// The modal coordinates of the reduced model.
    pub n_modes: usize,
    /// The versions of the code that computed the result ([`versions`]).
    pub versions: BTreeMap<String, String>,
    /// The numerics fingerprints behind the numbers (empty when read from a result
    /// written before the field).
    #[serde(default)]
    pub numerics: NumericsRecord,
    /// The data of the figures.
    pub figures: Figures,
}

/// Which arithmetic computed a result (docs/method.md §1, "The same bits on every node"): the fingerprint of the
/// process that ran the analysis, and of every process whose realizations it used.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct NumericsRecord {
    /// [`crate::numerics::fingerprint`] of the analysing process.
    pub fingerprint: String,
    /// Every fingerprint whose realizations were stored for the job, sorted. The
    /// analysing one alone, unless a coordinator admitted another knowingly
    /// (`--accept-numerics`).
    pub contributors: Vec<String>,
}

impl NumericsRecord {
    /// This process alone: the in-process run, which computes everything itself.
    pub fn this_process() -> Self {
        let own = crate::numerics::fingerprint().to_string();
        NumericsRecord {
            fingerprint: own.clone(),
            contributors: vec![own],
        }
    }
}

/// The git commit this build was made from (`unknown` without git; `-dirty` when tracked
/// files differed from it). Not part of a result, whose bytes must not depend on the
/// commit: the numerics fingerprint says whether two builds compute the same bits.
pub fn build_commit() -> &'static str {
    env!("DRILLID_COMMIT")
}

/// The build string a program reports (the worker with each claim, the coordinator in
/// `GET /v1/workers`): `PROGRAM=VERSION commit=COMMIT` and the numerical crates.
pub fn build_string(program: &str, version: &str) -> String {
    let mut s = format!("{program}={version} commit={}", build_commit());
    for (k, v) in versions() {
        s.push_str(&format!(" {k}={v}"));
    }
    s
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

/// The realizations of one δ the analysis uses: the usable ones of the converged prefix,
/// in index order, and their germs (realization indices).
struct Usable<'a> {
    outputs: Vec<&'a RealizationOutput>,
    germs: Vec<u64>,
    sampled: Sampled,
}

/// The analysis of a job from its outputs: `samples[d]` holds realizations 0 … k − 1 of
/// δ_d in index order (at least up to where [`plan`] says the δ converged; any beyond are
/// ignored), `experiments` the outputs of the `Task::Experiment` tasks by index.
pub fn analyze(
    job: &PreparedJob,
    samples: &[Vec<RealizationOutput>],
    deterministic: (&RealizationOutput, &Record),
    experiments: &BTreeMap<usize, RealizationOutput>,
    numerics: NumericsRecord,
) -> Result<IdentificationResult, AnalysisError> {
    let experiment_spectra = job.experiment_spectra(experiments)?;
    let experiment_gs: Vec<Option<GMatrix>> = (0..job.experiments.len())
        .map(|e| experiments.get(&e).map(|o| o.g))
        .collect();

    // Per δ: the usable realizations the prefix rule chose, and what was left out.
    let usable: Vec<Usable> = samples
        .iter()
        .enumerate()
        .map(|(d, outputs)| usable_realizations(job, d, outputs))
        .collect::<Result<_, _>>()?;

    // The records the likelihood reads: the spectrum, followed by the channel features
    // when the experiments carry channels (the learned summary's, docs/method.md §6.7).
    let spectra: Vec<Vec<Vec<f64>>> = usable
        .iter()
        .enumerate()
        .map(|(d, u)| {
            u.outputs
                .iter()
                .zip(&u.germs)
                .map(|(o, &germ)| record_of(job, &o.spectrum, o.channels.as_ref(), d, germ))
                .collect()
        })
        .collect::<Result<_, _>>()?;
    let gs: Vec<Vec<GMatrix>> = usable
        .iter()
        .map(|u| u.outputs.iter().map(|o| o.g).collect())
        .collect();
    let delta_samples: Vec<DeltaSamples> = spectra
        .iter()
        .zip(&usable)
        .zip(&gs)
        .map(|((spectra, u), gs)| DeltaSamples {
            spectra,
            germs: &u.germs,
            gs,
        })
        .collect();
    let grid: Vec<f64> = job.deltas.iter().map(|d| d.value()).collect();
    let m = experiment_spectra.len();
    let choice = choose_likelihood(job, &grid, &delta_samples, m)?;
    let mut settings = likelihood_settings(job);
    if let Some(c) = &choice {
        settings.likelihood = c.chosen;
    }
    let model = GridModel::fit(&grid, &delta_samples, &settings)?;
    let experiment_records: Vec<Vec<f64>> = experiment_spectra
        .iter()
        .zip(job.experiment_features(experiments)?)
        .map(|(w, f)| w.iter().copied().chain(f).collect())
        .collect();
    let analyses: Vec<DeltaAnalysis> = model.analyses(&experiment_records)?;
    let opt = optimum(&analyses)?;
    let l: Vec<f64> = analyses.iter().map(|a| a.log_likelihood).collect();
    let delta_hat = refine(&grid, &l);

    let (calibration, confidence_set) = calibrate(
        job,
        &grid,
        &delta_samples,
        &model,
        m,
        Observed {
            index: opt.index,
            delta_hat: Some(delta_hat),
        },
        choice.as_ref(),
    )?;
    let oracle = experiment_gs
        .iter()
        .copied()
        .collect::<Option<Vec<GMatrix>>>()
        .and_then(|g| oracle_delta(&g));

    let figures = figures(job, &usable[opt.index].outputs, deterministic);
    let deltas: Vec<DeltaResult> = analyses
        .into_iter()
        .zip(usable)
        .map(|(analysis, u)| delta_result(analysis, u.sampled))
        .collect();
    Ok(IdentificationResult {
        schema_version: RESULT_SCHEMA_VERSION,
        name: job.spec.name.clone(),
        delta_opt: opt.delta_opt,
        on_grid_edge: opt.on_grid_edge,
        delta_hat: Some(delta_hat),
        floors: floors(&grid, m),
        oracle_delta: oracle,
        summary: model.summary_report().cloned(),
        likelihood_choice: choice,
        curve: curve(&deltas),
        deltas,
        frequencies_hz: job.plan.frequencies().to_vec(),
        experiment_spectrum: experiment_spectra[0].clone(),
        experiment_g: experiment_gs[0],
        experiment_spectra,
        experiment_gs,
        confidence_set,
        calibration,
        adaptation: None,
        spec: job.spec.clone(),
        model_params: job.model.params.to_map(),
        n_modes: job.model.n_modes(),
        versions: versions(),
        numerics,
        figures,
    })
}

/// The record of a realization as the likelihood reads it: its spectrum, then the
/// features of the job's channels (none with ω_bit alone).
fn record_of(
    job: &PreparedJob,
    spectrum: &[f64],
    channels: Option<&Channels>,
    d: usize,
    germ: u64,
) -> Result<Vec<f64>, AnalysisError> {
    let mut record = spectrum.to_vec();
    if job.channels.is_empty() {
        return Ok(record);
    }
    let channels = channels.ok_or_else(|| {
        AnalysisError::InvalidParameter(format!(
            "delta {}: realization {germ} has no channels stored (simulated by a worker \
             that predates them); the experiments' channels need them",
            job.deltas[d].value()
        ))
    })?;
    channels.features_into(&job.channels, &mut record);
    Ok(record)
}

/// The usable realizations of δ_d among `outputs` (realizations 0, 1, … of it), up to
/// where the prefix rule converged, and the tally of those it left out.
fn usable_realizations<'a>(
    job: &PreparedJob,
    d: usize,
    outputs: &'a [RealizationOutput],
) -> Result<Usable<'a>, AnalysisError> {
    let reject = job.spec.sampling.reject;
    let delta = job.deltas[d].value();
    let drawn: Vec<Drawn> = outputs.iter().map(Drawn::of).collect();
    let consumed = match plan(job, d, &drawn) {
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
    Ok(Usable {
        outputs: u,
        germs: g,
        sampled: Sampled {
            drawn: consumed,
            refined_dt,
            failed,
            stick,
            rejected,
            solver,
            conv_history: conv_history(&conv),
            converged_by_tol,
        },
    })
}

/// The calibration of δ_opt (docs/method.md §6), if the job asks for it: the
/// pseudo-experiments of every δ from `samples` (each δ's usable spectra, their germs and
/// G_b) with groups of `m` germs left out together (the job's number of experiments),
/// by the job's method (`model`, the likelihood fitted on the whole samples, serves
/// keep-basis and refit, which need its per-δ densities);
/// the rows of the confusion matrix and the confidence sets of the `observed` answer.
/// With `"likelihood": "auto"`, `choice` (from [`choose_likelihood`]) names the
/// likelihood, which is calibrated on the folds its choice did not see.
pub fn calibrate(
    job: &PreparedJob,
    grid: &[f64],
    samples: &[DeltaSamples],
    model: &GridModel,
    m: usize,
    observed: Observed,
    choice: Option<&LikelihoodChoice>,
) -> Result<(Option<Vec<CalibrationRow>>, Option<ConfidenceSet>), AnalysisError> {
    let a = &job.spec.analysis;
    let Some(c) = &a.calibration else {
        return Ok((None, None));
    };
    let mut settings = likelihood_settings(job);
    let from_fold = match (a.likelihood, choice) {
        (Likelihood::Auto, Some(ch)) => {
            settings.likelihood = ch.chosen;
            ch.selection_folds
        }
        (Likelihood::Auto, None) => {
            return Err(AnalysisError::InvalidParameter(
                "\"auto\" calibrates the likelihood it chose: no choice was made".into(),
            ));
        }
        _ => 0,
    };
    let (pseudo, germs, folds, observed) = match c.method {
        Method::KeepBasis | Method::Refit => {
            let dens = model.densities().ok_or(AnalysisError::InvalidParameter(
                "keep_basis and refit calibrate the KDE likelihoods only".into(),
            ))?;
            let per_delta = c.pseudo_experiments.map(|n| n.div_ceil(grid.len()));
            let optima = pseudo_optima(
                grid,
                samples,
                dens,
                m,
                per_delta.unwrap_or(usize::MAX),
                c.method,
                settings,
            )?;
            let germs = optima.iter().map(|r| r.len() * m).collect();
            let pseudo = on_the_grid(grid, &optima);
            // Their answers are grid indices only: no continuous belt.
            let observed = Observed {
                delta_hat: None,
                ..observed
            };
            (pseudo, germs, None, observed)
        }
        Method::CrossFit => {
            let folds = cross_fit_folds(job, samples, m);
            let (pseudo, germs) =
                job_cross_fit(job, grid, samples, m, &settings, folds, from_fold)?;
            (pseudo, germs, Some(folds), observed)
        }
    };
    let (rows, set) = summarize_pseudo(
        grid,
        &pseudo,
        &observed,
        set_settings(job),
        Provenance {
            group_size: m,
            method: c.method,
            folds,
            germs,
        },
    );
    Ok((Some(rows), Some(set)))
}

/// How the job's confidence sets are drawn (level 0.9 and central ordering when the
/// calibration is off, for `auto`'s sizes only).
fn set_settings(job: &PreparedJob) -> SetSettings {
    let c = job.spec.analysis.calibration.clone().unwrap_or_default();
    SetSettings {
        level: c.level,
        ordering: c.ordering,
    }
}

/// The folds K of the job's cross-fit: its `folds`, fewer when a δ has too few germs for
/// every fold to hold m of them, at least 2.
fn cross_fit_folds(job: &PreparedJob, samples: &[DeltaSamples], m: usize) -> usize {
    let asked = job
        .spec
        .analysis
        .calibration
        .as_ref()
        .map_or(10, |c| c.folds);
    let n_min = samples.iter().map(|s| s.germs.len()).min().unwrap_or(0);
    asked.min(n_min / m.max(1)).max(2)
}

/// The job's cross-fit with the likelihood of `settings` over `folds` folds, its
/// pseudo-experiments from folds `from_fold` on.
fn job_cross_fit(
    job: &PreparedJob,
    grid: &[f64],
    samples: &[DeltaSamples],
    m: usize,
    settings: &LikelihoodSettings,
    folds: usize,
    from_fold: usize,
) -> Result<(Vec<Vec<Pseudo>>, Vec<usize>), AnalysisError> {
    let c = job.spec.analysis.calibration.clone().unwrap_or_default();
    let threads = available_threads();
    let fit = |kept: &[DeltaSamples]| -> Result<FittedLikelihood, AnalysisError> {
        Ok(Box::new(GridModel::fit(grid, kept, settings)?))
    };
    cross_fit(
        grid,
        samples,
        m,
        &CrossFitSettings {
            from_fold,
            folds,
            groups: c.groups,
            per_delta: c.pseudo_experiments.map(|n| n.div_ceil(grid.len())),
            seed: job.spec.sampling.seed,
            threads,
        },
        &fit,
    )
}

/// `"likelihood": "auto"` (docs/method.md §6.8): the germs of the first half of the
/// cross-fit's folds (germ g with g mod K < ⌊K/2⌋) are cross-fitted alone, over ⌊K/2⌋
/// folds, with each candidate likelihood; the one whose pseudo-experiments get the
/// smallest mean confidence set wins (the first listed on a tie). [`calibrate`] then
/// draws the pseudo-experiments of the chosen likelihood from the other folds only: the
/// choice saw none of their germs, so it does not spend the coverage (as in split
/// conformal prediction). The candidates are the seed's, the common basis and the
/// learned summary, or the learned summary alone when the experiments carry channels
/// (the others read ω_bit only). None unless the job asks for `auto`.
pub fn choose_likelihood(
    job: &PreparedJob,
    grid: &[f64],
    samples: &[DeltaSamples],
    m: usize,
) -> Result<Option<LikelihoodChoice>, AnalysisError> {
    if job.spec.analysis.likelihood != Likelihood::Auto {
        return Ok(None);
    }
    let folds = cross_fit_folds(job, samples, m);
    let half = folds / 2;
    if half < 2 {
        let n_min = samples.iter().map(|s| s.germs.len()).min().unwrap_or(0);
        return Err(AnalysisError::InvalidParameter(format!(
            "\"auto\" needs 4 folds of {m} germs (one per experiment) in every delta, and a \
             delta has {n_min} usable realizations: raise sampling.min_realizations to {} or \
             name the likelihood",
            4 * m
        )));
    }
    let first = kept_samples(samples, |g| g % (folds as u64) < half as u64);
    let first = DeltaSamples::of_kept(&first);
    let names: &[Likelihood] = if job.channels.is_empty() {
        &[
            Likelihood::Seed,
            Likelihood::CommonBasis,
            Likelihood::LearnedSummary,
        ]
    } else {
        &[Likelihood::LearnedSummary]
    };
    let mut candidates = Vec::with_capacity(names.len());
    for &likelihood in names {
        let settings = LikelihoodSettings {
            likelihood,
            ..likelihood_settings(job)
        };
        let (pseudo, germs) = job_cross_fit(job, grid, &first, m, &settings, half, 0)?;
        let (rows, set) = summarize_pseudo(
            grid,
            &pseudo,
            &Observed {
                index: 0,
                delta_hat: None,
            },
            set_settings(job),
            Provenance {
                group_size: m,
                method: Method::CrossFit,
                folds: Some(half),
                germs,
            },
        );
        candidates.push(Candidate {
            likelihood,
            mean_set_size: mean_set_size(grid, &rows, &pseudo),
            coverage: set.coverage,
            pseudo_experiments: set.pseudo_experiments,
        });
    }
    let chosen = candidates
        .iter()
        .min_by(|a, b| a.mean_set_size.total_cmp(&b.mean_set_size))
        .map_or(Likelihood::Seed, |c| c.likelihood);
    Ok(Some(LikelihoodChoice {
        chosen,
        candidates,
        folds,
        selection_folds: half,
    }))
}

/// The likelihood settings of a job's analysis.
pub fn likelihood_settings(job: &PreparedJob) -> LikelihoodSettings {
    let a = &job.spec.analysis;
    LikelihoodSettings {
        likelihood: a.likelihood,
        eps: a.pca_eps,
        n_red: a.n_red,
        bandwidth: a.bandwidth,
        summary: a.summary,
        channels: job.channels.clone(),
    }
}

/// The result of one δ: its analysis and what its sampling left.
fn delta_result(analysis: DeltaAnalysis, p: Sampled) -> DeltaResult {
    DeltaResult {
        analysis,
        drawn: p.drawn,
        refined_dt: p.refined_dt,
        failed: p.failed,
        stick: p.stick,
        rejected: p.rejected,
        conv_history: p.conv_history,
        converged_by_tol: p.converged_by_tol,
        solver: p.solver,
    }
}

/// L(δ) over the grid, as the result lists it.
fn curve(deltas: &[DeltaResult]) -> Vec<CurvePoint> {
    deltas
        .iter()
        .map(|d| CurvePoint {
            delta: d.analysis.delta,
            log_likelihood: d.analysis.log_likelihood,
            n_red: d.analysis.n_red,
            n_s: d.analysis.n_s,
        })
        .collect()
}

fn figures(
    job: &PreparedJob,
    at_opt: &[&RealizationOutput],
    det: (&RealizationOutput, &Record),
) -> Figures {
    let (det_out, det_rec) = det;
    let r = det_rec;
    let deterministic = r.decimated(FIGURE_DECIMATION);
    let lateral_summary = r
        .lateral
        .as_ref()
        .map(|l| l.summary(job.window.sample_interval(), job.model.params.omega));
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
        lateral_summary,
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
    /// The spec is refused, or the job cannot be prepared.
    #[error(transparent)]
    Job(#[from] JobError),
    /// A task's simulation failed (a sample's unfinished solve is an output, not this
    /// error: docs/method.md §6.5).
    #[error("simulating {task:?}: {error}")]
    Simulation {
        /// The task.
        task: Task,
        /// Why its simulation failed.
        error: SimulationError,
    },
    /// The analysis of the outputs failed.
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
    /// A δ has fewer usable realizations than `min_realizations` within the cap
    /// ([`Plan::Exhausted`]).
    #[error(
        "delta {delta}: only {usable} of the first {drawn} realizations are usable (the others failed or were rejected)"
    )]
    Exhausted {
        /// The grid δ.
        delta: f64,
        /// Its usable realizations.
        usable: usize,
        /// Its realizations drawn.
        drawn: usize,
    },
}

/// Progress of an in-process identification, reported after every round of tasks.
#[derive(Clone, Debug)]
pub struct Progress {
    /// Realizations simulated so far, over every δ.
    pub realizations_done: usize,
    /// Per δ: realizations simulated so far and whether the δ has converged.
    pub per_delta: Vec<(f64, usize, bool)>,
}

/// A whole identification in this process: the deterministic run, the experiment,
/// then rounds of Monte Carlo realizations until every δ has converged by the prefix
/// rule, then the analysis; for an adaptive grid, the next stage's δ simulated and the
/// whole grid analysed again, until [`conclude`] says the grid is final. `threads`
/// realizations run at once.
pub fn identify(
    spec: &JobSpec,
    threads: usize,
    progress: &mut dyn FnMut(&Progress),
) -> Result<IdentificationResult, IdentifyError> {
    let mut job = spec.prepare()?;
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

    let mut samples: Vec<Vec<RealizationOutput>> = vec![Vec::new(); job.deltas.len()];
    loop {
        sample(&job, &mut samples, threads, progress)?;
        let result = analyze(
            &job,
            &samples,
            (&deterministic.0, &deterministic.1),
            &experiments,
            NumericsRecord::this_process(),
        )?;
        match conclude(&job, result) {
            Conclusion::Final(result) => return Ok(*result),
            Conclusion::Stage(spec) => {
                let next = spec.prepare()?;
                // Each δ keeps its realizations on the grown grid; the added ones start
                // empty.
                let mut old: BTreeMap<u64, Vec<RealizationOutput>> = job
                    .deltas
                    .iter()
                    .map(|d| d.value().to_bits())
                    .zip(samples)
                    .collect();
                samples = next
                    .deltas
                    .iter()
                    .map(|d| old.remove(&d.value().to_bits()).unwrap_or_default())
                    .collect();
                job = next;
            }
        }
    }
}

/// Rounds of realizations of every δ of `job` until each has converged by the prefix
/// rule (`samples[d]`: δ d's realizations 0 … k − 1, extended in place).
fn sample(
    job: &PreparedJob,
    samples: &mut [Vec<RealizationOutput>],
    threads: usize,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(), IdentifyError> {
    let n_delta = job.deltas.len();
    let mut done = vec![false; n_delta];
    loop {
        let mut tasks = Vec::new();
        for d in 0..n_delta {
            if done[d] {
                continue;
            }
            let drawn: Vec<Drawn> = samples[d].iter().map(Drawn::of).collect();
            match plan(job, d, &drawn) {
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
            return Ok(());
        }
        for (task, out) in tasks.iter().zip(run_tasks(job, &tasks, threads)) {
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
}

/// How an adaptive grid ended (docs/result.md, "adaptation"); its stages are in the
/// result's `spec.deltas.stages`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Adaptation {
    /// The stages that added δ.
    pub stages: usize,
    /// Why no further stage.
    pub stopped: StopReason,
    /// The realizations drawn over every δ of the final grid.
    pub realizations: usize,
}

/// What follows the analysis of a job's grid.
#[derive(Clone, Debug, PartialEq)]
pub enum Conclusion {
    /// The job's result.
    Final(Box<IdentificationResult>),
    /// An adaptive grid's next stage: this spec's added δ are to be simulated and the
    /// whole grid analysed again.
    Stage(Box<JobSpec>),
}

/// The analysis `result` of `job` concluded: a racing job's first analysis gives the spec
/// with its raced δ (`RacingSpec::decide`); a fixed grid's result is as it is; for an
/// adaptive grid, the spec of its next stage ([`Deltas::next_stage`], from δ_opt, the
/// confidence set and the realizations drawn), or the result with its
/// [`Adaptation`]. The in-process run and the coordinator both end an analysis here.
pub fn conclude(job: &PreparedJob, mut result: IdentificationResult) -> Conclusion {
    if let Some(racing) = &job.spec.sampling.racing
        && racing.raced.is_none()
    {
        // Every δ has its first min_realizations: decide which stop there.
        let grid: Vec<f64> = job.deltas.iter().map(|d| d.value()).collect();
        let set = result
            .confidence_set
            .as_ref()
            .map(|c| c.deltas.clone())
            .unwrap_or_default();
        let counts: Vec<Vec<usize>> = result
            .calibration
            .iter()
            .flatten()
            .map(|row| row.counts.clone())
            .collect();
        let observed = grid
            .iter()
            .position(|d| d.to_bits() == result.delta_opt.to_bits())
            .unwrap_or(0);
        let mut spec = job.spec.clone();
        spec.sampling.racing = Some(RacingSpec {
            raced: Some(racing.decide(&grid, &set, &counts, observed)),
            ..racing.clone()
        });
        return Conclusion::Stage(Box::new(spec));
    }
    let realizations = result.deltas.iter().map(|d| d.drawn).sum();
    let set = result
        .confidence_set
        .as_ref()
        .map(|c| c.deltas.clone())
        .unwrap_or_default();
    let outcome = StageOutcome {
        delta_opt: result.delta_opt,
        set: &set,
        realizations,
    };
    let next = job
        .spec
        .deltas
        .next_stage(job.spec.sampling.max_realizations, &outcome)
        .map(|next| match next {
            Next::Stage(deltas) => {
                let spec = JobSpec {
                    deltas,
                    ..job.spec.clone()
                };
                // A grid beyond the job's limits (200 δ, the realizations per job) ends
                // the adaptation.
                match spec.prepare() {
                    Ok(_) => Ok(spec),
                    Err(_) => Err(StopReason::Limit),
                }
            }
            Next::Stop(stopped) => Err(stopped),
        });
    match next {
        None => Conclusion::Final(Box::new(result)),
        Some(Ok(spec)) => Conclusion::Stage(Box::new(spec)),
        Some(Err(stopped)) => {
            let stages = match &job.spec.deltas {
                Deltas::Range(r) => r.stages.len(),
                Deltas::List(_) => 0,
            };
            result.adaptation = Some(Adaptation {
                stages,
                stopped,
                realizations,
            });
            Conclusion::Final(Box::new(result))
        }
    }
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
            plan(&keep, 0, &drawn(10, &[], &[3])),
            Plan::Converged {
                n_s: 10,
                consumed: 10
            }
        );
        // One failure among the first 10: the 11th realization is needed.
        assert_eq!(
            plan(&keep, 0, &drawn(10, &[4], &[3])),
            Plan::NeedMore { up_to: 11 }
        );
        assert_eq!(
            plan(&keep, 0, &drawn(11, &[4], &[3])),
            Plan::Converged {
                n_s: 10,
                consumed: 11
            }
        );
        let reject = job("stick", 10, 40);
        assert_eq!(
            plan(&reject, 0, &drawn(11, &[4], &[3])),
            Plan::NeedMore { up_to: 12 }
        );
        // Realizations beyond the decision do not change it.
        assert_eq!(
            plan(&reject, 0, &drawn(30, &[4], &[3])),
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
        assert_eq!(max_drawn(&j, 0), 40);
        // 8 usable (every 5th) of 40: fewer than min_realizations.
        let stick: Vec<usize> = (0..40).filter(|i| i % 5 != 0).collect();
        assert_eq!(
            plan(&j, 0, &drawn(40, &[], &stick)),
            Plan::Exhausted {
                usable: 8,
                drawn: 40
            }
        );
        // Never asks beyond the cap.
        assert_eq!(
            plan(&j, 0, &drawn(38, &[], &stick)),
            Plan::NeedMore { up_to: 40 }
        );
        // 13 usable (every 3rd) whose conv never settles: the cap stops the sampling
        // and the δ is analysed with its 13.
        let mut d = drawn(40, &[], &(0..40).filter(|i| i % 3 != 0).collect::<Vec<_>>());
        for (i, x) in d.iter_mut().enumerate() {
            x.conv = if i % 2 == 0 { 1.0 } else { 100.0 };
        }
        assert_eq!(
            plan(&j, 0, &d),
            Plan::Converged {
                n_s: 14,
                consumed: 40
            }
        );
    }

    /// The result opens with `"schema_version": 1`, and a result written before the
    /// field existed still reads (as version 0).
    #[test]
    fn the_result_leads_with_its_schema_version() {
        let job = job("none", 10, 40);
        let result = IdentificationResult {
            schema_version: RESULT_SCHEMA_VERSION,
            name: job.spec.name.clone(),
            delta_opt: 0.06,
            on_grid_edge: false,
            delta_hat: None,
            floors: Vec::new(),
            oracle_delta: None,
            summary: None,
            likelihood_choice: None,
            curve: Vec::new(),
            deltas: Vec::new(),
            frequencies_hz: Vec::new(),
            experiment_spectrum: Vec::new(),
            experiment_g: None,
            experiment_spectra: Vec::new(),
            experiment_gs: Vec::new(),
            confidence_set: None,
            calibration: None,
            adaptation: None,
            spec: job.spec.clone(),
            model_params: BTreeMap::new(),
            n_modes: 8,
            versions: versions(),
            numerics: NumericsRecord::default(),
            figures: Figures {
                deterministic: Record::default(),
                deterministic_spectrum: Vec::new(),
                time_decimated: Vec::new(),
                sample_omega: Vec::new(),
                coefficient_of_variation: Vec::new(),
                spectrum_q05: Vec::new(),
                spectrum_q95: Vec::new(),
                spectrum_mean: Vec::new(),
                lateral_summary: None,
            },
        };
        let text = serde_json::to_string(&result).unwrap();
        assert!(text.starts_with(r#"{"schema_version":1,"name":"#), "{text}");
        let back: IdentificationResult = serde_json::from_str(&text).unwrap();
        assert_eq!(back, result);
        let old = text.replacen(r#""schema_version":1,"#, "", 1);
        let back: IdentificationResult = serde_json::from_str(&old).unwrap();
        assert_eq!(back.schema_version, 0);
        assert_eq!(
            IdentificationResult {
                schema_version: RESULT_SCHEMA_VERSION,
                ..back
            },
            result
        );
    }
}
