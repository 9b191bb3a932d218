//! Load: 64 concurrent workers against one real coordinator process
//! for 60 s, over loopback keep-alive connections. The workers claim and upload
//! precomputed valid outputs as fast as they can (no simulation: the coordinator is the
//! thing under load). Afterwards the database must hold exactly the realizations the
//! workers were told were accepted — none lost, none doubled — and no request may have
//! been answered 5xx (or any other error). The p50/p99/max latencies of claims and
//! uploads seen by the workers are printed (`--nocapture`); nothing is timed.
//!
//! `DRILLID_LOAD_SECONDS` (default 60), `DRILLID_LOAD_WORKERS` (default 64) and
//! `DRILLID_LOAD_JOBS` (active jobs, default 2: the claims choose among them by fair
//! share) change the run; `cargo bench -p drillid-tests --bench load` is the in-process benchmark.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use drillid_tests::{CannedOutputs, Coordinator, TempDir, quantile_ms, query};
use shared::identification::Task;
use shared::job::JobSpec;
use shared::protocol::{ClaimRequest, ClaimResponse, PROTOCOL_VERSION, UploadResponse};

use crate::chaos::HEAVY;
use crate::service::bins;

fn env_number(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// 20 δ × 5 000 realizations in batches of 10 per job, the seed's analysis sizes (250
/// frequencies, 10 000 window samples): more work than a minute can do. Job k simulates
/// a few seconds more than the others (`t_end`), so that no two share a stream (docs/api.md,
/// "Reuse across jobs"): every upload here is a job's own, and a duplicate is an error.
fn load_spec(k: u64) -> String {
    let name = format!("load-{k}");
    let t_end = 250 + k;
    let deltas: Vec<String> = (1..=20).map(|k| format!("{}", k as f64 * 0.005)).collect();
    format!(
        r#"{{"name": "{name}", "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001, "t_end": {t_end}}}}},
            "deltas": [{}], "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
            "sampling": {{"batch_size": 10, "min_realizations": 5000, "max_realizations": 5000}}}}"#,
        deltas.join(", ")
    )
}

/// The row key of a task (as the realizations table has it).
fn key(job: &str, task: Task) -> (String, String, i64, i64) {
    let (kind, d, i) = match task {
        Task::Deterministic => ("deterministic", -1, 0),
        Task::Experiment { index } => ("experiment", -1, index as i64),
        Task::Sample { delta_index, index } => ("sample", delta_index as i64, index as i64),
    };
    (job.to_string(), kind.to_string(), d, i)
}

/// What one worker saw.
#[derive(Default)]
struct Seen {
    claims: Vec<Duration>,
    uploads: Vec<Duration>,
    accepted: Vec<(String, String, i64, i64)>,
    stored: u64,
    errors: Vec<String>,
}

async fn worker(
    url: String,
    name: String,
    outputs: Arc<CannedOutputs>,
    deadline: Instant,
) -> anyhow::Result<Seen> {
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(120))
        .build()?;
    let mut seen = Seen::default();
    let claim = serde_json::to_vec(&ClaimRequest {
        worker_id: name.clone(),
        host: "load".into(),
        build: "load".into(),
        numerics: shared::numerics::fingerprint().into(),
        threads: 1,
        protocol: PROTOCOL_VERSION,
        known_jobs: Vec::new(),
    })?;
    while Instant::now() < deadline {
        let t0 = Instant::now();
        let r = http
            .post(format!("{url}/v1/work/claim"))
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(claim.clone())
            .send()
            .await?;
        let status = r.status();
        let bytes = r.bytes().await?;
        seen.claims.push(t0.elapsed());
        if !status.is_success() {
            seen.errors.push(format!(
                "claim {status}: {}",
                String::from_utf8_lossy(&bytes)
            ));
            continue;
        }
        let response: ClaimResponse = serde_json::from_slice(&bytes)?;
        let Some(b) = response.batch else {
            tokio::time::sleep(Duration::from_millis(10)).await;
            continue;
        };
        let body = outputs.upload_body(&name, b.attempt, &b.tasks);
        let t1 = Instant::now();
        let r = http
            .post(format!("{url}/v1/work/batches/{}/result", b.batch_id))
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .body(body)
            .send()
            .await?;
        let status = r.status();
        let bytes = r.bytes().await?;
        seen.uploads.push(t1.elapsed());
        if !status.is_success() {
            seen.errors.push(format!(
                "upload {status}: {}",
                String::from_utf8_lossy(&bytes)
            ));
            continue;
        }
        let accepted: UploadResponse = serde_json::from_slice(&bytes)?;
        if accepted.stored != b.tasks.len() || accepted.duplicates != 0 {
            seen.errors.push(format!(
                "batch {} of {} tasks: {accepted:?}",
                b.batch_id,
                b.tasks.len()
            ));
        }
        seen.stored += accepted.stored as u64;
        seen.accepted
            .extend(b.tasks.iter().map(|&t| key(&b.job_id, t)));
    }
    Ok(seen)
}

