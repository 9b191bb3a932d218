//! What any program needs to reach a coordinator, whichever side of the API it speaks:
//! the worker (the worker protocol, `worker/src/client.rs`) and the coordinator's client
//! commands (`coordinator submit|status|wait|…`, `coordinator/src/cli/`).
//!
//! - the URL checked once, at start ([`check_base`]);
//! - HTTPS (docs/api.md, "Transport"): rustls, trusting the system's roots and the CAs of
//!   `--ca-cert` ([`http_client`]);
//! - a TLS failure is a configuration error, not an outage: it is found in the causes of
//!   a failed call ([`rustls_error`]) and told by what to change ([`tls_message`]), so a
//!   caller can fail at once instead of retrying;
//! - a token read from a file, so that it is in no command line or environment
//!   (docs/api.md, "Tokens"; [`read_token_file`]).
//!
//! Each message names the flag the user gave, because the two programs name their
//! flags differently (`--coordinator` for a worker, `--url` for a client command).

use std::path::Path;
use std::time::Duration;

/// Why no client could be made.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The URL flag (named first) is not an http(s) URL with a host (the text given).
    #[error("{flag} must be an http:// URL, got '{given}'")]
    NotHttp {
        /// The flag that gave the URL, e.g. `--coordinator`.
        flag: &'static str,
        /// The text given.
        given: String,
    },
    /// reqwest could not build the client (its TLS setup).
    #[error("building the HTTP client")]
    Build(#[source] reqwest::Error),
    /// The file of `--ca-cert` could not be read or holds no PEM certificate.
    #[error("--ca-cert {path}: {reason}")]
    CaCert {
        /// The path given to `--ca-cert`.
        path: String,
        /// What is wrong with the file.
        reason: String,
    },
}

/// `base` without its trailing `/`, if it is an http(s) URL with a host; `flag` names
/// where it came from in the error.
pub fn check_base(flag: &'static str, base: &str) -> Result<String, SetupError> {
    let base = base.trim().trim_end_matches('/');
    match reqwest::Url::parse(base) {
        Ok(url) if matches!(url.scheme(), "http" | "https") && url.has_host() => {
            Ok(base.to_string())
        }
        _ => Err(SetupError::NotHttp {
            flag,
            given: base.to_string(),
        }),
    }
}

/// The certificates of `--ca-cert` (PEM, one or more `CERTIFICATE` blocks).
pub fn ca_certificates(path: &Path) -> Result<Vec<reqwest::Certificate>, SetupError> {
    let error = |reason: String| SetupError::CaCert {
        path: path.display().to_string(),
        reason,
    };
    let pem = std::fs::read(path).map_err(|e| error(format!("cannot read it: {e}")))?;
    let certs = reqwest::Certificate::from_pem_bundle(&pem)
        .map_err(|e| error(format!("not a PEM certificate file: {e}")))?;
    if certs.is_empty() {
        return Err(error(
            "no PEM certificate in it (expected a \"-----BEGIN CERTIFICATE-----\" block)".into(),
        ));
    }
    Ok(certs)
}

/// An HTTP client that gives up connecting after `connect` and on a whole call after
/// `call`, trusting the system's roots and the CAs of `ca_cert` (`--ca-cert`).
pub fn http_client(
    connect: Duration,
    call: Duration,
    ca_cert: Option<&Path>,
) -> Result<reqwest::Client, SetupError> {
    let mut builder = reqwest::Client::builder()
        .connect_timeout(connect)
        .timeout(call);
    if let Some(path) = ca_cert {
        builder = builder.tls_certs_merge(ca_certificates(path)?);
    }
    builder.build().map_err(SetupError::Build)
}

