//! Random numbers: per-realization counter-based streams, Soize's SG+ generator and
//! the random matrix G_b of the bit–rock law it produces (docs/method.md §1, docs/model.md
//! §8). Everything random in a job is a pure function of the job's seed and the
//! realization index, never of scheduling: that is what lets any worker run any
//! realization and still give the same bytes.
//!
//! `random` imports nothing of the rest of the crate, so the model, the identification
//! and the job can all draw from it.

pub mod g_matrix;
pub mod sg_plus;
pub mod streams;

pub use g_matrix::GMatrix;
pub use sg_plus::realization_matrix;
