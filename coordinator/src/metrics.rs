//! The coordinator's own counters and latency histograms, rendered with the store's
//! counts in the Prometheus text format at `GET /metrics`.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Upper bounds (seconds) of the latency buckets.
const LATENCY_BOUNDS: [f64; 14] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

/// A fixed-bucket histogram of durations.
#[derive(Debug)]
pub struct Histogram {
    buckets: [AtomicU64; LATENCY_BOUNDS.len()],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }
}

impl Histogram {
    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        if let Some(k) = LATENCY_BOUNDS.iter().position(|b| s <= *b) {
            self.buckets[k].fetch_add(1, Ordering::Relaxed);
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns
            .fetch_add(d.as_nanos() as u64, Ordering::Relaxed);
    }

    fn render(&self, name: &str, help: &str, out: &mut String) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cumulative = 0;
        for (bound, n) in LATENCY_BOUNDS.iter().zip(&self.buckets) {
            cumulative += n.load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{bound}\"}} {cumulative}");
        }
        let count = self.count.load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(
            out,
            "{name}_sum {}",
            self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9
        );
        let _ = writeln!(out, "{name}_count {count}");
    }
}

#[derive(Debug, Default)]
pub struct Metrics {
    pub claim_seconds: Histogram,
    pub upload_seconds: Histogram,
    pub upload_write_seconds: Histogram,
    pub claims_with_batch: AtomicU64,
    pub claims_empty: AtomicU64,
    pub lease_expiries: AtomicU64,
    pub realizations_stored: AtomicU64,
    pub duplicates: AtomicU64,
    pub duplicate_mismatches: AtomicU64,
    pub uploads_rejected: AtomicU64,
    /// Uploads refused as invalid (sizes, non-finite values, unreadable outputs).
    pub uploads_invalid: AtomicU64,
    /// Duplicate mismatches by the worker that uploaded the differing copy.
    pub mismatches_by_worker: std::sync::Mutex<std::collections::BTreeMap<String, u64>>,
    pub batch_failures: AtomicU64,
    pub analyses: AtomicU64,
    pub analysis_seconds: Histogram,
}

fn counter(out: &mut String, name: &str, help: &str, value: u64) {
    let _ = writeln!(
        out,
        "# HELP {name} {help}\n# TYPE {name} counter\n{name} {value}"
    );
}

/// Workers given their own label in `drillid_duplicate_mismatches_by_worker_total`;
/// beyond, they are counted under `worker="other"` (ids come from workers: bounded).
const MAX_WORKER_LABELS: usize = 1000;

