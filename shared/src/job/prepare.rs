//! Validation of a job spec: [`JobSpec::prepare`] and its steps, one per part of the
//! spec (docs/api.md lists every field with its limits).
//!
//! Why each step returns what it checked (the parameters, the δ grid, the rule, the
//! window and spectrum plan, the experiments): a value is checked once, where it is
//! built, and what comes out is what the job runs with. The steps run in a fixed order,
//! so a spec with several faults always names the same field first.

use super::error::{JobError, err};
use super::limits;
use super::spec::{ExperimentSpec, Experiments, JobSpec};
use crate::model::Model;
use crate::model::params::{ModelParams, ParamError, Preset};
use crate::model::window::Window;
use crate::random::sg_plus::Dispersion;
use crate::stats::calibration::Method as CalibrationMethod;
use crate::stats::channels::{Channel, Channels, Moments};
use crate::stats::convergence::{ConvergenceRule, RuleViolation};
use crate::stats::density::Likelihood;
use crate::stats::spectrum::SpectrumPlan;

/// One experiment once checked.
#[derive(Clone, Debug, PartialEq)]
pub enum Experiment {
    /// Germ `germ` of the experiment stream of `seed`.
    Synthetic {
        /// δ_exp (None: the deterministic model, δ = 0).
        delta: Option<Dispersion>,
        /// The experiment stream's seed.
        seed: u64,
        /// The germ drawn from it.
        germ: u64,
    },
    /// ω_bit already resampled onto the window grid (from a `series`, or one bit-speed
    /// column of a `record`), and the window moments of the channels logged with it (those it did not log are zero: `PreparedJob::channels`
    /// says which are read).
    Series {
        /// ω_bit at the window's n_t instants, rad/s.
        omega_bit: Vec<f64>,
        /// The window moments of ROP, TOB and WOB (zero where not logged).
        channels: Channels,
    },
    /// A spectrum given on the job's frequency grid.
    Spectrum {
        /// W_k at each f_k.
        values: Vec<f64>,
    },
}

/// A validated job: defaults resolved, model built, every size checked.
#[derive(Clone, Debug)]
pub struct PreparedJob {
    /// The spec it was prepared from.
    pub spec: JobSpec,
    /// The model, built once for every task.
    pub model: Model,
    /// The candidate δ, in the spec's order.
    pub deltas: Vec<Dispersion>,
    /// Every experiment, a synthetic entry of `count` m expanded into its m germs.
    pub experiments: Vec<Experiment>,
    /// The channels every experiment carries besides ω_bit, in [`Channel::ALL`] order
    /// (empty: ω_bit only).
    pub channels: Vec<Channel>,
    /// The observation window (`analysis.t_window`, `analysis.n_t`).
    pub window: Window,
    /// The spectrum's frequency grid and its twiddles (`analysis.band_hz`,
    /// `analysis.n_freq`).
    pub plan: SpectrumPlan,
    /// The Monte Carlo convergence rule (`sampling`, docs/method.md §2).
    pub rule: ConvergenceRule,
}

impl PreparedJob {
    /// The prefix rule of δ #`d`: the job's, or capped at `min_realizations` by racing
    /// (docs/api.md, "Racing").
    pub fn rule_of(&self, d: usize) -> ConvergenceRule {
        match &self.spec.sampling.racing {
            Some(racing) => racing.rule_of(self.deltas[d].value(), &self.rule),
            None => self.rule,
        }
    }
}

impl JobSpec {
    /// `sampling.racing`: decided by a calibration, so it needs one; not yet with an
    /// adaptive grid; the raced δ on the grid.
    fn check_racing(&self, deltas: &[Dispersion]) -> Result<(), JobError> {
        let Some(racing) = &self.sampling.racing else {
            return Ok(());
        };
        if self.analysis.calibration.is_none() {
            return err(
                "sampling.racing",
                "racing is decided by the calibration: it needs analysis.calibration",
            );
        }
        if self
            .analysis
            .calibration
            .as_ref()
            .is_some_and(|c| c.method == CalibrationMethod::KeepBasis)
        {
            // Keep-basis rows are over-confident (docs/method.md §6.1): measured on fresh
            // experiments, racing on them lost coverage (docs/performance.md, "Racing").
            return err(
                "analysis.calibration.method",
                "racing trusts the calibration's rows: it needs cross_fit or refit, not keep_basis",
            );
        }
        if self.deltas.adapt().is_some() {
            return err(
                "sampling.racing",
                "racing and an adaptive grid (deltas.adapt) do not run together",
            );
        }
        let grid: Vec<f64> = deltas.iter().map(|d| d.value()).collect();
        racing.check(&grid)
    }

