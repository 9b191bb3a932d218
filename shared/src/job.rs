//! The job spec (docs/api.md, `POST /v1/jobs` and `coordinator local JOB.json`): its
//! defaults and its validation, in one place for the command line and the service.
//!
//! A [`JobSpec`] is what the user wrote; [`JobSpec::prepare`] checks every field and
//! yields a [`PreparedJob`] with every default resolved and the model built, or a
//! [`JobError`] that names the field at fault. Nothing downstream re-validates.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::identify::calibration::Method as CalibrationMethod;
use crate::identify::convergence::ConvergenceRule;
use crate::identify::kde::Bandwidth;
use crate::identify::spectrum::SpectrumPlan;
use crate::model::Model;
use crate::model::params::{ModelParams, ParamError, ParamValue, Preset};
use crate::model::realization::Window;
use crate::random::sg_plus::Dispersion;

/// The seed's trial grid δ ∈ {0.01, …, 0.10}.
pub fn seed_grid() -> Vec<f64> {
    (1..=10).map(|k| k as f64 / 100.0).collect()
}

/// Upper bounds that keep one job within what a coordinator can hold and its workers
/// can run. Each refusal names the field at fault.
pub mod limits {
    /// Candidates δ in one grid (`deltas`).
    pub const MAX_DELTAS: usize = 200;
    /// Realizations per δ (`sampling.max_realizations`).
    pub const MAX_REALIZATIONS: usize = 100_000;
    /// Realizations of the whole job: the δ count × `sampling.max_realizations`
    /// (each stored realization holds a spectrum and a decimated ω_bit).
    pub const MAX_JOB_REALIZATIONS: usize = 1_000_000;
    /// Window samples (`analysis.n_t`).
    pub const MAX_N_T: usize = 1_000_000;
    /// Frequencies of the spectrum grid (`analysis.n_freq`).
    pub const MAX_N_FREQ: usize = 4_096;
    /// Samples of a measured series (`experiment.series.omega_bit`).
    pub const MAX_SERIES: usize = 10_000_000;
    /// Bytes of `name`.
    pub const MAX_NAME: usize = 200;
    /// Experiments of one job (the entries of `experiment`, each synthetic one counted
    /// `count` times).
    pub const MAX_EXPERIMENTS: usize = 1_000;
    /// Finite elements of the mesh, (l_dp + l_dc) / element_length (the default is 160):
    /// the modal basis is a dense eigenproblem of this size per family.
    pub const MAX_ELEMENTS: usize = 2_000;
    /// Time steps of one realization, t_end / dt (the default is 5 000 000).
    pub const MAX_STEPS: f64 = 1e8;
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    #[serde(default = "default_name")]
    pub name: String,
    pub model: ModelSpec,
    #[serde(default = "seed_grid")]
    pub deltas: Vec<f64>,
    pub experiment: Experiments,
    #[serde(default)]
    pub sampling: SamplingSpec,
    #[serde(default)]
    pub analysis: AnalysisSpec,
}

fn default_name() -> String {
    "unnamed".into()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    pub preset: String,
    #[serde(default)]
    pub params: BTreeMap<String, ParamValue>,
}

/// The `experiment` field: one experimental observation, or several records of the same
/// drill string whose log-likelihoods add (L(δ) = Σ_e L_e(δ)). Written back in the form
/// it was given.
#[derive(Clone, Debug, PartialEq)]
pub enum Experiments {
    One(ExperimentSpec),
    Many(Vec<ExperimentSpec>),
}

impl Experiments {
    /// The entries as given (one or several).
    pub fn entries(&self) -> &[ExperimentSpec] {
        match self {
            Experiments::One(e) => std::slice::from_ref(e),
            Experiments::Many(v) => v,
        }
    }
}

impl Serialize for Experiments {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Experiments::One(e) => e.serialize(s),
            Experiments::Many(v) => v.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Experiments {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Experiments;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an experiment object ({\"synthetic\": …}, {\"series\": …}, {\"spectrum\": …}) or an array of them")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                m: A,
            ) -> Result<Experiments, A::Error> {
                ExperimentSpec::deserialize(serde::de::value::MapAccessDeserializer::new(m))
                    .map(Experiments::One)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                q: A,
            ) -> Result<Experiments, A::Error> {
                Vec::<ExperimentSpec>::deserialize(serde::de::value::SeqAccessDeserializer::new(q))
                    .map(Experiments::Many)
            }
        }
        d.deserialize_any(V)
    }
}

