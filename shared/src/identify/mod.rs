//! The statistical method of the seed paper (identification.md): spectrum of the bit
//! speed, convergence of the Monte Carlo, PCA reduction, kernel density estimation
//! and the log-likelihood of the one experimental spectrum.

pub mod calibration;
pub mod convergence;
pub mod density;
pub mod kde;
pub mod likelihood;
pub mod pca;
pub mod procedure;
pub mod spectrum;

pub use procedure::{IdentificationResult, Task, identify};
