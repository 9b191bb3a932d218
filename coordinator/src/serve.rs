//! `coordinator serve`: open the database, start the service, serve until SIGTERM or
//! ctrl-c, then finish the requests in flight and close the database.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

use anyhow::Context;

use crate::config::{ServeArgs, init_logging, seconds, token};
use crate::store::Store;
use crate::{AppState, Settings, app};

/// With a token missing, the service listens on loopback only (api.md).
pub fn effective_addr(listen: SocketAddr, client_token: bool, worker_token: bool) -> SocketAddr {
    if listen.ip().is_loopback() || (client_token && worker_token) {
        return listen;
    }
    let loopback = match listen.ip() {
        IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::LOCALHOST),
    };
    SocketAddr::new(loopback, listen.port())
}

pub fn settings(args: &ServeArgs) -> anyhow::Result<Settings> {
    Ok(Settings {
        lease: seconds(args.lease_seconds, "--lease-seconds")?,
        lookahead_batches: args.lookahead_batches,
        client_token: token(&args.client_token),
        worker_token: token(&args.worker_token),
        max_body_bytes: args.max_body_mib.max(1) << 20,
        analysis_delay: std::time::Duration::from_millis(args.analysis_delay_ms),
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
    let addr = effective_addr(
        args.listen,
        settings.client_token.is_some(),
        settings.worker_token.is_some(),
    );
    if addr != args.listen {
        tracing::warn!(
            requested = %args.listen,
            "no --client-token and --worker-token (DRILLID_CLIENT_TOKEN, DRILLID_WORKER_TOKEN) set: \
             binding to loopback only ({addr})"
        );
    } else if settings.client_token.is_none() || settings.worker_token.is_none() {
        tracing::info!(
            "not every token is set: the unprotected endpoints are open to local users of this machine"
        );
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
