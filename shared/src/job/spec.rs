//! The job spec as the user writes it (docs/api.md, "The job spec"): the serde form of
//! every field and its default. Validation is not here but in `prepare.rs`: a spec that
//! parses is well-formed, not yet valid, and the service answers the two differently
//! (400 and 422).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use super::Likelihood;
use super::error::{JobError, err, parse_json};
use super::grid::Deltas;
use super::limits;
use super::racing::RacingSpec;
use super::schema::ParamValueSchema;
use crate::model::params::ParamValue;
use crate::stats::calibration::{Groups, Method as CalibrationMethod, Ordering};
use crate::stats::channels::Channel;
use crate::stats::convergence::ConvergenceRule;
use crate::stats::kde::Bandwidth;
use crate::stats::summary::SummarySettings;

/// A job as the user wrote it (docs/api.md, "Top level").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// A label (`"unnamed"` when absent).
    #[serde(default = "default_name")]
    #[schemars(length(max = limits::MAX_NAME))]
    pub name: String,
    /// The model: a preset and parameter overrides.
    pub model: ModelSpec,
    /// The candidate δ grid: a strictly increasing list, or a range that may follow the
    /// data (the seed's 0.01 … 0.10 when absent).
    #[serde(default)]
    pub deltas: Deltas,
    /// The observation(s) δ is identified from.
    pub experiment: Experiments,
    /// The Monte Carlo: seed, sizes, stopping rule, rejection.
    #[serde(default)]
    pub sampling: SamplingSpec,
    /// The window, the spectrum, the likelihood and the calibration.
    #[serde(default)]
    pub analysis: AnalysisSpec,
    /// The job's weight in the coordinator's fair share (docs/api.md, "Fair shares"),
    /// 1 when absent. A scheduling hint, not part of what is computed: it is never
    /// written back (not in the stored spec, not in the result), so the result of a
    /// spec is the same at any priority.
    #[serde(default, skip_serializing)]
    #[schemars(range(min = *limits::PRIORITIES.start(), max = *limits::PRIORITIES.end()))]
    pub priority: Option<i64>,
}

fn default_name() -> String {
    "unnamed".into()
}

/// The `model` field: a preset and parameter overrides.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// A [`Preset`](crate::model::params::Preset) name, read by `Preset::parse` in
    /// `JobSpec::prepare`: an unknown preset is an invalid field (422, "model.preset"),
    /// not a malformed body.
    #[schemars(extend("enum" = ["axial-torsional", "seed"]))]
    pub preset: String,
    /// Overrides of model parameters by name (`worker params` lists them).
    #[serde(default)]
    #[schemars(with = "BTreeMap<String, ParamValueSchema>")]
    pub params: BTreeMap<String, ParamValue>,
}

