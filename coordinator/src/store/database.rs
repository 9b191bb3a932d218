//! The SQLite database of a coordinator: its pools and pragmas, the migrations, the
//! counts in memory, the size limit and the pages given back.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use sqlx::sqlite::{
    SqliteAutoVacuum, SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions,
    SqliteSynchronous,
};

use super::Result;
use super::recent::RecentClaims;
use super::tally::{self, Counts, Tally};

/// The migrations of `../migrations`, embedded at build time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

/// The database's page size (migrations/0009_page_size.sql says why 8 KiB).
pub const PAGE_SIZE: u32 = 8192;

/// The SQLite database of a coordinator.
#[derive(Clone, Debug)]
pub struct Store {
    /// The database file (its size and its WAL's for `/metrics`).
    pub(super) path: std::path::PathBuf,
    pub(super) write: SqlitePool,
    pub(super) read: SqlitePool,
    /// Bulk writes (uploads) pass one at a time, so that at most one waits for the
    /// writer: short writes (claims, heartbeats) queue behind one upload, not behind all.
    pub(super) bulk: std::sync::Arc<tokio::sync::Semaphore>,
    /// The largest the database may grow, in bytes ([`Store::limit_size`]); 0: no limit.
    pub(super) size_limit: std::sync::Arc<AtomicU64>,
    pub(super) housekeeping: std::sync::Arc<std::sync::Mutex<Housekeeping>>,
    pub(super) tally: std::sync::Arc<Tally>,
    /// The last minute's claims by owner, for `--max-share-per-owner`.
    pub(super) recent: std::sync::Arc<std::sync::Mutex<RecentClaims>>,
    /// Exports of spectra read at once ([`EXPORTS_AT_ONCE`]), each on a connection of its own.
    pub(super) exports: std::sync::Arc<tokio::sync::Semaphore>,
}

/// Exports of spectra read at once (docs/api.md, `GET /v1/jobs/{id}/spectra.npz`): each
/// holds a read transaction for as long as its client takes, which keeps the WAL from
/// being checkpointed past it; a third waits for one of them to end.
pub const EXPORTS_AT_ONCE: usize = 2;

/// When claims last swept expired leases, and when each worker was last recorded.
#[derive(Debug, Default)]
pub(super) struct Housekeeping {
    pub(super) last_sweep_ms: i64,
    pub(super) workers_seen: std::collections::HashMap<String, i64>,
}

