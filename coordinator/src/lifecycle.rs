//! What happens to a job, its δ candidates and its batches, decided in one place: pure
//! functions from a state and an event to a decision. No SQL, no async, no clock.
//!
//! The store reads the inputs of a decision and applies it in the same transaction
//! ([`crate::store`]); the service ([`crate::service`]) asks for the decision between
//! the two. Submit and upload plan a δ with the same function, [`Planner::plan_delta`]:
//! at submit on an empty prefix, after an upload on the contiguous prefix of stored
//! realizations (failed and rejected ones included, in index order). A plan is a pure
//! function of that prefix, so n_s — and with it the result — does not depend on how
//! many workers ran, how fast, or in which order their batches arrived
//! (docs/method.md §2).
//!
//! - a δ after an upload: [`DeltaDecision`] (converged, more batches, or exhausted);
//! - a batch after a failed attempt: [`FailDecision`] (offered again, or the job fails
//!   with a message naming every attempt);
//! - a job after an event: [`next_state`] over [`JobEvent`], and [`refusal`], the
//!   message of an event its state does not allow.

use std::str::FromStr;

use shared::identification::{Drawn, Plan, Task, max_drawn, plan};
use shared::job::PreparedJob;
use shared::protocol::TaskKind;

/// The states of a job (docs/api.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum JobState {
    /// Stored with its first batches; no batch claimed yet.
    Queued,
    /// A batch was claimed; realizations are coming in.
    Running,
    /// Every δ converged: the analysis runs.
    Analyzing,
    /// The result is stored.
    Done,
    /// A batch failed on its last attempt, a δ ran out of usable realizations, or the
    /// analysis failed (the job's `error` says which).
    Failed,
    /// Cancelled by its owner.
    Cancelled,
}

impl JobState {
    /// Every state, in the order of the lifecycle.
    pub const ALL: [JobState; 6] = [
        JobState::Queued,
        JobState::Running,
        JobState::Analyzing,
        JobState::Done,
        JobState::Failed,
        JobState::Cancelled,
    ];

    /// The name in the `state` column and in the API.
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Analyzing => "analyzing",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    /// Whether the job can still change (not done, failed or cancelled).
    pub fn is_active(self) -> bool {
        matches!(
            self,
            JobState::Queued | JobState::Running | JobState::Analyzing
        )
    }

    /// Whether the job still wants realizations (queued or running).
    pub fn wants_outputs(self) -> bool {
        matches!(self, JobState::Queued | JobState::Running)
    }
}

/// A state name that is not one of the lifecycle's (a corrupt row).
#[derive(Debug, thiserror::Error)]
#[error("unknown {what} state '{name}'")]
pub struct UnknownState {
    what: &'static str,
    name: String,
}

impl FromStr for JobState {
    type Err = UnknownState;
    fn from_str(s: &str) -> Result<Self, UnknownState> {
        JobState::ALL
            .into_iter()
            .find(|state| state.as_str() == s)
            .ok_or_else(|| UnknownState {
                what: "job",
                name: s.to_string(),
            })
    }
}

/// The states of a batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BatchState {
    /// In the queue.
    Pending,
    /// Held by a worker until its lease expires.
    Leased,
    /// Its outputs are stored.
    Done,
    /// No longer needed (its δ converged, or its job ended).
    Cancelled,
}

impl BatchState {
    /// Every state.
    pub const ALL: [BatchState; 4] = [
        BatchState::Pending,
        BatchState::Leased,
        BatchState::Done,
        BatchState::Cancelled,
    ];

    /// The name in the `state` column (and the label of `/metrics`).
    pub fn as_str(self) -> &'static str {
        match self {
            BatchState::Pending => "pending",
            BatchState::Leased => "leased",
            BatchState::Done => "done",
            BatchState::Cancelled => "cancelled",
        }
    }

    /// Whether a worker may still hold or be given the batch.
    pub fn is_open(self) -> bool {
        matches!(self, BatchState::Pending | BatchState::Leased)
    }
}

impl FromStr for BatchState {
    type Err = UnknownState;
    fn from_str(s: &str) -> Result<Self, UnknownState> {
        BatchState::ALL
            .into_iter()
            .find(|state| state.as_str() == s)
            .ok_or_else(|| UnknownState {
                what: "batch",
                name: s.to_string(),
            })
    }
}

/// A batch to create: one fixed task (the deterministic run, a synthetic experiment), or
/// `count` consecutive realizations of one δ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NewBatch {
    /// A task of the job that is not a sample.
    Fixed(Task),
    /// Realizations `first … first + count − 1` of δ #`delta_index`.
    Samples {
        /// The δ's index on the job's grid.
        delta_index: usize,
        /// The first realization index.
        first: usize,
        /// How many realizations.
        count: usize,
    },
}

