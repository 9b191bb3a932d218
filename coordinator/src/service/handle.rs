//! The service itself: the store, the scheduler and the metrics it keeps in step, the
//! numerics it admits, the background work (upkeep, retention, the end of an
//! analysis). Its operations are in the sibling modules, each an `impl` of its own.

use std::sync::Arc;
use std::time::{Duration, Instant};

use shared::identification::IdentificationResult;
use shared::job::{JobSpec, PreparedJob};

use crate::config::Settings;
use crate::lifecycle::{JobEvent, next_state};
use crate::metrics::Metrics;
use crate::scheduler::{PrepareError, Scheduler};
use crate::store::{JobRow, JobState, Store, StoreError};

/// The service; clones share it.
#[derive(Clone)]
pub struct Service(pub(super) Arc<Parts>);

pub(super) struct Parts {
    pub(super) store: Store,
    pub(super) scheduler: Scheduler,
    pub(super) metrics: Metrics,
    /// The analyses to run, one at a time.
    pub(super) analysis: tokio::sync::mpsc::UnboundedSender<AnalysisRequest>,
    pub(super) lease: Duration,
    /// `--max-share-per-owner`.
    pub(super) max_share_per_owner: f64,
    /// `--retain-days` as an age, and `--keep-results`.
    pub(super) retention: Option<(Duration, bool)>,
    pub(super) numerics: Admitted,
    /// When the upkeep last dropped old claims (unix ms).
    pub(super) last_prune_ms: std::sync::atomic::AtomicI64,
    /// `--worker-death-timeout-seconds`: a worker seen within it is active.
    pub(super) worker_death_timeout: Duration,
    /// The workers whose claims were refused, since the start.
    pub(super) refusals: super::refused::Refusals,
    /// Taken by the analysis queue around each analysis; [`Service::hold_analyses`].
    pub(super) analysis_gate: Arc<tokio::sync::Mutex<()>>,
}

/// The numerics fingerprints a coordinator admits (docs/api.md, "Numerics"): its own,
/// which every job submitted to it is pinned to, and at most one other, admitted
/// knowingly (`--accept-numerics`).
#[derive(Clone, Debug)]
pub struct Admitted {
    /// This build's fingerprint, the one every job submitted here is pinned to.
    pub own: String,
    /// The other fingerprint admitted knowingly (`--accept-numerics`), if any.
    pub accepted: Option<String>,
    /// Both as a JSON array, own first, made once: the claim statement's parameter.
    json: String,
}

impl Admitted {
    /// Admit `own` and, if given, `accepted`.
    pub fn new(own: String, accepted: Option<String>) -> Admitted {
        let list: Vec<&String> = std::iter::once(&own).chain(&accepted).collect();
        let json = serde_json::to_string(&list).expect("strings serialize");
        Admitted {
            own,
            accepted,
            json,
        }
    }

    /// Whether a worker with `fingerprint` may claim: it is `own` or `accepted`.
    pub fn admits(&self, fingerprint: &str) -> bool {
        fingerprint == self.own || self.accepted.as_deref() == Some(fingerprint)
    }

    /// The admitted fingerprints as a JSON array, own first.
    pub fn json(&self) -> &str {
        &self.json
    }
}

/// What the analysis queue runs ([`crate::analysis::run_queue`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnalysisRequest {
    /// The job's own analysis, once every δ has converged: it ends the job (done or
    /// failed). The job's row id.
    Job(i64),
    /// Another analysis of a done job's stored realizations (docs/api.md, "Reanalysis"):
    /// the job's row id and the analysis' number.
    Again {
        /// The job's row id.
        job_id: i64,
        /// The analysis' number (1, 2, …).
        number: i64,
    },
}

/// What a job's own analysis ended with.
pub enum Analysed {
    /// Its result, ready to store.
    Result(Computed),
    /// The spec of its next stage (an adaptive grid's, or racing's).
    Stage(Box<JobSpec>),
}

/// A finished analysis, ready to store: the whole result and its summary (JSON), and
/// (N_red, L) per δ.
pub struct Computed {
    /// The whole result (JSON), served byte for byte by `GET /v1/jobs/{id}/result`.
    pub result: String,
    /// The job view's `result` (JSON, [`summary`]).
    pub summary: String,
    /// (N_red, L(δ)) of each δ in grid order, for its `job_deltas` row.
    pub per_delta: Vec<(i64, f64)>,
}

