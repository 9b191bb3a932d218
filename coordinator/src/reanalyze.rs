//! `coordinator reanalyze --db PATH ANALYSIS.json`: another analysis of a done job's
//! stored realizations (docs/api.md, "Reanalysis"), on the database of a coordinator
//! that is not running — the one `coordinator local --db PATH` leaves, or a stopped
//! server's. It runs the service's own reanalysis (the same checks, the same stored
//! analysis, the same result as `POST /v1/jobs/{id}/analyses`), waits for it, writes
//! `OUT/result.json` and the figures, and prints the curve and the time it took. No
//! worker is started: nothing is simulated.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};

use shared::identification::IdentificationResult;

use crate::access::User;
use crate::config::{LogFormat, ReanalyzeArgs, Settings, init_logging};
use crate::lifecycle::JobState;
use crate::state::AppState;
use crate::store::Store;

/// Run `coordinator reanalyze`.
pub fn run(args: ReanalyzeArgs) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(run_async(args))
}

async fn run_async(args: ReanalyzeArgs) -> Result<()> {
    let started = Instant::now();
    let body = std::fs::read_to_string(&args.analysis)
        .with_context(|| format!("reading {}", args.analysis.display()))?;
    if !args.db.exists() {
        bail!("--db {}: no such database", args.db.display());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    init_logging(
        LogFormat::Text,
        Some(std::fs::File::create(args.out.join("coordinator.log"))?),
    );
    let store = Store::open(&args.db)
        .await
        .with_context(|| format!("opening {}", args.db.display()))?;
    let outcome = reanalyze(&store, &args, &body, started).await;
    store.close().await;
    outcome
}

async fn reanalyze(
    store: &Store,
    args: &ReanalyzeArgs,
    body: &str,
    started: Instant,
) -> Result<()> {
    let job = match &args.job {
        Some(id) => store
            .job_by_uid(id)
            .await?
            .ok_or_else(|| anyhow!("--job {id}: no such job in {}", args.db.display()))?,
        None => store
            .list_jobs()
            .await?
            .into_iter()
            .rfind(|j| j.state == JobState::Done)
            .ok_or_else(|| anyhow!("{}: no done job to reanalyse", args.db.display()))?,
    };
    let state = AppState::start(store.clone(), Settings::default()).await?;
    // Whoever can open the database acts for the job's owner.
    let owner = User(job.owner.clone());
    let analyses = state.service.analyses();
    let asked = analyses
        .request(&job.uid, body, &owner)
        .await
        .map_err(|e| anyhow!("{}: {e}", args.analysis.display()))?;
    let number = asked.number;
    let entry = loop {
        let entry = analyses.get(&job.uid, number).await?;
        if entry.state != JobState::Analyzing {
            break entry;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    if entry.state != JobState::Done {
        bail!(
            "analysis {number} of job {} failed: {}",
            job.uid,
            entry.error.unwrap_or_default()
        );
    }
    let text = analyses.result(&job.uid, number).await?;
    let path = args.out.join("result.json");
    std::fs::write(&path, &text).with_context(|| format!("writing {}", path.display()))?;
    let result: IdentificationResult = serde_json::from_str(&text)?;
    crate::local::print_curve(&result);
    crate::local::write_table(&result, &args.out)?;
    let figures = crate::figures::write_all(&result, &args.out)
        .with_context(|| format!("writing the figures under {}", args.out.display()))?;
    println!(
        "analysis {number} of job {}: result {}, {} figures in {}, {:.2} s, nothing simulated",
        job.uid,
        path.display(),
        figures.len(),
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
