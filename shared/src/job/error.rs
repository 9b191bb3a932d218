//! The error of a job that is not valid, naming the field at fault, and the JSON parse
//! that names the field it stopped at. Both the job spec and the service's other request
//! bodies are read through [`parse_json`], so every refusal of a body has the same form
//! (docs/api.md, the error body).

use serde::Serialize;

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
            } else if path.is_empty() || path.ends_with('.') {
                // A key that is the empty string (`{"": 1}`), shown as JSON writes it.
                format!("{path}\"\"")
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the fuzz target of tests/fuzz.rs: an unknown key that is the empty
    /// string was refused with an empty `field`.
    #[test]
    fn an_empty_key_is_named_as_json_writes_it() {
        #[derive(Debug, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Inner {
            a: u8,
        }
        #[derive(Debug, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Outer {
            inner: Option<Inner>,
        }
        let e = parse_json::<Outer>(r#"{"": 1}"#).unwrap_err();
        assert_eq!(e.field, r#""""#, "{e}");
        let e = parse_json::<Outer>(r#"{"inner": {"": 1}}"#).unwrap_err();
        assert!(
            e.field.starts_with("inner") && e.field.ends_with(r#""""#),
            "{e}"
        );
        let e = parse_json::<Outer>(r#"{"inner": {"b": 1}}"#).unwrap_err();
        assert_eq!(e.field, "inner.b", "{e}");
    }
}

/// A field of the job that is not valid, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[error("{field}: {message}")]
pub struct JobError {
    /// The field's path in the spec (e.g. `analysis.t_window`).
    pub field: String,
    /// Why it is refused.
    pub message: String,
}

/// `Err` of a [`JobError`] for `field`.
pub(super) fn err<T>(field: impl Into<String>, message: impl Into<String>) -> Result<T, JobError> {
    Err(JobError {
        field: field.into(),
        message: message.into(),
    })
}
