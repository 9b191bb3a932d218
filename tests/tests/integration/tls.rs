//! HTTPS (docs/api.md, "Transport") with the real binaries: a CA and the coordinator's
//! certificate (SAN 127.0.0.1 and localhost) made here with rcgen, `coordinator serve
//! --tls-cert --tls-key` on loopback, and
//!
//! - a job run to `done` by a worker given `--ca-cert`, its result the library's bytes;
//!   SIGTERM during a request whose body is half sent lets it finish (201), exit 0;
//! - a worker without the CA stopped at once with a message naming `--ca-cert`; a
//!   worker with `http://` told that the port serves HTTPS; plain HTTP answered 400,
//!   and the coordinator still serving HTTPS after both;
//! - a non-loopback `--listen` without TLS refused (exit 1, naming `--tls-cert` and
//!   `--allow-plaintext`), started with `--allow-plaintext` (a warning in the log);
//!   unreadable or mismatched PEM files refused, naming the flag and the file.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use drillid_tests::{Coordinator, Http, TempDir, Worker, sigterm, wait_exit, wait_for};
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};

use crate::service::{SMALL, assert_result_is_reference, bins, follow};

/// The files of a private CA and of a server certificate it signed.
pub(crate) struct Pki {
    pub(crate) dir: TempDir,
    pub(crate) ca: PathBuf,
    pub(crate) ca_pem: Vec<u8>,
    cert: PathBuf,
    key: PathBuf,
}

impl Pki {
    pub(crate) fn new(tag: &str) -> Pki {
        let dir = TempDir::new(tag);
        let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
        ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca_params
            .distinguished_name
            .push(DnType::CommonName, "drillid test CA");
        ca_params.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();

        let key = KeyPair::generate().unwrap();
        let mut params =
            CertificateParams::new(vec!["127.0.0.1".to_string(), "localhost".to_string()]).unwrap();
        params
            .distinguished_name
            .push(DnType::CommonName, "drillid coordinator");
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
        let cert = params.signed_by(&key, &ca).unwrap();

        let write = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let ca_pem = ca.pem();
        Pki {
            ca: write("ca.pem", &ca_pem),
            ca_pem: ca_pem.into_bytes(),
            cert: write("server.pem", &cert.pem()),
            key: write("server.key", &key.serialize_pem()),
            dir,
        }
    }

