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
pub fn check_listen(listen: SocketAddr, credentials: &access::Credentials) -> anyhow::Result<()> {
    if listen.ip().is_loopback() {
        return Ok(());
    }
    let missing: Vec<&str> = [
        (
            !credentials.has_client_tokens(),
            "--client-token (DRILLID_CLIENT_TOKEN) or --client-tokens FILE",
        ),
        (
            credentials.worker_token.is_none(),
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

/// Where `serve`'s tokens come from: the two single tokens of the command line or the
/// environment, and the two files, which SIGHUP re-reads.
pub fn token_sources(args: &ServeArgs) -> access::TokenSources {
    access::TokenSources {
        client_token: token(&args.client_token),
        client_tokens: args.client_tokens.clone(),
        worker_token: token(&args.worker_token),
        worker_token_file: args.worker_token_file.clone(),
    }
}

/// The settings of `serve` with the tokens it starts with; `tls_names` are the DNS
/// names of its certificate, if it serves HTTPS.
pub fn settings(
    args: &ServeArgs,
    credentials: access::Credentials,
    tls_names: Option<&[String]>,
) -> anyhow::Result<Settings> {
    if !credentials.client_tokens.is_empty() {
        let names: Vec<&str> = credentials
            .client_tokens
            .iter()
            .map(|c| c.user.as_str())
            .collect();
        tracing::info!(users = %names.join(" "), "client users of --client-tokens");
    }
    let mut names = args.allowed_hosts.clone();
    names.extend(tls_names.unwrap_or_default().iter().cloned());
    let allowed_hosts =
        crate::http::hosts::AllowedHosts::new(args.listen, &names).map_err(anyhow::Error::msg)?;
    let crate::access::Credentials {
        client_token,
        client_tokens,
        worker_token,
    } = credentials;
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
        allowed_hosts,
        hsts_max_age: tls_names.map(|_| std::time::Duration::from_secs(args.hsts_max_age_seconds)),
        auth_failures: crate::http::failure_limit::FailureBudget::new(
            args.auth_failure_burst,
            args.auth_failures_per_minute,
        ),
        cross_site_checks: true,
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

/// On each SIGHUP, read the token files again (docs/api.md, "Tokens"): the new set
/// replaces the old one whole for the requests that follow; a file that does not load
/// keeps the old set, and the log names the file and the line.
async fn reload_on_hangup(state: AppState, sources: access::TokenSources) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let Ok(mut hangup) = signal(SignalKind::hangup()) else {
            tracing::warn!("SIGHUP cannot be caught here: the token files are read at start only");
            return;
        };
        while hangup.recv().await.is_some() {
            if !sources.has_files() {
                tracing::info!(
                    "SIGHUP: no --client-tokens or --worker-token-file to read again; the \
                     tokens stay as they are"
                );
                continue;
            }
            match sources.load() {
                Ok(credentials) => {
                    let users: Vec<&str> = credentials.client_users().map(|(u, _)| u).collect();
                    tracing::info!(users = %users.join(" "), "SIGHUP: the token files were read again");
                    state.replace_credentials(credentials);
                }
                Err(e) => tracing::error!(
                    error = %format!("{e:#}"),
                    "SIGHUP: the token files were not reloaded; the previous tokens stay in force"
                ),
            }
        }
    }
    #[cfg(not(unix))]
    let _ = (state, sources);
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

/// Run `coordinator serve`: load the tokens and the TLS files and check the address
/// before anything is opened (a bad flag or file stops the start with nothing done),
/// then open and migrate the database, serve until SIGTERM or ctrl-c ([`shutdown_signal`],
/// the requests in flight finished), and close the database. SIGHUP reads the token files
/// again meanwhile (docs/api.md, "Tokens").
pub async fn run(args: ServeArgs) -> anyhow::Result<()> {
    init_logging(args.log_format, None);
    let credentials = token_sources(&args).load()?;
    check_listen(args.listen, &credentials)?;
    check_transport(args.listen, args.tls_cert.is_some(), args.allow_plaintext)?;
    // Read before the database is opened: a bad file stops the start with nothing done.
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(crate::tls::server_config(cert, key)?),
        // clap: each of the two flags requires the other.
        _ => None,
    };
    let settings = settings(
        &args,
        credentials,
        tls.as_ref().map(|t| t.dns_names.as_slice()),
    )?;
    let addr = args.listen;
    match (
        settings.credentials().has_client_tokens(),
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
    tokio::spawn(reload_on_hangup(state.clone(), token_sources(&args)));
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {addr}"))?;
    let bound = listener.local_addr()?;
    let app = app(state);
    match tls {
        Some(tls) => {
            tracing::info!(db = %args.db.display(), lease_seconds = args.lease_seconds, "listening on https://{bound}");
            crate::tls::serve(listener, tls.config, app, shutdown_signal()).await?;
        }
        None => {
            if !bound.ip().is_loopback() {
                tracing::warn!(
                    "serving plain HTTP on {bound} (--allow-plaintext): the tokens and the jobs \
                     cross the network in clear text unless a proxy in front terminates TLS"
                );
            }
            tracing::info!(db = %args.db.display(), lease_seconds = args.lease_seconds, "listening on http://{bound}");
            // The peer's address reaches the handlers (the limit on failed
            // authentications is per address).
            axum::serve(
                listener,
                app.into_make_service_with_connect_info::<SocketAddr>(),
            )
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
