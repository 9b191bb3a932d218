//! `coordinator local JOB.json`: the embedded default (docs/api.md). The service runs in this
//! process on a loopback port over an SQLite file, N real `worker` processes talk to it
//! over real HTTP, the job is submitted like any client would, progress is shown on
//! stderr, and the curve, δ_opt, what the sampling of each δ left out and the confidence
//! set of δ_opt are printed at the end. The result is written to `OUT/result.json` and the
//! figures to `OUT/fig*.svg` (the seed's 1–5, the calibration, the terms of L); the logs
//! of the coordinator and the workers go to `OUT/*.log`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use serde_json::Value;

use shared::identification::{DeltaResult, IdentificationResult};
use shared::job::JobSpec;
use shared::stats::calibration::ConfidenceSet;

use crate::client::progress::Progress;
use crate::config::{LocalArgs, LogFormat, Settings, init_logging, seconds};
use crate::http::app;
use crate::state::AppState;
use crate::store::Store;

/// The worker processes of a local run; killed when dropped.
struct Workers {
    children: Vec<Child>,
}

impl Workers {
    fn spawn(program: &Path, url: &str, n: usize, threads: usize, out: &Path) -> Result<Workers> {
        let mut children = Vec::with_capacity(n);
        for k in 0..n {
            let log = std::fs::File::create(out.join(format!("worker-{k}.log")))?;
            let child = Command::new(program)
                .args([
                    "--coordinator",
                    url,
                    "--threads",
                    &threads.to_string(),
                    "--death-timeout",
                    "30",
                ])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .with_context(|| format!("starting the worker {}", program.display()))?;
            children.push(child);
        }
        Ok(Workers { children })
    }

    /// Whether every worker has exited.
    fn all_exited(&mut self) -> bool {
        self.children
            .iter_mut()
            .all(|c| matches!(c.try_wait(), Ok(Some(_))))
    }

    fn kill(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The worker binary: `--worker-bin` (or `DRILLID_WORKER_BIN`), else the `worker` next to
/// this executable, where `cargo build -p coordinator -p worker` and `cargo install` put
/// it. Without one, an error that says how to get one, before anything is created.
fn worker_binary(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        if !p.is_file() {
            bail!(
                "--worker-bin (or DRILLID_WORKER_BIN) {}: no such file",
                p.display()
            );
        }
        return Ok(p.to_path_buf());
    }
    let exe = std::env::current_exe()?;
    let sibling = exe
        .parent()
        .ok_or_else(|| anyhow!("the coordinator executable has no directory"))?
        .join(format!("worker{}", std::env::consts::EXE_SUFFIX));
    if !sibling.is_file() {
        bail!(
            "no worker binary next to {}: build both with \
             `cargo build --release --locked -p coordinator -p worker`, \
             or name one with --worker-bin PATH (or DRILLID_WORKER_BIN)",
            exe.display()
        );
    }
    Ok(sibling)
}

/// `coordinator local JOB.json`: the whole run, on a runtime of its own.
pub fn run(args: LocalArgs) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(run_async(args))
}

