//! Load generator for the coordinator alone: the real
//! service on a loopback port over an SQLite file, and 64 concurrent fake workers that
//! claim batches and upload precomputed valid outputs as fast as they can (no
//! simulation). The test `load::sixty_four_workers_for_a_minute_lose_and_double_nothing`
//! (tests/tests/integration/load.rs) runs the same load for 60 s against the real
//! coordinator binary and checks the database afterwards.
//!
//! Reports realizations stored per second and the claim and upload latencies
//! (p50/p99/max) seen by the workers. Targets on a 2-core machine: ≥ 2000 realizations/s, claim p99 ≤ 20 ms.
//! It measures; it does not assert.
//!
//! `cargo bench -p drillid-tests --bench load` (env: BENCH_WORKERS, BENCH_DELTAS,
//! BENCH_REALIZATIONS per δ, BENCH_BATCH, BENCH_JOBS: that many such jobs active at once,
//! the run stopping after one job's worth of realizations, so that none finishes and
//! the claims choose among all of them throughout).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use coordinator::protocol::{ClaimRequest, ClaimResponse, PROTOCOL_VERSION};
use coordinator::store::Store;
use coordinator::{AppState, Settings, app};
use drillid_tests::{CannedOutputs, quantile_ms};
use shared::job::JobSpec;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// From a Prometheus histogram in `text`: the bucket bounds holding p50 and p99, and the mean.
fn server_quantiles(text: &str, name: &str) -> (String, String, f64) {
    let mut buckets = Vec::new();
    let (mut sum, mut count) = (0.0, 0.0);
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix(&format!("{name}_bucket{{le=\"")) {
            if let Some((le, n)) = rest.split_once("\"} ") {
                buckets.push((le.to_string(), n.trim().parse::<f64>().unwrap_or(0.0)));
            }
        } else if let Some(v) = line.strip_prefix(&format!("{name}_sum ")) {
            sum = v.trim().parse().unwrap_or(0.0);
        } else if let Some(v) = line.strip_prefix(&format!("{name}_count ")) {
            count = v.trim().parse().unwrap_or(0.0);
        }
    }
    let at = |p: f64| {
        buckets
            .iter()
            .find(|(_, n)| *n >= p * count)
            .map_or("?".to_string(), |(le, _)| le.clone())
    };
    (
        at(0.5),
        at(0.99),
        if count > 0.0 { sum / count } else { 0.0 },
    )
}

