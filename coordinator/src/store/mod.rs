//! The store: the only code that speaks SQL (SQLite through sqlx).
//!
//! One writer pool of a single connection (SQLite has one writer; transactions that
//! read then write start with `BEGIN IMMEDIATE`) and a read pool for the status pages.
//! The connection settings (WAL, synchronous=NORMAL, busy_timeout, foreign_keys) are
//! set in [`SqliteConnectOptions`], so every connection has them.
//!
//! - [`jobs`]: submit, list, status, cancel, results;
//! - [`work`]: the batch queue — claim, heartbeat, upload (with the per-δ prefix
//!   bookkeeping), release, fail, lease expiry;
//! - [`codec`]: outputs to and from rows (spectra as little-endian f64 blobs).
//!
//! Moving to Postgres (`FOR UPDATE SKIP LOCKED` claims) is a change inside this module.

pub mod codec;
pub mod jobs;
pub mod work;

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

pub use codec::EncodedOutput;
pub use jobs::{CancelOutcome, DeltaRow, JobRow, JobView, NewBatch, NewJob, ResultLookup};
pub use work::{BatchRow, Claimed, FailOutcome, HeartbeatOutcome, UploadOutcome, WorkerInfo};

/// The migrations of `../migrations`, embedded at build time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    #[error("migrating the database: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("corrupt row: {0}")]
    Corrupt(String),
}

pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// The states of a job (docs/api.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum JobState {
    Queued,
    Running,
    Analyzing,
    Done,
    Failed,
    Cancelled,
}

impl JobState {
    pub const ALL: [JobState; 6] = [
        JobState::Queued,
        JobState::Running,
        JobState::Analyzing,
        JobState::Done,
        JobState::Failed,
        JobState::Cancelled,
    ];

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
}

impl FromStr for JobState {
    type Err = StoreError;
    fn from_str(s: &str) -> Result<Self> {
        JobState::ALL
            .into_iter()
            .find(|state| state.as_str() == s)
            .ok_or_else(|| StoreError::Corrupt(format!("unknown job state '{s}'")))
    }
}

/// The states of a batch.
pub const BATCH_STATES: [&str; 4] = ["pending", "leased", "done", "cancelled"];

/// The SQLite database of a coordinator.
#[derive(Clone, Debug)]
pub struct Store {
    write: SqlitePool,
    read: SqlitePool,
    /// Bulk writes (uploads) pass one at a time, so that at most one waits for the
    /// writer: short writes (claims, heartbeats) queue behind one upload, not behind all.
    bulk: std::sync::Arc<tokio::sync::Semaphore>,
    housekeeping: std::sync::Arc<std::sync::Mutex<Housekeeping>>,
}

/// When claims last swept expired leases, and when each worker was last recorded.
#[derive(Debug, Default)]
struct Housekeeping {
    last_sweep_ms: i64,
    workers_seen: std::collections::HashMap<String, i64>,
}

impl Store {
    /// Open (creating it if missing) and migrate the database at `path`.
    pub async fn open(path: &Path) -> Result<Store> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true)
            .pragma("journal_size_limit", (64 << 20).to_string());
        // The writer never checkpoints (a checkpoint fsyncs): `checkpoint` does it from
        // a read connection, beside the writer, on the upkeep loop.
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .acquire_timeout(Duration::from_secs(30))
            .connect_with(options.clone().pragma("wal_autocheckpoint", "0"))
            .await?;
        MIGRATOR.run(&write).await?;
        let read = SqlitePoolOptions::new()
            .max_connections(4)
            .acquire_timeout(Duration::from_secs(30))
            .connect_with(options)
            .await?;
        Ok(Store {
            write,
            read,
            bulk: std::sync::Arc::new(tokio::sync::Semaphore::new(1)),
            housekeeping: Default::default(),
        })
    }

    /// Copy the WAL into the database file as far as readers allow (PASSIVE: it waits
    /// for nobody). The WAL is reused from its start once fully checkpointed.
    pub async fn checkpoint(&self) -> Result<()> {
        sqlx::query("PRAGMA wal_checkpoint(PASSIVE)")
            .execute(&self.read)
            .await?;
        Ok(())
    }

    /// Close both pools (checkpoints the WAL on the last connection).
    pub async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
    }
}

/// Milliseconds since the Unix epoch (leases survive a restart, so they are wall-clock).
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}
