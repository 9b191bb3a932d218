//! The coordinator's metrics, served at `GET /metrics` in the Prometheus text format
//! (version 0.0.4; every metric is listed in docs/api.md).
//!
//! **Why `prometheus-client`, not a hand-written exposition.** Decided by what it
//! removes. The hand-written module (250 lines without its tests) spent about 90 of
//! them on encoding: its own histogram (an atomic per bucket, cumulated at render
//! time), a `# HELP`/`# TYPE` writer, a label-value escaper and the rendering of its one
//! labelled family; the rest was the list of metrics. `prometheus-client` takes all of
//! the encoding: metrics are registered `Counter`, `Histogram`, `Family` and `Info`
//! values, written by its `prometheus_text` encoder in the same format 0.0.4 and content
//! type as before (the sample lines are unchanged), an encoder its authors test against
//! the reference Python parser. What is left here is the list of metrics — the file is
//! not shorter, as it gained requests by route and status, the build, the active
//! workers and the gauges read from memory, but none of these needed encoding code
//! (a labelled family is a derived label struct). The exposition is also more correct:
//! a histogram's buckets, sum and count are read under one lock, so a scrape during an
//! observation can no longer show a finite bucket above `+Inf` (the atomics read one by
//! one could), and every label value and help text is escaped by the same code. The
//! gauges computed at scrape time (jobs and batches by state, realizations, active
//! workers) are one small `Collector`, which also keeps their states in a fixed order.
//!
//! Nothing here queries the database: the row counts come from the store's in-memory
//! tally ([`crate::store::tally`]), the active workers from [`WorkersSeen`].

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric};
use prometheus_client::metrics::MetricType;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::metrics::info::Info;
use prometheus_client::registry::Registry;

use crate::store::{BatchState, JobState, Tally, now_ms};

/// The content type of [`Metrics::render`]'s text.
pub const CONTENT_TYPE: &str = prometheus_client::encoding::prometheus_text::CONTENT_TYPE;

/// Upper bounds (seconds) of the latency buckets.
const LATENCY_BOUNDS: [f64; 14] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

/// Workers given their own label in `drillid_duplicate_mismatches_by_worker_total`;
/// beyond, they are counted under `worker="other"` (ids come from workers: bounded).
const MAX_WORKER_LABELS: usize = 1000;

/// The labels of `drillid_http_requests_total`.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabels {
    /// The request's method (`other` for a method no route has).
    pub method: &'static str,
    /// The matched route template (`/v1/jobs/{id}`), `unmatched` for no route.
    pub route: String,
    /// The status code of the answer.
    pub status: u16,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct WorkerLabel {
    worker: String,
}

/// The coordinator's counters and histograms, and the registry that renders them.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    /// Latency of claims (seconds).
    pub claim_seconds: Histogram,
    /// Latency of uploads (seconds).
    pub upload_seconds: Histogram,
    /// Time of an upload's write transaction (seconds).
    pub upload_write_seconds: Histogram,
    /// Duration of analyses (seconds).
    pub analysis_seconds: Histogram,
    /// Claims answered with a batch.
    pub claims_with_batch: Counter,
    /// Claims answered with no batch.
    pub claims_empty: Counter,
    /// Leases that expired, their batch back in the queue.
    pub lease_expiries: Counter,
    /// Realizations stored by this process.
    pub realizations_stored: Counter,
    /// Uploaded realizations that were already stored (verified against the stored copy).
    pub duplicates: Counter,
    /// Duplicate realizations whose bytes differed from the stored copy.
    pub duplicate_mismatches: Counter,
    /// Uploads refused (stale, gone, invalid, unreadable).
    pub uploads_rejected: Counter,
    /// Uploads refused as invalid (sizes, non-finite values, unreadable outputs).
    pub uploads_invalid: Counter,
    /// Writes refused because the database is full (SQLITE_FULL).
    pub writes_refused_full: Counter,
    /// Batches reported failed by workers.
    pub batch_failures: Counter,
    /// Analyses finished.
    pub analyses: Counter,
    /// Requests answered 401: no token, or one that is not configured.
    pub auth_failures: Counter,
    /// Requests answered 429 for too many failed authentications from their address.
    pub auth_rate_limited: Counter,
    /// Handlers that panicked (answered 500).
    pub panics: Counter,
    mismatches_by_worker: Family<WorkerLabel, Counter>,
    labelled_workers: Mutex<HashSet<String>>,
    requests: Family<RequestLabels, Counter>,
    workers: Arc<WorkersSeen>,
}

