//! Helpers of the integration tests: the real `coordinator` and `worker` binaries as
//! processes on loopback, a blocking HTTP client ([`Http`]), a scripted worker speaking
//! the work protocol by hand ([`FakeWorker`]), direct reads of the coordinator's SQLite
//! file ([`query`]), temporary directories, polling, and inputs that several tests
//! share, made once per build ([`made_once`]).
//!
//! Every process started here is killed when its handle is dropped, so a failing test
//! leaves nothing running.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

/// Paths of the binaries under test (the tests pass `env!("CARGO_BIN_EXE_…")`).
#[derive(Clone, Debug)]
pub struct Binaries {
    pub coordinator: PathBuf,
    pub worker: PathBuf,
}

/// A directory removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let p =
            std::env::temp_dir().join(format!("drillid-test-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).expect("create temp dir");
        TempDir(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Send SIGTERM (via kill(1), to keep this crate free of libc).
pub fn sigterm(child: &Child) {
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status();
}

/// Wait for a child to exit, at most `timeout`.
pub fn wait_exit(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// A running `coordinator serve`; killed on drop. Its stderr is collected in `log`.
pub struct Coordinator {
    child: Child,
    pub addr: SocketAddr,
    pub url: String,
    pub log: Arc<Mutex<String>>,
    http: Http,
}

impl Coordinator {
    /// `coordinator serve --db DB --listen LISTEN EXTRA…`, waiting for its
    /// "listening on http://ADDR" line.
    pub fn start(bin: &Path, db: &Path, listen: &str, extra: &[&str]) -> Coordinator {
        Coordinator::try_start(bin, db, listen, extra).unwrap_or_else(|log| {
            panic!("the coordinator did not announce its address; log:\n{log}")
        })
    }

    /// [`Coordinator::start`] on a fixed address, retried for up to `timeout` while it
    /// fails (e.g. the port of a killed predecessor is not free yet).
    pub fn start_retrying(
        bin: &Path,
        db: &Path,
        listen: &str,
        extra: &[&str],
        timeout: Duration,
    ) -> Coordinator {
        let deadline = Instant::now() + timeout;
        loop {
            match Coordinator::try_start(bin, db, listen, extra) {
                Ok(c) => return c,
                Err(log) if Instant::now() >= deadline => {
                    panic!("the coordinator did not start on {listen}; last log:\n{log}")
                }
                Err(_) => std::thread::sleep(Duration::from_millis(200)),
            }
        }
    }

    /// Err: the log, if the process exited or stayed silent for 30 s.
    pub fn try_start(
        bin: &Path,
        db: &Path,
        listen: &str,
        extra: &[&str],
    ) -> Result<Coordinator, String> {
        let mut child = Command::new(bin)
            .arg("serve")
            .arg("--db")
            .arg(db)
            .args(["--listen", listen])
            .args(extra)
            .env("RUST_LOG", "info")
            .env_remove("DRILLID_CLIENT_TOKEN")
            .env_remove("DRILLID_WORKER_TOKEN")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start the coordinator");
        let stderr = child.stderr.take().expect("piped stderr");
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = std::sync::mpsc::channel();
        let sink = log.clone();
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(addr) = parse_listening(&line)
                    && let Some(tx) = tx.take()
                {
                    let _ = tx.send(addr);
                }
                let mut l = sink.lock().unwrap_or_else(|p| p.into_inner());
                l.push_str(&line);
                l.push('\n');
            }
        });
        let addr = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(a) => a,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                let text = log.lock().unwrap_or_else(|p| p.into_inner()).clone();
                return Err(text);
            }
        };
        Ok(Coordinator {
            child,
            addr,
            url: format!("http://{addr}"),
            log,
            http: Http::new(addr),
        })
    }

    pub fn child(&mut self) -> &mut Child {
        &mut self.child
    }

    /// The process id (for a signal: `kill -HUP PID`).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn log(&self) -> String {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// SIGKILL: a crash, nothing flushed but what SQLite committed.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM and wait (graceful shutdown).
    pub fn terminate(&mut self) -> Option<ExitStatus> {
        sigterm(&self.child);
        wait_exit(&mut self.child, Duration::from_secs(20))
    }

    /// A client of this coordinator.
    pub fn client(&self) -> Http {
        self.http.clone()
    }
}

