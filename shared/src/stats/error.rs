//! The error type of the whole `stats` module.
//!
//! Why one type for spectrum, convergence, PCA, KDE, density, likelihood and
//! calibration: their errors are all "this input cannot be analysed" (too few samples,
//! a length or a non-finite value, a degenerate grid or spread), they propagate through
//! each other unchanged (a KDE's `ZeroVariance` is the likelihood's), and the
//! coordinator reports them as one kind of failure of a job's analysis. It lives in its
//! own module so that each of those modules depends on it and none on another's
//! internals.

/// Everything that can be wrong with the input of the identification analysis.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum AnalysisError {
    /// Fewer samples than the computation needs (a covariance or a standard deviation needs 2).
    #[error("too few samples: {n}")]
    TooFewSamples {
        /// The number of samples given.
        n: usize,
    },
    /// A vector does not have the length its context requires.
    #[error("length mismatch: expected {expected}, got {got}")]
    LengthMismatch {
        /// The length required.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A NaN or infinity, located by `what` (e.g. `spectra[3][17]`).
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Where the value is.
        what: String,
    },
    /// A frequency or δ grid that cannot be used.
    #[error("bad grid: {0}")]
    BadGrid(String),
    /// A scalar parameter out of its domain.
    #[error("invalid parameter: {0}")]
    InvalidParameter(String),
    /// A Monte Carlo convergence rule that cannot be applied.
    #[error("invalid convergence rule: {0}")]
    InvalidRule(String),
    /// The data have no spread (e.g. all spectra equal: δ = 0 simulated as if random).
    #[error("zero variance: {what}")]
    ZeroVariance {
        /// What has no spread.
        what: String,
    },
    /// nalgebra's symmetric eigen-solver did not converge within its iteration budget.
    #[error("symmetric eigen-decomposition of a {dim}x{dim} matrix did not converge")]
    EigenFailed {
        /// The matrix's dimension.
        dim: usize,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_messages_name_the_problem() {
        let e = AnalysisError::LengthMismatch {
            expected: 250,
            got: 249,
        };
        assert_eq!(e.to_string(), "length mismatch: expected 250, got 249");
        let e = AnalysisError::NonFinite {
            what: "experiment[3]".into(),
        };
        assert_eq!(e.to_string(), "non-finite value in experiment[3]");
    }
}