    /// Validate every field and build the model.
    pub fn prepare(&self) -> Result<PreparedJob, JobError> {
        self.check_name()?;
        self.check_priority()?;
        let (preset, params) = self.model_params()?;
        check_model_size(&params)?;
        let deltas = self.delta_grid()?;
        let rule = self.sampling_rule()?;
        let (window, plan) = self.window_and_spectrum(&params)?;
        let (experiments, channels) = self.experiments(&window)?;
        self.check_channels(&channels)?;
        self.check_n_red()?;
        self.check_summary()?;
        self.check_calibration(experiments.len())?;
        self.check_racing(&deltas)?;
        let model = Model::new(preset, params).map_err(|e| JobError {
            field: "model".into(),
            message: e.to_string(),
        })?;
        Ok(PreparedJob {
            spec: self.clone(),
            model,
            deltas,
            experiments,
            channels,
            window,
            plan,
            rule,
        })
    }

    /// `priority`: a whole number in `limits::PRIORITIES`.
    fn check_priority(&self) -> Result<(), JobError> {
        match self.priority {
            Some(p) if !limits::PRIORITIES.contains(&p) => err(
                "priority",
                format!(
                    "must be a whole number from {} to {}, got {p}",
                    limits::PRIORITIES.start(),
                    limits::PRIORITIES.end()
                ),
            ),
            _ => Ok(()),
        }
    }

    /// `name`: at most `limits::MAX_NAME` bytes.
    fn check_name(&self) -> Result<(), JobError> {
        if self.name.len() > limits::MAX_NAME {
            return err(
                "name",
                format!("longer than {} characters", limits::MAX_NAME),
            );
        }
        Ok(())
    }

    /// `model`: the preset and its parameters with the overrides applied, each checked.
    fn model_params(&self) -> Result<(Preset, ModelParams), JobError> {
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
        Ok((preset, params))
    }

    /// `deltas`: a range of the right form ([`Deltas`](super::Deltas)'s check), then the
    /// grid non-empty, at most `limits::MAX_DELTAS`, strictly increasing, each in
    /// (0, √(3/7)).
    fn delta_grid(&self) -> Result<Vec<Dispersion>, JobError> {
        self.deltas.check()?;
        let grid = self.deltas.grid();
        // A list's δ are named by their index; a range's by the range (its stages are
        // the adaptation's).
        let list = matches!(self.deltas, super::Deltas::List(_));
        let name = |k: usize| {
            if list {
                format!("deltas[{k}]")
            } else {
                "deltas".to_string()
            }
        };
        if grid.is_empty() {
            return err("deltas", "the grid of candidate deltas is empty");
        }
        if grid.len() > limits::MAX_DELTAS {
            return err(
                "deltas",
                format!("more than {} candidates", limits::MAX_DELTAS),
            );
        }
        let mut deltas = Vec::with_capacity(grid.len());
        for (k, &d) in grid.iter().enumerate() {
            deltas.push(Dispersion::new(d).map_err(|e| JobError {
                field: name(k),
                message: e.to_string(),
            })?);
            if k > 0 && d <= grid[k - 1] {
                return err(
                    name(k),
                    "the grid must be strictly increasing (sorted, no duplicates)",
                );
            }
        }
        Ok(deltas)
    }

    /// `sampling`: the convergence rule's own checks ([`ConvergenceRule`]'s `check_*`),
    /// interleaved with the job's limits on the number of realizations.
    fn sampling_rule(&self) -> Result<ConvergenceRule, JobError> {
        let rule = self.sampling.rule();
        let named = |v: RuleViolation| JobError {
            field: format!("sampling.{}", v.field),
            message: v.message,
        };
        rule.check_batch_size().map_err(named)?;
        rule.check_min_realizations().map_err(named)?;
        rule.check_max_realizations().map_err(named)?;
        let max = rule.max_realizations;
        if max > limits::MAX_REALIZATIONS {
            return err(
                "sampling.max_realizations",
                format!("must be <= {}", limits::MAX_REALIZATIONS),
            );
        }
        let n_deltas = self.deltas.grid().len();
        let job_realizations = n_deltas.saturating_mul(max);
        if job_realizations > limits::MAX_JOB_REALIZATIONS {
            return err(
                "sampling.max_realizations",
                format!(
                    "{} deltas × max_realizations {} = {job_realizations} realizations, more than {} per job",
                    n_deltas,
                    max,
                    limits::MAX_JOB_REALIZATIONS
                ),
            );
        }
        rule.check_batch_fits().map_err(named)?;
        rule.check_window().map_err(named)?;
        rule.check_window_fits().map_err(named)?;
        rule.check_tol().map_err(named)?;
        rule.check_representable().map_err(named)?;
        Ok(rule)
    }

