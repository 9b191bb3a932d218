//! The JSON Schema (2020-12) of the job spec and of the result, for `GET /v1/openapi.json`
//! (docs/api.md, "The OpenAPI document"): the spec's types derive it, and this module
//! holds what their fields need besides.
//!
//! Why mirrors: some types of the spec and of the result live in `stats/`, `model/` and
//! `random/`, whose files do not carry a schema. A field of such a type names one of the
//! mirrors below instead (`#[schemars(with = …)]`): a type with the same serde form. Each
//! mirror's test converts every value of the real type (an exhaustive `match` or a
//! destructuring, so a new variant or field stops the build) and compares the two
//! serializations. The parts of the result that are large records of the numerical core
//! (a δ's analysis, the calibration, the records of the figures) are described as JSON
//! objects whose fields docs/result.md lists.

use schemars::{JsonSchema, Schema, SchemaGenerator, json_schema};
use serde::Serialize;
use std::borrow::Cow;

/// A model parameter's value (`model.params`): a number, or `"all"` for a count of modes
/// (the serde form of `model::params::ParamValue`, untagged).
#[derive(Serialize, JsonSchema)]
#[serde(untagged)]
#[schemars(rename = "ParamValue")]
pub enum ParamValueSchema {
    /// A value in the parameter's unit.
    Number(f64),
    /// Keep every mode of that family (a count of modes only).
    Word(AllWord),
}

/// The word `all`.
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AllWord {
    /// Every mode.
    All,
}

/// `analysis.bandwidth` (`stats::kde::Bandwidth`).
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "Bandwidth")]
pub enum BandwidthSchema {
    /// Silverman's rule.
    Silverman,
    /// Soize's corrected rule.
    SoizeCorrected,
}

/// `analysis.likelihood` (`stats::density::Likelihood`).
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "Likelihood")]
pub enum LikelihoodSchema {
    /// The seed's per-δ basis (paper eqs. 13–17).
    Seed,
    /// One basis of the pooled spectra.
    CommonBasis,
    /// The learned summary (docs/method.md §6.4).
    LearnedSummary,
    /// The smallest mean confidence set on half of the folds (docs/method.md §6.8).
    Auto,
}

/// A channel besides ω_bit (`stats::channels::Channel`).
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "Channel")]
pub enum ChannelSchema {
    /// Rate of penetration, m/s.
    Rop,
    /// Torque on bit, N m.
    Tob,
    /// Weight on bit, N.
    Wob,
}

/// `analysis.calibration.method` (`stats::calibration::Method`).
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "CalibrationMethod")]
pub enum CalibrationMethodSchema {
    /// Each δ's basis kept, the group's kernels dropped.
    KeepBasis,
    /// Every density rebuilt without the group.
    Refit,
    /// Every density fitted without a fold of the germs.
    CrossFit,
}

/// `analysis.calibration.groups` (`stats::calibration::Groups`).
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "CalibrationGroups")]
pub enum GroupsSchema {
    /// Random m-subsets of a fold.
    Random,
    /// Consecutive runs of m germs.
    Consecutive,
}

/// `analysis.calibration.ordering` (`stats::calibration::Ordering`).
#[derive(Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "CalibrationOrdering")]
pub enum OrderingSchema {
    /// The central interval of each row.
    Central,
    /// The largest counts first.
    HighestCounts,
}

/// `analysis.summary` (`stats::summary::SummarySettings`).
#[derive(Serialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
#[schemars(rename = "SummarySettings")]
pub struct SummarySettingsSchema {
    /// The standardized scores of the log spectrum the regression sees.
    #[schemars(range(min = 1))]
    pub components: usize,
    /// The ridge penalty.
    #[schemars(range(min = 0.0))]
    pub ridge: f64,
}

impl Default for SummarySettingsSchema {
    fn default() -> Self {
        let crate::stats::summary::SummarySettings { components, ridge } = Default::default();
        SummarySettingsSchema { components, ridge }
    }
}

