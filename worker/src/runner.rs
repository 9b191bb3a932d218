//! The pull loop of a worker: claim batches from the coordinator, run
//! `--threads` realizations at once, heartbeat while running, upload the outputs.
//!
//! - Tasks, not batches, fill the threads: a batch's tasks run in parallel, and a new
//!   batch is claimed as soon as a thread would otherwise fall idle.
//! - The coordinator unreachable: every call retries with exponential backoff and
//!   jitter; after `--death-timeout` seconds without contact the worker exits (error).
//! - A heartbeat answered "stop" (job cancelled, batch no longer needed) or 409 (the
//!   lease was lost to another attempt) abandons the batch.
//! - SIGTERM or ctrl-c drains: stop claiming and hand back every held batch at once (it
//!   is offered to other workers right away, not after its lease). Tasks not started
//!   are dropped; a batch whose every task had started is finished and uploaded — stored
//!   if nobody claimed it meanwhile, refused (409) if somebody did; then exit 0. A
//!   second signal exits at once (0).
//! - `--exit-when-idle`: exit 0 once the coordinator has no active job left (the
//!   work-queue pattern of a Kubernetes Job, or a test).

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use rand::RngExt;
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore, watch};
use tokio::task::JoinSet;

use shared::identification::{RealizationOutput, Task};
use shared::job::{JobSpec, PreparedJob};
use shared::model::SimulationError;
use shared::model::realization::Record;
use shared::numerics::{SelfTest, self_test};
use shared::secret::Secret;

use crate::client::protocol::WireOutput;
use crate::client::protocol::{
    Action, Batch, ClaimRequest, ClaimResponse, FailRequest, LeaseRequest, PROTOCOL_VERSION,
    TaskOutput, UploadRequest,
};
use crate::client::{CallError, Client, jitter};

/// Options of `worker --coordinator URL`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Base URL of the coordinator, e.g. http://10.0.0.5:8080.
    #[arg(long, env = "DRILLID_COORDINATOR", value_parser = coordinator_url)]
    pub coordinator: Option<String>,
    /// Realizations run at once (default: all cores).
    #[arg(long, env = "DRILLID_THREADS")]
    pub threads: Option<usize>,
    /// Bearer token of the worker protocol (prefer --token-file: a command line and an
    /// environment are visible to other processes).
    #[arg(long, env = "DRILLID_WORKER_TOKEN", hide_env_values = true)]
    pub token: Option<Secret>,
    /// The worker token read from this file (trimmed, one token), so that it is in no
    /// environment or command line; not with --token.
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<std::path::PathBuf>,
    /// CA certificates (PEM) trusted besides the system's roots: for a coordinator serving
    /// HTTPS with a certificate of a private CA (docs/api.md, "Transport").
    #[arg(long, value_name = "PEM", env = "DRILLID_CA_CERT")]
    pub ca_cert: Option<std::path::PathBuf>,
    /// Exit (with an error) after this many seconds without contact with the coordinator.
    #[arg(long, default_value = "60", value_parser = positive_seconds)]
    pub death_timeout: Duration,
    /// Exit 0 as soon as the coordinator has no active job left.
    #[arg(long)]
    pub exit_when_idle: bool,
    /// This worker's id (default: HOST-PID-RANDOM).
    #[arg(long)]
    pub worker_id: Option<String>,
    /// Logs on stderr as JSON lines.
    #[arg(long)]
    pub log_json: bool,
    /// Print this build's numerics fingerprint (docs/api.md, "Numerics") and exit.
    #[arg(long)]
    pub print_numerics: bool,
    /// For the tests of the refusal only: run the self-test one ulp off, so that this
    /// worker's fingerprint differs from its build's (its simulations are unchanged).
    #[arg(long, hide = true)]
    pub test_perturb_numerics: bool,
}

/// `--coordinator`: an http(s) URL, without its trailing `/`.
fn coordinator_url(text: &str) -> Result<String, String> {
    crate::client::check_base(text)
        .map_err(|_| "expected an http:// URL with a host, e.g. http://10.0.0.5:8080".to_string())
}