impl Computed {
    /// Serialize a result of the analysis for [`Store::finish_job`].
    pub fn new(result: &IdentificationResult) -> serde_json::Result<Computed> {
        Ok(Computed {
            result: serde_json::to_string(result)?,
            summary: summary(result).to_string(),
            per_delta: result
                .curve
                .iter()
                .map(|p| (p.n_red as i64, p.log_likelihood))
                .collect(),
        })
    }
}

/// The summary of a result shown in `GET /v1/jobs/{id}` (docs/api.md), as a JSON value:
/// its keys sorted at every depth, as stored by every version (the confidence set's too).
pub fn summary(result: &IdentificationResult) -> serde_json::Value {
    serde_json::to_value(ResultSummary {
        confidence_set: result.confidence_set.as_ref(),
        curve: &result.curve,
        delta_opt: result.delta_opt,
        on_grid_edge: result.on_grid_edge,
    })
    .unwrap_or(serde_json::Value::Null)
}

/// The job view's `result` (docs/api.md, `GET /v1/jobs/{id}`): δ_opt, L(δ) and the
/// confidence set of a done job; its schema is the document's (`GET /v1/openapi.json`).
#[derive(serde::Serialize, schemars::JsonSchema)]
pub struct ResultSummary<'a> {
    /// The Neyman confidence set (null without a calibration).
    #[schemars(with = "Option<ConfidenceSetPart>")]
    pub confidence_set: Option<&'a shared::stats::calibration::ConfidenceSet>,
    /// L(δ) of every grid δ.
    pub curve: &'a [shared::identification::CurvePoint],
    /// The δ of the largest L(δ).
    pub delta_opt: f64,
    /// Whether δ_opt is the first or last grid δ.
    pub on_grid_edge: bool,
}

type ConfidenceSetPart = shared::job::schema::ResultPart<shared::job::schema::ConfidenceSetPart>;

impl Service {
    /// The service over an open store; the analyses to run are sent on `analysis`.
    pub fn new(
        store: Store,
        settings: &Settings,
        analysis: tokio::sync::mpsc::UnboundedSender<AnalysisRequest>,
    ) -> Service {
        let metrics = Metrics::new(store.tally().clone(), settings.worker_death_timeout)
            .with_database(store.path().to_path_buf());
        Service(Arc::new(Parts {
            scheduler: Scheduler::new(settings.lookahead_batches, settings.max_analysis_memory),
            metrics,
            analysis,
            lease: settings.lease,
            max_share_per_owner: settings.max_share_per_owner,
            retention: settings.retention.map(|age| (age, settings.keep_results)),
            numerics: Admitted::new(
                shared::numerics::fingerprint().to_string(),
                settings.accept_numerics.clone(),
            ),
            last_prune_ms: Default::default(),
            worker_death_timeout: settings.worker_death_timeout,
            refusals: Default::default(),
            analysis_gate: Default::default(),
            store,
        }))
    }

    /// Pick up where a previous run stopped: the workers it saw recently count as
    /// active, and the jobs it left `analyzing` are analysed again.
    pub async fn resume(&self) -> Result<(), StoreError> {
        let pinned = self.store().pin_unpinned_jobs(&self.numerics().own).await?;
        if pinned > 0 {
            tracing::warn!(
                jobs = pinned,
                numerics = %self.numerics().own,
                "jobs stored before numerics pins are pinned to this coordinator's fingerprint"
            );
        }
        for w in self.store().workers().await? {
            self.metrics().saw_worker_at(&w.id, w.last_seen);
        }
        for job_id in self.store().jobs_in_state(JobState::Analyzing).await? {
            tracing::info!(
                job = job_id,
                "resuming the analysis of a job left analyzing"
            );
            self.start_analysis(job_id);
        }
        for (job_id, number) in self.store().analyses_analyzing().await? {
            tracing::info!(job = job_id, number, "resuming a reanalysis left analyzing");
            self.queue_analysis(AnalysisRequest::Again { job_id, number });
        }
        Ok(())
    }