impl Store {
    /// Open (creating it if missing) and migrate the database at `path`.
    pub async fn open(path: &Path) -> Result<Store> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            // Only a new database takes these two (an existing one got them from
            // migrations 0008 and 0009); they come before the WAL, which fixes them.
            .page_size(PAGE_SIZE)
            .auto_vacuum(SqliteAutoVacuum::Incremental)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true)
            .pragma("journal_size_limit", (64 << 20).to_string());
        // The size limit is a setting of the connection: the writer gets it again
        // whenever the pool opens its connection anew.
        let size_limit = std::sync::Arc::new(AtomicU64::new(0));
        let limit = size_limit.clone();
        // The writer never checkpoints (a checkpoint fsyncs): `checkpoint` does it from
        // a read connection, beside the writer, on the upkeep loop.
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .acquire_timeout(Duration::from_secs(30))
            .after_connect(move |conn, _| {
                let bytes = limit.load(Ordering::Relaxed);
                Box::pin(async move {
                    if bytes > 0 {
                        max_page_count(conn, bytes).await?;
                    }
                    Ok(())
                })
            })
            .connect_with(options.clone().pragma("wal_autocheckpoint", "0"))
            .await?;
        MIGRATOR.run(&write).await?;
        let read = SqlitePoolOptions::new()
            .max_connections(4)
            .acquire_timeout(Duration::from_secs(30))
            .connect_with(options)
            .await?;
        let tally = std::sync::Arc::new(Tally::default());
        tally.set(count_rows(&write).await?);
        Ok(Store {
            path: path.to_path_buf(),
            write,
            read,
            bulk: std::sync::Arc::new(tokio::sync::Semaphore::new(1)),
            size_limit,
            housekeeping: Default::default(),
            tally,
            recent: Default::default(),
            exports: std::sync::Arc::new(tokio::sync::Semaphore::new(EXPORTS_AT_ONCE)),
        })
    }

    /// The rows by state, as kept in memory (no SQL).
    pub fn tally(&self) -> &std::sync::Arc<Tally> {
        &self.tally
    }

    /// The rows by state, counted in SQL (what [`Store::tally`] is started from, and is
    /// checked against in tests).
    pub async fn count_rows(&self) -> Result<Counts> {
        count_rows(&self.read).await
    }

    /// Copy the WAL into the database file as far as readers allow (PASSIVE: it waits
    /// for nobody). The WAL is reused from its start once fully checkpointed.
    pub async fn checkpoint(&self) -> Result<()> {
        sqlx::query("PRAGMA wal_checkpoint(PASSIVE)")
            .execute(&self.read)
            .await?;
        Ok(())
    }

    /// Give the free pages back to the file system (`PRAGMA incremental_vacuum`, the
    /// database being in auto_vacuum = INCREMENTAL: migrations/0008), then checkpoint
    /// the WAL so that the database file itself shrinks. Returns the pages freed.
    pub async fn reclaim(&self) -> Result<i64> {
        let free = || sqlx::query_scalar::<_, i64>("PRAGMA freelist_count").fetch_one(&self.write);
        let before = free().await?;
        sqlx::query("PRAGMA incremental_vacuum")
            .execute(&self.write)
            .await?;
        // A checkpoint running elsewhere (the upkeep's PASSIVE one, a backup's reader)
        // makes this one answer busy (its first column) instead of waiting: try again
        // for a while, or the freed pages stay in the file until the next checkpoint.
        for _ in 0..50 {
            let (busy, _, _): (i64, i64, i64) = sqlx::query_as("PRAGMA wal_checkpoint(TRUNCATE)")
                .fetch_one(&self.write)
                .await?;
            if busy == 0 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        Ok(before - free().await?)
    }

    /// Let the database grow to at most `bytes` (`serve --max-database-size`; None: as
    /// far as the disk allows). A write that would grow it further fails as a full disk
    /// does ([`StoreError::is_full`](super::StoreError::is_full)), so a coordinator can be kept from filling a disk
    /// it shares, and the handling of a full disk can be tested. Pages freed by a purge
    /// are reused first, so a purge makes room under the limit. The limit cannot be
    /// below the database's present size: SQLite raises it to that. Returns the
    /// limit in effect, in bytes.
    pub async fn limit_size(&self, bytes: Option<u64>) -> Result<u64> {
        let bytes = bytes.unwrap_or(0);
        self.size_limit.store(bytes, Ordering::Relaxed);
        let mut conn = self.write.acquire().await?;
        Ok(max_page_count(&mut conn, if bytes == 0 { u64::MAX } else { bytes }).await?)
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A trivial query (`SELECT 1`) on a read connection: the database answers. For
    /// `GET /readyz` (docs/api.md); a read connection, so that it never queues behind
    /// the single writer's upload. Fails once the pools are closed.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query_scalar::<_, i64>("SELECT 1")
            .fetch_one(&self.read)
            .await?;
        Ok(())
    }

    /// Close both pools (checkpoints the WAL on the last connection).
    pub async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
    }
}

/// The sizes in bytes of the database file at `path` and of its WAL (0 when absent),
/// for `/metrics`.
pub fn file_sizes(path: &Path) -> (u64, u64) {
    let size = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len());
    let mut wal = path.to_path_buf().into_os_string();
    wal.push("-wal");
    (size(path), size(Path::new(&wal)))
}

/// `PRAGMA max_page_count` for at most `bytes` on `conn`; returns the limit in effect,
/// in bytes (SQLite keeps it at or above the pages in use, and at or below its own
/// largest page count).
async fn max_page_count(conn: &mut sqlx::SqliteConnection, bytes: u64) -> sqlx::Result<u64> {
    let page_size: i64 = sqlx::query_scalar("PRAGMA page_size")
        .fetch_one(&mut *conn)
        .await?;
    let page_size = page_size.max(512) as u64;
    let pages = (bytes / page_size).clamp(1, u32::MAX as u64 - 1);
    // A pragma takes no bound parameter; `pages` is a number.
    let sql = format!("PRAGMA max_page_count = {pages}");
    let set: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(sql))
        .fetch_one(&mut *conn)
        .await?;
    Ok(set as u64 * page_size)
}

/// Jobs and batches by state, and the realizations stored.
async fn count_rows(pool: &SqlitePool) -> Result<Counts> {
    let mut counts = Counts::default();
    let jobs: Vec<(String, i64)> =
        sqlx::query_as("SELECT state, COUNT(*) FROM jobs GROUP BY state")
            .fetch_all(pool)
            .await?;
    for (state, n) in jobs {
        counts.jobs[tally::job_slot(state.parse()?)] = n;
    }
    let batches: Vec<(String, i64)> =
        sqlx::query_as("SELECT state, COUNT(*) FROM batches GROUP BY state")
            .fetch_all(pool)
            .await?;
    for (state, n) in batches {
        counts.batches[tally::batch_slot(state.parse()?)] = n;
    }
    counts.realizations = sqlx::query_scalar("SELECT COUNT(*) FROM realizations")
        .fetch_one(pool)
        .await?;
    Ok(counts)
}

/// Milliseconds since the Unix epoch (leases survive a restart, so they are wall-clock).
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}