/// `--death-timeout`: seconds, within the bounds of [`shared::protocol::checked_seconds`]
/// (a huge value is a usage error, not a panic).
fn positive_seconds(text: &str) -> Result<Duration, String> {
    let seconds = text
        .trim()
        .parse::<f64>()
        .map_err(|_| format!("expected a number of seconds, got '{text}'"))?;
    shared::protocol::checked_seconds(seconds)
}

/// How long a draining worker waits for the answer of a request already sent (a claim
/// the coordinator may have granted) before it lets it go.
const HAND_BACK_WAIT: Duration = Duration::from_secs(10);

/// Prepared jobs kept (a worker rarely sees more than one or two at a time).
const JOB_CACHE: usize = 16;

/// `worker --coordinator URL`: the pull loop, until drained (SIGTERM, ctrl-c), idle with
/// `--exit-when-idle` (both exit 0), or the coordinator unreachable past the death
/// timeout (an error); `--print-numerics` prints the fingerprint instead.
pub fn run(args: RunArgs) -> Result<()> {
    let mode = if args.test_perturb_numerics {
        SelfTest::OneUlpOff
    } else {
        SelfTest::Exact
    };
    if args.print_numerics {
        println!("{}", self_test(mode));
        return Ok(());
    }
    let url = args.coordinator.clone().ok_or_else(|| {
        anyhow!("--coordinator URL is required (or use `worker simulate` / `worker modes`)")
    })?;
    init_logging(args.log_json);
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let token = worker_token(&args)?;
    let client = Client::new(&url, token, args.death_timeout, args.ca_cert.as_deref())?;
    let host = hostname();
    let worker_id = args.worker_id.clone().unwrap_or_else(|| {
        format!(
            "{host}-{}-{:04x}",
            std::process::id(),
            rand::rng().random::<u16>()
        )
    });
    let numerics = self_test(mode);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .max_blocking_threads(threads + 4)
        .enable_all()
        .build()?;
    let shared = Arc::new(Shared {
        client,
        worker_id,
        host,
        numerics,
        threads,
        permits: Arc::new(Semaphore::new(threads)),
        queued: AtomicUsize::new(0),
        wake: Notify::new(),
        drain: watch::channel(false).0,
        jobs: Mutex::new(HashMap::new()),
        held: Mutex::new(HashMap::new()),
    });
    let outcome = runtime.block_on(main_loop(shared, args.exit_when_idle));
    // Simulations still running after a hard stop cannot be interrupted: do not wait.
    runtime.shutdown_timeout(Duration::from_millis(200));
    outcome
}

/// The token of `--token` (DRILLID_WORKER_TOKEN) or of `--token-file`, never both: a
/// file keeps it out of the process's environment and command line (docs/api.md,
/// "Tokens"). Errors name the file, never the token.
fn worker_token(args: &RunArgs) -> Result<Option<String>> {
    let direct = args
        .token
        .as_ref()
        .map(|t| t.0.trim())
        .filter(|t| !t.is_empty());
    let Some(path) = &args.token_file else {
        return Ok(direct.map(str::to_string));
    };
    if direct.is_some() {
        anyhow::bail!(
            "--token-file {} and --token (DRILLID_WORKER_TOKEN) are both given: give the worker \
             token one way",
            path.display()
        );
    }
    let file = drillid_client::read_token_file("--token-file", path).map_err(anyhow::Error::msg)?;
    if file.shared {
        tracing::warn!(file = %path.display(), "--token-file: the token file is accessible to group or others; `chmod 600` it");
    }
    Ok(Some(file.token))
}

fn init_logging(json: bool) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown-host".into())
}

fn build() -> String {
    shared::identification::build_string("worker", env!("CARGO_PKG_VERSION"))
}

struct Shared {
    client: Client,
    worker_id: String,
    host: String,
    /// The fingerprint of this process's self-test, sent with every claim.
    numerics: String,
    threads: usize,
    /// One permit per thread: a task runs while it holds one.
    permits: Arc<Semaphore>,
    /// Tasks of held batches that have not started yet.
    queued: AtomicUsize,
    /// The main loop's doorbell: a task started or ended, a batch ended.
    wake: Notify,
    /// true once draining.
    drain: watch::Sender<bool>,
    jobs: Mutex<HashMap<String, Arc<PreparedJob>>>,
    /// Held batches and their attempt, for a hard stop.
    held: Mutex<HashMap<i64, i64>>,
}