fn one() -> u64 {
    1
}

/// One experimental observation (docs/method.md §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ExperimentSpec {
    /// `count` realizations of the same model at δ_exp, from germs 0 … count − 1 of the
    /// experiment's own stream (δ_exp = 0: the deterministic model).
    Synthetic {
        delta: f64,
        seed: u64,
        #[serde(default = "one")]
        count: u64,
    },
    /// A measured ω_bit(t), samples at `sample_rate_hz` from `t0_s`.
    Series {
        sample_rate_hz: f64,
        t0_s: f64,
        omega_bit: Vec<f64>,
    },
    /// A spectrum on the job's frequency grid.
    Spectrum { values: Vec<f64> },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingSpec {
    pub seed: u64,
    pub batch_size: usize,
    pub min_realizations: usize,
    pub max_realizations: usize,
    pub window: usize,
    pub tol: f64,
    pub reject: Reject,
}

/// Which realizations the Monte Carlo leaves out (replaced by the next germs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reject {
    /// Keep every realization the solver finished.
    #[default]
    None,
    /// Leave out realizations whose bit speed reaches ω_bit ≤ 0 in the window (the seed
    /// "only considered stable behaviours").
    Stick,
}

impl Default for SamplingSpec {
    fn default() -> Self {
        SamplingSpec {
            seed: 1,
            batch_size: 10,
            min_realizations: 50,
            max_realizations: 1000,
            window: 3,
            tol: 1e-3,
            reject: Reject::None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AnalysisSpec {
    pub t_window: [f64; 2],
    pub n_t: usize,
    pub band_hz: [f64; 2],
    pub n_freq: usize,
    pub pca_eps: f64,
    pub bandwidth: Bandwidth,
    pub likelihood: Likelihood,
    /// A fixed number of components for the whole grid (`common_basis` only); None: from
    /// `pca_eps`.
    pub n_red: Option<usize>,
    /// The calibration of δ_opt by leaving germs out; None (`false` in JSON): off.
    #[serde(with = "calibration_field")]
    pub calibration: Option<CalibrationSpec>,
}

/// The likelihood L(δ) of the analysis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Likelihood {
    /// The seed's eqs. 13–17: a PCA basis and N_red per δ, standardized scores.
    #[default]
    Seed,
    /// One PCA basis of the pooled spectra of every δ, one N for the grid, densities of the
    /// unstandardized coordinates: L(δ) values of the same space at every δ.
    CommonBasis,
}

/// Settings of the calibration (leave-germs-out pseudo-experiments, Neyman confidence set).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationSpec {
    /// Level 1 − α of the confidence set.
    pub level: f64,
    /// At most this many pseudo-experiments in all, spread evenly over the grid; None:
    /// every usable group of germs of every δ.
    pub pseudo_experiments: Option<usize>,
    /// How a group of germs is left out: `keep_basis` (each δ's basis kept, the group's
    /// kernels dropped; seconds) or `refit` (every density rebuilt without the group;
    /// exact, a PCA per group and δ).
    pub method: CalibrationMethod,
}

impl Default for CalibrationSpec {
    fn default() -> Self {
        CalibrationSpec {
            level: 0.9,
            pseudo_experiments: None,
            method: CalibrationMethod::KeepBasis,
        }
    }
}

/// `analysis.calibration`: an object of settings, `true` (the defaults) or `false` (off).
mod calibration_field {
    use super::CalibrationSpec;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Field {
        Switch(bool),
        Settings(CalibrationSpec),
    }

    pub fn serialize<S: Serializer>(v: &Option<CalibrationSpec>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(c) => c.serialize(s),
            None => false.serialize(s),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<CalibrationSpec>, D::Error> {
        Ok(
            match Field::deserialize(d).map_err(|_| {
                serde::de::Error::custom(
                    "must be false, true or {\"level\": 0.9, \"pseudo_experiments\": null}",
                )
            })? {
                Field::Switch(false) => None,
                Field::Switch(true) => Some(CalibrationSpec::default()),
                Field::Settings(c) => Some(c),
            },
        )
    }
}

impl Default for AnalysisSpec {
    fn default() -> Self {
        AnalysisSpec {
            t_window: [150.0, 250.0],
            n_t: 10_000,
            band_hz: [0.0, 1.5],
            n_freq: 250,
            pca_eps: 1e-4,
            bandwidth: Bandwidth::Silverman,
            likelihood: Likelihood::Seed,
            n_red: None,
            calibration: Some(CalibrationSpec::default()),
        }
    }
}

/// Parse JSON text into `T`; an error names the field it stopped at, as a path
/// (`sampling.batch_size`, `deltas[3]`, `experiment.series.omega_bit[7]`), or `body`
/// when the text is not JSON at all (empty, cut short, trailing characters). Used for job
/// specs and for the service's other request bodies.
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, JobError> {
    let mut de = serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        JobError {
            // A truncated body is the body's fault, not the field's it ended in.
            field: if path == "." || inner.is_eof() {
                "body".into()
            } else {
                path
            },
            message: inner.to_string(),
        }
    })?;
    de.end().map_err(|e| JobError {
        field: "body".into(),
        message: e.to_string(),
    })?;
    Ok(value)
}

