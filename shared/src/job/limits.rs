//! Upper bounds that keep one job within what a coordinator can hold and its workers
//! can run. Each refusal names the field at fault.
//!
//! They are the job's and not the method's: the method works at any size, a service
//! must refuse what it cannot hold (docs/api.md lists each limit with its field).

/// Candidates δ in one grid (`deltas`).
pub const MAX_DELTAS: usize = 200;
/// Realizations per δ (`sampling.max_realizations`).
pub const MAX_REALIZATIONS: usize = 100_000;
/// Realizations of the whole job: the δ count × `sampling.max_realizations`
/// (each stored realization holds a spectrum and a decimated ω_bit).
pub const MAX_JOB_REALIZATIONS: usize = 1_000_000;
/// Window samples (`analysis.n_t`).
pub const MAX_N_T: usize = 1_000_000;
/// Frequencies of the spectrum grid (`analysis.n_freq`).
pub const MAX_N_FREQ: usize = 4_096;
/// Samples of a measured series (`experiment.series.omega_bit`).
pub const MAX_SERIES: usize = 10_000_000;
/// Products of a record's resampler: its taps (about 2 × the kernel's half-width × the
/// record's rate) × the window's samples, about 80 ns each (3·10⁸: half a minute).
pub const MAX_RESAMPLE_TAPS: f64 = 3e8;
/// Bytes of `name`.
pub const MAX_NAME: usize = 200;
/// Experiments of one job (the entries of `experiment`, each synthetic one counted
/// `count` times).
pub const MAX_EXPERIMENTS: usize = 1_000;
/// Finite elements of the mesh, (l_dp + l_dc) / element_length (the default is 160):
/// the modal basis is a dense eigenproblem of this size per family.
pub const MAX_ELEMENTS: usize = 2_000;
/// Time steps of one realization, t_end / dt (the default is 5 000 000).
pub const MAX_STEPS: f64 = 1e8;
/// Priorities of a job in the coordinator's fair share (`priority`; docs/api.md).
pub const PRIORITIES: std::ops::RangeInclusive<i64> = 1..=100;
