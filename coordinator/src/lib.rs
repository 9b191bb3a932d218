//! The drillid coordinator: an HTTP service over SQLite that turns a job
//! spec into realization batches, leases them to pull workers, stores their outputs,
//! follows the prefix convergence rule per δ, and runs the analysis of `shared` once
//! every δ has converged.
//!
//! The data of a job travels one way: spec ([`http::client_api`]) → batches
//! ([`lifecycle::Planner`], [`store::jobs`]) → realizations (uploads, [`http::worker_protocol`],
//! [`service::upload`], [`store::uploads`]) → analysis ([`analysis`]) → result
//! ([`store::results`]).
//!
//! The modules are layered, each using only those below it: [`http`] (requests and
//! answers; every refusal of the service mapped once, in `http/error.rs`) → [`state`] →
//! [`service`] (every operation; [`analysis`] beside it) → [`scheduler`] (admission,
//! output checks, the prepared-job cache), [`metrics`] → [`store`] (SQL: reads the
//! inputs of a decision, applies it) → [`lifecycle`] (what happens to a job, its δ and
//! batches: pure decisions) → `shared`.
//!
//! - [`app`] builds the router from an [`AppState`], with no socket (testable);
//! - [`serve`] is `coordinator serve`, [`local`] is `coordinator local`, [`client`] the
//!   client commands (`submit`, `wait`, …) against a running coordinator;
//! - [`protocol`] is the worker protocol's JSON, shared with the worker.

#![warn(missing_docs)]

pub mod access;
pub mod analysis;
pub mod backup;
pub mod build_info;
pub mod client;
pub mod config;
pub mod cpu;
pub mod figures;
pub mod http;
pub mod lifecycle;
pub mod local;
pub mod metrics;
pub mod npz;
pub use shared::protocol;
pub mod reanalyze;
pub mod scheduler;
pub mod serve;
pub mod service;
pub mod state;
pub mod store;
pub mod tls;

pub use build_info::build;
pub use config::Settings;

pub use http::app;
pub use state::AppState;