/// A symmetric 2×2 G_b (`random::GMatrix`).
#[derive(Serialize, JsonSchema)]
#[schemars(rename = "GMatrix")]
pub struct GMatrixSchema {
    /// G₁₁.
    pub g11: f64,
    /// G₁₂ = G₂₁.
    pub g12: f64,
    /// G₂₂.
    pub g22: f64,
}

/// The solver's counts (`model::newmark::SolverStats`).
#[derive(Serialize, JsonSchema)]
#[schemars(rename = "SolverStats")]
pub struct SolverStatsSchema {
    /// Full steps of size Δt.
    pub n_steps: u64,
    /// Sub-steps of halved steps.
    pub n_halvings: u64,
    /// Evaluations of the bit law by the implicit solve.
    pub newton_iterations: u64,
    /// Fixed-point iterations on q̈.
    #[serde(default)]
    pub fixed_point_iterations: u64,
    /// (Sub)steps whose fixed point did not converge.
    #[serde(default)]
    pub fixed_point_failures: u64,
}

/// f64 values on the wire (`protocol::F64s`): standard base64 of their little-endian
/// bytes, 8 a value.
pub struct Base64F64s;

impl JsonSchema for Base64F64s {
    fn schema_name() -> Cow<'static, str> {
        "Base64F64s".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "type": "string",
            "contentEncoding": "base64",
            "description": "f64 values as standard base64 (RFC 4648 §4) of their little-endian bytes",
        })
    }
}

/// A part of the result that is a record of the numerical core, described by
/// docs/result.md: a JSON object of the fields listed there (the type parameter names
/// which part).
pub struct ResultPart<T: PartName>(std::marker::PhantomData<T>);

/// The name and the docs/result.md section of a [`ResultPart`].
pub trait PartName {
    /// The schema's name.
    const NAME: &'static str;
    /// Its description.
    const DESCRIPTION: &'static str;
}

impl<T: PartName> JsonSchema for ResultPart<T> {
    fn schema_name() -> Cow<'static, str> {
        T::NAME.into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({"type": "object", "description": T::DESCRIPTION})
    }
}

