//! `GET /readyz` (docs/api.md): `200 ok` while the database answers, `503` with the
//! JSON error body naming the database once it does not (here: its pools closed), while
//! `/healthz`, the liveness answer, stays `200` — Kubernetes then stops routing to the
//! pod instead of restarting it (docs/deploy.md).

use crate::common;

use axum::http::StatusCode;
use common::{call, fixture};
use coordinator::Settings;

#[tokio::test]
async fn readyz_answers_ok_while_the_database_answers_and_503_once_it_is_closed() {
    // Tokens configured: /readyz is open all the same (a probe carries no token).
    let f = fixture(Settings {
        client_token: Some("client-secret".into()),
        worker_token: Some("worker-secret".into()),
        ..Settings::default()
    })
    .await;
    let s = &f.state;
    let (status, body) = call(s, "GET", "/readyz", None, None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body, serde_json::json!("ok"));

    s.store().close().await;
    let (status, body) = call(s, "GET", "/readyz", None, None).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{body}");
    assert_eq!(body["detail"]["field"], "database", "{body}");
    let error = body["error"].as_str().expect("an error message");
    assert!(error.starts_with("database: "), "{error}");
    // Liveness does not depend on the database.
    let (status, _) = call(s, "GET", "/healthz", None, None).await;
    assert_eq!(status, StatusCode::OK);
    // Only GET is served.
    let (status, _) = call(s, "POST", "/readyz", None, None).await;
    assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
}