impl Shared {
    fn lease(&self, attempt: i64) -> LeaseRequest {
        LeaseRequest {
            worker_id: self.worker_id.clone(),
            attempt,
        }
    }

    fn draining(&self) -> bool {
        *self.drain.borrow()
    }
}

/// A fatal condition: the worker exits.
type Fatal = anyhow::Error;

async fn main_loop(shared: Arc<Shared>, exit_when_idle: bool) -> Result<()> {
    let mut signals = Signals::new()?;
    let mut batches: JoinSet<Result<(), Fatal>> = JoinSet::new();
    let mut idle_until: Option<tokio::time::Instant> = None;
    tracing::info!(
        coordinator = shared.client.base(),
        worker = %shared.worker_id,
        threads = shared.threads,
        numerics = %shared.numerics,
        build = %build(),
        "worker started"
    );
    loop {
        if shared.draining() {
            if batches.is_empty() {
                tracing::info!("drained; exiting");
                return Ok(());
            }
        } else if may_claim(&shared, idle_until) {
            let request = claim_request(&shared);
            let claim = shared.client.claim(&request);
            tokio::pin!(claim);
            let claimed = tokio::select! {
                r = &mut claim => r,
                s = signals.next() => {
                    on_signal(&shared, s).await?;
                    // The coordinator may have granted the claim already: take its answer
                    // (for a while) and hand the batch straight back, rather than leave it
                    // leased to nobody until its lease expires.
                    if let Ok(Ok(ClaimResponse { batch: Some(batch), .. })) =
                        tokio::time::timeout(HAND_BACK_WAIT, claim).await
                    {
                        tracing::info!(batch = batch.batch_id, "handing the batch back (draining)");
                        hand_back(&shared, &batch).await?;
                    }
                    continue;
                }
            };
            let response = match claimed {
                Ok(response) => response,
                Err(e @ (CallError::Unreachable { .. } | CallError::Tls(_))) => {
                    return Err(e.into());
                }
                // A refused claim (another protocol, numerics the coordinator does not
                // admit) says why in its JSON body: show its message, not the JSON.
                Err(CallError::Conflict(body)) => {
                    let message = serde_json::from_str::<serde_json::Value>(&body)
                        .ok()
                        .and_then(|v| v["error"].as_str().map(str::to_string))
                        .unwrap_or(body);
                    return Err(anyhow!("the coordinator refused the claim: {message}"));
                }
                Err(e) => return Err(anyhow!(e).context("the coordinator refused the claim")),
            };
            match response.batch {
                Some(batch) => {
                    idle_until = None;
                    start_batch(&shared, &mut batches, batch);
                    continue;
                }
                None => {
                    if exit_when_idle && response.active_jobs == 0 && batches.is_empty() {
                        tracing::info!("no work left; exiting (--exit-when-idle)");
                        return Ok(());
                    }
                    let wait = jitter(Duration::from_millis(response.retry_after_ms.max(100)));
                    idle_until = Some(tokio::time::Instant::now() + wait);
                }
            }
        }
        let idle_wait = async {
            match idle_until {
                Some(t) => tokio::time::sleep_until(t).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = shared.wake.notified() => {}
            _ = idle_wait => {}
            Some(done) = batches.join_next(), if !batches.is_empty() => {
                match done {
                    Ok(Ok(())) => {}
                    Ok(Err(fatal)) => return Err(fatal),
                    Err(e) if e.is_panic() => return Err(anyhow!("a batch panicked: {e}")),
                    Err(_) => {}
                }
            }
            s = signals.next() => on_signal(&shared, s).await?,
        }
    }
}

/// Whether to claim now: a thread would otherwise fall idle, and the coordinator's
/// "nothing to do, ask again later" has run out.
fn may_claim(shared: &Shared, idle_until: Option<tokio::time::Instant>) -> bool {
    let idle_threads = shared
        .permits
        .available_permits()
        .saturating_sub(shared.queued.load(Ordering::SeqCst));
    idle_threads > 0 && idle_until.is_none_or(|t| t <= tokio::time::Instant::now())
}

/// The claim of this worker, naming the jobs whose spec it holds.
fn claim_request(shared: &Shared) -> ClaimRequest {
    ClaimRequest {
        worker_id: shared.worker_id.clone(),
        host: shared.host.clone(),
        build: build(),
        numerics: shared.numerics.clone(),
        threads: shared.threads,
        protocol: PROTOCOL_VERSION,
        known_jobs: shared
            .jobs
            .lock()
            .expect("jobs lock")
            .keys()
            .cloned()
            .collect(),
    }
}

/// Hold a claimed batch and run it in the background.
fn start_batch(shared: &Arc<Shared>, batches: &mut JoinSet<Result<(), Fatal>>, batch: Batch) {
    tracing::info!(
        batch = batch.batch_id,
        attempt = batch.attempt,
        job = %batch.job_id,
        tasks = batch.tasks.len(),
        "claimed"
    );
    shared.queued.fetch_add(batch.tasks.len(), Ordering::SeqCst);
    shared
        .held
        .lock()
        .expect("held lock")
        .insert(batch.batch_id, batch.attempt);
    batches.spawn(run_batch(shared.clone(), batch));
}

/// First signal: drain. Second: hand back everything and exit.
async fn on_signal(shared: &Arc<Shared>, count: usize) -> Result<()> {
    if count == 1 {
        tracing::info!(
            "signal: draining (no new claims; every batch handed back at once; a batch whose tasks \
             have all started is finished and uploaded unless claimed again meanwhile)"
        );
        shared.drain.send_replace(true);
        shared.wake.notify_one();
        return Ok(());
    }
    tracing::warn!("second signal: handing back every batch and exiting");
    let held: Vec<(i64, i64)> = shared.held.lock().expect("held lock").drain().collect();
    for (batch_id, attempt) in held {
        let lease = shared.lease(attempt);
        let _ = tokio::time::timeout(
            Duration::from_secs(2),
            shared.client.release(batch_id, &lease),
        )
        .await;
    }
    std::process::exit(0);
}

/// The job of a batch, prepared once per job id.
async fn prepared(shared: &Shared, batch: &Batch) -> Result<Arc<PreparedJob>, Unprepared> {
    if let Some(job) = shared.jobs.lock().expect("jobs lock").get(&batch.job_id) {
        return Ok(job.clone());
    }
    let spec = batch
        .spec
        .as_ref()
        .ok_or(Unprepared::NoSpec)?
        .get()
        .to_string();
    let job =
        tokio::task::spawn_blocking(move || JobSpec::from_json(&spec).and_then(|s| s.prepare()))
            .await
            .map_err(|e| Unprepared::Invalid(e.to_string()))?
            .map_err(|e| Unprepared::Invalid(format!("preparing the job: {e}")))?;
    let job = Arc::new(job);
    let mut jobs = shared.jobs.lock().expect("jobs lock");
    if jobs.len() >= JOB_CACHE {
        jobs.clear();
    }
    jobs.insert(batch.job_id.clone(), job.clone());
    Ok(job)
}

/// Why a batch's job is not at hand.
enum Unprepared {
    /// The claim said the job was known, and it has since left the cache: hand the batch
    /// back; the next claim, not listing the job, gets its spec.
    NoSpec,
    /// The spec does not prepare on this worker (a different build?).
    Invalid(String),
}

type TaskResult = Result<(RealizationOutput, Record), SimulationError>;

enum TaskEnd {
    Ran(Task, Box<TaskResult>),
    /// Not started: the batch was stopped, or the worker drains and the batch had not begun.
    Skipped,
}

/// Run one batch to its end: upload, hand back, report a failure, or abandon.
async fn run_batch(shared: Arc<Shared>, batch: Batch) -> Result<(), Fatal> {
    let outcome = run_batch_inner(&shared, &batch).await;
    shared
        .held
        .lock()
        .expect("held lock")
        .remove(&batch.batch_id);
    shared.wake.notify_one();
    outcome
}

/// The steps of a batch: its job; its tasks, under a heartbeat; then what their ends call
/// for (abandon, hand back, report the failure, or upload).
async fn run_batch_inner(shared: &Arc<Shared>, batch: &Batch) -> Result<(), Fatal> {
    let Some(job) = job_of(shared, batch).await? else {
        return Ok(());
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let (done_tx, done_rx) = watch::channel(false);
    let heartbeat = tokio::spawn(heartbeat_loop(
        shared.clone(),
        batch.batch_id,
        batch.attempt,
        batch.heartbeat_ms,
        stop_tx,
        done_rx,
    ));
    let started_at = Instant::now();
    let ran = run_tasks(shared, batch, &job, &stop_rx).await?;
    // Ended between beats, not aborted: a heartbeat or a release in flight gets its
    // answer, so the coordinator's view of the lease and the worker's agree.
    done_tx.send_replace(true);
    if let Ok(Err(fatal)) = heartbeat.await {
        return Err(fatal);
    }
    if *stop_rx.borrow() {
        tracing::info!(batch = batch.batch_id, "batch abandoned (told to stop)");
        return Ok(());
    }
    if ran.skipped {
        // Usually handed back already by the heartbeat loop; this is for a drain that
        // came before its first beat. A no-op if another attempt holds the batch now.
        tracing::info!(batch = batch.batch_id, "handing the batch back (draining)");
        return hand_back(shared, batch).await;
    }
    match outputs(ran.ends) {
        Ok(outputs) => upload(shared, batch, outputs, started_at).await,
        Err((task, error)) => {
            tracing::error!(batch = batch.batch_id, ?task, error = %error, "simulation failed");
            fail(shared, batch, Some(task), error.to_string()).await
        }
    }
}

/// The prepared job of `batch`; None once the batch has been handed back (its job left
/// the cache) or reported failed (its spec does not prepare on this worker).
async fn job_of(shared: &Arc<Shared>, batch: &Batch) -> Result<Option<Arc<PreparedJob>>, Fatal> {
    let unprepared = match prepared(shared, batch).await {
        Ok(job) => return Ok(Some(job)),
        Err(unprepared) => unprepared,
    };
    shared.queued.fetch_sub(batch.tasks.len(), Ordering::SeqCst);
    match unprepared {
        Unprepared::NoSpec => hand_back(shared, batch).await?,
        Unprepared::Invalid(error) => {
            tracing::error!(batch = batch.batch_id, error = %error, "cannot run the batch");
            fail(shared, batch, None, error).await?;
        }
    }
    Ok(None)
}

/// What the tasks of a batch came to.
struct Ran {
    /// Per task, in the batch's order; None for those not waited for (a drain).
    ends: Vec<Option<TaskEnd>>,
    /// Some task was not started: told to stop, or draining.
    skipped: bool,
}

/// Start every task of the batch (each waits for a thread) and collect their ends.
/// Draining, stop waiting at the first task that was not started: the batch cannot be
/// completed and the worker is leaving, so its running tasks are not waited for (their
/// threads end with the process).
async fn run_tasks(
    shared: &Arc<Shared>,
    batch: &Batch,
    job: &Arc<PreparedJob>,
    stop: &watch::Receiver<bool>,
) -> Result<Ran, Fatal> {
    let n = batch.tasks.len();
    let started = Arc::new(AtomicUsize::new(0));
    let mut tasks = JoinSet::new();
    for (k, &task) in batch.tasks.iter().enumerate() {
        let slot = TaskSlot {
            shared: shared.clone(),
            job: job.clone(),
            batch_id: batch.batch_id,
            started: started.clone(),
            of: n,
            stop: stop.clone(),
            drain: shared.drain.subscribe(),
        };
        tasks.spawn(async move { (k, slot.run(task).await) });
    }
    let mut ends: Vec<Option<TaskEnd>> = (0..n).map(|_| None).collect();
    let mut skipped = false;
    while let Some(joined) = tasks.join_next().await {
        let (k, end) = joined.map_err(|e| anyhow!("a task panicked: {e}"))?;
        if matches!(end, TaskEnd::Skipped) {
            skipped = true;
            if shared.draining() {
                break;
            }
        }
        ends[k] = Some(end);
    }
    Ok(Ran { ends, skipped })
}

/// One task of a batch, waiting for a thread.
struct TaskSlot {
    shared: Arc<Shared>,
    job: Arc<PreparedJob>,
    batch_id: i64,
    /// How many tasks of the batch have started, out of `of`.
    started: Arc<AtomicUsize>,
    of: usize,
    stop: watch::Receiver<bool>,
    drain: watch::Receiver<bool>,
}

impl TaskSlot {
    /// Told to stop, or draining: a task not started is not started.
    fn give_up(&self) -> bool {
        *self.stop.borrow() || *self.drain.borrow()
    }

    /// A thread's permit, unless the task is given up first.
    async fn permit(&mut self) -> Option<OwnedSemaphorePermit> {
        loop {
            if self.give_up() {
                return None;
            }
            tokio::select! {
                p = self.shared.permits.clone().acquire_owned() => return p.ok(),
                _ = self.stop.changed() => {}
                _ = self.drain.changed() => {}
            }
        }
    }

    /// Simulate `task` on a blocking thread once a permit is held.
    async fn run(mut self, task: Task) -> TaskEnd {
        let permit = self.permit().await;
        self.shared.queued.fetch_sub(1, Ordering::SeqCst);
        let end = match permit {
            Some(permit) if !self.give_up() => {
                if self.started.fetch_add(1, Ordering::SeqCst) + 1 == self.of {
                    tracing::info!(batch = self.batch_id, "every task of the batch started");
                }
                let job = self.job.clone();
                let result = tokio::task::spawn_blocking(move || job.run(task)).await;
                drop(permit);
                let result = result.unwrap_or_else(|e| {
                    Err(SimulationError::Window(format!(
                        "the simulation thread died: {e}"
                    )))
                });
                TaskEnd::Ran(task, Box::new(result))
            }
            _ => TaskEnd::Skipped,
        };
        self.shared.wake.notify_one();
        end
    }
}

/// The wire outputs of a batch whose every task ran, or its first failure.
fn outputs(ends: Vec<Option<TaskEnd>>) -> Result<Vec<TaskOutput>, (Task, SimulationError)> {
    let mut outputs = Vec::with_capacity(ends.len());
    for end in ends.into_iter().flatten() {
        let TaskEnd::Ran(task, result) = end else {
            continue;
        };
        let (output, record) = (*result).map_err(|error| (task, error))?;
        outputs.push(TaskOutput {
            task,
            output: WireOutput::from_output(&output),
            record: (task == Task::Deterministic).then_some(record),
        });
    }
    Ok(outputs)
}

async fn upload(
    shared: &Shared,
    batch: &Batch,
    outputs: Vec<TaskOutput>,
    started_at: Instant,
) -> Result<(), Fatal> {
    let seconds = started_at.elapsed().as_secs_f64();
    let req = UploadRequest {
        worker_id: shared.worker_id.clone(),
        attempt: batch.attempt,
        outputs,
    };
    match shared.client.upload(batch.batch_id, &req).await {
        Ok(r) => {
            tracing::info!(
                batch = batch.batch_id,
                stored = r.stored,
                duplicates = r.duplicates,
                seconds,
                "uploaded"
            );
            Ok(())
        }
        other => report(other.map(|_| ()), batch.batch_id, "upload"),
    }
}

/// Hand the batch back (release): offered to other workers at once.
async fn hand_back(shared: &Shared, batch: &Batch) -> Result<(), Fatal> {
    let released = shared
        .client
        .release(batch.batch_id, &shared.lease(batch.attempt))
        .await;
    report(released, batch.batch_id, "release")
}

/// Report the batch failed (a failed attempt: the coordinator offers it again, and
/// fails its δ at the third).
async fn fail(
    shared: &Shared,
    batch: &Batch,
    task: Option<Task>,
    error: String,
) -> Result<(), Fatal> {
    let req = FailRequest {
        worker_id: shared.worker_id.clone(),
        attempt: batch.attempt,
        task,
        error,
    };
    report(
        shared.client.fail(batch.batch_id, &req).await,
        batch.batch_id,
        "fail",
    )
}

/// Log the end of a call whose failure only costs this batch; unreachable is fatal.
fn report<T>(result: Result<T, CallError>, batch_id: i64, what: &str) -> Result<(), Fatal> {
    match result {
        Ok(_) => Ok(()),
        Err(e @ CallError::Unreachable { .. }) => Err(e.into()),
        Err(e) => {
            tracing::warn!(batch = batch_id, error = %e, "{what} not accepted; the batch is dropped");
            Ok(())
        }
    }
}

/// Extend the lease every `period_ms`; flip `stop` when told to stop or when the lease
/// is lost. Unreachable coordinator: fatal. On a drain, hand the batch back at once and
/// stop beating (a beat would lease it again); the batch's calls are serialized here, so
/// a beat in flight cannot undo the hand-back.
async fn heartbeat_loop(
    shared: Arc<Shared>,
    batch_id: i64,
    attempt: i64,
    period_ms: u64,
    stop: watch::Sender<bool>,
    mut done: watch::Receiver<bool>,
) -> Result<(), Fatal> {
    let period = Duration::from_millis(period_ms.max(100));
    let mut drain = shared.drain.subscribe();
    loop {
        if *done.borrow_and_update() {
            return Ok(());
        }
        if !*drain.borrow_and_update() {
            tokio::select! {
                _ = tokio::time::sleep(period) => {}
                _ = drain.changed() => {}
                _ = done.changed() => return Ok(()),
            }
        }
        if *drain.borrow() {
            let released = shared
                .client
                .release(batch_id, &shared.lease(attempt))
                .await;
            if let Ok(r) = &released {
                tracing::info!(
                    batch = batch_id,
                    released = r.released,
                    "batch handed back (draining)"
                );
            }
            return report(released, batch_id, "release");
        }
        match shared
            .client
            .heartbeat(batch_id, &shared.lease(attempt))
            .await
        {
            Ok(r) if r.action == Action::Continue => {}
            Ok(_) => {
                tracing::info!(batch = batch_id, "the coordinator says stop");
                stop.send_replace(true);
                return Ok(());
            }
            Err(e @ CallError::Unreachable { .. }) => {
                stop.send_replace(true);
                return Err(anyhow::Error::new(e).context("heartbeat"));
            }
            Err(e) => {
                tracing::warn!(batch = batch_id, error = %e, "lease lost");
                stop.send_replace(true);
                return Ok(());
            }
        }
    }
}

/// SIGTERM and ctrl-c, counted.
struct Signals {
    count: usize,
    #[cfg(unix)]
    term: tokio::signal::unix::Signal,
}

impl Signals {
    fn new() -> Result<Signals> {
        Ok(Signals {
            count: 0,
            #[cfg(unix)]
            term: tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                .context("installing the SIGTERM handler")?,
        })
    }

    /// Waits for the next signal; returns how many have arrived.
    async fn next(&mut self) -> usize {
        #[cfg(unix)]
        tokio::select! {
            _ = self.term.recv() => {}
            _ = tokio::signal::ctrl_c() => {}
        }
        #[cfg(not(unix))]
        let _ = tokio::signal::ctrl_c().await;
        self.count += 1;
        self.count
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use crate::cli::Cli;

    /// A token given on the command line (or by DRILLID_WORKER_TOKEN) reaches the client
    /// but never a print of the arguments.
    #[test]
    fn the_token_is_hidden_from_debug() {
        let cli = Cli::try_parse_from([
            "worker",
            "--coordinator",
            "http://127.0.0.1:9",
            "--token",
            "w-5e1f-secret",
        ])
        .unwrap();
        let shown = format!("{cli:?}");
        assert!(shown.contains("Secret(<hidden>)"), "{shown}");
        assert!(!shown.contains("w-5e1f-secret"), "{shown}");
        assert_eq!(
            super::worker_token(&cli.run).unwrap().as_deref(),
            Some("w-5e1f-secret")
        );
    }
}