/// Batches of `batch_size` realizations covering `from … to−1` of δ `delta_index`, the
/// last one shorter if the range does not divide.
fn sample_batches(delta_index: usize, from: usize, to: usize, batch_size: usize) -> Vec<NewBatch> {
    (from..to)
        .step_by(batch_size.max(1))
        .map(|first| NewBatch::Samples {
            delta_index,
            first,
            count: (to - first).min(batch_size),
        })
        .collect()
}

/// Where a δ stands, as stored: the realizations it has batches for, and (conv, failed,
/// stick) of realizations 0 … k−1 — the contiguous prefix, all stored, in index order.
#[derive(Clone, Copy, Debug)]
pub struct DeltaProgress<'a> {
    /// The δ's value (for the messages).
    pub delta: f64,
    /// Realizations 0 … planned−1 have batches.
    pub planned: usize,
    /// The prefix.
    pub drawn: &'a [Drawn],
}

/// What a δ needs next.
#[derive(Clone, Debug, PartialEq)]
pub enum DeltaDecision {
    /// n_s is known; realizations from `consumed` on are never read (their batches can
    /// be cancelled).
    Converged {
        /// The realizations the analysis uses (the usable ones among 0 … consumed−1).
        n_s: usize,
        /// One past the last realization index the analysis reads.
        consumed: usize,
    },
    /// The rule needs realizations 0 … up_to−1: these batches (those not planned yet)
    /// are to be created.
    Enqueue {
        /// The new planned count (never below the old one).
        up_to: usize,
        /// Batches of `planned … up_to−1`.
        batches: Vec<NewBatch>,
    },
    /// The δ ran out of usable realizations within the cap: it cannot be analysed, and the
    /// job fails with this message.
    Exhausted {
        /// What to tell the user (names the δ, its index and the counts).
        message: String,
    },
}

/// The planning policy of a coordinator: the prefix rule with a lookahead.
#[derive(Clone, Copy, Debug)]
pub struct Planner {
    /// Extra batches enqueued beyond what the rule needs now (0: none).
    lookahead_batches: usize,
}

impl Planner {
    /// A planner that enqueues `lookahead_batches` batches beyond what the rule needs.
    pub fn new(lookahead_batches: usize) -> Planner {
        Planner { lookahead_batches }
    }

    /// The one planning function: what δ #`delta_index` of `job` needs, given where it
    /// stands. The prefix rule (`shared::identification::plan`) plus this planner's
    /// lookahead, never past the index cap [`max_drawn`].
    pub fn plan_delta(
        &self,
        job: &PreparedJob,
        delta_index: usize,
        progress: &DeltaProgress,
    ) -> DeltaDecision {
        match plan(job, delta_index, progress.drawn) {
            Plan::Converged { n_s, consumed } => DeltaDecision::Converged { n_s, consumed },
            Plan::NeedMore { up_to } => {
                let batch_size = job.rule.batch_size;
                let up_to =
                    (up_to + self.lookahead_batches * batch_size).min(max_drawn(job, delta_index));
                let batches = if up_to > progress.planned {
                    sample_batches(delta_index, progress.planned, up_to, batch_size)
                } else {
                    Vec::new()
                };
                DeltaDecision::Enqueue { up_to, batches }
            }
            Plan::Exhausted { usable, drawn } => DeltaDecision::Exhausted {
                message: format!(
                    "δ = {} (deltas[{delta_index}]) cannot be analysed: only {usable} of its \
                     first {drawn} realizations are usable (the others failed or were rejected \
                     by sampling.reject), fewer than sampling.min_realizations",
                    progress.delta
                ),
            },
        }
    }

    /// The batches a job starts with — the fixed tasks, then for every δ what
    /// [`Planner::plan_delta`] plans on an empty prefix — and per δ how many
    /// realizations that plans.
    pub fn first_batches(&self, job: &PreparedJob) -> (Vec<NewBatch>, Vec<usize>) {
        let empty = vec![Vec::new(); job.deltas.len()];
        let start = self.plan_start(
            job,
            &StoredWork {
                prefixes: &empty,
                fixed: &[],
            },
        );
        let planned = start.deltas.iter().map(|d| d.planned).collect();
        (start.batches, planned)
    }

