//! `coordinator serve`: open the database, start the service, serve until SIGTERM or
//! ctrl-c, then finish the requests in flight and close the database.

use std::net::SocketAddr;

use anyhow::Context;

use crate::access;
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
            !settings.has_client_tokens(),
            "--client-token (DRILLID_CLIENT_TOKEN) or --client-tokens FILE",
        ),
        (
            settings.worker_token.is_none(),
            "--worker-token (DRILLID_WORKER_TOKEN) or --worker-token-file FILE",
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
    // The worker token from a file keeps it out of every environment and command line
    // (docs/api.md, "Tokens"); one way only, so that no forgotten variable wins.
    let (worker_token, worker_flag) = match (&args.worker_token_file, token(&args.worker_token)) {
        (Some(path), Some(_)) => anyhow::bail!(
            "--worker-token-file {} and --worker-token (DRILLID_WORKER_TOKEN) are both given: give \
             the worker token one way",
            path.display()
        ),
        (Some(path), None) => (
            Some(access::read_token_file(path, "--worker-token-file")?),
            "--worker-token-file",
        ),
        (None, t) => (t, "--worker-token"),
    };
    if client_token.is_some() && client_token == worker_token {
        anyhow::bail!(
            "--client-token and {worker_flag} are the same: give workers and clients different \
             tokens (a worker's machine must not be able to submit or cancel jobs)"
        );
    }
    let client_tokens = match &args.client_tokens {
        Some(path) => access::read_client_tokens(
            path,
            access::Reserved {
                default_token: client_token.as_deref(),
                worker_token: worker_token.as_deref(),
            },
        )?,
        None => Vec::new(),
    };
    if !client_tokens.is_empty() {
        let names: Vec<&str> = client_tokens.iter().map(|c| c.user.as_str()).collect();
        tracing::info!(users = %names.join(" "), "client users of --client-tokens");
    }
    Ok(Settings {
        lease: seconds(args.lease_seconds, "--lease-seconds")?,
        lookahead_batches: args.lookahead_batches,
        client_token,
        client_tokens,
        worker_token,
        max_body_bytes: args.max_body_mib.max(1) << 20,
        request_timeout: seconds(args.request_timeout_seconds, "--request-timeout-seconds")?,
        analysis_delay: std::time::Duration::from_millis(args.analysis_delay_ms),
        worker_death_timeout: seconds(
            args.worker_death_timeout_seconds,
            "--worker-death-timeout-seconds",
        )?,
        max_analysis_memory: args
            .max_analysis_memory_mib
            .map(|mib| mib.saturating_mul(1 << 20)),
        max_share_per_owner: args.max_share_per_owner,
        accept_numerics: args.accept_numerics.clone(),
        retention: args
            .retain_days
            .map(|d| std::time::Duration::from_secs_f64(d * 86_400.0)),
        keep_results: args.keep_results,
    })
}

/// A non-loopback address carries the tokens and every job across the network: in plain
/// HTTP it is refused, unless `--allow-plaintext` says that a proxy in front of the
/// coordinator terminates TLS (docs/api.md, "Transport"). Loopback needs neither.
pub fn check_transport(listen: SocketAddr, tls: bool, allow_plaintext: bool) -> anyhow::Result<()> {
    if listen.ip().is_loopback() || tls || allow_plaintext {
        return Ok(());
    }
    anyhow::bail!(
        "refusing to serve plain HTTP on {listen}, which is not a loopback address: the tokens and \
         the jobs would cross the network in clear text; give --tls-cert PEM and --tls-key PEM, or \
         --allow-plaintext if a proxy in front of the coordinator terminates TLS"
    )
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
    check_transport(args.listen, args.tls_cert.is_some(), args.allow_plaintext)?;
    // Read before the database is opened: a bad file stops the start with nothing done.
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(crate::tls::server_config(cert, key)?),
        // clap: each of the two flags requires the other.
        _ => None,
    };
    let addr = args.listen;
    match (
        settings.has_client_tokens(),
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
    if let Some(bytes) = args.max_database_size {
        let limit = store
            .limit_size(Some(bytes))
            .await
            .context("setting --max-database-size")?;
        tracing::info!(
            max_database_bytes = limit,
            "the database grows to at most this size"
        );
    }
    let state = AppState::start(store.clone(), settings).await?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {addr}"))?;
    let bound = listener.local_addr()?;
    let app = app(state);
    match tls {
        Some(config) => {
            tracing::info!(db = %args.db.display(), lease_seconds = args.lease_seconds, "listening on https://{bound}");
            crate::tls::serve(listener, config, app, shutdown_signal()).await?;
        }
        None => {
            if !bound.ip().is_loopback() {
                tracing::warn!(
                    "serving plain HTTP on {bound} (--allow-plaintext): the tokens and the jobs \
                     cross the network in clear text unless a proxy in front terminates TLS"
                );
            }
            tracing::info!(db = %args.db.display(), lease_seconds = args.lease_seconds, "listening on http://{bound}");
            axum::serve(listener, app)
                .with_graceful_shutdown(shutdown_signal())
                .await?;
        }
    }
    tracing::info!("shutting down");
    store.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_http_off_loopback_needs_allow_plaintext() {
        let public: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        let e = check_transport(public, false, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("refusing to serve plain HTTP on 0.0.0.0:8080")
                && e.contains("--tls-cert PEM and --tls-key PEM")
                && e.contains("--allow-plaintext"),
            "{e}"
        );
        check_transport(public, true, false).unwrap();
        check_transport(public, false, true).unwrap();
        for loopback in ["127.0.0.1:8080", "[::1]:8080", "127.3.4.5:0"] {
            check_transport(loopback.parse().unwrap(), false, false).unwrap();
        }
        let v6: SocketAddr = "[::]:8080".parse().unwrap();
        assert!(check_transport(v6, false, false).is_err());
    }
}
