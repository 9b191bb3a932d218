//! `coordinator serve`: open the database, start the service, serve until SIGTERM or
//! ctrl-c, then finish the requests in flight and close the database.

use std::net::SocketAddr;

use anyhow::Context;

use crate::config::{ServeArgs, Settings, init_logging, seconds, token};
use crate::http::app;
use crate::state::AppState;
use crate::store::Store;

/// Without both tokens the service is open to anyone who reaches it, so it listens on
/// loopback only: a non-loopback address is refused, with the missing tokens named.
pub fn check_listen(listen: SocketAddr, settings: &Settings) -> anyhow::Result<()> {
    if listen.ip().is_loopback() {
        return Ok(());
    }
    let missing: Vec<&str> = [
        (
            settings.client_token.is_none(),
            "--client-token (DRILLID_CLIENT_TOKEN)",
        ),
        (
            settings.worker_token.is_none(),
            "--worker-token (DRILLID_WORKER_TOKEN)",
        ),
    ]
    .into_iter()
    .filter_map(|(m, name)| m.then_some(name))
    .collect();
    if !missing.is_empty() {
        anyhow::bail!(
            "refusing to listen on {listen}, which is not a loopback address, without {}: set both \
             tokens, or listen on 127.0.0.1 / [::1]",
            missing.join(" and ")
        );
    }
    Ok(())
}

pub fn settings(args: &ServeArgs) -> anyhow::Result<Settings> {
    let client_token = token(&args.client_token);
    let worker_token = token(&args.worker_token);
    if client_token.is_some() && client_token == worker_token {
        anyhow::bail!(
            "--client-token and --worker-token are the same: give workers and clients different \
             tokens (a worker's machine must not be able to submit or cancel jobs)"
        );
    }
    Ok(Settings {
        lease: seconds(args.lease_seconds, "--lease-seconds")?,
        lookahead_batches: args.lookahead_batches,
        client_token,
        worker_token,
        max_body_bytes: args.max_body_mib.max(1) << 20,
        request_timeout: seconds(args.request_timeout_seconds, "--request-timeout-seconds")?,
        analysis_delay: std::time::Duration::from_millis(args.analysis_delay_ms),
        worker_death_timeout: seconds(
            args.worker_death_timeout_seconds,
            "--worker-death-timeout-seconds",
        )?,
    })
}

/// Resolves on SIGTERM or ctrl-c.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    init_logging(args.log_format, None);
    let settings = settings(&args)?;
    check_listen(args.listen, &settings)?;
    let addr = args.listen;
    match (
        settings.client_token.is_some(),
        settings.worker_token.is_some(),
    ) {
        (true, true) => {}
        (false, false) => tracing::warn!(
            "no --client-token and --worker-token (DRILLID_CLIENT_TOKEN, DRILLID_WORKER_TOKEN) set: \
             listening on loopback only, every endpoint open to the users of this machine"
        ),
        _ => tracing::warn!(
            "only one of --client-token and --worker-token is set: listening on loopback only, the \
             other kind of endpoint open to the users of this machine"
        ),
    }
    let store = Store::open(&args.db)
        .await
        .with_context(|| format!("opening the database {}", args.db.display()))?;
    let state = AppState::start(store.clone(), settings).await?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {addr}"))?;
    let bound = listener.local_addr()?;
    tracing::info!(db = %args.db.display(), lease_seconds = args.lease_seconds, "listening on http://{bound}");
    axum::serve(listener, app(state))
        .with_graceful_shutdown(shutdown_signal())
        .await?;
    tracing::info!("shutting down");
    store.close().await;
    Ok(())
}
