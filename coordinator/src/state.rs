//! The state of the running service: the [`Service`] and the [`Settings`] it runs with,
//! shared by the HTTP handlers and the background tasks (the analysis queue and the
//! once-a-second upkeep); the tokens in force, which a reload replaces; the failed
//! authentications of each address.

use std::sync::{Arc, RwLock};
use std::time::Duration;

use crate::access::Credentials;
use crate::analysis;
use crate::config::Settings;
use crate::http::failure_limit::FailureLimit;
use crate::service::Service;
use crate::store::{Store, StoreError};

/// What the handlers and background tasks share.
#[derive(Clone)]
pub struct AppState(Arc<Running>);

/// What an [`AppState`] holds (it derefs to this).
pub struct Running {
    /// The service: every operation of the API and the background work.
    pub service: Service,
    /// The settings it started with (the tokens in force: [`AppState::credentials`]).
    pub settings: Settings,
    /// The tokens in force: the settings' at start, then each reload's.
    credentials: RwLock<Arc<Credentials>>,
    /// Failed authentications by address.
    pub auth_failures: FailureLimit,
}

impl std::ops::Deref for AppState {
    type Target = Running;
    fn deref(&self) -> &Running {
        &self.0
    }
}

impl AppState {
    /// Build the state over an open store and start the background tasks: the analysis
    /// queue (jobs left `analyzing` by a previous run are analysed again) and the lease
    /// upkeep. Needs a tokio runtime.
    pub async fn start(store: Store, settings: Settings) -> Result<AppState, StoreError> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let service = Service::new(store, &settings, tx);
        tokio::spawn(analysis::run_queue(
            service.clone(),
            rx,
            settings.analysis_delay,
        ));
        service.resume().await?;
        tokio::spawn(upkeep(service.clone()));
        Ok(AppState(Arc::new(Running {
            service,
            credentials: RwLock::new(Arc::new(settings.credentials())),
            auth_failures: FailureLimit::new(settings.auth_failures),
            settings,
        })))
    }

    /// The tokens in force now.
    pub fn credentials(&self) -> Arc<Credentials> {
        self.credentials
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Put a new set of tokens in force: requests checked from now on see it whole.
    pub fn replace_credentials(&self, credentials: Credentials) {
        *self.credentials.write().unwrap_or_else(|p| p.into_inner()) = Arc::new(credentials);
    }

    /// The store under the service (tests read it).
    pub fn store(&self) -> &Store {
        self.service.store()
    }
}

/// [`Service::upkeep`] every second.
async fn upkeep(service: Service) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        service.upkeep().await;
    }
}