    /// Keep the analysis queue from starting an analysis until the guard drops (one
    /// already running finishes first). A test's hook: it sets the store's state
    /// between a job's last upload and its analysis without racing the queue.
    pub async fn hold_analyses(&self) -> tokio::sync::OwnedMutexGuard<()> {
        self.0.analysis_gate.clone().lock_owned().await
    }

    /// The store under the service.
    pub fn store(&self) -> &Store {
        &self.0.store
    }

    /// Admission, output checks and the prepared-job cache.
    pub fn scheduler(&self) -> &Scheduler {
        &self.0.scheduler
    }

    /// The metrics `/metrics` renders.
    pub fn metrics(&self) -> &Metrics {
        &self.0.metrics
    }

    /// The Prometheus text of `/metrics` (no query: docs/api.md).
    pub fn render_metrics(&self) -> String {
        self.metrics().render()
    }

    /// Once a second: checkpoint the WAL (off the writer, which never checkpoints), and
    /// put expired leases back in the queue (claims do it too) so that `/metrics` and the
    /// status pages do not show dead leases as held.
    pub async fn upkeep(&self) {
        if let Err(e) = self.store().checkpoint().await {
            tracing::warn!(error = %e, "WAL checkpoint failed");
        }
        match self.store().expire_leases(crate::store::now_ms()).await {
            Ok(0) => {}
            Ok(n) => {
                tracing::info!(
                    expired = n,
                    "leases expired; their batches are offered again"
                );
                self.metrics().lease_expiries.inc_by(n);
            }
            Err(e) => tracing::warn!(error = %e, "lease upkeep failed"),
        }
        if let Some((age, keep_results)) = self.0.retention {
            self.retain(age, keep_results).await;
        }
        // The claims behind the shares and rates: kept ten minutes, pruned once a minute.
        let now = crate::store::now_ms();
        let last = &self.0.last_prune_ms;
        if now - last.load(std::sync::atomic::Ordering::Relaxed) >= 60_000 {
            last.store(now, std::sync::atomic::Ordering::Relaxed);
            if let Err(e) = self.store().prune_claims().await {
                tracing::warn!(error = %e, "dropping old claims failed");
            }
        }
    }

    /// `--retain-days`: purge the finished jobs older than `age`, each logged, then give
    /// the freed pages back.
    async fn retain(&self, age: Duration, keep_results: bool) {
        let expired = match self.store().expired_jobs(age, keep_results).await {
            Ok(ids) => ids,
            Err(e) => {
                tracing::warn!(error = %e, "retention: listing the expired jobs failed");
                return;
            }
        };
        let mut purged = 0;
        for uid in expired {
            let job = match self.store().job_by_uid(&uid).await {
                Ok(Some(job)) if next_state(job.state, JobEvent::Purge).is_some() => job,
                Ok(_) => continue,
                Err(e) => {
                    tracing::warn!(id = %uid, error = %e, "retention: purge failed");
                    continue;
                }
            };
            match self.purge(&job, keep_results, "retention").await {
                Ok(Some(_)) => purged += 1,
                Ok(None) => {}
                Err(e) => tracing::warn!(id = %uid, error = %e, "retention: purge failed"),
            }
        }
        if purged > 0 {
            self.reclaim("retention").await;
        }
    }

    /// Purge `job` (finished, as read) by `by` (a user, or the retention): its rows
    /// (with `keep_results`, all but its result) go, it is logged, and its prepared form
    /// forgotten. Returns the realizations removed; None when it changed meanwhile.
    pub(super) async fn purge(
        &self,
        job: &JobRow,
        keep_results: bool,
        by: &str,
    ) -> Result<Option<u64>, StoreError> {
        let purged = self
            .store()
            .purge_job(job.id, job.state, keep_results)
            .await?;
        if let Some(realizations) = purged {
            tracing::info!(job = job.id, id = %job.uid, by, realizations, kept_result = keep_results, "job purged");
            self.job_ended(job.id);
        }
        Ok(purged)
    }

    /// Give the freed pages back to the file system after `what` (a purge, the
    /// retention); a failure costs only space.
    pub(super) async fn reclaim(&self, what: &str) {
        match self.store().reclaim().await {
            Ok(pages) => tracing::info!(pages, after = what, "freed pages returned"),
            Err(e) => tracing::warn!(after = what, error = %e, "reclaiming freed pages failed"),
        }
    }