/// A field of the job that is not valid, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[error("{field}: {message}")]
pub struct JobError {
    pub field: String,
    pub message: String,
}

fn err<T>(field: impl Into<String>, message: impl Into<String>) -> Result<T, JobError> {
    Err(JobError {
        field: field.into(),
        message: message.into(),
    })
}

/// One experiment once checked.
#[derive(Clone, Debug, PartialEq)]
pub enum Experiment {
    /// Germ `germ` of the experiment stream of `seed`.
    Synthetic {
        delta: Option<Dispersion>,
        seed: u64,
        germ: u64,
    },
    /// ω_bit already resampled onto the window grid.
    Series {
        omega_bit: Vec<f64>,
    },
    Spectrum {
        values: Vec<f64>,
    },
}

/// A validated job: defaults resolved, model built, every size checked.
#[derive(Clone, Debug)]
pub struct PreparedJob {
    pub spec: JobSpec,
    pub model: Model,
    pub deltas: Vec<Dispersion>,
    /// Every experiment, a synthetic entry of `count` m expanded into its m germs.
    pub experiments: Vec<Experiment>,
    pub window: Window,
    pub plan: SpectrumPlan,
    pub rule: ConvergenceRule,
}

impl JobSpec {
    /// Parse a job from JSON text; a serde error names the field it stopped at.
    pub fn from_json(text: &str) -> Result<JobSpec, JobError> {
        // serde would also read a struct from an array, by position: not a job.
        let first = text.trim_start().chars().next();
        if first.is_some() && first != Some('{') {
            return err(
                "body",
                "a job is a JSON object ({\"model\": …, \"experiment\": …})",
            );
        }
        parse_json(text)
    }

