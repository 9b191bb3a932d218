//! Why an operation of the service was refused: one type for the client API and the
//! worker protocol, which the HTTP layer maps to answers in one place
//! (`http/error.rs`). The store's outcomes stay below the service: each operation turns
//! them into its value or one of these.

use crate::lifecycle::JobState;
use crate::scheduler::{PrepareError, SpecError};
use crate::store::StoreError;

/// A refused operation, with what the client needs to know.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The request names no job (404).
    #[error("id: no job {id}")]
    NoJob {
        /// The id asked for.
        id: String,
    },
    /// The job has no analysis of that number (404).
    #[error("analysis: job {id} has no analysis {number}")]
    NoAnalysis {
        /// The job.
        id: String,
        /// The number asked for.
        number: i64,
    },
    /// The job's stored realizations cannot give what was asked (409): they were purged,
    /// or an earlier version trimmed their series.
    #[error("{message}")]
    NotStored {
        /// Why (names the job).
        message: String,
    },
    /// The analysis asked for is not done (409): it runs, or it failed.
    #[error("{message}")]
    AnalysisState {
        /// Its state.
        state: JobState,
        /// Why (names the job and the analysis).
        message: String,
    },
    /// The request names no batch (404).
    #[error("no batch {batch}")]
    NoBatch {
        /// The batch id asked for.
        batch: i64,
    },
    /// Only a job's owner may do this (403; docs/api.md).
    #[error(
        "authorization: job {id} belongs to {owner}; only its owner may {action} (you are {user})"
    )]
    NotOwner {
        /// The job.
        id: String,
        /// Its owner.
        owner: String,
        /// Who asked.
        user: String,
        /// What was refused, as the message says it ("cancel it", "change its priority").
        action: &'static str,
    },
    /// The job's state does not allow this (409); the message is the lifecycle's.
    #[error("{message}")]
    JobState {
        /// The job's state.
        state: JobState,
        /// Why (names the job and its state).
        message: String,
    },
    /// The submitted body is not a job that can run (400 or 422).
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The attempt does not hold the batch (409). `mismatches`: for an upload, how many of
    /// its outputs differ from the stored copies (a late duplicate is still verified).
    #[error("batch {batch}: attempt {attempt} is stale (the batch was leased again)")]
    Stale {
        /// The batch.
        batch: i64,
        /// The stale attempt.
        attempt: i64,
        /// For an upload: its outputs that differ from the stored copies.
        mismatches: Option<usize>,
    },
    /// The batch is no longer needed (409).
    #[error("batch {batch} is no longer needed (its job was cancelled or failed, or it converged)")]
    Gone {
        /// The batch.
        batch: i64,
    },
    /// A repeat of an accepted upload whose bytes differ from the stored copies (409;
    /// the stored copies are kept).
    #[error(
        "batch {batch}: {mismatches} of the re-uploaded realizations differ from the stored copies \
         (the stored copies are kept)"
    )]
    Mismatch {
        /// The batch.
        batch: i64,
        /// Outputs that differ.
        mismatches: usize,
    },
    /// The outputs do not fit the batch (422); `field` names the part of the body at
    /// fault, `then` what became of the batch.
    #[error("batch {batch}: {message}")]
    Invalid {
        /// The batch.
        batch: i64,
        /// The field at fault.
        field: String,
        /// What is wrong.
        message: String,
        /// What became of the batch.
        then: Refused,
    },
    /// An upload body that does not parse (400); `then`: what became of the batch, when
    /// the body named its attempt.
    #[error("invalid request body: {message}")]
    Unreadable {
        /// The batch.
        batch: i64,
        /// Why it does not parse.
        message: String,
        /// What became of the batch.
        then: Option<Refused>,
    },
    /// The worker speaks another protocol version (409).
    #[error("worker protocol {0} but this coordinator speaks {PROTOCOL_VERSION}", PROTOCOL_VERSION = shared::protocol::PROTOCOL_VERSION)]
    Protocol(u32),
    /// The worker's numerics fingerprint is not one the coordinator admits: its
    /// realizations would not have the bits of this coordinator's results (409).
    #[error(
        "worker {worker} (build '{build}') computes with numerics fingerprint {worker_numerics}, \
         this coordinator with {coordinator_numerics}{accepted}: its realizations would not have \
         the bits of this coordinator's results, so it gets no work. Run the worker from the \
         coordinator's build, or admit its fingerprint knowingly with `coordinator serve \
         --accept-numerics {worker_numerics}`",
        accepted = accepted.as_ref().map(|a| format!(" (and admits {a})")).unwrap_or_default()
    )]
    Numerics {
        /// The worker.
        worker: String,
        /// Its build string.
        build: String,
        /// Its fingerprint.
        worker_numerics: String,
        /// The coordinator's.
        coordinator_numerics: String,
        /// The other fingerprint the coordinator admits, if any.
        accepted: Option<String>,
    },
    /// The database refused (503 when full, else 500).
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Something that should not happen (500; the text is logged, never shown).
    #[error("{0}")]
    Internal(String),
}

impl From<PrepareError> for ServiceError {
    fn from(e: PrepareError) -> ServiceError {
        match e {
            PrepareError::Job(message) => ServiceError::Internal(message),
            PrepareError::Store(e) => ServiceError::Store(e),
        }
    }
}

impl ServiceError {
    /// A job refused by its state, with the lifecycle's message.
    pub fn job_state(state: JobState, message: String) -> ServiceError {
        ServiceError::JobState { state, message }
    }

    /// Duplicates of a refused upload that differ from the stored copies.
    pub fn mismatches(&self) -> usize {
        match self {
            ServiceError::Stale {
                mismatches: Some(m),
                ..
            }
            | ServiceError::Mismatch { mismatches: m, .. } => *m,
            _ => 0,
        }
    }
}

/// What became of a batch whose upload was refused as invalid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Refused {
    /// Back in the queue at once (this attempt counted as one failure of the batch).
    OfferedAgain {
        /// The batch's failures, this one included.
        failures: i64,
    },
    /// That was the batch's last allowed failure: its job is `failed`.
    JobFailed,
    /// The uploading attempt does not hold the batch (done, cancelled or re-leased):
    /// nothing changed.
    NotHeld,
}

impl Refused {
    /// The name in `detail.batch_is` (docs/api.md).
    pub fn as_str(&self) -> &'static str {
        match self {
            Refused::OfferedAgain { .. } => "offered_again",
            Refused::JobFailed => "job_failed",
            Refused::NotHeld => "not_held",
        }
    }
}
