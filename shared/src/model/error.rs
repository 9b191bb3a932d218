//! Why a model cannot be built, and why a realization has no history.

use super::newmark::StepError;
use super::params::ParamError;
use super::{modes, prestress};

/// Why [`Model::new`](super::Model::new) cannot build a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A parameter is refused by [`ModelParams::validate`](super::params::ModelParams::validate).
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The static prestress cannot be solved (§3.4).
    #[error(transparent)]
    Prestress(#[from] prestress::PrestressError),
    /// A family's modal basis cannot be built (§3.5), e.g. the string buckles (D1).
    #[error(transparent)]
    Modes(#[from] modes::ModesError),
}

/// Why one realization has no history: the errors of [`Model::simulate`](super::Model::simulate) and its
/// variants.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimulationError {
    /// The window does not fit the model's simulated time or step
    /// ([`Window::steps`](super::window::Window::steps)), or its samples cannot be analysed; the message says
    /// which.
    #[error("window: {0}")]
    Window(String),
    /// A time step failed even after halving (D13).
    #[error(transparent)]
    Step(#[from] StepError),
    /// The solve failed at the model's step and at every finer step tried, the last `dt`.
    #[error("{reason}")]
    Unfinished {
        /// The last step's error, with the step and the number of re-runs.
        reason: String,
        /// The finest step tried, s.
        dt: f64,
    },
}