    /// `--max-share-per-owner`.
    pub fn max_share_per_owner(&self) -> f64 {
        self.0.max_share_per_owner
    }

    /// The numerics fingerprints this coordinator admits.
    pub fn numerics(&self) -> &Admitted {
        &self.0.numerics
    }

    /// The prepared form of a job (cached), as its own analysis reads it.
    pub async fn prepared_job(&self, job_id: i64) -> Result<Arc<PreparedJob>, PrepareError> {
        self.prepared(job_id).await
    }

    /// An analysis ended (`outcome`, after `elapsed`): store the result and mark the job
    /// done (unless it was cancelled meanwhile), or fail the job with the error.
    pub async fn analysis_finished(
        &self,
        job_id: i64,
        outcome: anyhow::Result<Computed>,
        started: Instant,
    ) {
        let stored = match outcome {
            Ok(c) => self
                .store_result(job_id, &c)
                .await
                .map_err(anyhow::Error::from),
            Err(e) => Err(e),
        };
        match stored {
            Ok(true) => tracing::info!(
                job = job_id,
                seconds = started.elapsed().as_secs_f64(),
                "job done"
            ),
            Ok(false) => tracing::info!(
                job = job_id,
                "analysis finished after the job was cancelled; dropped"
            ),
            Err(e) => {
                tracing::error!(job = job_id, error = %e, "analysis failed");
                self.analysis_failed(job_id, &format!("analysis: {e}"))
                    .await;
            }
        }
        self.count_analysis(started);
        self.job_ended(job_id);
    }

    /// An analysis (started at `started`) ended, whatever its outcome: the metrics.
    pub(super) fn count_analysis(&self, started: Instant) {
        self.metrics()
            .analysis_seconds
            .observe(started.elapsed().as_secs_f64());
        self.metrics().analyses.inc();
    }

    /// Job `job_id` failed in its analysis, with `error` for its owner.
    pub(super) async fn analysis_failed(&self, job_id: i64, error: &str) {
        let from = JobState::Analyzing;
        let to = next_state(from, JobEvent::Failed).expect("an analysis can fail");
        if let Err(e) = self.store().move_job(job_id, from, to, Some(error)).await {
            tracing::error!(job = job_id, error = %e, "could not mark the job failed");
        }
    }

    /// Store a job's result and mark it done (false: it was cancelled meanwhile). While
    /// the database is full the result waits here, in memory, and the job stays
    /// `analyzing`: the write is tried again, more and more slowly, until space is
    /// freed. (A coordinator stopped meanwhile analyses the job again at its start.)
    async fn store_result(&self, job_id: i64, c: &Computed) -> Result<bool, StoreError> {
        let from = JobState::Analyzing;
        let done = (
            from,
            next_state(from, JobEvent::Analysed).expect("an analysis ends"),
        );
        let mut pause = Duration::from_millis(500);
        loop {
            match self
                .store()
                .finish_job(job_id, done, &c.summary, &c.result, &c.per_delta)
                .await
            {
                Err(e) if e.is_full() => {
                    self.metrics().writes_refused_full.inc();
                    tracing::warn!(job = job_id, error = %e, retry_in_ms = pause.as_millis() as u64,
                        "database full: the result waits in memory, the job stays analyzing");
                    tokio::time::sleep(pause).await;
                    pause = (pause * 2).min(Duration::from_secs(10));
                }
                stored => return stored,
            }
        }
    }

    /// The prepared job of a row id.
    pub(super) async fn prepared(&self, job_id: i64) -> Result<Arc<PreparedJob>, PrepareError> {
        self.scheduler().prepared(self.store(), job_id).await
    }

    /// A job reached an end (done, failed, cancelled): nothing will need its prepared
    /// form again.
    pub(super) fn job_ended(&self, job_id: i64) {
        self.scheduler().forget(job_id);
    }

    /// Queue a job for its own analysis.
    pub(super) fn start_analysis(&self, job_id: i64) {
        self.queue_analysis(AnalysisRequest::Job(job_id));
    }

    /// Queue an analysis.
    pub(super) fn queue_analysis(&self, request: AnalysisRequest) {
        // The receiver lives as long as the service; a send error means it is shutting down
        // and the analysis, still `analyzing`, runs again at the next start.
        let _ = self.0.analysis.send(request);
    }
}
