//! The statistical method of the seed paper (docs/method.md): spectrum of the bit
//! speed, convergence of the Monte Carlo, PCA reduction, kernel density estimation
//! and the log-likelihood of the one experimental spectrum.
//!
//! Section numbers (§N) in the comments of this module refer to `docs/method.md`; "seed
//! eq. N" is an equation of the paper (Ritto, Soize & Sampaio).

pub mod calibration;
pub mod convergence;
pub mod density;
pub mod kde;
pub mod likelihood;
pub mod pca;
pub mod procedure;
pub mod spectrum;

pub use procedure::{IdentificationResult, Task, identify};