    /// What a new job does first, given what its streams already hold (realizations
    /// another job stored, docs/api.md "Reuse across jobs"): the fixed tasks not stored,
    /// then each δ planned by [`Planner::plan_delta`] on its stored prefix, its batches
    /// starting after it. With nothing stored, the job's first batches.
    pub fn plan_start(&self, job: &PreparedJob, stored: &StoredWork) -> Start {
        let mut batches: Vec<NewBatch> = job
            .fixed_tasks()
            .into_iter()
            .filter(|t| !stored.fixed.contains(t))
            .map(NewBatch::Fixed)
            .collect();
        let mut deltas = Vec::with_capacity(job.deltas.len());
        for (d, delta) in job.deltas.iter().enumerate() {
            let drawn = &stored.prefixes[d];
            let progress = DeltaProgress {
                delta: delta.value(),
                planned: drawn.len(),
                drawn,
            };
            let decision = self.plan_delta(job, d, &progress);
            let planned = match &decision {
                DeltaDecision::Enqueue { up_to, batches: b } => {
                    batches.extend(b.iter().cloned());
                    (*up_to).max(drawn.len())
                }
                DeltaDecision::Converged { .. } | DeltaDecision::Exhausted { .. } => drawn.len(),
            };
            deltas.push(StartDelta { planned, decision });
        }
        Start { batches, deltas }
    }
}

/// What a new job's streams already hold.
#[derive(Clone, Copy, Debug)]
pub struct StoredWork<'a> {
    /// Per δ: the contiguous prefix of its stored realizations.
    pub prefixes: &'a [Vec<Drawn>],
    /// The fixed tasks stored.
    pub fixed: &'a [Task],
}

/// How a new job starts ([`Planner::plan_start`]).
#[derive(Clone, Debug)]
pub struct Start {
    /// Its first batches.
    pub batches: Vec<NewBatch>,
    /// Per δ, in grid order.
    pub deltas: Vec<StartDelta>,
}

impl Start {
    /// The job's state at submit: queued; analyzing when its streams hold everything;
    /// failed (with the message) when a δ's stored prefix already exhausts it.
    pub fn state(&self) -> (JobState, Option<String>) {
        let exhausted = self.deltas.iter().find_map(|d| match &d.decision {
            DeltaDecision::Exhausted { message } => Some(message.clone()),
            _ => None,
        });
        let event = match (&exhausted, self.batches.is_empty()) {
            (Some(_), _) => Some(JobEvent::Failed),
            (None, true) => Some(JobEvent::Converged),
            (None, false) => None,
        };
        let state = event
            .and_then(|e| next_state(JobState::Queued, e))
            .unwrap_or(JobState::Queued);
        (state, exhausted)
    }
}

/// How one δ of a new job starts.
#[derive(Clone, Debug)]
pub struct StartDelta {
    /// Realizations 0 … planned−1 are stored or have batches.
    pub planned: usize,
    /// What [`Planner::plan_delta`] decided on its stored prefix.
    pub decision: DeltaDecision,
}

/// conv of a prefix for the status page: the mean over its finished realizations (None:
/// none finished).
pub fn conv_mean(drawn: &[Drawn]) -> Option<f64> {
    let finished: Vec<f64> = drawn.iter().filter(|d| !d.failed).map(|d| d.conv).collect();
    (!finished.is_empty()).then(|| finished.iter().sum::<f64>() / finished.len() as f64)
}

/// Longest worker id or error text kept in a batch's failure history (both come from
/// workers: untrusted sizes).
pub const HISTORY_FIELD_CHARS: usize = 300;

fn clip(text: &str, chars: usize) -> String {
    match text.char_indices().nth(chars) {
        Some((end, _)) => format!("{}…", &text[..end]),
        None => text.to_string(),
    }
}

/// A failed attempt of a batch, with what is stored of the batch.
#[derive(Clone, Copy, Debug)]
pub struct FailedAttempt<'a> {
    /// The batch's id.
    pub batch_id: i64,
    /// What it computes: one fixed task, or realizations `first … first + count − 1`.
    pub kind: TaskKind,
    /// The δ's index (samples).
    pub delta_index: i64,
    /// The δ's value, if the batch has one.
    pub delta: Option<f64>,
    /// The first realization (a sample batch) or the experiment's index.
    pub first: i64,
    /// How many tasks.
    pub count: i64,
    /// Failures before this one.
    pub failures_before: i64,
    /// The history of the earlier failures ("attempt N by worker 'W': error; …").
    pub history: Option<&'a str>,
    /// The failing attempt.
    pub attempt: i64,
    /// Its worker.
    pub worker_id: &'a str,
    /// Why it failed.
    pub error: &'a str,
}

/// What becomes of a batch after a failed attempt.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FailDecision {
    /// Its failures, this one included.
    pub failures: i64,
    /// The history to keep, this attempt appended.
    pub history: String,
    /// None: back in the queue. Some: that was its last allowed failure, and the job
    /// fails with this error (which names the δ or fixed task, the batch, and every
    /// attempt with its worker); `delta_failed`: the δ is marked failed too.
    pub job_fails: Option<JobFailure>,
}