fn histogram() -> Histogram {
    Histogram::new(LATENCY_BOUNDS)
}

impl Metrics {
    /// The metrics of a coordinator whose rows are counted by `tally`; a worker counts
    /// as active for `worker_window` after its last request.
    pub fn new(tally: Arc<Tally>, worker_window: Duration) -> Metrics {
        let workers = Arc::new(WorkersSeen::new(worker_window));
        let m = Metrics {
            registry: Registry::default(),
            claim_seconds: histogram(),
            upload_seconds: histogram(),
            upload_write_seconds: histogram(),
            analysis_seconds: histogram(),
            claims_with_batch: Counter::default(),
            claims_empty: Counter::default(),
            lease_expiries: Counter::default(),
            realizations_stored: Counter::default(),
            duplicates: Counter::default(),
            duplicate_mismatches: Counter::default(),
            uploads_rejected: Counter::default(),
            uploads_invalid: Counter::default(),
            writes_refused_full: Counter::default(),
            batch_failures: Counter::default(),
            analyses: Counter::default(),
            auth_failures: Counter::default(),
            auth_rate_limited: Counter::default(),
            panics: Counter::default(),
            mismatches_by_worker: Family::default(),
            labelled_workers: Mutex::new(HashSet::new()),
            requests: Family::default(),
            workers: workers.clone(),
        };
        m.register(tally, workers)
    }

    /// Report the sizes of the database at `path` and of its WAL
    /// (`drillid_database_bytes`).
    pub fn with_database(mut self, path: std::path::PathBuf) -> Metrics {
        self.registry
            .register_collector(Box::new(DatabaseFiles { path }));
        self
    }

    /// Register every metric, in the order of the exposition: the build, the counters of
    /// the work and of the requests, the labelled families, the latencies, then the
    /// gauges read at scrape time.
    fn register(mut self, tally: Arc<Tally>, workers: Arc<WorkersSeen>) -> Metrics {
        register_build(&mut self.registry);
        self.register_work_counters();
        self.register_request_counters();
        self.register_families();
        self.register_latencies();
        self.registry
            .register_collector(Box::new(Gauges { tally, workers }));
        self
    }

    /// The counters of the work: realizations stored and duplicated, leases and claims,
    /// uploads refused, batches failed and analyses.
    fn register_work_counters(&mut self) {
        let r = &mut self.registry;
        let counters = [
            (
                "drillid_realizations_stored",
                "Realizations stored by this process",
                &self.realizations_stored,
            ),
            (
                "drillid_duplicate_realizations",
                "Uploaded realizations that were already stored (verified against the stored copy)",
                &self.duplicates,
            ),
            (
                "drillid_duplicate_mismatches",
                "Duplicates whose bytes differed from the stored copy",
                &self.duplicate_mismatches,
            ),
            (
                "drillid_lease_expiries",
                "Leases that expired and whose batch went back to the queue",
                &self.lease_expiries,
            ),
            (
                "drillid_claims",
                "Claims answered with a batch",
                &self.claims_with_batch,
            ),
            (
                "drillid_claims_empty",
                "Claims answered with no batch",
                &self.claims_empty,
            ),
            (
                "drillid_uploads_rejected",
                "Uploads refused (stale attempt, cancelled batch, invalid outputs)",
                &self.uploads_rejected,
            ),
            (
                "drillid_uploads_invalid",
                "Uploads refused as invalid (wrong sizes, non-finite values, unreadable outputs); \
                 each counts as a failed attempt of its batch",
                &self.uploads_invalid,
            ),
            (
                "drillid_writes_refused_full",
                "Uploads and results refused because the database is full (SQLITE_FULL: the \
                 disk or --max-database-size); the uploads were answered 503 and are retried",
                &self.writes_refused_full,
            ),
            (
                "drillid_batch_failures",
                "Batches reported failed by workers",
                &self.batch_failures,
            ),
            ("drillid_analyses", "Analyses finished", &self.analyses),
        ];
        register_counters(r, &counters);
    }