macro_rules! parts {
    ($($(#[$doc:meta])* $ty:ident = $name:literal, $description:literal;)*) => {$(
        $(#[$doc])*
        pub struct $ty;
        impl PartName for $ty {
            const NAME: &'static str = $name;
            const DESCRIPTION: &'static str = $description;
        }
    )*};
}

parts! {
    /// `stats::likelihood::DeltaAnalysis`, written flat into each entry of `deltas`.
    DeltaAnalysisPart = "DeltaAnalysis", "The likelihood analysis of one grid δ, its fields written flat into the entry (docs/result.md, \"Per δ\").";
    /// `stats::floor::Floor`.
    FloorPart = "Floor", "The information floors of one grid δ (docs/result.md, \"floors\").";
    /// `stats::summary::SummaryReport`.
    SummaryReportPart = "SummaryReport", "The regression of the learned-summary likelihood (docs/result.md, \"summary\").";
    /// `stats::calibration::LikelihoodChoice`.
    LikelihoodChoicePart = "LikelihoodChoice", "What \"likelihood\": \"auto\" chose and why (docs/result.md, \"likelihood_choice\").";
    /// `stats::calibration::ConfidenceSet`.
    ConfidenceSetPart = "ConfidenceSet", "The Neyman confidence set of δ_opt and the calibration behind it (docs/result.md, \"confidence_set\").";
    /// `stats::calibration::CalibrationRow`.
    CalibrationRowPart = "CalibrationRow", "One row of the confusion matrix (docs/result.md, \"calibration\").";
    /// `model::realization::Record`.
    RecordPart = "Record", "A record of a run on the window: time, bit and top series (docs/result.md, \"figures\").";
    /// `model::lateral::LateralSummary`.
    LateralSummaryPart = "LateralSummary", "The lateral summary of the deterministic run (docs/result.md, \"The lateral record\").";
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::ParamValue;
    use crate::stats::calibration::{Groups, Method, Ordering};
    use crate::stats::channels::Channel;
    use crate::stats::density::Likelihood;
    use crate::stats::kde::Bandwidth;

    fn same<A: Serialize, B: Serialize>(real: &A, mirror: &B) {
        assert_eq!(
            serde_json::to_value(real).unwrap(),
            serde_json::to_value(mirror).unwrap()
        );
    }

    /// Every value of each real enum serializes as its mirror does (the `match`es have no
    /// wildcard: a variant added to a real type stops the build here).
    #[test]
    fn the_mirrors_serialize_as_the_real_types() {
        for b in [Bandwidth::Silverman, Bandwidth::SoizeCorrected] {
            same(
                &b,
                &match b {
                    Bandwidth::Silverman => BandwidthSchema::Silverman,
                    Bandwidth::SoizeCorrected => BandwidthSchema::SoizeCorrected,
                },
            );
        }
        for l in [
            Likelihood::Seed,
            Likelihood::CommonBasis,
            Likelihood::LearnedSummary,
            Likelihood::Auto,
        ] {
            same(
                &l,
                &match l {
                    Likelihood::Seed => LikelihoodSchema::Seed,
                    Likelihood::CommonBasis => LikelihoodSchema::CommonBasis,
                    Likelihood::LearnedSummary => LikelihoodSchema::LearnedSummary,
                    Likelihood::Auto => LikelihoodSchema::Auto,
                },
            );
        }
        for c in [Channel::Rop, Channel::Tob, Channel::Wob] {
            same(
                &c,
                &match c {
                    Channel::Rop => ChannelSchema::Rop,
                    Channel::Tob => ChannelSchema::Tob,
                    Channel::Wob => ChannelSchema::Wob,
                },
            );
        }
        for m in [Method::KeepBasis, Method::Refit, Method::CrossFit] {
            same(
                &m,
                &match m {
                    Method::KeepBasis => CalibrationMethodSchema::KeepBasis,
                    Method::Refit => CalibrationMethodSchema::Refit,
                    Method::CrossFit => CalibrationMethodSchema::CrossFit,
                },
            );
        }
        for g in [Groups::Random, Groups::Consecutive] {
            same(
                &g,
                &match g {
                    Groups::Random => GroupsSchema::Random,
                    Groups::Consecutive => GroupsSchema::Consecutive,
                },
            );
        }
        for o in [Ordering::Central, Ordering::HighestCounts] {
            same(
                &o,
                &match o {
                    Ordering::Central => OrderingSchema::Central,
                    Ordering::HighestCounts => OrderingSchema::HighestCounts,
                },
            );
        }
        for p in [ParamValue::Number(2.5), ParamValue::Word("all".into())] {
            same(
                &p,
                &match &p {
                    ParamValue::Number(x) => ParamValueSchema::Number(*x),
                    ParamValue::Word(_) => ParamValueSchema::Word(AllWord::All),
                },
            );
        }
        let s = crate::stats::summary::SummarySettings::default();
        same(&s, &SummarySettingsSchema::default());
        let g = crate::random::GMatrix {
            g11: 1.5,
            g12: -0.25,
            g22: 0.75,
        };
        let crate::random::GMatrix { g11, g12, g22 } = g;
        same(&g, &GMatrixSchema { g11, g12, g22 });
        let stats = crate::model::newmark::SolverStats {
            n_steps: 1,
            n_halvings: 2,
            newton_iterations: 3,
            fixed_point_iterations: 4,
            fixed_point_failures: 5,
        };
        let crate::model::newmark::SolverStats {
            n_steps,
            n_halvings,
            newton_iterations,
            fixed_point_iterations,
            fixed_point_failures,
        } = stats;
        same(
            &stats,
            &SolverStatsSchema {
                n_steps,
                n_halvings,
                newton_iterations,
                fixed_point_iterations,
                fixed_point_failures,
            },
        );
    }

    /// The control of the comparison: a mirror of another serde form differs.
    #[test]
    fn a_mirror_of_another_form_is_told_apart() {
        let real = serde_json::to_value(Bandwidth::SoizeCorrected).unwrap();
        assert_ne!(
            real,
            serde_json::to_value(BandwidthSchema::Silverman).unwrap()
        );
    }
}
