//! Why a queued or running job waits (docs/api.md, "Why a job waits"): each reason that
//! holds, from what the store reads ([`WaitInputs`]) and what the service admits.

use super::Service;
use crate::store::{JobRow, JobState, StoreError, WaitInputs, now_ms};

/// One reason a job's unclaimed batches are not being claimed (or not first).
#[derive(Clone, Debug, PartialEq)]
pub enum WaitReason {
    /// No worker may claim it: its pin is not admitted here, or no active worker has it.
    NoAdmittedWorker {
        /// The fingerprint the job is pinned to.
        numerics: String,
        /// The fingerprints this coordinator admits, its own first.
        admitted: Vec<String>,
        /// Whether the pin is admitted (then no active worker has it).
        pin_admitted: bool,
        /// The fingerprints of the active workers.
        active: Vec<String>,
    },
    /// No worker made a request within `--worker-death-timeout-seconds`.
    NoActiveWorker {
        /// That timeout, in seconds.
        timeout_seconds: f64,
    },
    /// Its owner is over `--max-share-per-owner` while another owner has work.
    OwnerShareCap {
        /// The owner.
        owner: String,
        /// Its share of the realizations claimed over the last minute.
        share: f64,
        /// The cap.
        max_share: f64,
    },
    /// Jobs the claims take first.
    JobsAhead {
        /// How many.
        count: i64,
    },
}

impl WaitReason {
    /// Its name in the API.
    pub fn name(&self) -> &'static str {
        match self {
            WaitReason::NoAdmittedWorker { .. } => "no_admitted_worker",
            WaitReason::NoActiveWorker { .. } => "no_active_worker",
            WaitReason::OwnerShareCap { .. } => "owner_share_cap",
            WaitReason::JobsAhead { .. } => "jobs_ahead",
        }
    }

    /// What it means, for a person.
    pub fn detail(&self) -> String {
        match self {
            WaitReason::NoAdmittedWorker {
                numerics,
                admitted,
                pin_admitted: false,
                ..
            } => format!(
                "the job is pinned to numerics {numerics}, which this coordinator does not admit \
                 (it admits {}): no worker can claim its batches. It was submitted to a coordinator \
                 of another build; serve it with that build, or with --accept-numerics {numerics} \
                 if the two builds are known to agree (docs/api.md, \"Numerics\")",
                admitted.join(", ")
            ),
            WaitReason::NoAdmittedWorker {
                numerics, active, ..
            } => format!(
                "the job is pinned to numerics {numerics} and no active worker has it (the active \
                 workers have {}): start a worker of the build with that fingerprint",
                active.join(", ")
            ),
            WaitReason::NoActiveWorker { timeout_seconds } => format!(
                "no worker has made a request in the last {timeout_seconds} s \
                 (--worker-death-timeout-seconds): start workers (worker --coordinator URL)"
            ),
            WaitReason::OwnerShareCap {
                owner,
                share,
                max_share,
            } => format!(
                "{owner} received {:.0} % of the realizations claimed over the last minute, over \
                 --max-share-per-owner {max_share}: the owner's jobs are served only when no other \
                 owner's job waits",
                share * 100.0
            ),
            WaitReason::JobsAhead { count } => format!(
                "{count} job{} with work waiting come{} before it in the claim order (docs/api.md, \
                 \"Fair shares\")",
                if *count == 1 { "" } else { "s" },
                if *count == 1 { "s" } else { "" },
            ),
        }
    }
}

/// The reasons that hold, in the order of the API (the hardest first): none when
/// nothing holds the job back but the next claim.
pub fn reasons(
    w: &WaitInputs,
    job: &JobRow,
    admitted: &[String],
    timeout_seconds: f64,
    max_share: f64,
) -> Vec<WaitReason> {
    let mut out = Vec::new();
    let has_pin = w.active_numerics.contains(&job.numerics);
    if !w.admitted || (!w.active_numerics.is_empty() && !has_pin) {
        out.push(WaitReason::NoAdmittedWorker {
            numerics: job.numerics.clone(),
            admitted: admitted.to_vec(),
            pin_admitted: w.admitted,
            active: w.active_numerics.clone(),
        });
    }
    if w.active_numerics.is_empty() {
        out.push(WaitReason::NoActiveWorker { timeout_seconds });
    }
    if w.admitted {
        if let (true, Some(share)) = (w.capped, w.owner_share) {
            out.push(WaitReason::OwnerShareCap {
                owner: job.owner.clone(),
                share,
                max_share,
            });
        }
        if w.ahead > 0 {
            out.push(WaitReason::JobsAhead { count: w.ahead });
        }
    }
    out
}

impl Service {
    /// Why `job` waits: None unless it is queued or running with unclaimed (pending)
    /// batches; else each reason that holds (maybe none).
    pub async fn waiting(&self, job: &JobRow) -> Result<Option<Vec<WaitReason>>, StoreError> {
        if !matches!(job.state, JobState::Queued | JobState::Running) {
            return Ok(None);
        }
        let admitted = self.numerics();
        let timeout = self.0.worker_death_timeout;
        let since = now_ms() - timeout.as_millis() as i64;
        let max_share = self.max_share_per_owner();
        let Some(w) = self
            .store()
            .wait_inputs(job.id, admitted.json(), since, max_share)
            .await?
        else {
            return Ok(None);
        };
        if w.pending == 0 {
            return Ok(None);
        }
        let list: Vec<String> = std::iter::once(admitted.own.clone())
            .chain(admitted.accepted.clone())
            .collect();
        Ok(Some(reasons(
            &w,
            job,
            &list,
            timeout.as_secs_f64(),
            max_share,
        )))
    }
}