    /// The counters of the requests: refused authentications and panicked handlers.
    fn register_request_counters(&mut self) {
        let r = &mut self.registry;
        let counters = [
            (
                "drillid_auth_failures",
                "Requests answered 401: no bearer token, or one that is not configured",
                &self.auth_failures,
            ),
            (
                "drillid_auth_rate_limited",
                "Requests answered 429 because their address failed to authenticate too often \
                 (serve --auth-failure-burst, --auth-failures-per-minute)",
                &self.auth_rate_limited,
            ),
            (
                "drillid_handler_panics",
                "Requests whose handler panicked, answered 500 (the log has the panic under the \
                 request id)",
                &self.panics,
            ),
        ];
        register_counters(r, &counters);
    }

    /// The labelled families: duplicate mismatches by worker, requests by route.
    fn register_families(&mut self) {
        let r = &mut self.registry;
        r.register(
            "drillid_duplicate_mismatches_by_worker",
            "Duplicate mismatches by the worker that uploaded the differing copy",
            self.mismatches_by_worker.clone(),
        );
        r.register(
            "drillid_http_requests",
            "HTTP requests answered, by method, matched route and status",
            self.requests.clone(),
        );
    }

    /// The latency histograms: claims, uploads and their writes, analyses.
    fn register_latencies(&mut self) {
        let r = &mut self.registry;
        let histograms = [
            (
                "drillid_claim_seconds",
                "Latency of claims",
                &self.claim_seconds,
            ),
            (
                "drillid_upload_seconds",
                "Latency of uploads",
                &self.upload_seconds,
            ),
            (
                "drillid_upload_write_seconds",
                "Time of an upload's write transaction (SQLite's single writer)",
                &self.upload_write_seconds,
            ),
            (
                "drillid_analysis_seconds",
                "Duration of analyses",
                &self.analysis_seconds,
            ),
        ];
        for (name, help, h) in histograms {
            r.register(name, help, h.clone());
        }
    }

    /// `n` uploaded realizations of `worker` differed from the stored copies.
    pub fn record_mismatches(&self, worker: &str, n: u64) {
        self.duplicate_mismatches.inc_by(n);
        let mut labelled = self
            .labelled_workers
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let worker = if labelled.contains(worker) || labelled.len() < MAX_WORKER_LABELS {
            labelled.insert(worker.to_string());
            worker
        } else {
            "other"
        };
        self.mismatches_by_worker
            .get_or_create(&WorkerLabel {
                worker: worker.to_string(),
            })
            .inc_by(n);
    }

    /// One HTTP request answered.
    pub fn record_request(&self, labels: RequestLabels) {
        self.requests.get_or_create(&labels).inc();
    }

    /// `worker` made a request now.
    pub fn saw_worker(&self, worker: &str) {
        self.workers.saw(worker, now_ms());
    }

    /// A worker's last request at `at_ms` (read back from the database at start).
    pub fn saw_worker_at(&self, worker: &str, at_ms: i64) {
        self.workers.saw(worker, at_ms);
    }

    /// The Prometheus text of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry)
            .expect("writing to a String does not fail");
        out
    }
}