    /// Validate every field and build the model.
    pub fn prepare(&self) -> Result<PreparedJob, JobError> {
        if self.name.len() > limits::MAX_NAME {
            return err(
                "name",
                format!("longer than {} characters", limits::MAX_NAME),
            );
        }
        let preset = Preset::parse(&self.model.preset).map_err(|e| JobError {
            field: "model.preset".into(),
            message: e.to_string(),
        })?;
        let params = ModelParams::for_preset(preset, &self.model.params).map_err(|e| {
            let field = match &e {
                ParamError::Unknown(name) | ParamError::Invalid { name, .. } => {
                    format!("model.params.{name}")
                }
                ParamError::UnknownPreset(_) => "model.preset".into(),
            };
            JobError {
                field,
                message: e.to_string(),
            }
        })?;
        // The size of the model and of one realization: a dense eigenproblem per family
        // of the mesh's size, and t_end / dt time steps.
        let elements = params.length() / params.element_length;
        if elements.is_nan() || elements > limits::MAX_ELEMENTS as f64 {
            return err(
                "model.params.element_length",
                format!(
                    "the mesh (l_dp + l_dc) / element_length has {elements:.0} elements, more than {}",
                    limits::MAX_ELEMENTS
                ),
            );
        }
        let steps = params.t_end / params.dt;
        if steps.is_nan() || steps > limits::MAX_STEPS {
            return err(
                "model.params.dt",
                format!(
                    "t_end / dt = {steps:.3e} time steps per realization, more than {:.0e}",
                    limits::MAX_STEPS
                ),
            );
        }

        // δ grid: non-empty, strictly increasing, each in (0, √(3/7)).
        if self.deltas.is_empty() {
            return err("deltas", "the grid of candidate deltas is empty");
        }
        if self.deltas.len() > limits::MAX_DELTAS {
            return err(
                "deltas",
                format!("more than {} candidates", limits::MAX_DELTAS),
            );
        }
        let mut deltas = Vec::with_capacity(self.deltas.len());
        for (k, &d) in self.deltas.iter().enumerate() {
            let field = format!("deltas[{k}]");
            deltas.push(Dispersion::new(d).map_err(|e| JobError {
                field: field.clone(),
                message: e.to_string(),
            })?);
            if k > 0 && d <= self.deltas[k - 1] {
                return err(
                    field,
                    "the grid must be strictly increasing (sorted, no duplicates)",
                );
            }
        }

        let s = &self.sampling;
        let rule = ConvergenceRule {
            batch_size: s.batch_size,
            min_realizations: s.min_realizations,
            max_realizations: s.max_realizations,
            window: s.window,
            tol: s.tol,
        };
        if s.batch_size == 0 {
            return err("sampling.batch_size", "must be >= 1");
        }
        if s.min_realizations < 2 {
            return err(
                "sampling.min_realizations",
                "must be >= 2 (a covariance needs two samples)",
            );
        }
        if s.max_realizations < s.min_realizations {
            return err("sampling.max_realizations", "must be >= min_realizations");
        }
        if s.max_realizations > limits::MAX_REALIZATIONS {
            return err(
                "sampling.max_realizations",
                format!("must be <= {}", limits::MAX_REALIZATIONS),
            );
        }
        let job_realizations = self.deltas.len().saturating_mul(s.max_realizations);
        if job_realizations > limits::MAX_JOB_REALIZATIONS {
            return err(
                "sampling.max_realizations",
                format!(
                    "{} deltas × max_realizations {} = {job_realizations} realizations, more than {} per job",
                    self.deltas.len(),
                    s.max_realizations,
                    limits::MAX_JOB_REALIZATIONS
                ),
            );
        }
        if s.batch_size > s.max_realizations {
            return err("sampling.batch_size", "must be <= max_realizations");
        }
        if s.window == 0 {
            return err("sampling.window", "must be >= 1 batch");
        }
        if s.window > s.max_realizations {
            return err(
                "sampling.window",
                "must be <= max_realizations (it counts batches)",
            );
        }
        if !(s.tol.is_finite() && s.tol > 0.0) {
            return err("sampling.tol", "must be a finite number > 0");
        }
        rule.validate().map_err(|e| JobError {
            field: "sampling".into(),
            message: e.to_string(),
        })?;

        let a = &self.analysis;
        if a.n_t < 16 || a.n_t > limits::MAX_N_T {
            return err(
                "analysis.n_t",
                format!("must lie in 16..={}", limits::MAX_N_T),
            );
        }
        if a.n_freq < 2 || a.n_freq > limits::MAX_N_FREQ {
            return err(
                "analysis.n_freq",
                format!("must lie in 2..={}", limits::MAX_N_FREQ),
            );
        }
        if !(a.pca_eps.is_finite() && a.pca_eps > 0.0 && a.pca_eps < 1.0) {
            return err("analysis.pca_eps", "must lie in (0, 1)");
        }
        let window = Window {
            t_start: a.t_window[0],
            t_end: a.t_window[1],
            n_t: a.n_t,
        };
        window
            .steps(params.t_end, params.dt)
            .map_err(|e| JobError {
                field: "analysis.t_window".into(),
                message: e.to_string(),
            })?;
        let [f_lo, f_hi] = a.band_hz;
        if !(f_lo.is_finite() && f_hi.is_finite() && f_lo >= 0.0 && f_hi > f_lo) {
            return err(
                "analysis.band_hz",
                "must be [f_lo, f_hi] with 0 <= f_lo < f_hi",
            );
        }
        if f_hi > 0.5 * window.sample_rate() {
            return err(
                "analysis.band_hz",
                format!(
                    "f_hi = {f_hi} Hz is above the Nyquist frequency {} Hz of the window",
                    0.5 * window.sample_rate()
                ),
            );
        }
        let plan = SpectrumPlan::new(a.n_t, window.sample_rate(), (f_lo, f_hi), a.n_freq).map_err(
            |e| JobError {
                field: "analysis".into(),
                message: e.to_string(),
            },
        )?;

        let many = matches!(self.experiment, Experiments::Many(_));
        if many && self.experiment.entries().is_empty() {
            return err("experiment", "the list of experiments is empty");
        }
        let mut experiments = Vec::new();
        for (e, entry) in self.experiment.entries().iter().enumerate() {
            let field = if many {
                format!("experiment[{e}]")
            } else {
                "experiment".to_string()
            };
            match entry {
                ExperimentSpec::Synthetic { delta, seed, count } => {
                    let delta = if *delta == 0.0 {
                        None
                    } else {
                        Some(Dispersion::new(*delta).map_err(|e| JobError {
                            field: format!("{field}.synthetic.delta"),
                            message: e.to_string(),
                        })?)
                    };
                    if *count < 1 || *count > limits::MAX_EXPERIMENTS as u64 {
                        return err(
                            format!("{field}.synthetic.count"),
                            format!("must lie in 1..={}", limits::MAX_EXPERIMENTS),
                        );
                    }
                    for germ in 0..*count {
                        experiments.push(Experiment::Synthetic {
                            delta,
                            seed: *seed,
                            germ,
                        });
                    }
                }
                ExperimentSpec::Series {
                    sample_rate_hz,
                    t0_s,
                    omega_bit,
                } => experiments.push(Experiment::Series {
                    omega_bit: resample_series(
                        &format!("{field}.series"),
                        *sample_rate_hz,
                        *t0_s,
                        omega_bit,
                        &window,
                    )?,
                }),
                ExperimentSpec::Spectrum { values } => {
                    if values.len() != a.n_freq {
                        return err(
                            format!("{field}.spectrum.values"),
                            format!(
                                "has {} values, the frequency grid has n_freq = {}",
                                values.len(),
                                a.n_freq
                            ),
                        );
                    }
                    if let Some(k) = values.iter().position(|v| !v.is_finite() || *v < 0.0) {
                        return err(
                            format!("{field}.spectrum.values[{k}]"),
                            "must be a finite modulus >= 0",
                        );
                    }
                    experiments.push(Experiment::Spectrum {
                        values: values.clone(),
                    });
                }
            }
            if experiments.len() > limits::MAX_EXPERIMENTS {
                return err(
                    "experiment",
                    format!("more than {} experiments in all", limits::MAX_EXPERIMENTS),
                );
            }
        }
        match (a.likelihood, a.n_red) {
            (Likelihood::Seed, Some(_)) => {
                return err(
                    "analysis.n_red",
                    "a fixed n_red needs \"likelihood\": \"common_basis\" (the seed's likelihood takes N_red per delta from pca_eps)",
                );
            }
            (_, Some(n)) if n < 1 || n > a.n_freq => {
                return err(
                    "analysis.n_red",
                    format!("must lie in 1..=n_freq ({})", a.n_freq),
                );
            }
            _ => {}
        }
        if let Some(c) = &a.calibration {
            if !(c.level.is_finite() && c.level > 0.0 && c.level < 1.0) {
                return err("analysis.calibration.level", "must lie in (0, 1)");
            }
            if c.pseudo_experiments == Some(0) {
                return err(
                    "analysis.calibration.pseudo_experiments",
                    "must be >= 1, or null for every usable realization",
                );
            }
            // The calibration leaves m germs out together: each δ must keep enough samples.
            let m = experiments.len();
            if 2 * m > s.min_realizations {
                return err(
                    "analysis.calibration",
                    format!(
                        "{m} experiments leave {m} germs out together, more than half of \
                         sampling.min_realizations = {}: raise min_realizations or set \
                         \"calibration\": false",
                        s.min_realizations
                    ),
                );
            }
        }
        let model = Model::new(preset, params).map_err(|e| JobError {
            field: "model".into(),
            message: e.to_string(),
        })?;
        Ok(PreparedJob {
            spec: self.clone(),
            model,
            deltas,
            experiments,
            window,
            plan,
            rule,
        })
    }
}