/// A Prometheus label value: `\`, `"` and newlines escaped.
fn label_value(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

impl Metrics {
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    /// `n` uploaded realizations of `worker` differed from the stored copies.
    pub fn record_mismatches(&self, worker: &str, n: u64) {
        Metrics::add(&self.duplicate_mismatches, n);
        let mut by_worker = self
            .mismatches_by_worker
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        let key = if by_worker.contains_key(worker) || by_worker.len() < MAX_WORKER_LABELS {
            worker
        } else {
            "other"
        };
        *by_worker.entry(key.to_string()).or_insert(0) += n;
    }

    /// The Prometheus text: the store's counts, then this process' counters.
    pub fn render(
        &self,
        jobs: &[(String, i64)],
        batches: &[(String, i64)],
        realizations: i64,
    ) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# HELP drillid_jobs Jobs by state.\n# TYPE drillid_jobs gauge"
        );
        for state in crate::store::JobState::ALL {
            let n = jobs
                .iter()
                .find(|(s, _)| s == state.as_str())
                .map_or(0, |(_, n)| *n);
            let _ = writeln!(out, "drillid_jobs{{state=\"{}\"}} {n}", state.as_str());
        }
        let _ = writeln!(
            out,
            "# HELP drillid_batches Batches by state.\n# TYPE drillid_batches gauge"
        );
        for state in crate::store::BATCH_STATES {
            let n = batches
                .iter()
                .find(|(s, _)| s == state)
                .map_or(0, |(_, n)| *n);
            let _ = writeln!(out, "drillid_batches{{state=\"{state}\"}} {n}");
        }
        let _ = writeln!(
            out,
            "# HELP drillid_realizations Realizations in the database.\n# TYPE drillid_realizations gauge\n\
             drillid_realizations {realizations}"
        );
        let load = |c: &AtomicU64| c.load(Ordering::Relaxed);
        counter(
            &mut out,
            "drillid_realizations_stored_total",
            "Realizations stored by this process.",
            load(&self.realizations_stored),
        );
        counter(
            &mut out,
            "drillid_duplicate_realizations_total",
            "Uploaded realizations that were already stored (verified against the stored copy).",
            load(&self.duplicates),
        );
        counter(
            &mut out,
            "drillid_duplicate_mismatches_total",
            "Duplicates whose bytes differed from the stored copy.",
            load(&self.duplicate_mismatches),
        );
        let _ = writeln!(
            out,
            "# HELP drillid_duplicate_mismatches_by_worker_total Duplicate mismatches by the worker that \
             uploaded the differing copy.\n# TYPE drillid_duplicate_mismatches_by_worker_total counter"
        );
        for (worker, n) in self
            .mismatches_by_worker
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
        {
            let _ = writeln!(
                out,
                "drillid_duplicate_mismatches_by_worker_total{{worker=\"{}\"}} {n}",
                label_value(worker)
            );
        }
        counter(
            &mut out,
            "drillid_lease_expiries_total",
            "Leases that expired and whose batch went back to the queue.",
            load(&self.lease_expiries),
        );
        counter(
            &mut out,
            "drillid_claims_total",
            "Claims answered with a batch.",
            load(&self.claims_with_batch),
        );
        counter(
            &mut out,
            "drillid_claims_empty_total",
            "Claims answered with no batch.",
            load(&self.claims_empty),
        );
        counter(
            &mut out,
            "drillid_uploads_rejected_total",
            "Uploads refused (stale attempt, cancelled batch, invalid outputs).",
            load(&self.uploads_rejected),
        );
        counter(
            &mut out,
            "drillid_uploads_invalid_total",
            "Uploads refused as invalid (wrong sizes, non-finite values, unreadable outputs); \
             each counts as a failed attempt of its batch.",
            load(&self.uploads_invalid),
        );
        counter(
            &mut out,
            "drillid_batch_failures_total",
            "Batches reported failed by workers.",
            load(&self.batch_failures),
        );
        counter(
            &mut out,
            "drillid_analyses_total",
            "Analyses finished.",
            load(&self.analyses),
        );
        self.claim_seconds
            .render("drillid_claim_seconds", "Latency of claims.", &mut out);
        self.upload_seconds
            .render("drillid_upload_seconds", "Latency of uploads.", &mut out);
        self.upload_write_seconds.render(
            "drillid_upload_write_seconds",
            "Time of an upload's write transaction (SQLite's single writer).",
            &mut out,
        );
        self.analysis_seconds.render(
            "drillid_analysis_seconds",
            "Duration of analyses.",
            &mut out,
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative() {
        let h = Histogram::default();
        h.observe(Duration::from_micros(300));
        h.observe(Duration::from_millis(3));
        h.observe(Duration::from_secs(60));
        let mut out = String::new();
        h.render("x", "help", &mut out);
        assert!(out.contains("x_bucket{le=\"0.0005\"} 1\n"));
        assert!(out.contains("x_bucket{le=\"0.005\"} 2\n"));
        assert!(out.contains("x_bucket{le=\"10\"} 2\n"));
        assert!(out.contains("x_bucket{le=\"+Inf\"} 3\n"));
        assert!(out.contains("x_count 3\n"));
    }

    #[test]
    fn mismatches_are_labelled_by_worker_and_escaped() {
        let m = Metrics::default();
        m.record_mismatches("w\"1", 2);
        m.record_mismatches("w\"1", 1);
        m.record_mismatches("b", 4);
        let out = m.render(&[], &[], 0);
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
}