/// The build's `drillid_build` info.
fn register_build(r: &mut Registry) {
    r.register(
        "drillid_build",
        "The coordinator's version, commit, worker protocol and numerics fingerprint",
        Info::new(vec![
            ("version", env!("CARGO_PKG_VERSION").to_string()),
            ("protocol", shared::protocol::PROTOCOL_VERSION.to_string()),
            ("commit", shared::identification::build_commit().to_string()),
            ("numerics", shared::numerics::fingerprint().to_string()),
        ]),
    );
}

/// Counters by name and help, in order.
fn register_counters(r: &mut Registry, counters: &[(&str, &str, &Counter)]) {
    for &(name, help, counter) in counters {
        r.register(name, help, counter.clone());
    }
}

/// When each worker was last seen, for `drillid_workers_active`.
#[derive(Debug)]
pub struct WorkersSeen {
    window_ms: i64,
    last: Mutex<HashMap<String, i64>>,
}

/// Workers tracked at most (ids come from workers); more are not counted until the
/// stale ones are dropped.
const MAX_TRACKED_WORKERS: usize = 100_000;

impl WorkersSeen {
    fn new(window: Duration) -> WorkersSeen {
        WorkersSeen {
            window_ms: window.as_millis().min(i64::MAX as u128) as i64,
            last: Mutex::new(HashMap::new()),
        }
    }

    fn map(&self) -> std::sync::MutexGuard<'_, HashMap<String, i64>> {
        self.last.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn saw(&self, worker: &str, at_ms: i64) {
        let mut last = self.map();
        if let Some(t) = last.get_mut(worker) {
            *t = (*t).max(at_ms);
            return;
        }
        if last.len() >= MAX_TRACKED_WORKERS {
            let window = self.window_ms;
            last.retain(|_, t| at_ms - *t <= window);
        }
        if last.len() < MAX_TRACKED_WORKERS {
            last.insert(worker.to_string(), at_ms);
        }
    }

    /// Workers seen within the window before `now_ms`; the others are forgotten.
    fn active(&self, now_ms: i64) -> i64 {
        let mut last = self.map();
        let window = self.window_ms;
        last.retain(|_, t| now_ms - *t <= window);
        last.len() as i64
    }
}

/// The gauges read at scrape time: rows by state (the store's tally) and active workers.
#[derive(Debug)]
struct Gauges {
    tally: Arc<Tally>,
    workers: Arc<WorkersSeen>,
}

impl Collector for Gauges {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let counts = self.tally.snapshot();
        let mut jobs =
            encoder.encode_descriptor("drillid_jobs", "Jobs by state.", None, MetricType::Gauge)?;
        for state in JobState::ALL {
            let labels = [("state", state.as_str())];
            ConstGauge::new(counts.jobs_in(state)).encode(jobs.encode_family(&labels)?)?;
        }
        let mut batches = encoder.encode_descriptor(
            "drillid_batches",
            "Batches by state.",
            None,
            MetricType::Gauge,
        )?;
        for state in BatchState::ALL {
            let labels = [("state", state.as_str())];
            ConstGauge::new(counts.batches_in(state)).encode(batches.encode_family(&labels)?)?;
        }
        let single = [
            (
                "drillid_realizations",
                "Realizations in the database.",
                counts.realizations,
            ),
            (
                "drillid_workers_active",
                "Workers that made a request within the workers' death timeout \
                 (--worker-death-timeout-seconds).",
                self.workers.active(now_ms()),
            ),
        ];
        for (name, help, value) in single {
            let gauge = encoder.encode_descriptor(name, help, None, MetricType::Gauge)?;
            ConstGauge::new(value).encode(gauge)?;
        }
        Ok(())
    }
}

/// The sizes of the database file and of its WAL, read from the file system at scrape
/// time (`drillid_database_bytes`).
#[derive(Debug)]
struct DatabaseFiles {
    path: std::path::PathBuf,
}