async fn run_async(args: LocalArgs) -> Result<()> {
    let worker = worker_binary(args.worker_bin.as_deref())?;
    let text = std::fs::read_to_string(&args.job)
        .with_context(|| format!("reading {}", args.job.display()))?;
    let text = crate::client::inline_record_files(&text, &args.job)?;
    // Refuse an invalid job before starting anything (the service would refuse it too).
    let spec = JobSpec::from_json(&text).map_err(|e| anyhow!("{}: {e}", args.job.display()))?;
    spec.prepare()
        .map_err(|e| anyhow!("{}: {e}", args.job.display()))?;
    if args.workers == 0 {
        bail!("--workers must be at least 1");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    init_logging(
        LogFormat::Text,
        Some(std::fs::File::create(args.out.join("coordinator.log"))?),
    );

    let (db, temporary) = match &args.db {
        Some(p) => (p.clone(), false),
        None => (
            std::env::temp_dir().join(format!(
                "drillid-local-{}-{}.sqlite",
                std::process::id(),
                crate::store::now_ms()
            )),
            true,
        ),
    };
    let store = Store::open(&db)
        .await
        .with_context(|| format!("opening {}", db.display()))?;
    let settings = Settings {
        lease: seconds(args.lease_seconds, "--lease-seconds")?,
        ..Settings::default()
    };
    let state = AppState::start(store.clone(), settings).await?;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let url = format!("http://{}", listener.local_addr()?);
    tracing::info!("listening on {url}");
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        axum::serve(listener, app(state))
            .with_graceful_shutdown(async {
                let _ = stop_rx.await;
            })
            .await
    });

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = args.threads.unwrap_or((cores / args.workers).max(1));
    eprintln!(
        "coordinator on {url} ({}), {} worker(s) × {threads} thread(s); logs in {}",
        db.display(),
        args.workers,
        args.out.display()
    );
    let mut workers = Workers::spawn(&worker, &url, args.workers, threads, &args.out)?;

    let outcome = tokio::select! {
        r = drive(&url, &text, &args.out, &mut workers) => r,
        _ = tokio::signal::ctrl_c() => Err(anyhow!("interrupted")),
    };
    workers.kill();
    let _ = stop_tx.send(());
    let _ = server.await;
    store.close().await;
    if temporary {
        for suffix in ["", "-wal", "-shm"] {
            let _ = std::fs::remove_file(format!("{}{suffix}", db.display()));
        }
    }
    outcome
}

