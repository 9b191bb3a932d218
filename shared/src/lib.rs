//! `shared`: the numerical core of drillid.
//!
//! Everything that decides a number lives here, so that the command-line tools, the
//! coordinator service and its workers compute exactly the same thing:
//!
//! - [`math`]: the transcendental functions of every stored number and the quantiles
//!   of the SG+ germs, in pure Rust, so that they give the same bits on every node
//!   (docs/method.md §1, "The same bits on every node");
//! - [`random`]: per-realization random streams, the SG+ generator and the random matrix
//!   G_b of the bit–rock law (docs/method.md §1, docs/model.md §8);
//! - [`model`]: the drill-string model, from named parameters to one simulated
//!   realization (docs/model.md);
//! - [`stats`]: the statistical kit of the method: spectra, Monte Carlo convergence,
//!   PCA, kernel densities, the likelihood L(δ), δ_opt and its calibration
//!   (docs/method.md), each on plain spectra and settings;
//! - [`numerics`]: the fingerprint of this build's arithmetic, the hash of a fixed
//!   self-test that the coordinator compares with each worker's (docs/method.md §1, "The same bits on every node");
//! - [`job`]: the job spec, its defaults and validation, and the tasks a job simulates;
//! - [`protocol`]: the wire messages of the coordinator and its workers;
//! - [`identification`]: the identification procedure, end to end, built from the kit of
//!   [`stats`]: which realizations each δ needs
//!   (`plan`), the analysis of a job's outputs (`analyze`), the in-process run
//!   (`identify`) and its result;
//! - [`table`]: a result as one table, a row per grid δ, as CSV.
//!
//! Each module uses only those above it in this list, so each can be read and tested
//! without the ones below; `codec` (the f64 byte codec) is used by `protocol` and the
//! coordinator's store.

#![warn(missing_docs)]

pub mod codec;
pub mod identification;
pub mod job;
pub mod math;
pub mod model;
pub mod numerics;
pub mod protocol;
pub mod random;
pub mod secret;
pub mod stats;
pub mod table;
