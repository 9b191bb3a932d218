//! HTTPS for `coordinator serve --tls-cert PEM --tls-key PEM` (docs/api.md, "Transport").
//!
//! - [`server_config`] reads the certificate chain and the key once, at start, with
//!   errors that name the flag and the file (missing, unreadable, not PEM, a key that
//!   is not the certificate's), and gives the certificate's DNS names, which the
//!   coordinator then answers to (`crate::http::hosts`).
//! - [`serve`] serves the router over rustls with the same graceful shutdown as the
//!   plain path: on the signal, stop accepting and finish the requests in flight.
//! - A plain-HTTP request on the HTTPS port gets a readable `400` naming the scheme
//!   (the way a TLS-only web server answers it), not a TLS alert that a client shows
//!   as garbage; the connection is then closed and the service goes on.

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::path::Path;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, anyhow};
use axum::Router;
use axum_server::accept::Accept;
use axum_server::tls_rustls::{RustlsAcceptor, RustlsConfig};
use rustls::ServerConfig;
use rustls::pki_types::pem::{self, PemObject};
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// The first byte of a TLS record carrying a handshake (RFC 8446 §5.1, `handshake(22)`):
/// every TLS client starts with one.
const TLS_HANDSHAKE: u8 = 0x16;

/// How long a new connection may stay silent before its first byte, and how long the
/// TLS handshake may take: a client that connects and sends nothing holds a task and a
/// socket until then.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// What `--tls-cert CERT --tls-key KEY` give the service.
#[derive(Debug)]
pub struct ServerTls {
    /// The rustls configuration.
    pub config: Arc<ServerConfig>,
    /// The DNS names of the server's certificate (its subject alternative names, a
    /// wildcard as `*.domain`), in certificate order.
    pub dns_names: Vec<String>,
}

/// The rustls configuration of `--tls-cert CERT --tls-key KEY`: HTTP/2 and HTTP/1.1
/// offered by ALPN, the aws-lc-rs provider (the one reqwest uses, so a single crypto
/// library is linked), TLS 1.2 and 1.3; and the certificate's DNS names.
pub fn server_config(cert: &Path, key: &Path) -> anyhow::Result<ServerTls> {
    let chain = read_chain(cert)?;
    let dns_names = webpki::EndEntityCert::try_from(&chain[0])
        .map_err(|e| {
            anyhow!(
                "--tls-cert {}: its first certificate does not parse as X.509: {e:?}",
                cert.display()
            )
        })?
        .valid_dns_names()
        .map(str::to_string)
        .collect();
    let key_der = read_key(key)?;
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("the TLS provider supports no default protocol version")?
        .with_no_client_auth()
        .with_single_cert(chain, key_der)
        .map_err(|e| match e {
            rustls::Error::InconsistentKeys(_) => anyhow!(
                "--tls-key {} is not the private key of the certificate in --tls-cert {} \
                 (its first certificate must be the server's own)",
                key.display(),
                cert.display()
            ),
            e => anyhow!(
                "--tls-key {} cannot be used with --tls-cert {}: {e}",
                key.display(),
                cert.display()
            ),
        })?;
    config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
    Ok(ServerTls {
        config: Arc::new(config),
        dns_names,
    })
}

fn read(flag: &str, path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| anyhow!("{flag} {}: cannot read it: {e}", path.display()))
}

/// Every `CERTIFICATE` block of the file, the server's own first.
fn read_chain(path: &Path) -> anyhow::Result<Vec<CertificateDer<'static>>> {
    let bytes = read("--tls-cert", path)?;
    let chain = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<Vec<_>, pem::Error>>()
        .map_err(|e| {
            anyhow!(
                "--tls-cert {}: not a PEM certificate file: {e}",
                path.display()
            )
        })?;
    if chain.is_empty() {
        anyhow::bail!(
            "--tls-cert {}: no PEM certificate in it (expected a \"-----BEGIN CERTIFICATE-----\" block)",
            path.display()
        );
    }
    Ok(chain)
}

/// The first private key of the file (`PRIVATE KEY`, `RSA PRIVATE KEY` or `EC PRIVATE KEY`).
fn read_key(path: &Path) -> anyhow::Result<PrivateKeyDer<'static>> {
    let bytes = read("--tls-key", path)?;
    PrivateKeyDer::from_pem_slice(&bytes).map_err(|e| match e {
        pem::Error::NoItemsFound => anyhow!(
            "--tls-key {}: no PEM private key in it (expected a \"-----BEGIN PRIVATE KEY-----\" block)",
            path.display()
        ),
        e => anyhow!(
            "--tls-key {}: not a PEM private key file: {e}",
            path.display()
        ),
    })
}

/// Serve `app` over TLS on `listener` until `shutdown` resolves, then stop accepting,
/// finish the requests in flight (however long they take, as `axum::serve` does) and
/// return.
pub async fn serve(
    listener: tokio::net::TcpListener,
    config: Arc<ServerConfig>,
    app: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    let handle = axum_server::Handle::<SocketAddr>::new();
    let on_signal = handle.clone();
    tokio::spawn(async move {
        shutdown.await;
        on_signal.graceful_shutdown(None);
    });
    let acceptor = RustlsAcceptor::new(RustlsConfig::from_config(config))
        .handshake_timeout(HANDSHAKE_TIMEOUT)
        .acceptor(PlainHttpRefused);
    axum_server::from_tcp(listener.into_std()?)?
        .acceptor(acceptor)
        .handle(handle)
        // A failed handshake costs its connection only; the log says why (a worker
        // without --ca-cert shows up here as the alert it sent, e.g. UnknownCA).
        .accept_error_handler(|peer, e| match peer {
            Some(peer) => tracing::info!(%peer, error = %e, "TLS connection refused"),
            None => tracing::warn!(error = %e, "accepting a connection failed"),
        })
        .serve(app.into_make_service_with_connect_info::<SocketAddr>())
        .await
}

