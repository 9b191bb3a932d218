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
use crate::model::params::{ModelParams, ParamValue, Preset};
use crate::model::realization::Window;
use crate::random::sg_plus::Dispersion;

/// The seed's trial grid δ ∈ {0.01, …, 0.10}.
pub fn seed_grid() -> Vec<f64> {
    (1..=10).map(|k| k as f64 / 100.0).collect()
}

/// Upper bounds that keep one job within what a coordinator can hold.
pub mod limits {
    pub const MAX_DELTAS: usize = 200;
    pub const MAX_REALIZATIONS: usize = 100_000;
    pub const MAX_N_T: usize = 1_000_000;
    pub const MAX_N_FREQ: usize = 4_096;
    pub const MAX_SERIES: usize = 10_000_000;
    pub const MAX_NAME: usize = 200;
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
        serde_json::from_str(text).map_err(|e| JobError {
            field: "body".into(),
            message: e.to_string(),
        })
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
        if preset == Preset::Seed {
            return err(
                "model.preset",
                "the 'seed' preset is not validated for jobs yet (issue 4: its 250 s runs, time-step study and \
                 cost are open); run it by hand with `worker simulate --preset seed`, or use 'axial-torsional'",
            );
        }
        let params = ModelParams::for_preset(preset, &self.model.params).map_err(|e| JobError {
            field: "model.params".into(),
            message: e.to_string(),
        })?;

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
        if s.window == 0 {
            return err("sampling.window", "must be >= 1 batch");
        }
        if !(s.tol.is_finite() && s.tol > 0.0) {
            return err("sampling.tol", "must be a finite number > 0");
        }
        rule.validate().map_err(|e| JobError {
            field: "sampling".into(),
            message: e.to_string(),
        })?;

        let a = &self.analysis;
        if a.n_t > limits::MAX_N_T {
            return err("analysis.n_t", format!("must be <= {}", limits::MAX_N_T));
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
            (r#"{"model": {"preset": "seed"}}"#, "issue 4"),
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
