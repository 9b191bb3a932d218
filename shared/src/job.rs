//! The job spec (api.md, `POST /v1/jobs` and `coordinator local JOB.json`): its
//! defaults and its validation, in one place for the command line and the service.
//!
//! A [`JobSpec`] is what the user wrote; [`JobSpec::prepare`] checks every field and
//! yields a [`PreparedJob`] with every default resolved and the model built, or a
//! [`JobError`] that names the field at fault. Nothing downstream re-validates.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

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
    pub experiment: ExperimentSpec,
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

/// The one experimental observation (identification.md §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ExperimentSpec {
    /// One realization of the same model at δ_exp from the experiment's own stream
    /// (δ_exp = 0: the deterministic model).
    Synthetic { delta: f64, seed: u64 },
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

/// The experiment once checked.
#[derive(Clone, Debug, PartialEq)]
pub enum Experiment {
    Synthetic {
        delta: Option<Dispersion>,
        seed: u64,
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
    pub experiment: Experiment,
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

        let experiment = match &self.experiment {
            ExperimentSpec::Synthetic { delta, seed } => {
                let delta = if *delta == 0.0 {
                    None
                } else {
                    Some(Dispersion::new(*delta).map_err(|e| JobError {
                        field: "experiment.synthetic.delta".into(),
                        message: e.to_string(),
                    })?)
                };
                Experiment::Synthetic { delta, seed: *seed }
            }
            ExperimentSpec::Series {
                sample_rate_hz,
                t0_s,
                omega_bit,
            } => Experiment::Series {
                omega_bit: resample_series(*sample_rate_hz, *t0_s, omega_bit, &window)?,
            },
            ExperimentSpec::Spectrum { values } => {
                if values.len() != a.n_freq {
                    return err(
                        "experiment.spectrum.values",
                        format!(
                            "has {} values, the frequency grid has n_freq = {}",
                            values.len(),
                            a.n_freq
                        ),
                    );
                }
                if let Some(k) = values.iter().position(|v| !v.is_finite() || *v < 0.0) {
                    return err(
                        format!("experiment.spectrum.values[{k}]"),
                        "must be a finite modulus >= 0",
                    );
                }
                Experiment::Spectrum {
                    values: values.clone(),
                }
            }
        };
        let model = Model::new(preset, params).map_err(|e| JobError {
            field: "model".into(),
            message: e.to_string(),
        })?;
        Ok(PreparedJob {
            spec: self.clone(),
            model,
            deltas,
            experiment,
            window,
            plan,
            rule,
        })
    }
}

/// Resample a measured series onto the window's sample instants by linear
/// interpolation; the series must cover every instant.
fn resample_series(
    rate: f64,
    t0: f64,
    values: &[f64],
    window: &Window,
) -> Result<Vec<f64>, JobError> {
    let field = "experiment.series";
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
        let r = resample_series(1000.0, 9.0, &values, &w).unwrap();
        for (k, v) in r.iter().enumerate() {
            let t = 10.0 + k as f64 * 0.01;
            assert!((v - 2.0 * t).abs() < 1e-9, "{k}: {v}");
        }
        assert!(resample_series(1000.0, 10.5, &values, &w).is_err());
    }
}