impl Drop for Coordinator {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The address in a log line "… listening on http://127.0.0.1:PORT …" (or https://,
/// `serve --tls-cert`).
pub fn parse_listening(line: &str) -> Option<SocketAddr> {
    let at = line.find("listening on http")? + "listening on http".len();
    let rest = line[at..]
        .strip_prefix("://")
        .or_else(|| line[at..].strip_prefix("s://"))?;
    let end = rest
        .find(|c: char| !(c.is_ascii_alphanumeric() || matches!(c, '.' | ':' | '[' | ']')))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

/// A running `worker --coordinator URL`; killed on drop. Its stderr goes to a file.
pub struct Worker {
    pub child: Child,
    pub log_path: PathBuf,
}

impl Worker {
    pub fn start(
        bin: &Path,
        url: &str,
        threads: usize,
        log_dir: &Path,
        name: &str,
        extra: &[&str],
    ) -> Worker {
        let log_path = log_dir.join(format!("{name}.log"));
        let log = std::fs::File::create(&log_path).expect("worker log");
        let child = Command::new(bin)
            .args([
                "--coordinator",
                url,
                "--threads",
                &threads.to_string(),
                "--worker-id",
                name,
            ])
            .args(extra)
            .env("RUST_LOG", "info")
            .env_remove("DRILLID_WORKER_TOKEN")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start a worker");
        Worker { child, log_path }
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log_path).unwrap_or_default()
    }

    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        sigterm(&self.child);
        wait_exit(&mut self.child, timeout)
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A blocking HTTP client of one coordinator (reqwest), one connection per request: no
/// pooled connection outlives a coordinator that a test kills or restarts on the same
/// port, and every request is a new connection that the server accepts (stop.rs relies
/// on it). Cheap to clone (the clones share one client).
#[derive(Clone, Debug)]
pub struct Http {
    pub addr: SocketAddr,
    base: String,
    client: reqwest::blocking::Client,
}

/// A response: status and body.
#[derive(Clone, Debug)]
pub struct Response {
    pub status: u16,
    pub body: Vec<u8>,
}

impl Response {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

impl Http {
    pub fn new(addr: SocketAddr) -> Http {
        let client = reqwest::blocking::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(60))
            .pool_max_idle_per_host(0)
            .build()
            .expect("an HTTP client");
        Http {
            addr,
            base: format!("http://{addr}"),
            client,
        }
    }

    /// A client of `coordinator serve --tls-cert` at `https://ADDR`, trusting the CA
    /// certificate `ca_pem` besides the system's roots.
    pub fn https(addr: SocketAddr, ca_pem: &[u8]) -> Http {
        let ca = reqwest::Certificate::from_pem(ca_pem).expect("a PEM CA certificate");
        let client = reqwest::blocking::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(60))
            .pool_max_idle_per_host(0)
            .tls_certs_merge([ca])
            .build()
            .expect("an HTTPS client");
        Http {
            addr,
            base: format!("https://{addr}"),
            client,
        }
    }

    /// `METHOD path` with a JSON body, if any; any status is a response.
    pub fn request(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<&[u8]>,
    ) -> reqwest::Result<Response> {
        let mut request = self.client.request(method, format!("{}{path}", self.base));
        if let Some(body) = body {
            request = request
                .header(reqwest::header::CONTENT_TYPE, "application/json")
                .body(body.to_vec());
        }
        let response = request.send()?;
        let status = response.status().as_u16();
        let body = response.bytes()?.to_vec();
        Ok(Response { status, body })
    }

    pub fn get(&self, path: &str) -> Response {
        self.request(reqwest::Method::GET, path, None)
            .unwrap_or_else(|e| panic!("GET {path}: {e}"))
    }

    pub fn post(&self, path: &str, body: &[u8]) -> Response {
        self.request(reqwest::Method::POST, path, Some(body))
            .unwrap_or_else(|e| panic!("POST {path}: {e}"))
    }

    pub fn delete(&self, path: &str) -> Response {
        self.request(reqwest::Method::DELETE, path, None)
            .unwrap_or_else(|e| panic!("DELETE {path}: {e}"))
    }

    /// POST a job; panics unless 201; returns its id.
    pub fn submit(&self, spec: &str) -> String {
        let r = self.post("/v1/jobs", spec.as_bytes());
        assert_eq!(r.status, 201, "POST /v1/jobs: {}", r.text());
        r.json()["id"].as_str().expect("id").to_string()
    }

    pub fn job(&self, id: &str) -> Value {
        let r = self.get(&format!("/v1/jobs/{id}"));
        assert_eq!(r.status, 200, "GET job: {}", r.text());
        r.json()
    }

    /// The value of an un-labelled or labelled sample of `/metrics`, e.g.
    /// `drillid_batches{state="leased"}`.
    pub fn metric(&self, name: &str) -> Option<f64> {
        let text = self.get("/metrics").text();
        text.lines()
            .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')))
            .and_then(|v| v.trim().parse().ok())
    }
}

/// A worker played by the test: the work protocol's requests, one by one, with the
/// bodies the test chooses (valid or not).
#[derive(Clone, Debug)]
pub struct FakeWorker {
    pub http: Http,
    pub id: String,
}

impl FakeWorker {
    pub fn new(http: &Http, id: &str) -> FakeWorker {
        FakeWorker {
            http: http.clone(),
            id: id.to_string(),
        }
    }

    pub fn claim(&self) -> Response {
        let body = serde_json::json!({
            "worker_id": self.id, "host": "test", "build": "test", "threads": 1,
            "protocol": shared::protocol::PROTOCOL_VERSION,
            "numerics": shared::numerics::fingerprint(),
        });
        self.http
            .post("/v1/work/claim", body.to_string().as_bytes())
    }

    /// The batch of a claim (panics unless 200), None when there is nothing to do.
    pub fn claim_batch(&self) -> Option<Value> {
        let r = self.claim();
        assert_eq!(r.status, 200, "claim: {}", r.text());
        let batch = r.json()["batch"].clone();
        (!batch.is_null()).then_some(batch)
    }

    /// Claim until a batch comes (at most `timeout`).
    pub fn claim_within(&self, timeout: Duration) -> Option<Value> {
        wait_for(timeout, Duration::from_millis(50), || self.claim_batch())
    }

    fn lease(&self, attempt: i64) -> Vec<u8> {
        serde_json::json!({"worker_id": self.id, "attempt": attempt})
            .to_string()
            .into_bytes()
    }

    pub fn heartbeat(&self, batch: i64, attempt: i64) -> Response {
        self.http.post(
            &format!("/v1/work/batches/{batch}/heartbeat"),
            &self.lease(attempt),
        )
    }

    pub fn release(&self, batch: i64, attempt: i64) -> Response {
        self.http.post(
            &format!("/v1/work/batches/{batch}/release"),
            &self.lease(attempt),
        )
    }

    pub fn fail(&self, batch: i64, attempt: i64, error: &str) -> Response {
        let body = serde_json::json!({"worker_id": self.id, "attempt": attempt, "task": null, "error": error});
        self.http.post(
            &format!("/v1/work/batches/{batch}/fail"),
            body.to_string().as_bytes(),
        )
    }

    /// POST a raw upload body.
    pub fn upload_raw(&self, batch: i64, body: &[u8]) -> Response {
        self.http
            .post(&format!("/v1/work/batches/{batch}/result"), body)
    }

    /// Upload `outputs` as attempt `attempt` of `batch`.
    pub fn upload(
        &self,
        batch: i64,
        attempt: i64,
        outputs: &[shared::protocol::TaskOutput],
    ) -> Response {
        self.upload_raw(batch, &upload_body(&self.id, attempt, outputs))
    }
}

/// The JSON of an upload.
pub fn upload_body(
    worker: &str,
    attempt: i64,
    outputs: &[shared::protocol::TaskOutput],
) -> Vec<u8> {
    serde_json::to_vec(&shared::protocol::UploadRequest {
        worker_id: worker.to_string(),
        attempt,
        outputs: outputs.to_vec(),
    })
    .expect("serialize an upload")
}

/// The batch id, attempt and tasks of a claimed batch (the JSON of `Batch`).
pub fn batch_parts(batch: &Value) -> (i64, i64, Vec<shared::identification::Task>) {
    let id = batch["batch_id"].as_i64().expect("batch_id");
    let attempt = batch["attempt"].as_i64().expect("attempt");
    let tasks = serde_json::from_value(batch["tasks"].clone()).expect("tasks");
    (id, attempt, tasks)
}

/// Simulate `tasks` of `job` in this process: the outputs a correct worker uploads.
pub fn simulate(
    job: &shared::job::PreparedJob,
    tasks: &[shared::identification::Task],
) -> Vec<shared::protocol::TaskOutput> {
    use shared::identification::Task;
    tasks
        .iter()
        .map(|&task| {
            let (output, record) = job.run(task).expect("simulate a task");
            shared::protocol::TaskOutput {
                task,
                output: shared::protocol::WireOutput::from_output(&output),
                record: (task == Task::Deterministic).then_some(record),
            }
        })
        .collect()
}

/// One value of an SQLite result row.
#[derive(Clone, Debug, PartialEq)]
pub enum Cell {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
    Blob(Vec<u8>),
}

impl Cell {
    pub fn int(&self) -> i64 {
        match self {
            Cell::Int(v) => *v,
            other => panic!("not an integer: {other:?}"),
        }
    }

    pub fn text(&self) -> &str {
        match self {
            Cell::Text(v) => v,
            other => panic!("not text: {other:?}"),
        }
    }

    pub fn blob(&self) -> &[u8] {
        match self {
            Cell::Blob(v) => v,
            other => panic!("not a blob: {other:?}"),
        }
    }
}

/// Run one statement (a SELECT or a PRAGMA) on the SQLite file `db` with a connection
/// of this test's own — not through the code under test — and return its rows.
pub fn query(db: &Path, sql: &str) -> Vec<Vec<Cell>> {
    use sqlx::{ConnectOptions, Connection, Row, TypeInfo, ValueRef};
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("a runtime");
    runtime.block_on(async {
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(db)
            .create_if_missing(false)
            .busy_timeout(Duration::from_secs(30))
            .connect()
            .await
            .unwrap_or_else(|e| panic!("open {}: {e}", db.display()));
        let rows = sqlx::query(sqlx::AssertSqlSafe(sql.to_string()))
            .fetch_all(&mut conn)
            .await
            .unwrap_or_else(|e| panic!("{sql}: {e}"));
        let mut out = Vec::with_capacity(rows.len());
        for row in &rows {
            let mut cells = Vec::with_capacity(row.len());
            for k in 0..row.len() {
                let raw = row.try_get_raw(k).expect("a column");
                let cell = if raw.is_null() {
                    Cell::Null
                } else {
                    match raw.type_info().name() {
                        "INTEGER" | "BOOLEAN" => Cell::Int(row.get(k)),
                        "REAL" | "NUMERIC" => Cell::Real(row.get(k)),
                        "BLOB" => Cell::Blob(row.get(k)),
                        _ => Cell::Text(row.get(k)),
                    }
                };
                cells.push(cell);
            }
            out.push(cells);
        }
        let _ = conn.close().await;
        out
    })
}

/// Every realization row's key (job_id, kind, delta_index, idx), in key order.
pub fn realization_keys(db: &Path) -> Vec<(i64, String, i64, i64)> {
    query(
        db,
        "SELECT job_id, kind, delta_index, idx FROM realizations ORDER BY job_id, kind, delta_index, idx",
    )
    .into_iter()
    .map(|r| (r[0].int(), r[1].text().to_string(), r[2].int(), r[3].int()))
    .collect()
}

/// Check the stored realizations of a finished job against the analysis' needs: for
/// every δ with n_s set, the sample rows 0 … prefix−1 (the converged prefix, n_s usable
/// realizations and any failed or rejected among them) are there exactly once (no gap,
/// no duplicate), and the fixed tasks (each experiment by its index) once each. Returns
/// the n_s per δ.
pub fn assert_prefixes_stored_once(db: &Path, job_uid: &str) -> Vec<i64> {
    let job = query(
        db,
        &format!(
            "SELECT id FROM jobs WHERE uid = '{}'",
            job_uid.replace('\'', "")
        ),
    );
    assert_eq!(job.len(), 1, "job {job_uid} in the database");
    let job_id = job[0][0].int();
    let deltas: Vec<(i64, i64)> = query(
        db,
        &format!("SELECT n_s, prefix FROM job_deltas WHERE job_id = {job_id} ORDER BY delta_index"),
    )
    .into_iter()
    .map(|r| (r[0].int(), r[1].int()))
    .collect();
    for (d, (n_s, n)) in deltas.iter().enumerate() {
        assert!(n_s <= n, "δ #{d}: n_s = {n_s} beyond its prefix {n}");
        let idx: Vec<i64> = query(
            db,
            &format!(
                "SELECT r.idx FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id \
                 WHERE js.job_id = {job_id} AND js.kind = 'sample' AND js.delta_index = {d} \
                 AND r.idx < {n} ORDER BY r.idx"
            ),
        )
        .into_iter()
        .map(|r| r[0].int())
        .collect();
        assert_eq!(
            idx,
            (0..*n).collect::<Vec<_>>(),
            "δ #{d}: realizations 0…{} each stored once",
            n - 1
        );
    }
    let dup = query(
        db,
        &format!(
            "SELECT js.kind, js.delta_index, r.idx, COUNT(*) FROM job_streams js \
             JOIN realizations r ON r.stream_id = js.stream_id WHERE js.job_id = {job_id} \
             GROUP BY js.kind, js.delta_index, r.idx HAVING COUNT(*) > 1"
        ),
    );
    assert!(dup.is_empty(), "duplicated realizations: {dup:?}");
    let fixed = query(
        db,
        &format!(
            "SELECT js.kind, r.idx, COUNT(*) FROM job_streams js \
             JOIN realizations r ON r.stream_id = js.stream_id \
             WHERE js.job_id = {job_id} AND js.delta_index = -1 GROUP BY js.kind, r.idx ORDER BY js.kind, r.idx"
        ),
    );
    for row in &fixed {
        assert_eq!(
            row[2].int(),
            1,
            "fixed task {:?} #{:?} stored once",
            row[0],
            row[1]
        );
    }
    deltas.into_iter().map(|(n_s, _)| n_s).collect()
}

/// A small seeded generator (SplitMix64): reproducible random moments for chaos tests.
#[derive(Clone, Debug)]
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// `make()`, made once per build of the calling test binary and kept as JSON in `dir`
/// (the binary's `env!("CARGO_TARGET_TMPDIR")`), for an input several of its tests share
/// (thousands of simulations): under nextest every test is a process of its own, and
/// each would otherwise make it again.
///
/// The file is named by `name` and the test binary's path, size and modification time,
/// so a rebuild (any change to the code under test) makes it anew and removes the older
/// files of `name`. A lock file makes a second process wait for the first one's value
/// instead of computing it too. An unreadable file is made again. Give it values whose
/// JSON round trip is exact (serde_json's `float_roundtrip`, or the wire's base64 f64).
pub fn made_once<T: Serialize + DeserializeOwned>(
    dir: &Path,
    name: &str,
    make: impl FnOnce() -> T,
) -> T {
    use std::hash::{DefaultHasher, Hash, Hasher};
    let exe = std::env::current_exe().expect("the test binary's path");
    let meta = std::fs::metadata(&exe).expect("the test binary's metadata");
    let modified = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let mut hasher = DefaultHasher::new();
    (&exe, meta.len(), modified).hash(&mut hasher);
    let file_name = format!("{name}-{:016x}.json", hasher.finish());
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
    let lock = std::fs::File::create(dir.join(format!("{name}.lock")))
        .unwrap_or_else(|e| panic!("the lock file of {name}: {e}"));
    lock.lock()
        .unwrap_or_else(|e| panic!("locking the lock file of {name}: {e}"));
    let path = dir.join(&file_name);
    if let Ok(bytes) = std::fs::read(&path)
        && let Ok(value) = serde_json::from_slice(&bytes)
    {
        return value;
    }
    let value = make();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for entry in entries.flatten() {
            let other = entry.file_name().to_string_lossy().into_owned();
            if other.starts_with(&format!("{name}-")) && other.ends_with(".json") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let partial = dir.join(format!("{file_name}.partial"));
    let bytes = serde_json::to_vec(&value).expect("the value serializes");
    std::fs::write(&partial, bytes)
        .and_then(|()| std::fs::rename(&partial, &path))
        .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    value
}

/// Poll `f` every `every` until it returns Some, at most `timeout`.
pub fn wait_for<T>(
    timeout: Duration,
    every: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(every);
    }
}

/// Valid outputs of each kind of task, simulated once and serialized once, for load
/// generators (the load test and `cargo bench -p drillid-tests --bench load`): a fake
/// worker answers any batch of the job with them, so the coordinator is the only thing
/// doing work. Valid for every task of the job (same spec), not equal to what a real
/// worker would compute for index ≠ 0.
pub struct CannedOutputs {
    sample: String,
    deterministic: String,
    deterministic_record: String,
    experiment: String,
}

impl CannedOutputs {
    /// Simulate one output of each kind of `job`.
    pub fn of(job: &shared::job::PreparedJob) -> anyhow::Result<CannedOutputs> {
        use shared::identification::Task;
        use shared::protocol::WireOutput;
        let (det, det_record) = job.run(Task::Deterministic)?;
        let (exp, _) = job.run(Task::Experiment { index: 0 })?;
        let (sample, _) = job.run(Task::Sample {
            delta_index: 0,
            index: 0,
        })?;
        Ok(CannedOutputs {
            sample: serde_json::to_string(&WireOutput::from_output(&sample))?,
            deterministic: serde_json::to_string(&WireOutput::from_output(&det))?,
            deterministic_record: serde_json::to_string(&det_record)?,
            experiment: serde_json::to_string(&WireOutput::from_output(&exp))?,
        })
    }

    /// The upload body of a batch of `tasks` (assembled from the serialized outputs).
    pub fn upload_body(
        &self,
        worker: &str,
        attempt: i64,
        tasks: &[shared::identification::Task],
    ) -> String {
        use shared::identification::Task;
        let mut body = format!(r#"{{"worker_id":"{worker}","attempt":{attempt},"outputs":["#);
        for (k, task) in tasks.iter().enumerate() {
            if k > 0 {
                body.push(',');
            }
            let task_json = serde_json::to_string(task).expect("a task serializes");
            match task {
                Task::Deterministic => body.push_str(&format!(
                    r#"{{"task":{task_json},"output":{},"record":{}}}"#,
                    self.deterministic, self.deterministic_record
                )),
                Task::Experiment { .. } => body.push_str(&format!(
                    r#"{{"task":{task_json},"output":{}}}"#,
                    self.experiment
                )),
                Task::Sample { .. } => body.push_str(&format!(
                    r#"{{"task":{task_json},"output":{}}}"#,
                    self.sample
                )),
            }
        }
        body.push_str("]}");
        body
    }
}

/// The p-quantile of sorted latencies, in ms (0 for none).
pub fn quantile_ms(sorted: &[Duration], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize].as_secs_f64() * 1e3
}

/// A system tool a test needs (chromium, slurmctld, shellcheck, …), found on `PATH`, or
/// None: the test then says it skips, naming the tool and how to install it. With
/// `CI=true` a missing tool fails the test instead (`.ci/run` installs them all).
pub fn required_tool(name: &str, install: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|dir| dir.join(name))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true and no `{name}` on PATH ({install})"
        );
        eprintln!("skipped: no `{name}` on PATH ({install})");
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_announced_address() {
        let line = "2026-01-01T00:00:00Z  INFO coordinator::serve: listening on http://127.0.0.1:43123 db=x";
        assert_eq!(
            parse_listening(line),
            Some("127.0.0.1:43123".parse().unwrap())
        );
        let json = r#"{"fields":{"message":"listening on http://127.0.0.1:8080","db":"x"}}"#;
        assert_eq!(
            parse_listening(json),
            Some("127.0.0.1:8080".parse().unwrap())
        );
        let tls = "INFO coordinator::serve: listening on https://[::1]:8443 db=x";
        assert_eq!(parse_listening(tls), Some("[::1]:8443".parse().unwrap()));
        assert_eq!(parse_listening("listening on httpx://127.0.0.1:1"), None);
        assert_eq!(parse_listening("nothing here"), None);
    }
}
