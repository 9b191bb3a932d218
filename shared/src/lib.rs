//! `shared`: the numerical core of drillid.
//!
//! Everything that decides a number lives here, so that the command-line tools, the
//! coordinator service and its workers compute exactly the same thing:
//!
//! - [`model`]: the drill-string model, from named parameters to one simulated
//!   realization (docs/model.md);
//! - [`random`]: per-realization random streams and the SG+ generator of the random
//!   bit–rock law;
//! - [`identify`]: spectra, Monte Carlo convergence, PCA, kernel densities, the
//!   likelihood L(δ) and δ_opt (docs/method.md §1–§3);
//! - [`job`]: the job spec, its defaults and validation;
//! - [`protocol`]: the wire messages of the coordinator and its workers.

pub mod identify;
pub mod job;
pub mod model;
pub mod protocol;
pub mod random;