/// The `experiment` field: one experimental observation, or several records of the same
/// drill string whose log-likelihoods add (L(δ) = Σ_e L_e(δ)). Written back in the form
/// it was given.
#[derive(Clone, Debug, PartialEq, JsonSchema)]
#[schemars(untagged)]
pub enum Experiments {
    /// A single object.
    One(ExperimentSpec),
    /// An array of them.
    Many(#[schemars(length(min = 1, max = limits::MAX_EXPERIMENTS))] Vec<ExperimentSpec>),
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
                f.write_str("an experiment object ({\"synthetic\": …}, {\"series\": …}, {\"record\": …}, {\"spectrum\": …}) or an array of them")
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ExperimentSpec {
    /// `count` realizations of the same model at δ_exp, from germs 0 … count − 1 of the
    /// experiment's own stream (δ_exp = 0: the deterministic model).
    Synthetic {
        /// δ_exp: 0 (the deterministic model) or in (0, √(3/7)).
        #[schemars(range(min = 0.0), extend("exclusiveMaximum" = super::delta_bound()))]
        delta: f64,
        /// The seed of the experiment stream (a stream no simulation uses).
        seed: u64,
        /// How many records (1 when absent).
        #[serde(default = "one")]
        #[schemars(range(min = 1, max = limits::MAX_EXPERIMENTS))]
        count: u64,
        /// The channels each record carries besides ω_bit, taken from its simulation
        /// (docs/method.md §6.7); none by default.
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        channels: Vec<Channel>,
    },
    /// A measured ω_bit(t) (rad/s), samples at `sample_rate_hz` from `t0_s`, and the
    /// channels logged with it on the same clock, each optional: ROP (m/s), TOB (N m),
    /// WOB (N).
    Series {
        /// The sampling rate, Hz.
        #[schemars(extend("exclusiveMinimum" = 0.0))]
        sample_rate_hz: f64,
        /// The time of the first sample, s.
        t0_s: f64,
        /// ω_bit(t), rad/s.
        #[schemars(length(max = limits::MAX_SERIES))]
        omega_bit: Vec<f64>,
        /// ROP, m/s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        rop: Option<Vec<f64>>,
        /// TOB, N m.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        tob: Option<Vec<f64>>,
        /// WOB, N.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        wob: Option<Vec<f64>>,
    },
    /// A measured record: a CSV or TSV file's text, its columns chosen by header name
    /// (docs/api.md, "A record from a file"); one experiment per bit-speed column (boxed:
    /// the largest form by far).
    Record(Box<RecordSpec>),
    /// A spectrum on the job's frequency grid.
    Spectrum {
        /// W_k at each f_k (`n_freq` finite values ≥ 0).
        #[schemars(inner(range(min = 0.0)))]
        values: Vec<f64>,
    },
}

/// `experiment.record`: a measured record as a CSV or TSV file (docs/api.md, "A record from a
/// file"). The strings that choose (the unit, the delimiter, the alignment) are read by
/// `JobSpec::prepare`, so a wrong one is an invalid field (422) naming its choices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RecordSpec {
    /// The file's text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub content: Option<String>,
    /// The file, relative to the job file's directory: read by `coordinator local` and
    /// the command-line client ([`inline_paths`](super::record::inline_paths)), which put
    /// its text in `content`; the service refuses it (it never reads a client's files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// Where `content` came from (written by `inline_paths`: the path as given); a label,
    /// named in the errors, never read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// `"comma"` or `"tab"`; absent: a tab in the header line means tab, else comma.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("enum" = ["comma", "tab", null]))]
    pub delimiter: Option<String>,
    /// The header of the time column (s, on the record's own clock).
    pub time: String,
    /// The header of the bit-speed column, or a list of them (one experiment each).
    pub omega_bit: Columns,
    /// The bit speed's unit: `"rad/s"`, `"rpm"` or `"Hz"` (revolutions per second).
    #[schemars(extend("enum" = ["rad/s", "rpm", "Hz"]))]
    pub unit: String,
    /// The header of the ROP column (m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rop: Option<String>,
    /// The header of the TOB column (N m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tob: Option<String>,
    /// The header of the WOB column (N).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wob: Option<String>,
    /// The simulation's time of the record's t = 0, s (t_simulation = t_record + offset_s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_s: Option<f64>,
    /// Instead of `offset_s`: `"window"`, the record's first sample placed one resampler
    /// margin before the window's first instant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("enum" = ["window", null]))]
    pub align: Option<String>,
}

/// One column name, or a list of them; written back in the form given.
#[derive(Clone, Debug, PartialEq, JsonSchema)]
#[schemars(untagged)]
pub enum Columns {
    /// A single name.
    One(String),
    /// A list of names.
    Many(Vec<String>),
}

impl Columns {
    /// The names as given (one or several).
    pub fn names(&self) -> &[String] {
        match self {
            Columns::One(c) => std::slice::from_ref(c),
            Columns::Many(v) => v,
        }
    }
}

impl Serialize for Columns {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Columns::One(c) => c.serialize(s),
            Columns::Many(v) => v.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Columns {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Columns;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a column name or an array of column names")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Columns, E> {
                Ok(Columns::One(v.to_string()))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, q: A) -> Result<Columns, A::Error> {
                Vec::<String>::deserialize(serde::de::value::SeqAccessDeserializer::new(q))
                    .map(Columns::Many)
            }
        }
        d.deserialize_any(V)
    }
}

/// The `sampling` field: the Monte Carlo's seed, sizes and stopping rule, and which
/// realizations it leaves out.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingSpec {
    /// The seed of the realization streams (realization i uses the same germs at every δ).
    pub seed: u64,
    /// Realizations per batch; the prefix rule checks multiples of it (at most
    /// `max_realizations`).
    #[schemars(range(min = 1, max = limits::MAX_REALIZATIONS))]
    pub batch_size: usize,
    /// No δ converges with fewer (at least 2 × the experiments with a calibration).
    #[schemars(range(min = 2, max = limits::MAX_REALIZATIONS))]
    pub min_realizations: usize,
    /// A δ converges here at the latest (at least `min_realizations`; the δ count times
    /// it at most 10⁶).
    #[schemars(range(min = 2, max = limits::MAX_REALIZATIONS))]
    pub max_realizations: usize,
    /// How many previous batches the relative change of conv is checked against.
    #[schemars(range(min = 1, max = limits::MAX_REALIZATIONS))]
    pub window: usize,
    /// The relative-change threshold of conv.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub tol: f64,
    /// Which realizations are left out and replaced by the next germs.
    pub reject: Reject,
    /// Racing: δ excluded with margin after `min_realizations` stop there (absent: off).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub racing: Option<RacingSpec>,
}

/// Which realizations the Monte Carlo leaves out (replaced by the next germs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Reject {
    /// Keep every realization the solver finished.
    #[default]
    None,
    /// Leave out realizations whose bit speed reaches ω_bit ≤ 0 in the window (the seed
    /// "only considered stable behaviours").
    Stick,
}

