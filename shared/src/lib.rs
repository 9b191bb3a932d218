//! `shared`: the numerical core of drillid.
//!
//! Everything that decides a number lives here, so that the command-line tools, the
//! coordinator service and its workers compute exactly the same thing:
//!
//! - [`random`]: per-realization random streams, the SG+ generator and the random matrix
//!   G_b of the bit–rock law (docs/method.md §1, docs/model.md §8);
//! - [`model`]: the drill-string model, from named parameters to one simulated
//!   realization (docs/model.md);
//! - [`identify`]: the pieces of the statistical method: spectra, Monte Carlo
//!   convergence, PCA, kernel densities, the likelihood L(δ), δ_opt and its
//!   calibration (docs/method.md);
//! - [`job`]: the job spec, its defaults and validation, and the tasks a job simulates;
//! - [`protocol`]: the wire messages of the coordinator and its workers;
//! - [`identification`]: one whole identification: which realizations each δ needs
//!   (`plan`), the analysis of a job's outputs (`analyze`), the in-process run
//!   (`identify`) and its result.
//!
//! Each module uses only those above it in this list, so each can be read and tested
//! without the ones below; `codec` (the f64 byte codec) is used by `protocol` and the
//! coordinator's store.

pub mod codec;
pub mod identification;
pub mod identify;
pub mod job;
pub mod model;
pub mod protocol;
pub mod random;
