//! The drillid coordinator: an HTTP service over SQLite that turns a job
//! spec into realization batches, leases them to pull workers, stores their outputs,
//! follows the prefix convergence rule per δ, and runs the analysis of `shared` once
//! every δ has converged.
//!
//! The data of a job travels one way: spec ([`http::jobs`]) → batches
//! ([`scheduler`], [`store::work`]) → realizations (uploads, [`http::work`]) → analysis
//! ([`analysis`]) → result ([`store::jobs`]).
//!
//! - [`app`] builds the router from an [`AppState`], with no socket (testable);
//! - [`serve`] is `coordinator serve`, [`local`] is `coordinator local`;
//! - [`protocol`] is the worker protocol's JSON, shared with the worker.

pub mod analysis;
pub mod config;
pub mod figures;
pub mod http;
pub mod local;
pub mod metrics;
pub use shared::protocol;
pub mod scheduler;
pub mod serve;
pub mod store;

use std::sync::Arc;
use std::time::Duration;

pub use http::app;

use metrics::Metrics;
use scheduler::Scheduler;
use store::{JobState, Store};

/// What the service is run with. Its `Debug` form hides the tokens.
#[derive(Clone)]
pub struct Settings {
    /// How long a claimed batch stays leased without a heartbeat.
    pub lease: Duration,
    /// Batches enqueued per δ beyond what the convergence rule needs now.
    pub lookahead_batches: usize,
    /// Bearer token of the client API (`/v1/jobs…`, `/v1/workers`); None: open.
    pub client_token: Option<String>,
    /// Bearer token of the worker protocol (`/v1/work…`); None: open.
    pub worker_token: Option<String>,
    /// Largest accepted request body (413 above).
    pub max_body_bytes: usize,
    /// Longest time to answer one request, body upload included (408 after).
    pub request_timeout: Duration,
    /// Pause before each analysis (a test hook; zero in production).
    pub analysis_delay: Duration,
}

impl std::fmt::Debug for Settings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let hidden = |t: &Option<String>| t.as_ref().map(|_| "<hidden>");
        f.debug_struct("Settings")
            .field("lease", &self.lease)
            .field("lookahead_batches", &self.lookahead_batches)
            .field("client_token", &hidden(&self.client_token))
            .field("worker_token", &hidden(&self.worker_token))
            .field("max_body_bytes", &self.max_body_bytes)
            .field("request_timeout", &self.request_timeout)
            .field("analysis_delay", &self.analysis_delay)
            .finish()
    }
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            lease: Duration::from_secs(60),
            lookahead_batches: 0,
            client_token: None,
            worker_token: None,
            max_body_bytes: 256 << 20,
            request_timeout: Duration::from_secs(120),
            analysis_delay: Duration::ZERO,
        }
    }
}

/// The shared state of the service's handlers and background tasks.
#[derive(Clone)]
pub struct AppState(Arc<Inner>);

pub struct Inner {
    pub scheduler: Scheduler,
    pub metrics: Metrics,
    pub settings: Settings,
}

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// Build the state over an open store and start the background tasks: the analysis
    /// queue (jobs left `analyzing` by a previous run are analysed again) and the lease
    /// upkeep. Needs a tokio runtime.
    pub async fn start(store: Store, settings: Settings) -> Result<AppState, store::StoreError> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let state = AppState(Arc::new(Inner {
            scheduler: Scheduler::new(
                store.clone(),
                tx,
                settings.lease,
                settings.lookahead_batches,
            ),
            metrics: Metrics::default(),
            settings,
        }));
        tokio::spawn(analysis::run_queue(state.clone(), rx));
        for job_id in store.jobs_in_state(JobState::Analyzing).await? {
            tracing::info!(
                job = job_id,
                "resuming the analysis of a job left analyzing"
            );
            state.scheduler.start_analysis(job_id);
        }
        tokio::spawn(upkeep(state.clone()));
        Ok(state)
    }

    pub fn store(&self) -> &Store {
        self.scheduler.store()
    }
}

/// Every second: checkpoint the WAL (off the writer, which never checkpoints), and put
/// expired leases back in the queue (claims do it too) so that `/metrics` and the status
/// pages do not show dead leases as held.
async fn upkeep(state: AppState) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if let Err(e) = state.store().checkpoint().await {
            tracing::warn!(error = %e, "WAL checkpoint failed");
        }
        match state.store().expire_leases(store::now_ms()).await {
            Ok(0) => {}
            Ok(n) => {
                tracing::info!(
                    expired = n,
                    "leases expired; their batches are offered again"
                );
                Metrics::add(&state.metrics.lease_expiries, n);
            }
            Err(e) => tracing::warn!(error = %e, "lease upkeep failed"),
        }
    }
}