/// The sizes' defaults are the convergence rule's ([`ConvergenceRule::default`], the one
/// place they are written); the seed and the rejection are the job's own.
impl Default for SamplingSpec {
    fn default() -> Self {
        let ConvergenceRule {
            batch_size,
            min_realizations,
            max_realizations,
            window,
            tol,
        } = ConvergenceRule::default();
        SamplingSpec {
            seed: 1,
            batch_size,
            min_realizations,
            max_realizations,
            window,
            tol,
            reject: Reject::None,
            racing: None,
        }
    }
}

impl SamplingSpec {
    /// The Monte Carlo stopping rule these settings give (docs/method.md §2), unchecked:
    /// `JobSpec::prepare` checks it.
    pub fn rule(&self) -> ConvergenceRule {
        ConvergenceRule {
            batch_size: self.batch_size,
            min_realizations: self.min_realizations,
            max_realizations: self.max_realizations,
            window: self.window,
            tol: self.tol,
        }
    }
}

impl Reject {
    /// Whether the Monte Carlo uses a realization that `failed` (the solver did not
    /// finish it) or whose bit `stick`s in the window: the one statement of "usable"
    /// for the prefix rule and the analysis (docs/method.md §6.5).
    pub fn keeps(self, failed: bool, stick: bool) -> bool {
        !(failed || (self == Reject::Stick && stick))
    }
}

/// The `analysis` field: the window, the spectrum's grid and the likelihood's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct AnalysisSpec {
    /// The observation window [t_i, t_f], s (0 ≤ t_i < t_f ≤ t_end).
    #[schemars(inner(range(min = 0.0)))]
    pub t_window: [f64; 2],
    /// Samples in the window.
    #[schemars(range(min = 16, max = limits::MAX_N_T))]
    pub n_t: usize,
    /// The spectrum's band [f_lo, f_hi], Hz (0 ≤ f_lo < f_hi ≤ Nyquist).
    #[schemars(inner(range(min = 0.0)))]
    pub band_hz: [f64; 2],
    /// Frequencies of the spectrum, n_ω.
    #[schemars(range(min = 2, max = limits::MAX_N_FREQ))]
    pub n_freq: usize,
    /// ε of the PCA truncation (paper eq. 14, docs/method.md §3.3).
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub pca_eps: f64,
    /// The KDE's bandwidth rule.
    pub bandwidth: Bandwidth,
    /// Which likelihood (docs/method.md §6.4, §6.8).
    pub likelihood: Likelihood,
    /// A fixed number of components for the whole grid (`common_basis` only, at most
    /// `n_freq`); None: from `pca_eps`.
    #[schemars(range(min = 1, max = limits::MAX_N_FREQ))]
    pub n_red: Option<usize>,
    /// The calibration of δ_opt by leaving germs out; None (`false` in JSON): off.
    #[serde(with = "calibration_field")]
    #[schemars(with = "CalibrationFieldSchema")]
    pub calibration: Option<CalibrationSpec>,
    /// The regression of the `learned_summary` likelihood (ignored by the others).
    pub summary: SummarySettings,
}

/// Settings of the calibration (leave-germs-out pseudo-experiments, Neyman confidence set).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationSpec {
    /// Level 1 − α of the confidence set.
    #[schemars(extend("exclusiveMinimum" = 0.0, "exclusiveMaximum" = 1.0))]
    pub level: f64,
    /// At most this many pseudo-experiments in all, spread evenly over the grid; None:
    /// every usable group of germs of every δ.
    #[schemars(range(min = 1))]
    pub pseudo_experiments: Option<usize>,
    /// How a group of germs is left out: `cross_fit` (every density fitted without a
    /// fold of the germs, pseudo-experiments from that fold), `keep_basis` (each δ's basis
    /// kept, the group's kernels dropped; over-confident, kept for comparison) or `refit`
    /// (every density rebuilt without the group; a PCA per group and δ).
    pub method: CalibrationMethod,
    /// Folds of `cross_fit` (at most; fewer when a δ has fewer than folds × m germs).
    #[schemars(range(min = 2, max = 1000))]
    pub folds: usize,
    /// How the m germs of a pseudo-experiment are chosen in `cross_fit`: `random`
    /// subsets or `consecutive` runs.
    pub groups: Groups,
    /// How acceptance regions are chosen: `central` (intervals of δ_opt) or
    /// `highest_counts`.
    pub ordering: Ordering,
}

impl Default for CalibrationSpec {
    fn default() -> Self {
        CalibrationSpec {
            level: 0.9,
            pseudo_experiments: None,
            method: CalibrationMethod::CrossFit,
            folds: 10,
            groups: Groups::Random,
            ordering: Ordering::Central,
        }
    }
}

/// The JSON Schema of `analysis.calibration`: `false` (off), `true` (the defaults) or the
/// settings (the form `calibration_field` reads).
#[derive(Serialize, JsonSchema)]
#[serde(untagged)]
#[schemars(rename = "CalibrationField")]
pub enum CalibrationFieldSchema {
    /// `true` or `false`.
    Switch(bool),
    /// The settings.
    Settings(CalibrationSpec),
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
            summary: SummarySettings::default(),
        }
    }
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
}
