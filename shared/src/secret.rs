//! [`Secret`]: a token from the command line or the environment (the coordinator's
//! `--client-token` and `--worker-token`, the worker's `--token`) that never prints: its
//! `Debug` form is `Secret(<hidden>)` and it has no `Display`, so no print of the
//! arguments of either binary, and no log line, can show it. One type for both binaries,
//! here so that neither links the other.

/// A token from the command line or the environment. Its `Debug` form hides it, so that
/// no print of the arguments (the worker's `RunArgs`, the coordinator's `ServeArgs`)
/// shows it; there is no `Display`: read the token itself from the field.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(pub String);

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(<hidden>)")
    }
}

impl std::str::FromStr for Secret {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Secret, Self::Err> {
        Ok(Secret(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::Secret;

    #[test]
    fn debug_hides_the_token() {
        let s: Secret = "t-3c9d-secret".parse().unwrap();
        let shown = format!("{s:?} {:?}", Some(s.clone()));
        assert_eq!(shown, "Secret(<hidden>) Some(Secret(<hidden>))");
        assert_eq!(s.0, "t-3c9d-secret");
    }
}