    /// `analysis.t_window`, `n_t`, `band_hz`, `n_freq` and `pca_eps`: the window on the
    /// model's time grid and the spectrum's frequency grid below its Nyquist frequency.
    fn window_and_spectrum(
        &self,
        params: &ModelParams,
    ) -> Result<(Window, SpectrumPlan), JobError> {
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
        Ok((window, plan))
    }

    /// `experiment`: one entry or a non-empty list, each checked and a synthetic entry of
    /// `count` m expanded into its m germs; at most `limits::MAX_EXPERIMENTS` in all. Every
    /// entry carries the same channels, which come back beside the experiments.
    fn experiments(&self, window: &Window) -> Result<(Vec<Experiment>, Vec<Channel>), JobError> {
        let many = matches!(self.experiment, Experiments::Many(_));
        if many && self.experiment.entries().is_empty() {
            return err("experiment", "the list of experiments is empty");
        }
        let mut experiments = Vec::new();
        let mut channels: Option<Vec<Channel>> = None;
        for (e, entry) in self.experiment.entries().iter().enumerate() {
            let field = if many {
                format!("experiment[{e}]")
            } else {
                "experiment".to_string()
            };
            let carried = entry_channels(entry);
            match &channels {
                Some(first) if *first != carried => {
                    return err(
                        field,
                        format!(
                            "carries the channels [{}] but experiment[0] carries [{}]: every \
                             record of a job must carry the same channels",
                            names(&carried),
                            names(first)
                        ),
                    );
                }
                Some(_) => {}
                None => channels = Some(carried),
            }
            self.push_experiment(&field, entry, window, &mut experiments)?;
            if experiments.len() > limits::MAX_EXPERIMENTS {
                return err(
                    "experiment",
                    format!("more than {} experiments in all", limits::MAX_EXPERIMENTS),
                );
            }
        }
        Ok((experiments, channels.unwrap_or_default()))
    }

    /// Channels beyond ω_bit are read by the learned-summary likelihood only.
    fn check_channels(&self, channels: &[Channel]) -> Result<(), JobError> {
        if !channels.is_empty()
            && !matches!(
                self.analysis.likelihood,
                Likelihood::LearnedSummary | Likelihood::Auto
            )
        {
            return err(
                "analysis.likelihood",
                format!(
                    "the experiments carry the channels [{}], which only \"learned_summary\" \
                     reads (the seed's and the common basis' likelihoods see omega_bit alone)",
                    names(channels)
                ),
            );
        }
        Ok(())
    }