/// Submit the job, follow it to the end, write and print the result.
async fn drive(url: &str, text: &str, out: &Path, workers: &mut Workers) -> Result<()> {
    let http = reqwest::Client::new();
    let response = http
        .post(format!("{url}/v1/jobs"))
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(text.to_string())
        .send()
        .await?;
    let status = response.status();
    let body: Value = response.json().await?;
    if status.as_u16() != 201 {
        bail!("the job was refused ({status}): {body}");
    }
    let id = body["id"]
        .as_str()
        .ok_or_else(|| anyhow!("no id in {body}"))?
        .to_string();
    let mut progress = Progress::new();
    loop {
        let job: Value = http
            .get(format!("{url}/v1/jobs/{id}"))
            .send()
            .await?
            .json()
            .await?;
        progress.update(&job);
        match job["state"].as_str() {
            Some("done") => break,
            Some("failed") => bail!("the job failed: {}", job["error"]),
            Some("cancelled") => bail!("the job was cancelled"),
            _ => {}
        }
        if workers.all_exited() {
            bail!(
                "every worker exited before the job was done (see {}/worker-*.log)",
                out.display()
            );
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    progress.finish();
    let bytes = http
        .get(format!("{url}/v1/jobs/{id}/result"))
        .send()
        .await?
        .error_for_status()?
        .bytes()
        .await?;
    let path = out.join("result.json");
    std::fs::write(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
    let result: IdentificationResult = serde_json::from_slice(&bytes)?;
    print_curve(&result);
    println!("result: {}", path.display());
    write_table(&result, out)?;
    let figures = crate::figures::write_all(&result, out)
        .with_context(|| format!("writing the figures under {}", out.display()))?;
    println!("figures: {} SVG files in {}", figures.len(), out.display());
    Ok(())
}

/// `result.csv` beside `result.json`: the result as one table (`shared::table`).
pub(crate) fn write_table(result: &IdentificationResult, out: &Path) -> Result<()> {
    let path = out.join("result.csv");
    std::fs::write(&path, shared::table::per_delta_csv(result))
        .with_context(|| format!("writing {}", path.display()))?;
    println!("table: {}", path.display());
    Ok(())
}

/// The curve L(δ) as a table, and δ_opt (and the lines after it).
pub(crate) fn print_curve(result: &IdentificationResult) {
    println!(
        "{:>2} {:>10} {:>6} {:>6} {:>16}",
        "", "delta", "n_s", "n_red", "log_likelihood"
    );
    for p in &result.curve {
        let mark = if p.delta == result.delta_opt {
            "->"
        } else {
            ""
        };
        println!(
            "{mark:>2} {:>10.4} {:>6} {:>6} {:>16.6}",
            p.delta, p.n_s, p.n_red, p.log_likelihood
        );
    }
    println!(
        "delta_opt = {}{}",
        result.delta_opt,
        if result.on_grid_edge {
            " (on the edge of the grid: widen it)"
        } else {
            ""
        }
    );
    for d in &result.deltas {
        if let Some(line) = sampling_line(d) {
            println!("{line}");
        }
    }
    if let Some(set) = &result.confidence_set {
        let grid: Vec<f64> = result.curve.iter().map(|p| p.delta).collect();
        println!("{}", confidence_line(result.delta_opt, set, &grid));
        if let Some(note) = &set.note {
            println!("  the set is {note}");
        }
    }
    if let Some(line) = estimate_line(result) {
        println!("{line}");
    }
    if let Some(line) = floor_line(result) {
        println!("{line}");
    }
    if let Some(line) = choice_line(result) {
        println!("{line}");
    }
}

/// "likelihood auto: learned_summary (mean set on folds 0-4: seed 6.00, common_basis
/// 5.89, learned_summary 5.34; calibrated on folds 5-9)".
fn choice_line(result: &IdentificationResult) -> Option<String> {
    let c = result.likelihood_choice.as_ref()?;
    let name = |l: &shared::stats::density::Likelihood| {
        serde_json::to_value(l)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default()
    };
    let sizes: Vec<String> = c
        .candidates
        .iter()
        .map(|k| format!("{} {:.2}", name(&k.likelihood), k.mean_set_size))
        .collect();
    Some(format!(
        "likelihood auto: {} (mean set on folds 0-{}: {}; calibrated on folds {}-{})",
        name(&c.chosen),
        c.selection_folds.saturating_sub(1),
        sizes.join(", "),
        c.selection_folds,
        c.folds.saturating_sub(1)
    ))
}

/// "delta_hat = 0.0583, 90 % interval 0.041 … 0.079 (coverage 0.91 of the
/// pseudo-experiments); the oracle that saw G_b: 0.0612".
fn estimate_line(result: &IdentificationResult) -> Option<String> {
    let hat = result.delta_hat?;
    let mut line = format!("delta_hat = {hat:.4}");
    if let Some(set) = &result.confidence_set {
        match set.delta_hat_interval {
            Some([a, b]) => line.push_str(&format!(
                ", {} % interval {a:.4} … {b:.4}",
                crate::figures::percent(set.level)
            )),
            None if set.delta_hat_coverage.is_some() => {
                line.push_str(", interval empty (no delta's belt holds it)")
            }
            None => {}
        }
        if let Some(c) = set.delta_hat_coverage {
            line.push_str(&format!(" (coverage {c:.2} of the pseudo-experiments)"));
        }
    }
    if let Some(o) = result.oracle_delta {
        line.push_str(&format!(
            "; an oracle that saw the experiments' G_b: {o:.4}"
        ));
    }
    Some(line)
}

/// "information floor at delta_hat (m = 10): sd >= 0.0077 seeing all of G_b, 0.0134
/// seeing G12 alone (what omega_bit reveals)" — the floor of the grid δ nearest δ̂.
fn floor_line(result: &IdentificationResult) -> Option<String> {
    let at = result.delta_hat.unwrap_or(result.delta_opt);
    let f = result
        .floors
        .iter()
        .min_by(|a, b| (a.delta - at).abs().total_cmp(&(b.delta - at).abs()))?;
    let channels = result
        .summary
        .as_ref()
        .map(|s| s.channels.iter().map(|c| c.name()).collect::<Vec<_>>())
        .unwrap_or_default();
    let applies = if channels.is_empty() {
        String::new()
    } else {
        format!(
            "; the records' channels ({}) carry G11 and G22: the first applies",
            channels.join(", ")
        )
    };
    Some(format!(
        "information floor at delta = {} ({} record{}): sd >= {:.4} seeing all of G_b, \
         {:.4} seeing G12 alone (what omega_bit reveals){applies}",
        f.delta,
        f.records,
        if f.records == 1 { "" } else { "s" },
        f.all_g,
        f.g12
    ))
}

/// "delta_opt = 0.06, 90 % confidence set 0.03 … 0.09 (calibrated on 2 400
/// pseudo-experiments, coverage 0.91)"; "… set empty (…)" when no δ accepts it.
fn confidence_line(delta_opt: f64, set: &ConfidenceSet, grid: &[f64]) -> String {
    let groups = if set.group_size > 1 {
        format!(" of {} germs each", set.group_size)
    } else {
        String::new()
    };
    format!(
        "delta_opt = {}, {} (calibrated on {} pseudo-experiments{groups}, coverage {:.2})",
        crate::figures::grid_name(grid, delta_opt),
        crate::figures::confidence_phrase(set, grid),
        crate::figures::grouped(set.pseudo_experiments),
        set.coverage
    )
}

/// What the sampling of one δ left out or re-ran, when anything: "delta 0.0400: 3 of
/// 310 drawn stick, 3 rejected, 1 re-run at a finer step, 2 failed (first: #17 …)".
fn sampling_line(d: &DeltaResult) -> Option<String> {
    let mut parts = Vec::new();
    if d.stick > 0 {
        parts.push(format!("{} stick (ω_bit ≤ 0)", d.stick));
    }
    if d.rejected > 0 {
        parts.push(format!("{} rejected", d.rejected));
    }
    if !d.refined_dt.is_empty() {
        let finest = d
            .refined_dt
            .iter()
            .map(|r| r.dt)
            .fold(f64::INFINITY, f64::min);
        parts.push(format!(
            "{} re-run at a finer step (down to dt = {finest:e} s)",
            d.refined_dt.len()
        ));
    }
    if let Some(first) = d.failed.first() {
        parts.push(format!(
            "{} failed (first: realization {}: {})",
            d.failed.len(),
            first.index,
            first.reason
        ));
    }
    if parts.is_empty() {
        return None;
    }
    Some(format!(
        "delta {:.4}: of {} drawn, {}",
        d.analysis.delta,
        d.drawn,
        parts.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    use shared::stats::calibration::Method;

    #[test]
    fn confidence_line_says_the_set_or_that_it_is_empty() {
        let grid: Vec<f64> = (1..=10).map(|k| f64::from(k) / 100.0).collect();
        let mut set = ConfidenceSet {
            level: 0.9,
            deltas: vec![0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09],
            interval: Some([0.03, 0.09]),
            coverage: 0.912,
            pseudo_experiments: 2400,
            group_size: 1,
            method: Method::KeepBasis,
            ordering: Default::default(),
            folds: None,
            contiguous: true,
            note: None,
            delta_hat_interval: None,
            delta_hat_coverage: None,
        };
        assert_eq!(
            confidence_line(0.06, &set, &grid),
            "delta_opt = 0.06, 90 % confidence set 0.03 … 0.09 \
             (calibrated on 2 400 pseudo-experiments, coverage 0.91)"
        );
        set.deltas.clear();
        set.interval = None;
        set.group_size = 3;
        assert_eq!(
            confidence_line(0.1, &set, &grid),
            "delta_opt = 0.10, 90 % confidence set empty \
             (calibrated on 2 400 pseudo-experiments of 3 germs each, coverage 0.91)"
        );
    }
}
