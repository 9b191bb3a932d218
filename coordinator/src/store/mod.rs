//! The store: the only code that speaks SQL (SQLite through sqlx).
//!
//! One writer pool of a single connection (SQLite has one writer; transactions that
//! read then write start with `BEGIN IMMEDIATE`) and a read pool for the status pages.
//! The connection settings (WAL, synchronous=NORMAL, busy_timeout, foreign_keys) are
//! set in [`SqliteConnectOptions`](sqlx::sqlite::SqliteConnectOptions), so every connection has them.
//!
//! - [`jobs`]: submit, list, status, a job's state moves, purge;
//! - [`results`]: the analysis' inputs, the result;
//! - [`analyses`]: the reanalyses of a done job, each with its spec and result;
//! - [`leases`]: the batch queue — claim (by fair share), heartbeat, release, lease
//!   expiry;
//! - [`uploads`]: the write of an upload with its δ's bookkeeping, and the check of
//!   duplicates;
//! - [`failures`]: a failed attempt of a batch;
//! - [`growth`]: a done job grown (more realizations per δ, more δ), its grid renumbered;
//! - [`workers`]: the workers seen;
//! - [`share`]: fair shares between owners and jobs (the claim's order), priorities,
//!   where a job stands in the queue;
//! - [`spectra`]: a done job's realizations read for the export of its spectra;
//! - [`codec`]: outputs to and from rows (spectra as little-endian f64 blobs);
//! - [`tally`]: jobs and batches by state and the realizations stored, kept in memory
//!   beside the rows (counted once at open, then updated by every committed write), so
//!   that `/metrics` and claims count nothing in SQL.
//!
//! The store decides nothing: what a job, δ or batch becomes is the lifecycle's
//! ([`crate::lifecycle`]); the store reads its inputs and applies its decisions, each in
//! one transaction (where a decision is made inside one statement — a claim's queued →
//! running, a priority change — the store reads the lifecycle's `next_state` there).
//!
//! Moving to Postgres (`FOR UPDATE SKIP LOCKED` claims) is a change inside this module.

pub mod analyses;
pub mod codec;
pub mod database;
pub mod error;
pub mod failures;
pub mod growth;
pub mod jobs;
pub mod leases;
pub mod recent;
pub mod results;
pub mod share;
pub mod spectra;
pub mod tally;
pub mod uploads;
pub mod workers;

pub use analyses::AnalysisRow;
pub use codec::EncodedOutput;
pub use database::{MIGRATOR, PAGE_SIZE, Store, file_sizes, now_ms};
pub use error::{Result, StoreError};
pub use failures::{FailureTx, NotFailed};
pub use growth::GrowthTx;
pub use jobs::{
    DeltaRow, JobFilter, JobPage, JobRow, JobView, NewDelta, NewJob, NewStream, StreamRow, SubmitTx,
};
pub use leases::{BatchRow, Claimed, HeartbeatOutcome};
pub use results::{AnalysisInputs, ResultLookup};
pub use share::{OwnerStanding, PriorityOutcome, QueueStanding, WaitInputs};
pub use spectra::{RealizationState, SpectraLookup, SpectraReader, SpectraRow, SpectraShape};
pub use tally::{Counts, Tally};
pub use uploads::{NotHeld, Stored, StoredPrefix, UploadTx};
pub use workers::{WorkerInfo, WorkerRow};

pub use crate::lifecycle::{BatchState, JobState};