    /// One entry of `experiment` (named `field`), checked, appended to `out`.
    fn push_experiment(
        &self,
        field: &str,
        entry: &ExperimentSpec,
        window: &Window,
        out: &mut Vec<Experiment>,
    ) -> Result<(), JobError> {
        match entry {
            ExperimentSpec::Synthetic {
                delta, seed, count, ..
            } => {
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
                    out.push(Experiment::Synthetic {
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
                rop,
                tob,
                wob,
            } => {
                let series = |name: &str, values: &[f64]| {
                    resample_series(
                        &format!("{field}.series"),
                        name,
                        *sample_rate_hz,
                        *t0_s,
                        values,
                        window,
                    )
                };
                let omega_bit = series("omega_bit", omega_bit)?;
                let moments = |name: &str, values: &Option<Vec<f64>>| match values {
                    Some(v) => series(name, v).map(|r| Moments::of(&r)),
                    None => Ok(Moments::default()),
                };
                let channels = Channels {
                    rop: moments("rop", rop)?,
                    tob: moments("tob", tob)?,
                    wob: moments("wob", wob)?,
                };
                out.push(Experiment::Series {
                    omega_bit,
                    channels,
                });
            }
            ExperimentSpec::Record(record) => {
                let read = super::record::prepare_record(
                    &format!("{field}.record"),
                    record,
                    window,
                    self.analysis.band_hz[1],
                )?;
                for omega_bit in read.omega_bit {
                    out.push(Experiment::Series {
                        omega_bit,
                        channels: read.channels,
                    });
                }
            }
            ExperimentSpec::Spectrum { values } => {
                let n_freq = self.analysis.n_freq;
                if values.len() != n_freq {
                    return err(
                        format!("{field}.spectrum.values"),
                        format!(
                            "has {} values, the frequency grid has n_freq = {}",
                            values.len(),
                            n_freq
                        ),
                    );
                }
                if let Some(k) = values.iter().position(|v| !v.is_finite() || *v < 0.0) {
                    return err(
                        format!("{field}.spectrum.values[{k}]"),
                        "must be a finite modulus >= 0",
                    );
                }
                out.push(Experiment::Spectrum {
                    values: values.clone(),
                });
            }
        }
        Ok(())
    }

    /// `analysis.n_red`: only with the common basis, in 1..=n_freq.
    fn check_n_red(&self) -> Result<(), JobError> {
        let a = &self.analysis;
        match (a.likelihood, a.n_red) {
            (Likelihood::LearnedSummary, Some(_)) => {
                return err(
                    "analysis.n_red",
                    "a fixed n_red needs \"likelihood\": \"common_basis\" (the learned summary takes its components from analysis.summary.components)",
                );
            }
            (Likelihood::Auto, Some(_)) => {
                return err(
                    "analysis.n_red",
                    "a fixed n_red needs \"likelihood\": \"common_basis\" (\"auto\" tries the common basis with N_red from pca_eps)",
                );
            }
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
        Ok(())
    }

    /// `analysis.summary`: a positive number of components (at most what the data
    /// hold is used), a finite ridge ≥ 0.
    fn check_summary(&self) -> Result<(), JobError> {
        let s = &self.analysis.summary;
        if s.components == 0 {
            return err("analysis.summary.components", "must be >= 1");
        }
        if !(s.ridge.is_finite() && s.ridge >= 0.0) {
            return err("analysis.summary.ridge", "must be a finite number >= 0");
        }
        Ok(())
    }

    /// `analysis.calibration`: its level and count, and room in every δ's sample for the
    /// `m` germs (one per experiment) each pseudo-experiment leaves out.
    fn check_calibration(&self, m: usize) -> Result<(), JobError> {
        let Some(c) = &self.analysis.calibration else {
            if self.analysis.likelihood == Likelihood::Auto {
                return err(
                    "analysis.calibration",
                    "\"likelihood\": \"auto\" chooses by the calibration, which is off",
                );
            }
            return Ok(());
        };
        if !(c.level.is_finite() && c.level > 0.0 && c.level < 1.0) {
            return err("analysis.calibration.level", "must lie in (0, 1)");
        }
        if c.pseudo_experiments == Some(0) {
            return err(
                "analysis.calibration.pseudo_experiments",
                "must be >= 1, or null for every usable realization",
            );
        }
        if self.analysis.likelihood == Likelihood::Auto && c.method != CalibrationMethod::CrossFit {
            return err(
                "analysis.calibration.method",
                "\"auto\" chooses and calibrates by \"cross_fit\" only",
            );
        }
        if self.analysis.likelihood == Likelihood::Auto && c.folds < 4 {
            return err(
                "analysis.calibration.folds",
                "\"auto\" needs at least 4 folds: half of them choose the likelihood, the \
                 other half calibrate it",
            );
        }
        if self.analysis.likelihood == Likelihood::LearnedSummary
            && c.method != CalibrationMethod::CrossFit
        {
            return err(
                "analysis.calibration.method",
                "the learned_summary likelihood is calibrated by \"cross_fit\" only (keep_basis \
                 and refit need per-delta KDE densities)",
            );
        }
        if !(2..=1000).contains(&c.folds) {
            return err(
                "analysis.calibration.folds",
                "must lie in 2..=1000 (10 by default)",
            );
        }
        // The calibration leaves m germs out together: each δ must keep enough samples.
        let min = self.sampling.min_realizations;
        if 2 * m > min {
            return err(
                "analysis.calibration",
                format!(
                    "{m} experiments leave {m} germs out together, more than half of \
                     sampling.min_realizations = {min}: raise min_realizations or set \
                     \"calibration\": false"
                ),
            );
        }
        Ok(())
    }
}

/// The size of the model and of one realization: a dense eigenproblem per family of the
/// mesh's size, and t_end / dt time steps.
fn check_model_size(params: &ModelParams) -> Result<(), JobError> {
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
    Ok(())
}

/// The channels an entry of `experiment` carries, in [`Channel::ALL`] order.
fn entry_channels(entry: &ExperimentSpec) -> Vec<Channel> {
    match entry {
        ExperimentSpec::Synthetic { channels, .. } => Channel::ALL
            .into_iter()
            .filter(|c| channels.contains(c))
            .collect(),
        ExperimentSpec::Series { rop, tob, wob, .. } => Channel::ALL
            .into_iter()
            .zip([rop, tob, wob])
            .filter(|(_, v)| v.is_some())
            .map(|(c, _)| c)
            .collect(),
        ExperimentSpec::Record(r) => Channel::ALL
            .into_iter()
            .zip([&r.rop, &r.tob, &r.wob])
            .filter(|(_, v)| v.is_some())
            .map(|(c, _)| c)
            .collect(),
        ExperimentSpec::Spectrum { .. } => Vec::new(),
    }
}

fn names(channels: &[Channel]) -> String {
    channels
        .iter()
        .map(|c| c.name())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Resample a measured series (`field`.`name`) onto the window's sample instants by
/// linear interpolation; the series must cover every instant.
fn resample_series(
    field: &str,
    name: &str,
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
            format!("{field}.{name}"),
            format!("more than {} samples", limits::MAX_SERIES),
        );
    }
    if values.len() < 2 {
        return err(format!("{field}.{name}"), "needs at least 2 samples");
    }
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        return err(format!("{field}.{name}[{k}]"), "must be finite");
    }
    let dt = 1.0 / rate;
    let t_last = t0 + (values.len() - 1) as f64 * dt;
    let first = window.t_start;
    let last = window.t_start + (window.n_t - 1) as f64 * window.sample_interval();
    let slack = 1e-9 * last.abs().max(1.0);
    if first < t0 - slack || last > t_last + slack {
        return err(
            format!("{field}.{name}"),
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
    use crate::job::{AnalysisSpec, CalibrationSpec, Reject, SamplingSpec, seed_grid};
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
        assert_eq!(job.spec.deltas.grid(), seed_grid());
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

    /// The example jobs of the repository (README, docs/validation/) are valid specs.
    #[test]
    fn the_example_jobs_are_valid() {
        for (name, text) in [
            (
                "seed-axial-torsional",
                include_str!("../../../examples/seed-axial-torsional.json"),
            ),
            (
                "seed-full",
                include_str!("../../../examples/seed-full.json"),
            ),
            (
                "axial-torsional-10-records",
                include_str!("../../../examples/axial-torsional.json"),
            ),
            (
                "seed-dt-study",
                include_str!("../../../examples/seed-dt-study.json"),
            ),
            (
                "axial-torsional-10-records-with-channels",
                include_str!("../../../examples/axial-torsional-channels.json"),
            ),
            (
                "validation-seed-delta-0.06",
                include_str!("../../../docs/validation/seed-delta-0.06.json"),
            ),
        ] {
            let job = JobSpec::from_json(text)
                .and_then(|j| j.prepare())
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(job.spec.name, name);
        }
    }

    /// The example job of a record file (examples/axial-torsional-record.json) reads its
    /// `path` relative to its own directory and prepares: the record at 40 Hz in rpm, on the
    /// window's 10 000 instants, a bit speed of about 10 rad/s.
    #[test]
    fn the_example_record_job_reads_its_path_and_prepares() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
        let text = std::fs::read_to_string(dir.join("axial-torsional-record.json")).unwrap();
        let mut value: serde_json::Value = serde_json::from_str(&text).unwrap();
        crate::job::record::inline_paths(&mut value, &dir).unwrap();
        assert_eq!(
            value["experiment"]["record"]["source"],
            "axial-torsional-record.csv"
        );
        let job = JobSpec::from_json(&value.to_string())
            .unwrap()
            .prepare()
            .unwrap();
        assert_eq!(job.spec.name, "axial-torsional-record");
        let [Experiment::Series { omega_bit, .. }] = &job.experiments[..] else {
            panic!("one measured series: {:?}", job.experiments.len());
        };
        assert_eq!(omega_bit.len(), 10_000);
        let mean = omega_bit.iter().sum::<f64>() / omega_bit.len() as f64;
        assert!((5.0..20.0).contains(&mean), "{mean}");
        // The service's prepare refuses the path as written.
        let e = JobSpec::from_json(&text).unwrap().prepare().unwrap_err();
        assert_eq!(e.field, "experiment.record.path", "{e}");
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

    /// Channels beyond ω_bit: a series carries them by name, a synthetic entry lists them;
    /// every entry must carry the same ones, and only the learned summary reads them.
    #[test]
    fn channels_are_carried_checked_and_read_by_the_learned_summary_only() {
        use crate::stats::channels::Channel;
        let w = with("{}").unwrap().window;
        let (rate, t0) = (1000.0, w.t_start - 1.0);
        let n = ((w.t_start + w.n_t as f64 * w.sample_interval() - t0) * rate) as usize + 1000;
        let t = |k: usize| t0 + k as f64 / rate;
        let omega: Vec<f64> = (0..n).map(|k| 10.0 + crate::math::sin(t(k))).collect();
        let rop = vec![0.002; n];
        // TOB linear in t: its window mean is its value at the window's mid-sample.
        let tob: Vec<f64> = (0..n).map(|k| 2000.0 + 10.0 * t(k)).collect();
        let series = serde_json::json!({"series": {"sample_rate_hz": rate, "t0_s": t0,
            "omega_bit": omega, "rop": rop, "tob": tob}});
        let learned = serde_json::json!({"likelihood": "learned_summary"});
        let job = with(&serde_json::json!({"analysis": learned, "experiment": series}).to_string())
            .unwrap();
        assert_eq!(job.channels, [Channel::Rop, Channel::Tob]);
        let Experiment::Series { channels, .. } = &job.experiments[0] else {
            panic!("a series");
        };
        assert!((channels.rop.mean - 0.002).abs() < 1e-15 && channels.rop.sd < 1e-15);
        let mid = w.t_start + 0.5 * (w.n_t - 1) as f64 * w.sample_interval();
        assert!(
            (channels.tob.mean - (2000.0 + 10.0 * mid)).abs() < 1e-6,
            "{channels:?}"
        );
        assert_eq!(channels.wob, Default::default());

        let seed = with(&serde_json::json!({"experiment": series}).to_string()).unwrap_err();
        assert_eq!(seed.field, "analysis.likelihood", "{seed}");
        assert!(seed.message.contains("rop, tob"), "{seed}");
        let mixed = with(
            &serde_json::json!({"analysis": learned, "experiment": [
                {"synthetic": {"delta": 0.06, "seed": 1, "channels": ["tob", "rop"]}},
                {"synthetic": {"delta": 0.06, "seed": 2, "channels": ["rop"]}}]})
            .to_string(),
        )
        .unwrap_err();
        assert_eq!(mixed.field, "experiment[1]", "{mixed}");
        let mut bad = series.clone();
        bad["series"]["tob"][3] = serde_json::json!(null);
        let e = with(&serde_json::json!({"analysis": learned, "experiment": bad}).to_string())
            .unwrap_err();
        assert!(e.field.starts_with("experiment.series.tob"), "{e}");
        let mut short = series.clone();
        short["series"]["rop"] = serde_json::json!([0.002, 0.002]);
        let e = with(&serde_json::json!({"analysis": learned, "experiment": short}).to_string())
            .unwrap_err();
        assert_eq!(e.field, "experiment.series.rop", "{e}");
        let unknown = with(
            r#"{"experiment": {"synthetic": {"delta": 0.06, "seed": 1, "channels": ["torque"]}}}"#,
        )
        .unwrap_err();
        assert!(unknown.field.contains("experiment"), "{unknown}");
        // The order of a synthetic entry's list does not matter; it is written as given.
        let synthetic = with(
            r#"{"analysis": {"likelihood": "learned_summary"},
                "experiment": {"synthetic": {"delta": 0.06, "seed": 1, "channels": ["wob", "rop"]}}}"#,
        )
        .unwrap();
        assert_eq!(synthetic.channels, [Channel::Rop, Channel::Wob]);
        let text = serde_json::to_string(&synthetic.spec).unwrap();
        assert!(text.contains(r#""channels":["wob","rop"]"#), "{text}");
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
        let r =
            resample_series("experiment.series", "omega_bit", 1000.0, 9.0, &values, &w).unwrap();
        for (k, v) in r.iter().enumerate() {
            let t = 10.0 + k as f64 * 0.01;
            assert!((v - 2.0 * t).abs() < 1e-9, "{k}: {v}");
        }
        assert!(
            resample_series("experiment.series", "omega_bit", 1000.0, 10.5, &values, &w).is_err()
        );
    }
}