/// The rustls error somewhere in the causes of `e`, if the call failed in TLS. An
/// `io::Error` hides the error it wraps from `source()`, so it is opened by hand.
pub fn rustls_error<'a>(e: &'a (dyn std::error::Error + 'static)) -> Option<&'a rustls::Error> {
    let mut next = Some(e);
    while let Some(err) = next {
        if let Some(tls) = err.downcast_ref::<rustls::Error>() {
            return Some(tls);
        }
        if let Some(inner) = err
            .downcast_ref::<std::io::Error>()
            .and_then(|io| io.get_ref())
            .and_then(|inner| rustls_error(inner))
        {
            return Some(inner);
        }
        next = err.source();
    }
    None
}

/// What to tell the user about a failed TLS handshake with `url`, which `url_flag` gave.
pub fn tls_message(url: &str, url_flag: &str, e: &rustls::Error) -> String {
    use rustls::CertificateError as C;
    match e {
        rustls::Error::InvalidCertificate(
            C::UnknownIssuer | C::BadSignature | C::UnhandledCriticalExtension,
        ) => format!(
            "TLS: the coordinator's certificate at {url} is not trusted ({e}): pass --ca-cert PEM \
             with the CA that signed it"
        ),
        rustls::Error::InvalidCertificate(
            C::NotValidForName | C::NotValidForNameContext { .. },
        ) => {
            format!(
                "TLS: the coordinator's certificate at {url} is not valid for that host name ({e}): \
                 use in {url_flag} a name or address the certificate was made for"
            )
        }
        rustls::Error::InvalidCertificate(_) => format!(
            "TLS: the coordinator's certificate at {url} is refused ({e}): it must be a server \
             certificate (not a CA's own), valid now, signed by a CA this program trusts \
             (docs/api.md, \"Transport\")"
        ),
        rustls::Error::InvalidMessage(_) | rustls::Error::InappropriateMessage { .. } => format!(
            "TLS: {url} did not answer in TLS ({e}): if the coordinator serves plain HTTP, use an \
             http:// URL"
        ),
        e => format!("TLS: the handshake with {url} failed ({e})"),
    }
}

/// A token read from a file by [`read_token_file`].
#[derive(Debug)]
pub struct TokenFile {
    /// The token, trimmed.
    pub token: String,
    /// Whether the file is readable by its group or others (the caller warns: `chmod 600`).
    pub shared: bool,
}

/// The one token in the file at `path`, which `flag` named: trimmed, visible ASCII
/// without blanks inside. Errors name the flag and the file, never the token.
pub fn read_token_file(flag: &str, path: &Path) -> Result<TokenFile, String> {
    let shown = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| format!("{flag} {shown}: {e}"))?;
    let token = text.trim();
    if token.is_empty() {
        return Err(format!(
            "{flag} {shown}: the file is empty (expected one token)"
        ));
    }
    if token.split_whitespace().nth(1).is_some() || !token.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(format!(
            "{flag} {shown}: expected one token of visible ASCII, without blanks inside"
        ));
    }
    #[cfg(unix)]
    let shared = {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(path).is_ok_and(|m| m.permissions().mode() & 0o077 != 0)
    };
    #[cfg(not(unix))]
    let shared = false;
    Ok(TokenFile {
        token: token.to_string(),
        shared,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_base_must_be_an_http_url() {
        assert_eq!(
            check_base("--coordinator", "http://10.0.0.5:8080/").unwrap(),
            "http://10.0.0.5:8080"
        );
        assert_eq!(
            check_base("--url", "https://coord").unwrap(),
            "https://coord"
        );
        for bad in ["coord:8080", "ftp://coord", "http://", ""] {
            let e = check_base("--url", bad).unwrap_err();
            assert!(
                e.to_string().starts_with("--url must be an http:// URL"),
                "{bad}: {e}"
            );
        }
    }

    /// A certificate error is found behind the `io::Error` that carries it, and each
    /// kind says what to change.
    #[test]
    fn tls_errors_are_found_and_say_what_to_change() {
        let untrusted = std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            rustls::Error::InvalidCertificate(rustls::CertificateError::UnknownIssuer),
        );
        let wrapped = anyhow::Error::new(untrusted).context("connecting");
        let found = rustls_error(wrapped.as_ref()).expect("the rustls error");
        assert_eq!(
            tls_message("https://c:8443", "--coordinator", found),
            "TLS: the coordinator's certificate at https://c:8443 is not trusted (invalid peer \
             certificate: UnknownIssuer): pass --ca-cert PEM with the CA that signed it"
        );
        let name = rustls::Error::InvalidCertificate(rustls::CertificateError::NotValidForName);
        let named = tls_message("https://c", "--url", &name);
        assert!(named.contains("not valid for that host name"), "{named}");
        assert!(named.contains("use in --url a name"), "{named}");
        let plain = rustls::Error::InvalidMessage(rustls::InvalidMessage::InvalidContentType);
        assert!(tls_message("https://c", "--url", &plain).contains("use an http:// URL"));
        let refused = std::io::Error::new(std::io::ErrorKind::ConnectionRefused, "refused");
        assert!(rustls_error(&refused).is_none());
    }

    /// A token file gives its one token; an empty file, two tokens or a missing file are
    /// refused naming the flag and the file, never the token.
    #[test]
    fn a_token_file_holds_one_token() {
        let dir = std::env::temp_dir().join(format!("client-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("token");
        std::fs::write(&file, "  s3cret-Token\n").unwrap();
        assert_eq!(
            read_token_file("--token-file", &file).unwrap().token,
            "s3cret-Token"
        );
        std::fs::write(&file, "\n").unwrap();
        let e = read_token_file("--token-file", &file).unwrap_err();
        assert!(e.contains("--token-file") && e.contains("empty"), "{e}");
        std::fs::write(&file, "one two").unwrap();
        let e = read_token_file("--token-file", &file).unwrap_err();
        assert!(e.contains("one token") && !e.contains("two"), "{e}");
        let e = read_token_file("--token-file", &dir.join("absent")).unwrap_err();
        assert!(
            e.starts_with("--token-file ") && e.contains("absent"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
