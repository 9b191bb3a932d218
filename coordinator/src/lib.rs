//! The drillid coordinator: an HTTP service over SQLite that turns a job
//! spec into realization batches, leases them to pull workers, stores their outputs,
//! follows the prefix convergence rule per δ, and runs the analysis of `shared` once
//! every δ has converged.
//!
//! The data of a job travels one way: spec ([`http::jobs`]) → batches
//! ([`scheduler`], [`store::work`]) → realizations (uploads, [`http::work`]) → analysis
//! ([`analysis`]) → result ([`store::jobs`]).
//!
//! The modules are layered, each using only those below it: [`http`] (requests and
//! answers) → [`state`] → [`service`] (every operation; [`analysis`] beside it) →
//! [`scheduler`] (policy), [`metrics`] → [`store`] (SQL) → `shared`.
//!
//! - [`app`] builds the router from an [`AppState`], with no socket (testable);
//! - [`serve`] is `coordinator serve`, [`local`] is `coordinator local`;
//! - [`protocol`] is the worker protocol's JSON, shared with the worker.

pub mod access;
pub mod analysis;
pub mod backup;
pub mod config;
pub mod cpu;
pub mod figures;
pub mod http;
pub mod local;
pub mod metrics;
pub use shared::protocol;
pub mod scheduler;
pub mod serve;
pub mod service;
pub mod state;
pub mod store;
pub mod tls;

pub use config::Settings;

/// This coordinator's build: version, commit and the numerical crates.
pub fn build() -> String {
    shared::identification::build_string("coordinator", env!("CARGO_PKG_VERSION"))
}
pub use http::app;
pub use state::AppState;