/// Resample a measured series onto the window's sample instants by linear
/// interpolation; the series must cover every instant.
fn resample_series(
    field: &str,
    rate: f64,
    t0: f64,
    values: &[f64],
    window: &Window,
) -> Result<Vec<f64>, JobError> {
    if !(rate.is_finite() && rate > 0.0) {
        return err(
            format!("{field}.sample_rate_hz"),
            "must be a finite number > 0",
        );
    }
    if !t0.is_finite() {
        return err(format!("{field}.t0_s"), "must be finite");
    }
    if values.len() > limits::MAX_SERIES {
        return err(
            format!("{field}.omega_bit"),
            format!("more than {} samples", limits::MAX_SERIES),
        );
    }
    if values.len() < 2 {
        return err(format!("{field}.omega_bit"), "needs at least 2 samples");
    }
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        return err(format!("{field}.omega_bit[{k}]"), "must be finite");
    }
    let dt = 1.0 / rate;
    let t_last = t0 + (values.len() - 1) as f64 * dt;
    let first = window.t_start;
    let last = window.t_start + (window.n_t - 1) as f64 * window.sample_interval();
    let slack = 1e-9 * last.abs().max(1.0);
    if first < t0 - slack || last > t_last + slack {
        return err(
            format!("{field}.omega_bit"),
            format!(
                "the series covers [{t0}, {t_last}] s, too short for the window [{first}, {last}] s"
            ),
        );
    }
    Ok((0..window.n_t)
        .map(|k| {
            let t = window.t_start + k as f64 * window.sample_interval();
            let x = ((t - t0) / dt).clamp(0.0, (values.len() - 1) as f64);
            let j = (x.floor() as usize).min(values.len() - 2);
            let w = x - j as f64;
            (1.0 - w) * values[j] + w * values[j + 1]
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    const MINIMAL: &str = r#"{"model": {"preset": "axial-torsional"},
                              "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}}}"#;

    fn with(patch: &str) -> Result<PreparedJob, JobError> {
        let mut v: serde_json::Value = serde_json::from_str(MINIMAL).unwrap();
        let p: serde_json::Value = serde_json::from_str(patch).unwrap();
        for (k, val) in p.as_object().unwrap() {
            v[k] = val.clone();
        }
        JobSpec::from_json(&v.to_string())?.prepare()
    }

    #[test]
    fn minimal_job_gets_the_documented_defaults() {
        let job = JobSpec::from_json(MINIMAL).unwrap().prepare().unwrap();
        assert_eq!(job.spec.deltas, seed_grid());
        assert_eq!(job.spec.sampling, SamplingSpec::default());
        assert_eq!(job.spec.analysis, AnalysisSpec::default());
        assert_eq!(job.window, Window::default());
        assert_eq!(job.plan.frequencies().len(), 250);
        assert_eq!(job.model.params, ModelParams::default());
        assert_eq!(job.rule.min_realizations, 50);
    }

    /// A job on the seed preset prepares the full model with its own defaults (the
    /// 79 + 79 lateral modes, fluid, impacts, …), the parameter overrides applied.
    #[test]
    fn seed_jobs_get_the_full_model() {
        let job = with(r#"{"model": {"preset": "seed", "params": {"dt": 2e-4}}}"#).unwrap();
        assert_eq!(job.model.preset, Preset::Seed);
        assert_eq!(job.model.n_modes(), 4 + 4 + 79 + 79);
        assert_eq!(job.model.params.dt, 2e-4);
        assert_eq!(job.model.params.n_lateral_modes, 79.0);
        assert_eq!(job.model.params.strain_form, 0.0);
    }

    /// The example jobs of the repository (README) are valid specs.
    #[test]
    fn the_example_jobs_are_valid() {
        for (name, text) in [
            (
                "seed-axial-torsional",
                include_str!("../../examples/seed-axial-torsional.json"),
            ),
            ("seed-full", include_str!("../../examples/seed-full.json")),
            (
                "axial-torsional-10-records",
                include_str!("../../examples/axial-torsional.json"),
            ),
        ] {
            let job = JobSpec::from_json(text)
                .and_then(|j| j.prepare())
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(job.spec.name, name);
        }
    }

    /// Each invalid field is refused with its name.
    #[test]
    fn invalid_fields_are_named() {
        let cases = [
            (r#"{"deltas": []}"#, "deltas"),
            (r#"{"deltas": [0.05, 0.05]}"#, "deltas[1]"),
            (r#"{"deltas": [0.06, 0.05]}"#, "deltas[1]"),
            (r#"{"deltas": [0.0]}"#, "deltas[0]"),
            (r#"{"deltas": [0.7]}"#, "deltas[0]"),
            (r#"{"model": {"preset": "cubic"}}"#, "model.preset"),
            (
                r#"{"model": {"preset": "seed", "params": {"strain_form": 2}}}"#,
                "strain_form",
            ),
            (
                r#"{"model": {"preset": "axial-torsional", "params": {"f_cc": 1}}}"#,
                "f_cc",
            ),
            (
                r#"{"model": {"preset": "axial-torsional", "params": {"t_end": 100}}}"#,
                "analysis.t_window",
            ),
            (
                r#"{"analysis": {"t_window": [150.0, 260.0]}}"#,
                "past the simulated time",
            ),
            (
                r#"{"analysis": {"band_hz": [0.0, 80.0]}}"#,
                "analysis.band_hz",
            ),
            (r#"{"analysis": {"pca_eps": 0}}"#, "analysis.pca_eps"),
            (r#"{"sampling": {"batch_size": 0}}"#, "sampling.batch_size"),
            (
                r#"{"sampling": {"min_realizations": 60, "max_realizations": 50}}"#,
                "sampling.max_realizations",
            ),
            (r#"{"sampling": {"tol": -1}}"#, "sampling.tol"),
            (
                r#"{"experiment": {"synthetic": {"delta": 0.9, "seed": 1}}}"#,
                "experiment.synthetic.delta",
            ),
            (
                r#"{"experiment": {"spectrum": {"values": [1.0, 2.0]}}}"#,
                "experiment.spectrum.values",
            ),
            (
                r#"{"experiment": {"series": {"sample_rate_hz": 100, "t0_s": 0, "omega_bit": [1, 2, 3]}}}"#,
                "too short",
            ),
            (r#"{"experiment": []}"#, "experiment"),
            (
                r#"{"experiment": [{"synthetic": {"delta": 0.06, "seed": 1}}, {"spectrum": {"values": [1.0]}}]}"#,
                "experiment[1].spectrum.values",
            ),
            (
                r#"{"experiment": {"synthetic": {"delta": 0.06, "seed": 1, "count": 0}}}"#,
                "experiment.synthetic.count",
            ),
            (
                r#"{"experiment": {"synthetic": {"delta": 0.06, "seed": 1, "count": 30}}}"#,
                "analysis.calibration",
            ),
            (r#"{"analysis": {"n_red": 10}}"#, "analysis.n_red"),
            (
                r#"{"analysis": {"likelihood": "common_basis", "n_red": 0}}"#,
                "analysis.n_red",
            ),
            (
                r#"{"analysis": {"calibration": {"level": 1.5}}}"#,
                "analysis.calibration.level",
            ),
            (
                r#"{"analysis": {"calibration": {"pseudo_experiments": 0}}}"#,
                "analysis.calibration.pseudo_experiments",
            ),
            (
                r#"{"analysis": {"calibration": "yes"}}"#,
                "analysis.calibration",
            ),
            (
                r#"{"analysis": {"likelihood": "joint"}}"#,
                "analysis.likelihood",
            ),
            (r#"{"sampling": {"reject": "all"}}"#, "sampling.reject"),
            (r#"{"unknown": 1}"#, "unknown"),
            (r#"{"sampling": {"seeds": 1}}"#, "seeds"),
        ];
        for (patch, needle) in cases {
            let e = with(patch).map(|_| ()).unwrap_err();
            assert!(e.to_string().contains(needle), "{patch}: {e}");
        }
    }

    /// The limits, and errors of parsing, name the field exactly.
    #[test]
    fn limits_and_parse_errors_name_the_field() {
        let many: Vec<f64> = (1..=201).map(|k| k as f64 * 1e-3).collect();
        let twenty: Vec<f64> = (1..=20).map(|k| k as f64 * 1e-2).collect();
        let cases = [
            (json!({"deltas": many}), "deltas"),
            (
                json!({"deltas": twenty, "sampling": {"max_realizations": 100000}}),
                "sampling.max_realizations",
            ),
            (
                json!({"sampling": {"max_realizations": 200000}}),
                "sampling.max_realizations",
            ),
            (
                json!({"sampling": {"batch_size": 2000}}),
                "sampling.batch_size",
            ),
            (json!({"sampling": {"window": 5000}}), "sampling.window"),
            (
                json!({"model": {"preset": "axial-torsional", "params": {"element_length": 0.5}}}),
                "model.params.element_length",
            ),
            (
                json!({"model": {"preset": "axial-torsional", "params": {"dt": 1e-7}}}),
                "model.params.dt",
            ),
            (
                json!({"model": {"preset": "axial-torsional", "params": {"f_c": -1}}}),
                "model.params.f_c",
            ),
            (
                json!({"model": {"preset": "axial-torsional", "params": {"f_cc": 1}}}),
                "model.params.f_cc",
            ),
            (
                json!({"model": {"preset": "axial-torsional", "params": {"f_c": "NaN"}}}),
                "model.params.f_c",
            ),
            (json!({"analysis": {"n_t": 8}}), "analysis.n_t"),
        ];
        for (patch, field) in cases {
            let e = with(&patch.to_string()).map(|_| ()).unwrap_err();
            assert_eq!(e.field, field, "{patch}: {e}");
        }
        let minimal = MINIMAL.replace(char::is_whitespace, "");
        let texts = [
            (
                minimal.replace("0.06", "1e999"),
                "experiment.synthetic.delta",
            ),
            (
                minimal.replace("\"seed\":2024", "\"seed\":-1"),
                "experiment.synthetic.seed",
            ),
            (
                minimal.replace("}}}", "}},\"deltas\":[0.01,\"NaN\"]}"),
                "deltas[1]",
            ),
            (
                minimal.replace("}}}", "}},\"sampling\":{\"batch_size\":\"10\"}}"),
                "sampling.batch_size",
            ),
            (
                minimal.replace("}}}", "}},\"analysis\":{\"t_window\":[1.0]}}"),
                "analysis.t_window",
            ),
            (format!("{minimal} x"), "body"),
            (String::new(), "body"),
            ("[1, 2]".into(), "body"),
        ];
        for (text, field) in texts {
            let e = JobSpec::from_json(&text).unwrap_err();
            assert_eq!(e.field, field, "{text}: {e}");
        }
    }

    /// Several experiments: a list, synthetic ones expanded by `count` into germs of the
    /// experiment stream; the calibration switch takes false, true or its settings; the
    /// spec is written back in the form it was given.
    #[test]
    fn several_experiments_and_the_calibration_switch() {
        let job = with(
            r#"{"experiment": [{"synthetic": {"delta": 0.06, "seed": 5, "count": 3}},
                               {"spectrum": {"values": [1.0, 2.0]}}],
                "analysis": {"n_freq": 2, "likelihood": "common_basis", "n_red": 2,
                             "calibration": {"level": 0.8}},
                "sampling": {"reject": "stick"}}"#,
        )
        .unwrap();
        assert_eq!(job.experiments.len(), 4);
        assert!(matches!(
            job.experiments[2],
            Experiment::Synthetic {
                seed: 5,
                germ: 2,
                ..
            }
        ));
        assert_eq!(job.spec.sampling.reject, Reject::Stick);
        let c = job.spec.analysis.calibration.clone().unwrap();
        assert_eq!((c.level, c.pseudo_experiments), (0.8, None));
        let text = serde_json::to_string(&job.spec).unwrap();
        assert!(
            text.contains(r#""experiment":[{"synthetic":{"delta":0.06,"seed":5,"count":3}}"#),
            "{text}"
        );
        assert_eq!(JobSpec::from_json(&text).unwrap(), job.spec);

        let off = with(r#"{"analysis": {"calibration": false}}"#).unwrap();
        assert_eq!(off.spec.analysis.calibration, None);
        let text = serde_json::to_string(&off.spec).unwrap();
        assert!(text.contains(r#""calibration":false"#), "{text}");
        let on = with(r#"{"analysis": {"calibration": true}}"#).unwrap();
        assert_eq!(
            on.spec.analysis.calibration,
            Some(CalibrationSpec::default())
        );
        // One experiment object stays one object, with its count written out.
        let one = JobSpec::from_json(MINIMAL).unwrap();
        let text = serde_json::to_string(&one).unwrap();
        assert!(
            text.contains(r#""experiment":{"synthetic":{"delta":0.06,"seed":2024,"count":1}}"#),
            "{text}"
        );
    }

    /// A measured series is resampled onto the window grid by linear interpolation.
    #[test]
    fn series_is_resampled_onto_the_window() {
        let w = Window {
            t_start: 10.0,
            t_end: 11.0,
            n_t: 100,
        };
        // 1 kHz ramp from t0 = 9 s: ω(t) = 2t, linear, so interpolation is exact.
        let values: Vec<f64> = (0..3001).map(|k| 2.0 * (9.0 + k as f64 * 1e-3)).collect();
        let r = resample_series("experiment.series", 1000.0, 9.0, &values, &w).unwrap();
        for (k, v) in r.iter().enumerate() {
            let t = 10.0 + k as f64 * 0.01;
            assert!((v - 2.0 * t).abs() < 1e-9, "{k}: {v}");
        }
        assert!(resample_series("experiment.series", 1000.0, 10.5, &values, &w).is_err());
    }
}