/// The inner acceptor, before TLS: a connection whose first byte does not start a TLS
/// handshake is answered with a plain-HTTP `400` and closed.
#[derive(Clone, Copy, Debug)]
struct PlainHttpRefused;

impl<S: Send + 'static> Accept<TcpStream, S> for PlainHttpRefused {
    type Stream = TcpStream;
    type Service = S;
    type Future = Pin<Box<dyn Future<Output = io::Result<(TcpStream, S)>> + Send>>;

    fn accept(&self, stream: TcpStream, service: S) -> Self::Future {
        Box::pin(async move {
            let mut first = [0u8; 1];
            let n = tokio::time::timeout(HANDSHAKE_TIMEOUT, stream.peek(&mut first))
                .await
                .map_err(|_| io::Error::new(io::ErrorKind::TimedOut, "no TLS handshake"))??;
            if n == 1 && first[0] == TLS_HANDSHAKE {
                return Ok((stream, service));
            }
            answer_plain_http(stream).await;
            Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "plain HTTP on the HTTPS port: answered 400 (use an https:// URL)",
            ))
        })
    }
}

/// The `400` of a plain-HTTP request, in the error body of every endpoint
/// (docs/api.md). The request is read first and the rest drained after the answer: a
/// socket closed with unread bytes sends a reset, and the client would see "connection
/// reset" instead of the answer.
async fn answer_plain_http(mut stream: TcpStream) {
    let body = serde_json::json!({
        "error": "this port serves HTTPS only: use an https:// URL (docs/api.md, \"Transport\")",
        "detail": null,
    })
    .to_string();
    let answer = format!(
        "HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\
         connection: close\r\n\r\n{body}",
        body.len()
    );
    let exchange = async {
        let mut head = Vec::new();
        let mut buf = [0u8; 4096];
        while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < 64 << 10 {
            match stream.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => head.extend_from_slice(&buf[..n]),
            }
        }
        stream.write_all(answer.as_bytes()).await?;
        stream.shutdown().await?;
        // The body of the request, if any, until the client closes (it was told to).
        let mut drained = 0usize;
        while drained < 16 << 20 {
            match stream.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => drained += n,
            }
        }
        io::Result::Ok(())
    };
    let _ = tokio::time::timeout(HANDSHAKE_TIMEOUT, exchange).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A temporary directory of this test process, removed on drop.
    struct Dir(std::path::PathBuf);

    impl Dir {
        fn new(tag: &str) -> Dir {
            let p = std::env::temp_dir().join(format!(
                "drillid-tls-{tag}-{}-{:?}",
                std::process::id(),
                std::thread::current().id()
            ));
            std::fs::create_dir_all(&p).unwrap();
            Dir(p)
        }

        fn file(&self, name: &str, text: &str) -> std::path::PathBuf {
            let p = self.0.join(name);
            std::fs::write(&p, text).unwrap();
            p
        }
    }

    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn bad_files_are_named_with_their_flag() {
        let dir = Dir::new("files");
        let missing = dir.0.join("missing.pem");
        let text = dir.file("text.pem", "just some text\n");
        let garbled = dir.file(
            "garbled.pem",
            "-----BEGIN CERTIFICATE-----\nnot base64 !!\n-----END CERTIFICATE-----\n",
        );

        let e = server_config(&missing, &text).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("--tls-cert {}: cannot read it", missing.display())),
            "{e}"
        );
        let e = server_config(&text, &text).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "--tls-cert {}: no PEM certificate",
                text.display()
            )),
            "{e}"
        );
        let e = server_config(&garbled, &text).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "--tls-cert {}: not a PEM certificate file",
                garbled.display()
            )),
            "{e}"
        );
    }

    /// A self-signed certificate for localhost and its key, PEM.
    fn certificate() -> (String, String) {
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = rcgen::CertificateParams::new(vec!["localhost".to_string()])
            .unwrap()
            .self_signed(&key)
            .unwrap();
        (cert.pem(), key.serialize_pem())
    }

    #[test]
    fn a_key_must_be_the_certificates_own() {
        let dir = Dir::new("keys");
        let (cert_a, key_a) = certificate();
        let (_, key_b) = certificate();
        let cert = dir.file("a.crt", &cert_a);
        let own = dir.file("a.key", &key_a);
        let other = dir.file("b.key", &key_b);

        let tls = server_config(&cert, &own).unwrap();
        assert_eq!(tls.dns_names, ["localhost"]);
        assert_eq!(
            tls.config.alpn_protocols,
            [b"h2".to_vec(), b"http/1.1".to_vec()]
        );

        let e = server_config(&cert, &other).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "--tls-key {} is not the private key of the certificate in --tls-cert {} \
                 (its first certificate must be the server's own)",
                other.display(),
                cert.display()
            )
        );
        // The certificate given as the key: no key in it.
        let e = server_config(&cert, &cert).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("--tls-key {}: no PEM private key", cert.display())),
            "{e}"
        );
    }
}
