//! The JSON Schema (2020-12) of the job spec and of the result, for `GET /v1/openapi.json`
//! (docs/api.md, "The OpenAPI document"): the spec's types derive it, and this module
//! holds what their fields need besides.
//!
//! The types of the spec, of the protocol and of the result derive their schema where
//! they are defined, from their serde attributes. Here are only the forms a derive cannot
//! say: a model parameter's value, whose word may only be `all` (the type holds any
//! string and the check refuses the others); f64 arrays as base64 on the wire; and the
//! parts of the result that are large records of the numerical core (a δ's analysis, the
//! calibration, the records of the figures), described as JSON objects whose fields
//! docs/result.md lists. The one mirror, [`ParamValueSchema`], is tested against the real
//! type's serialization.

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

    fn form<T: Serialize>(v: &T) -> serde_json::Value {
        serde_json::to_value(v).unwrap()
    }

    /// Every value of the real `ParamValue` serializes as its mirror does (the `match` has
    /// no wildcard: a variant added to the real type stops the build here).
    #[test]
    fn the_mirror_serializes_as_the_real_type() {
        for p in [ParamValue::Number(2.5), ParamValue::Word("all".into())] {
            let mirror = match &p {
                ParamValue::Number(x) => ParamValueSchema::Number(*x),
                ParamValue::Word(_) => ParamValueSchema::Word(AllWord::All),
            };
            assert_eq!(form(&p), form(&mirror));
        }
    }

    /// The control of the comparison: a mirror of another value differs.
    #[test]
    fn a_mirror_of_another_value_is_told_apart() {
        assert_ne!(
            form(&ParamValue::Number(2.5)),
            form(&ParamValueSchema::Number(3.5))
        );
        assert_ne!(
            form(&ParamValue::Word("all".into())),
            form(&ParamValueSchema::Number(0.0))
        );
    }
}