    /// `coordinator serve --tls-cert --tls-key` on a free loopback port.
    pub(crate) fn serve(&self, extra: &[&str]) -> Coordinator {
        let mut args = vec![
            "--tls-cert",
            self.cert.to_str().unwrap(),
            "--tls-key",
            self.key.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        Coordinator::start(
            &bins().coordinator,
            &self.dir.path().join("db.sqlite"),
            "127.0.0.1:0",
            &args,
        )
    }
}

/// Run a worker to its end (at most `limit`): exit status, how long it took, its log.
fn worker_to_end(
    dir: &Path,
    url: &str,
    name: &str,
    extra: &[&str],
    limit: Duration,
) -> (ExitStatus, Duration, String) {
    let started = Instant::now();
    let mut w = Worker::start(&bins().worker, url, 1, dir, name, extra);
    let status = wait_exit(&mut w.child, limit)
        .unwrap_or_else(|| panic!("{name} still running after {limit:?}:\n{}", w.log()));
    (status, started.elapsed(), w.log())
}

#[test]
fn a_job_runs_over_https_to_the_librarys_result_and_sigterm_finishes_a_request_in_flight() {
    let pki = Pki::new("tls-job");
    let mut c = pki.serve(&[]);
    assert!(
        c.log()
            .contains(&format!("listening on https://{}", c.addr)),
        "{}",
        c.log()
    );
    let url = format!("https://127.0.0.1:{}", c.addr.port());
    let http = Http::https(c.addr, &pki.ca_pem);
    assert_eq!(http.get("/healthz").text(), "ok");

    let id = http.submit(SMALL);
    let _w = Worker::start(
        &bins().worker,
        &url,
        2,
        pki.dir.path(),
        "w-ca",
        &["--ca-cert", pki.ca.to_str().unwrap()],
    );
    follow(&http, &id);
    assert_result_is_reference(&http, &id, SMALL);

    // The certificate's DNS name serves as well as its address.
    let by_name = reqwest::blocking::Client::builder()
        .tls_certs_merge([reqwest::Certificate::from_pem(&pki.ca_pem).unwrap()])
        .build()
        .unwrap();
    let r = by_name
        .get(format!("https://localhost:{}/healthz", c.addr.port()))
        .send()
        .unwrap();
    assert_eq!(r.status(), 200);
    // Every HTTPS answer tells the browser to keep to HTTPS (a year by default).
    assert_eq!(r.headers()["strict-transport-security"], "max-age=31536000");
    drop(by_name);

    // SIGTERM while a job's body is half sent: the request finishes (201), then exit 0.
    let (go_on, wait) = mpsc::channel::<()>();
    let (started_tx, started) = mpsc::channel::<()>();
    let body = HalfThenWait {
        rest: SMALL.as_bytes().to_vec(),
        half_sent: false,
        started: Some(started_tx),
        go_on: wait,
    };
    let client = reqwest::blocking::Client::builder()
        .tls_certs_merge([reqwest::Certificate::from_pem(&pki.ca_pem).unwrap()])
        .timeout(Duration::from_secs(30))
        .build()
        .unwrap();
    let submit = std::thread::spawn({
        let url = url.clone();
        move || {
            client
                .post(format!("{url}/v1/jobs"))
                .header("content-type", "application/json")
                .body(reqwest::blocking::Body::new(body))
                .send()
                .map(|r| r.status().as_u16())
        }
    });
    started
        .recv_timeout(Duration::from_secs(10))
        .expect("the body started");
    // The head and the first half of the body reach the coordinator before the signal.
    std::thread::sleep(Duration::from_millis(300));
    sigterm(c.child());
    std::thread::sleep(Duration::from_millis(300));
    go_on.send(()).unwrap();
    let status = submit
        .join()
        .unwrap()
        .expect("the request in flight is answered");
    assert_eq!(status, 201, "{}", c.log());
    let exit = wait_exit(c.child(), Duration::from_secs(20)).expect("exits after SIGTERM");
    assert!(exit.success(), "exit {exit}: {}", c.log());
    assert!(c.log().contains("shutting down"), "{}", c.log());
}

/// A request body: the first half at once, the rest when the test says so.
struct HalfThenWait {
    rest: Vec<u8>,
    half_sent: bool,
    started: Option<mpsc::Sender<()>>,
    go_on: mpsc::Receiver<()>,
}

impl Read for HalfThenWait {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if let Some(started) = self.started.take() {
            let _ = started.send(());
        }
        if self.half_sent {
            let _ = self.go_on.recv_timeout(Duration::from_secs(20));
        }
        let n = if self.half_sent {
            self.rest.len()
        } else {
            self.rest.len() / 2
        }
        .min(buf.len());
        buf[..n].copy_from_slice(&self.rest[..n]);
        self.rest.drain(..n);
        self.half_sent = true;
        Ok(n)
    }
}

