//! The drill-string model: from named parameters to the reduced equations of motion
//! and one simulated realization.
//!
//! The path through this module: [`params`] → [`geometry`] (mesh) → [`element`],
//! [`fluid`] and [`assembly`] (family matrices) → [`prestress`] (u_S, hook load) → [`modes`]
//! (reduced basis) → [`Model`] (reduced operators) → [`newmark`] (time integration,
//! with the bit law of [`bit_rock`]) → [`realization`] (observation of one (δ, i)).
//!
//! Why a built [`Model`]: everything that does not depend on the realization (mesh,
//! prestress, modal bases, reduced operators, the seed preset's force data) is computed
//! once by [`Model::new`] and shared by every realization of a job and every thread of
//! a worker; a realization adds only its G_b, drawn by [`crate::random`]. The model
//! imports nothing of the identification or of the job.
//!
//! Section numbers (§N) and decisions (D1–D15) in the comments of this module refer to
//! `docs/model.md`, which states every equation the code implements and the reason for
//! each choice the paper leaves open; "eq. N" is an equation of the paper (Ritto, Soize
//! & Sampaio).

pub mod assembly;
pub mod bit_rock;
pub mod element;
pub mod error;
pub mod fluid;
pub mod forces;
pub mod geometry;
pub mod lateral;
pub mod modes;
pub mod newmark;
pub mod params;
pub mod prestress;
pub mod realization;
pub mod reduced;
#[cfg(test)]
pub(crate) mod testing;
pub mod window;

pub use error::{ModelError, SimulationError};
pub use reduced::{LateralBases, ModeReport, Model};
