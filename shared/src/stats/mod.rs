//! The statistical method of the seed paper (docs/method.md): spectrum of the bit
//! speed, convergence of the Monte Carlo, PCA reduction, kernel density estimation
//! and the log-likelihood of the experimental spectra, then the calibration of δ_opt.
//!
//! Why it is split this way: each step of the method is a module of its own that takes
//! plain numbers (spectra, scores, settings) and can be tested against its formula
//! alone; [`density`] composes [`pca`] and [`kde`] through their public API,
//! [`likelihood`] and [`calibration`] build on [`density`], every module reports
//! [`AnalysisError`] ([`error`]). None of them knows about jobs: `crate::job` builds on
//! them, and `crate::identification` puts both together.
//!
//! Section numbers (§N) in the comments of this module refer to `docs/method.md`; "seed
//! eq. N" is an equation of the paper (Ritto, Soize & Sampaio).

pub mod calibration;
pub mod channels;
pub mod convergence;
pub mod density;
pub mod error;
pub mod floor;
pub mod grid;
pub mod kde;
pub mod likelihood;
pub mod pca;
pub mod resample;
pub mod spectrum;
pub mod summary;
#[cfg(test)]
mod test_rng;

pub use error::AnalysisError;