#[test]
fn an_untrusted_certificate_and_plain_http_fail_at_once_and_the_coordinator_goes_on() {
    let pki = Pki::new("tls-refused");
    let c = pki.serve(&[]);
    let https = format!("https://127.0.0.1:{}", c.addr.port());
    let http_url = format!("http://127.0.0.1:{}", c.addr.port());
    let trusted = Http::https(c.addr, &pki.ca_pem);

    // Without --ca-cert: the system's roots do not hold the test CA. Fatal at the first
    // call, not retried until the death timeout (60 s).
    let (status, took, log) = worker_to_end(
        pki.dir.path(),
        &https,
        "w-no-ca",
        &["--death-timeout", "60"],
        Duration::from_secs(30),
    );
    assert!(!status.success(), "exit {status}: {log}");
    assert!(took < Duration::from_secs(15), "took {took:?}: {log}");
    assert!(
        log.contains(&format!(
            "TLS: the coordinator's certificate at {https} is not trusted"
        )) && log.contains("pass --ca-cert PEM with the CA that signed it"),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");
    // The coordinator names the refused handshake.
    wait_for(Duration::from_secs(5), Duration::from_millis(20), || {
        c.log().contains("TLS connection refused").then_some(())
    })
    .unwrap_or_else(|| panic!("no refused handshake in the log:\n{}", c.log()));

    // Plain HTTP to the HTTPS port: a readable 400, quickly.
    let plain = Http::new(c.addr);
    let started = Instant::now();
    let r = plain
        .request(reqwest::Method::GET, "/healthz", None)
        .expect("plain HTTP gets an answer");
    assert!(started.elapsed() < Duration::from_secs(10));
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .starts_with("this port serves HTTPS only: use an https:// URL"),
        "{}",
        r.text()
    );
    // A worker given http://: told so, at once.
    let (status, took, log) = worker_to_end(
        pki.dir.path(),
        &http_url,
        "w-plain",
        &["--death-timeout", "60"],
        Duration::from_secs(30),
    );
    assert!(!status.success(), "exit {status}: {log}");
    assert!(took < Duration::from_secs(15), "took {took:?}: {log}");
    assert!(
        log.contains("refused (400)") && log.contains("this port serves HTTPS only"),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");

    // Still serving HTTPS, and not crashed.
    assert_eq!(trusted.get("/healthz").text(), "ok");
    assert!(!c.log().contains("panicked"), "{}", c.log());
}

/// `coordinator serve ARGS` with both tokens in its environment, run to its end (30 s
/// at most): exit status and stderr.
fn serve_to_end(dir: &Path, args: &[&str]) -> (ExitStatus, String) {
    let mut child = Command::new(bins().coordinator)
        .arg("serve")
        .arg("--db")
        .arg(dir.join("refused.sqlite"))
        .args(args)
        .env("DRILLID_CLIENT_TOKEN", "tls-test-client-token")
        .env("DRILLID_WORKER_TOKEN", "tls-test-worker-token")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_exit(&mut child, Duration::from_secs(30)).unwrap_or_else(|| {
        let _ = child.kill();
        panic!("`coordinator serve {args:?}` still running after 30 s: it should have refused")
    });
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    (status, err)
}

#[test]
fn a_non_loopback_address_needs_tls_or_allow_plaintext_and_bad_pem_files_are_named() {
    let pki = Pki::new("tls-listen");
    let dir = pki.dir.path();

    let (status, err) = serve_to_end(dir, &["--listen", "0.0.0.0:0"]);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("refusing to serve plain HTTP on 0.0.0.0:0")
            && err.contains("--tls-cert")
            && err.contains("--allow-plaintext"),
        "{err}"
    );
    assert!(!err.contains("tls-test-"), "a token in the message: {err}");
    assert!(
        !dir.join("refused.sqlite").exists(),
        "refused before the database"
    );

    // Each file named with its flag; nothing started.
    let missing = dir.join("missing.pem");
    let (cert, key) = (pki.cert.to_str().unwrap(), pki.key.to_str().unwrap());
    let (status, err) = serve_to_end(
        dir,
        &[
            "--listen",
            "127.0.0.1:0",
            "--tls-cert",
            missing.to_str().unwrap(),
            "--tls-key",
            key,
        ],
    );
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("--tls-cert {}: cannot read it", missing.display())),
        "{err}"
    );
    let (status, err) = serve_to_end(
        dir,
        &[
            "--listen",
            "127.0.0.1:0",
            "--tls-cert",
            cert,
            "--tls-key",
            cert,
        ],
    );
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("--tls-key {cert}: no PEM private key")),
        "{err}"
    );
    let other = Pki::new("tls-listen-other");
    let (status, err) = serve_to_end(
        dir,
        &[
            "--listen",
            "127.0.0.1:0",
            "--tls-cert",
            cert,
            "--tls-key",
            other.key.to_str().unwrap(),
        ],
    );
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "--tls-key {} is not the private key of the certificate in --tls-cert {cert}",
            other.key.display()
        )),
        "{err}"
    );
    // One flag without the other is a usage error naming the missing one.
    let (status, err) = serve_to_end(dir, &["--listen", "127.0.0.1:0", "--tls-cert", cert]);
    assert!(!status.success() && err.contains("--tls-key"), "{err}");
    assert!(
        !dir.join("refused.sqlite").exists(),
        "refused before the database"
    );

    // With --allow-plaintext (a TLS-terminating proxy in front) it starts, and warns.
    let c = Coordinator::start(
        &bins().coordinator,
        &dir.join("plain.sqlite"),
        "0.0.0.0:0",
        &[
            "--client-token",
            "tls-test-client-token",
            "--worker-token",
            "tls-test-worker-token",
            "--allow-plaintext",
        ],
    );
    let log = c.log();
    assert!(
        log.contains("WARN")
            && log.contains(&format!(
                "serving plain HTTP on 0.0.0.0:{} (--allow-plaintext)",
                c.addr.port()
            )),
        "{log}"
    );
    assert!(!log.contains("tls-test-"), "a token in the log: {log}");
    let plain = Http::new(format!("127.0.0.1:{}", c.addr.port()).parse().unwrap());
    assert_eq!(plain.get("/healthz").text(), "ok");

    // A worker given https:// for that plain port: told so, at once.
    let (status, took, log) = worker_to_end(
        dir,
        &format!("https://127.0.0.1:{}", c.addr.port()),
        "w-https-to-plain",
        &[
            "--death-timeout",
            "60",
            "--ca-cert",
            pki.ca.to_str().unwrap(),
        ],
        Duration::from_secs(30),
    );
    assert!(!status.success(), "exit {status}: {log}");
    assert!(took < Duration::from_secs(15), "took {took:?}: {log}");
    assert!(
        log.contains("did not answer in TLS") && log.contains("use an http:// URL"),
        "{log}"
    );
}
