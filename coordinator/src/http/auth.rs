//! Bearer tokens by kind (docs/api.md, "Tokens"): 401 without a valid token, 403 for a
//! token of the other kind, and 429 for an address that failed too often.
//!
//! The tokens in force come from [`AppState::credentials`], which a reload replaces
//! whole. Every comparison takes a time that depends on the configured tokens only.
//!
//! Failed authentications are budgeted per peer address
//! ([`FailureLimit`](super::failure_limit::FailureLimit)): an address
//! over its budget is answered 429 with `Retry-After` *before* its token is looked at, so
//! that guessing goes no faster than the budget whatever the answers; a good token from
//! another address is not affected. An IPv6 peer counts by its /64, the block one host
//! is usually given. Behind a proxy every client has the proxy's address: the budget is
//! then shared.

use std::net::SocketAddr;
use std::time::Instant;

use axum::extract::{ConnectInfo, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::error::ApiError;
use crate::access::{self, Credentials};
use crate::state::AppState;

/// Which kind of caller a route is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Kind {
    Client,
    Worker,
}

/// Comparison of a presented token with a configured one whose time depends on the
/// configured token's length only (`subtle`'s constant-time equality): the presented
/// bytes are cut or zero-padded to that length, and their own length is compared apart.
fn token_choice(presented: &[u8], expected: &[u8]) -> subtle::Choice {
    use subtle::ConstantTimeEq;
    let fitted: Vec<u8> = (0..expected.len())
        .map(|k| presented.get(k).copied().unwrap_or(0))
        .collect();
    let same_length = (presented.len() as u64).ct_eq(&(expected.len() as u64));
    fitted.as_slice().ct_eq(expected) & same_length
}

#[cfg(test)]
fn token_matches(presented: &[u8], expected: &[u8]) -> bool {
    token_choice(presented, expected).into()
}

/// Which configured client user a presented token is, if any. Every client token is
/// compared, with no early exit once one matched, and the match is picked without a
/// branch (`subtle`'s conditional assignment), so the time tells neither which user
/// matched nor whether any did.
fn client_user(presented: &[u8], credentials: &Credentials) -> Option<access::User> {
    use subtle::ConditionallySelectable;
    let mut found = subtle::Choice::from(0);
    let mut index = 0u64;
    for (k, (_, token)) in credentials.client_users().enumerate() {
        let hit = token_choice(presented, token.as_bytes());
        index.conditional_assign(&(k as u64), hit);
        found |= hit;
    }
    bool::from(found).then(|| {
        let (name, _) = credentials
            .client_users()
            .nth(index as usize)
            .expect("the matched index is one of the users");
        access::User(name.to_string())
    })
}

/// The bearer token of a request, if it has an `Authorization: Bearer …` header.
fn bearer(req: &Request) -> Option<&str> {
    let value = req.headers().get(header::AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim())
        .filter(|t| !t.is_empty())
}

/// Why a request was not authenticated.
enum Refusal {
    /// No token, or not one of the configured: 401, and a failure of its address.
    Unauthorized(String),
    /// A valid token of the other kind: 403.
    WrongKind(String),
}

/// A request's user: the one its token names, or `default` while the client API is
/// open (a worker request's user is `default` too). The token is never echoed or
/// logged.
fn check_bearer(
    req: &Request,
    kind: Kind,
    credentials: &Credentials,
) -> Result<access::User, Refusal> {
    let (configured, this, that) = match kind {
        Kind::Client => (
            credentials.has_client_tokens(),
            "a client token",
            "the worker token",
        ),
        Kind::Worker => (
            credentials.worker_token.is_some(),
            "the worker token",
            "a client token",
        ),
    };
    if !configured {
        return Ok(access::User::default());
    }
    let Some(presented) = bearer(req) else {
        return Err(Refusal::Unauthorized(format!(
            "authorization: missing bearer token (send `Authorization: Bearer TOKEN` with {this})"
        )));
    };
    let presented = presented.as_bytes();
    // Both kinds are always compared.
    let client = client_user(presented, credentials);
    let worker = credentials
        .worker_token
        .as_deref()
        .is_some_and(|w| bool::from(token_choice(presented, w.as_bytes())));
    match (kind, client, worker) {
        (Kind::Client, Some(user), _) => Ok(user),
        (Kind::Worker, _, true) => Ok(access::User::default()),
        (Kind::Client, None, true) | (Kind::Worker, Some(_), _) => Err(Refusal::WrongKind(
            format!("authorization: {that} is not valid on this endpoint; it needs {this}"),
        )),
        _ => Err(Refusal::Unauthorized(
            "authorization: the bearer token is not valid".into(),
        )),
    }
}

/// Authenticate a request of `kind` from its peer (None: no socket, as in a test
/// driving the router), counting a failure against the peer's budget.
fn authenticate(req: &Request, kind: Kind, state: &AppState) -> Result<access::User, Response> {
    let peer = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0.ip());
    let metrics = state.service.metrics();
    if let Some(wait) = peer.and_then(|p| state.auth_failures.blocked(p, Instant::now())) {
        metrics.auth_rate_limited.inc();
        let mut refused = ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "authorization: too many failed authentications from this address; retry later",
        )
        .with_detail(json!({"field": "authorization", "reason": "rate_limited"}));
        refused.retry_after = Some(wait.as_secs_f64().ceil().max(1.0) as u64);
        return Err(refused.into_response());
    }
    match check_bearer(req, kind, &state.credentials()) {
        Ok(user) => Ok(user),
        Err(Refusal::WrongKind(message)) => Err(ApiError::new(StatusCode::FORBIDDEN, message)
            .with_detail(json!({"field": "authorization"}))
            .into_response()),
        Err(Refusal::Unauthorized(message)) => {
            metrics.auth_failures.inc();
            if let Some(peer) = peer {
                state.auth_failures.fail(peer, Instant::now());
            }
            let mut r = ApiError::new(StatusCode::UNAUTHORIZED, message)
                .with_detail(json!({"field": "authorization"}))
                .into_response();
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            Err(r)
        }
    }
}

/// The client API's authentication; the user goes to the handlers as a request
/// extension (`Extension<User>`), the owner of what it submits.
pub(super) async fn client_auth(
    State(state): State<AppState>,
    mut req: Request,
    next: Next,
) -> Response {
    match authenticate(&req, Kind::Client, &state) {
        Ok(user) => {
            req.extensions_mut().insert(user);
            next.run(req).await
        }
        Err(r) => r,
    }
}

pub(super) async fn worker_auth(
    State(state): State<AppState>,
    req: Request,
    next: Next,
) -> Response {
    match authenticate(&req, Kind::Worker, &state) {
        Ok(_) => next.run(req).await,
        Err(r) => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_match_only_themselves() {
        assert!(token_matches(b"secret", b"secret"));
        assert!(!token_matches(b"secreT", b"secret"));
        assert!(!token_matches(b"secret-and-more", b"secret"));
        assert!(!token_matches(b"secre", b"secret"));
        assert!(!token_matches(b"", b"secret"));
        // A presented prefix padded with zeros never matches by accident.
        assert!(!token_matches(b"sec", b"sec\0\0"));
        assert!(!token_matches(b"sec\0\0", b"sec"));
        assert!(token_matches(b"", b""));
    }
}
