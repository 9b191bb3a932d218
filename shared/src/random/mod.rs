//! Random numbers: per-realization counter-based streams and Soize's SG+ generator
//! (docs/method.md §1). Everything random in a job is a pure function of the job's
//! seed and the realization index, never of scheduling.

pub mod sg_plus;
pub mod streams;