fn main() -> anyhow::Result<()> {
    let n_workers = env_usize("BENCH_WORKERS", 64);
    let n_deltas = env_usize("BENCH_DELTAS", 20);
    let per_delta = env_usize("BENCH_REALIZATIONS", 1000);
    let batch = env_usize("BENCH_BATCH", 10);
    let n_jobs = env_usize("BENCH_JOBS", 1).max(1);
    let deltas: Vec<String> = (1..=n_deltas)
        .map(|k| format!("{}", k as f64 * 0.1 / n_deltas as f64))
        .collect();
    // The seed's analysis settings (250 frequencies, 10 000 samples), a cheap model step:
    // only one realization of each kind is ever simulated, to have valid outputs.
    let spec_text = format!(
        r#"{{"name": "load", "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001}}}},
            "deltas": [{}], "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
            "sampling": {{"batch_size": {batch}, "min_realizations": {per_delta}, "max_realizations": {per_delta}}}}}"#,
        deltas.join(", ")
    );
    let spec = JobSpec::from_json(&spec_text).map_err(|e| anyhow::anyhow!("{e}"))?;
    let job = spec.prepare().map_err(|e| anyhow::anyhow!("{e}"))?;
    eprintln!("precomputing one output of each kind …");
    let outputs = Arc::new(CannedOutputs::of(&job)?);
    let target = (n_deltas * per_delta + 2) as u64;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let dir = std::env::temp_dir().join(format!("drillid-load-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let store = Store::open(&dir.join("load.sqlite")).await?;
        let state = AppState::start(store.clone(), Settings::default()).await?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let url = format!("http://{}", listener.local_addr()?);
        let server = tokio::spawn(async move { axum::serve(listener, app(state)).await });

        // Every body is JSON, as the service requires of a body.
        let mut json = reqwest::header::HeaderMap::new();
        json.insert(
            reqwest::header::CONTENT_TYPE,
            reqwest::header::HeaderValue::from_static("application/json"),
        );
        let http = reqwest::Client::builder().default_headers(json).build()?;
        for _ in 0..n_jobs {
            let submitted = http.post(format!("{url}/v1/jobs")).body(spec_text.clone()).send().await?;
            anyhow::ensure!(submitted.status().as_u16() == 201, "submit: {}", submitted.text().await?);
        }
        eprintln!(
            "{n_workers} fake workers, {n_jobs} job(s) of {n_deltas} deltas × {per_delta} realizations in batches \
             of {batch} (until {target} realizations are stored)"
        );

        let stored = Arc::new(AtomicU64::new(0));
        let deadline = Instant::now() + Duration::from_secs(300);
        let started = Instant::now();
        let mut handles = Vec::new();
        for w in 0..n_workers {
            let (url, outputs, stored) = (url.clone(), outputs.clone(), stored.clone());
            handles.push(tokio::spawn(async move {
                // Every body is JSON, as the service requires of a body.
        let mut json = reqwest::header::HeaderMap::new();
        json.insert(
            reqwest::header::CONTENT_TYPE,
            reqwest::header::HeaderValue::from_static("application/json"),
        );
        let http = reqwest::Client::builder().default_headers(json).build()?;
                let worker_id = format!("load-{w}");
                let mut claims = Vec::new();
                let mut uploads = Vec::new();
                while stored.load(Ordering::Relaxed) < target && Instant::now() < deadline {
                    let request = ClaimRequest {
                        worker_id: worker_id.clone(),
                        host: "bench".into(),
                        build: "bench".into(),
                        numerics: shared::numerics::fingerprint().into(),
                        threads: 1,
                        protocol: PROTOCOL_VERSION,
                        known_jobs: Vec::new(),
                    };
                    let t0 = Instant::now();
                    let response: ClaimResponse = http
                        .post(format!("{url}/v1/work/claim"))
                        .body(serde_json::to_vec(&request)?)
                        .send()
                        .await?
                        .json()
                        .await?;
                    claims.push(t0.elapsed());
                    let Some(b) = response.batch else {
                        tokio::time::sleep(Duration::from_millis(2)).await;
                        continue;
                    };
                    let body = outputs.upload_body(&worker_id, b.attempt, &b.tasks);
                    let t1 = Instant::now();
                    let r = http
                        .post(format!("{url}/v1/work/batches/{}/result", b.batch_id))
                        .body(body)
                        .send()
                        .await?;
                    let status = r.status();
                    let text = r.text().await?;
                    uploads.push(t1.elapsed());
                    anyhow::ensure!(status.is_success(), "upload {status}: {text}");
                    stored.fetch_add(b.tasks.len() as u64, Ordering::Relaxed);
                }
                anyhow::Ok((claims, uploads))
            }));
        }
        let mut claims = Vec::new();
        let mut uploads = Vec::new();
        for h in handles {
            let (c, u) = h.await??;
            claims.extend(c);
            uploads.extend(u);
        }
        let elapsed = started.elapsed();
        claims.sort();
        uploads.sort();
        let n = stored.load(Ordering::Relaxed);
        println!("realizations stored: {n} in {:.2} s = {:.0} realizations/s", elapsed.as_secs_f64(), n as f64 / elapsed.as_secs_f64());
        println!(
            "claims: {} — p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            claims.len(),
            quantile_ms(&claims, 0.5),
            quantile_ms(&claims, 0.99),
            quantile_ms(&claims, 1.0)
        );
        println!(
            "uploads: {} — p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            uploads.len(),
            quantile_ms(&uploads, 0.5),
            quantile_ms(&uploads, 0.99),
            quantile_ms(&uploads, 1.0)
        );
        let metrics = http.get(format!("{url}/metrics")).send().await?.text().await?;
        for name in ["drillid_claim_seconds", "drillid_upload_seconds", "drillid_upload_write_seconds"] {
            let (p50, p99, mean) = server_quantiles(&metrics, name);
            println!("server {name}: mean {:.2} ms, p50 ≤ {p50} s, p99 ≤ {p99} s (bucket bounds)", mean * 1e3);
        }
        server.abort();
        store.close().await;
        let _ = std::fs::remove_dir_all(&dir);
        anyhow::Ok(())
    })
}