/// The job's error after a batch's last allowed failure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JobFailure {
    /// The job's error.
    pub error: String,
    /// The batch was a δ's: that δ is marked failed with the same error.
    pub delta_failed: bool,
}

/// The decision after a failed attempt: offer the batch again, or fail the job after
/// `max_failures` failures.
pub fn after_failure(a: &FailedAttempt, max_failures: i64) -> FailDecision {
    let failures = a.failures_before + 1;
    let entry = format!(
        "attempt {} by worker '{}': {}",
        a.attempt,
        clip(a.worker_id, HISTORY_FIELD_CHARS),
        clip(a.error, HISTORY_FIELD_CHARS)
    );
    let history = match a.history {
        Some(before) if !before.is_empty() => format!("{before}; {entry}"),
        _ => entry,
    };
    let job_fails = (failures >= max_failures).then(|| {
        let (batch_id, first) = (a.batch_id, a.first);
        let what = match a.kind {
            TaskKind::Sample => format!(
                "δ = {} (deltas[{}]) failed: realizations {first}–{} (batch {batch_id})",
                a.delta.map_or("?".to_string(), |d| d.to_string()),
                a.delta_index,
                first + a.count - 1
            ),
            TaskKind::Experiment => {
                format!("the experiment task (experiment #{first}) failed (batch {batch_id})")
            }
            TaskKind::Deterministic => {
                format!("the {} task failed (batch {batch_id})", a.kind)
            }
        };
        JobFailure {
            error: format!("{what} failed on {failures} attempts: {history}"),
            delta_failed: a.kind == TaskKind::Sample,
        }
    });
    FailDecision {
        failures,
        history,
        job_fails,
    }
}

/// What may happen to a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobEvent {
    /// A worker claimed one of its batches.
    Claimed,
    /// Every δ converged and the fixed tasks are stored.
    Converged,
    /// A batch failed on its last attempt, a δ ran out of usable realizations, or the
    /// analysis failed.
    Failed,
    /// Its owner cancels it.
    Cancel,
    /// The analysis stored its result.
    Analysed,
    /// Its owner purges it (its rows; with `keep_results` all but the result).
    Purge,
    /// Its owner changes its priority.
    Reprioritize,
    /// Its owner asks for another analysis of its stored realizations (docs/api.md,
    /// "Reanalysis"): the job itself does not move.
    Reanalyse,
    /// Its owner raises its realizations per δ or adds δ candidates (docs/api.md, "Jobs
    /// that grow"): it is queued again for the new work only.
    Grow,
    /// Its analysis asked for its next stage (docs/api.md, "Adaptive grids", "Racing"):
    /// it is queued again for the δ an adaptive grid added, or the δ racing kept.
    Adapt,
}

/// The state a job in `from` moves to on `event`; None when the event does not apply in
/// that state (the job is left as it is, and [`refusal`] says why to a client).
pub fn next_state(from: JobState, event: JobEvent) -> Option<JobState> {
    use JobState::*;
    match (event, from) {
        (JobEvent::Claimed, Queued | Running) => Some(Running),
        (JobEvent::Converged, Queued | Running) => Some(Analyzing),
        (JobEvent::Failed, Queued | Running | Analyzing) => Some(Failed),
        (JobEvent::Cancel, Queued | Running | Analyzing) => Some(Cancelled),
        (JobEvent::Analysed, Analyzing) => Some(Done),
        (JobEvent::Purge, Done | Failed | Cancelled) => Some(from),
        (JobEvent::Reprioritize, Queued | Running | Analyzing) => Some(from),
        (JobEvent::Reanalyse, Done) => Some(Done),
        (JobEvent::Grow, Done) => Some(Queued),
        (JobEvent::Adapt, Analyzing) => Some(Queued),
        _ => None,
    }
}

/// Why a client's `event` on job `id` in state `from` was refused (docs/api.md: 409).
pub fn refusal(id: &str, from: JobState, event: JobEvent) -> String {
    let state = from.as_str();
    match event {
        JobEvent::Cancel => format!("job {id} is already {state}"),
        JobEvent::Purge => format!("job {id} is {state}; cancel it first, then purge it"),
        JobEvent::Reprioritize => {
            format!("job {id} is already {state}: its priority no longer matters")
        }
        JobEvent::Reanalyse => {
            format!("job {id} is {state}: it can be reanalysed once it is done")
        }
        JobEvent::Grow => format!("job {id} is {state}: it can grow once it is done"),
        JobEvent::Adapt => format!("job {id} is {state}: a next stage follows only its analysis"),
        _ => format!("job {id} is {state}"),
    }
}

#[cfg(test)]
mod tests;