impl Collector for DatabaseFiles {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let (db, wal) = crate::store::file_sizes(&self.path);
        let mut files = encoder.encode_descriptor(
            "drillid_database_bytes",
            "Size of the SQLite database file and of its write-ahead log.",
            None,
            MetricType::Gauge,
        )?;
        for (file, bytes) in [("database", db), ("wal", wal)] {
            let labels = [("file", file)];
            ConstGauge::new(bytes as i64).encode(files.encode_family(&labels)?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics() -> Metrics {
        Metrics::new(Arc::new(Tally::default()), Duration::from_secs(60))
    }

    #[test]
    fn histograms_are_cumulative() {
        let m = metrics();
        m.claim_seconds.observe(300e-6);
        m.claim_seconds.observe(3e-3);
        m.claim_seconds.observe(60.0);
        let out = m.render();
        let x = "drillid_claim_seconds";
        assert!(
            out.contains(&format!("{x}_bucket{{le=\"0.0005\"}} 1\n")),
            "{out}"
        );
        assert!(out.contains(&format!("{x}_bucket{{le=\"0.005\"}} 2\n")));
        assert!(out.contains(&format!("{x}_bucket{{le=\"10\"}} 2\n")));
        assert!(out.contains(&format!("{x}_bucket{{le=\"+Inf\"}} 3\n")));
        assert!(out.contains(&format!("{x}_count 3\n")));
        assert!(out.contains(&format!("# TYPE {x} histogram\n")));
    }

    #[test]
    fn mismatches_are_labelled_by_worker_and_escaped() {
        let m = metrics();
        m.record_mismatches("w\"1", 2);
        m.record_mismatches("w\"1", 1);
        m.record_mismatches("b", 4);
        let out = m.render();
        assert!(
            out.contains("drillid_duplicate_mismatches_total 7\n"),
            "{out}"
        );
        assert!(
            out.contains("drillid_duplicate_mismatches_by_worker_total{worker=\"w\\\"1\"} 3\n"),
            "{out}"
        );
        assert!(out.contains("drillid_duplicate_mismatches_by_worker_total{worker=\"b\"} 4\n"));
    }

    #[test]
    fn every_metric_has_help_type_and_a_sample() {
        let m = metrics();
        m.record_request(RequestLabels {
            method: "GET",
            route: "/v1/jobs/{id}".into(),
            status: 404,
        });
        m.saw_worker("w-1");
        m.saw_worker_at("w-old", now_ms() - 61_000);
        let out = m.render();
        for line in [
            "# TYPE drillid_claims_total counter\n",
            "drillid_claims_total 0\n",
            "# HELP drillid_claims_total Claims answered with a batch.\n",
            "drillid_jobs{state=\"queued\"} 0\n",
            "drillid_batches{state=\"cancelled\"} 0\n",
            "drillid_realizations 0\n",
            "drillid_workers_active 1\n",
            "drillid_http_requests_total{method=\"GET\",route=\"/v1/jobs/{id}\",status=\"404\"} 1\n",
        ] {
            assert!(out.contains(line), "{line} not in\n{out}");
        }
        let build = format!(
            "drillid_build_info{{version=\"{}\",protocol=\"{}\",commit=\"{}\",numerics=\"{}\"}} 1\n",
            env!("CARGO_PKG_VERSION"),
            shared::protocol::PROTOCOL_VERSION,
            shared::identification::build_commit(),
            shared::numerics::fingerprint(),
        );
        assert!(out.contains(&build), "{out}");
        // Each TYPE line names a family whose samples follow it.
        for line in out.lines().filter(|l| l.starts_with("# TYPE ")) {
            let name = line.split(' ').nth(2).unwrap();
            assert!(
                out.lines()
                    .any(|l| !l.starts_with('#') && l.starts_with(name)),
                "{name}"
            );
        }
    }

    #[test]
    fn workers_age_out_of_the_window() {
        let w = WorkersSeen::new(Duration::from_secs(60));
        w.saw("a", 1_000);
        w.saw("b", 50_000);
        w.saw("a", 30_000);
        assert_eq!(w.active(61_000), 2);
        assert_eq!(w.active(95_000), 1);
        assert_eq!(w.active(200_000), 0);
    }
}