#[test]
fn sixty_four_workers_for_a_minute_lose_and_double_nothing() {
    let _heavy = HEAVY.lock().unwrap_or_else(|p| p.into_inner());
    let seconds = env_number("DRILLID_LOAD_SECONDS", 60);
    let n_workers = env_number("DRILLID_LOAD_WORKERS", 64) as usize;
    let n_jobs = env_number("DRILLID_LOAD_JOBS", 2).max(1);
    let b = bins();
    let dir = TempDir::new("load");
    let db = dir.path().join("db.sqlite");
    let mut c = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = c.client();

    // One output of each kind, simulated once (they are valid for every task).
    let spec = load_spec(1);
    let job = JobSpec::from_json(&spec).unwrap().prepare().unwrap();
    let outputs = Arc::new(CannedOutputs::of(&job).unwrap());
    http.submit(&spec);
    for k in 2..=n_jobs {
        http.submit(&load_spec(k));
    }

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let started = Instant::now();
    let deadline = started + Duration::from_secs(seconds);
    let seen: Vec<Seen> = runtime.block_on(async {
        let handles: Vec<_> = (0..n_workers)
            .map(|k| {
                tokio::spawn(worker(
                    c.url.clone(),
                    format!("load-{k}"),
                    outputs.clone(),
                    deadline,
                ))
            })
            .collect();
        let mut seen = Vec::new();
        for h in handles {
            seen.push(h.await.expect("a worker task").expect("a worker's HTTP"));
        }
        seen
    });
    let elapsed = started.elapsed().as_secs_f64();
    drop(runtime);

    let mut claims: Vec<Duration> = seen.iter().flat_map(|s| s.claims.clone()).collect();
    let mut uploads: Vec<Duration> = seen.iter().flat_map(|s| s.uploads.clone()).collect();
    claims.sort();
    uploads.sort();
    let stored: u64 = seen.iter().map(|s| s.stored).sum();
    eprintln!(
        "load: {n_workers} workers, {elapsed:.1} s: {stored} realizations stored = {:.0}/s; \
         claims {} (p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms); uploads {} (p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms)",
        stored as f64 / elapsed,
        claims.len(),
        quantile_ms(&claims, 0.5),
        quantile_ms(&claims, 0.99),
        quantile_ms(&claims, 1.0),
        uploads.len(),
        quantile_ms(&uploads, 0.5),
        quantile_ms(&uploads, 0.99),
        quantile_ms(&uploads, 1.0),
    );
    let errors: Vec<&String> = seen.iter().flat_map(|s| &s.errors).collect();
    assert!(
        errors.is_empty(),
        "{} errors, e.g. {:?}",
        errors.len(),
        &errors[..errors.len().min(5)]
    );
    assert!(stored > 0, "nothing was stored");

    // A graceful stop, then the database itself.
    let status = c.terminate().expect("the coordinator exits on SIGTERM");
    assert!(status.success(), "{status}");
    let mut accepted: Vec<(String, String, i64, i64)> =
        seen.into_iter().flat_map(|s| s.accepted).collect();
    let told = accepted.len();
    accepted.sort();
    let distinct: BTreeSet<_> = accepted.iter().cloned().collect();
    assert_eq!(distinct.len(), told, "a realization was accepted twice");
    let in_db: Vec<(String, String, i64, i64)> = query(
        &db,
        "SELECT j.uid, r.kind, r.delta_index, r.idx FROM realizations r JOIN jobs j ON j.id = r.job_id
         ORDER BY j.uid, r.kind, r.delta_index, r.idx",
    )
    .into_iter()
    .map(|r| (r[0].text().to_string(), r[1].text().to_string(), r[2].int(), r[3].int()))
    .collect();
    assert_eq!(
        in_db.len() as u64,
        stored,
        "stored rows vs. the workers' accepted counts"
    );
    assert!(
        in_db == accepted,
        "the database's realizations are not those the workers were told were accepted"
    );
    // And the bookkeeping of each δ agrees with its rows.
    let mismatched = query(
        &db,
        "SELECT d.job_id, d.delta_index, d.stored, COUNT(r.id) FROM job_deltas d
         LEFT JOIN realizations r ON r.job_id = d.job_id AND r.kind = 'sample' AND r.delta_index = d.delta_index
         GROUP BY d.job_id, d.delta_index HAVING d.stored != COUNT(r.id)",
    );
    assert!(
        mismatched.is_empty(),
        "job_deltas.stored is off: {mismatched:?}"
    );
}
