//! The worker registry: who has claimed, from which host and build, with which numerics,
//! and when it was last seen (`GET /v1/workers`).

use super::{Result, Store};

/// Who claims.
#[derive(Clone, Debug)]
pub struct WorkerInfo {
    /// Its id (`worker --worker-id`, or host, process id and a random suffix).
    pub id: String,
    /// Its host name.
    pub host: String,
    /// Its build: version, commit and numerical crates.
    pub build: String,
    /// Its numerics fingerprint (admitted: a refused worker is never stored).
    pub numerics: String,
    /// Realizations it runs at once.
    pub threads: i64,
}

/// A worker as `GET /v1/workers` shows it.
#[derive(Clone, Debug)]
pub struct WorkerRow {
    /// Its id, as it claims.
    pub id: String,
    /// Its host name.
    pub host: String,
    /// Its build: version, commit and numerical crates.
    pub build: String,
    /// Its numerics fingerprint.
    pub numerics: String,
    /// Realizations it runs at once.
    pub threads: i64,
    /// Unix ms.
    pub first_seen: i64,
    /// Its last heartbeat or recorded claim (at most every 5 s), Unix ms.
    pub last_seen: i64,
}

/// Record (or refresh) a worker that claims, inside the claim's transaction.
pub(super) async fn record_worker(
    tx: &mut sqlx::SqliteConnection,
    worker: &WorkerInfo,
    now: i64,
) -> Result<()> {
    sqlx::query(
        "INSERT INTO workers (id, host, build, numerics, threads, first_seen, last_seen)
         VALUES (?, ?, ?, ?, ?, ?, ?)
         ON CONFLICT (id) DO UPDATE SET host = excluded.host, build = excluded.build,
             numerics = excluded.numerics, threads = excluded.threads,
             last_seen = excluded.last_seen",
    )
    .bind(&worker.id)
    .bind(&worker.host)
    .bind(&worker.build)
    .bind(&worker.numerics)
    .bind(worker.threads)
    .bind(now)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

impl Store {
    /// The workers seen, most recent first.
    pub async fn workers(&self) -> Result<Vec<WorkerRow>> {
        let rows: Vec<(String, String, String, String, i64, i64, i64)> = sqlx::query_as(
            "SELECT id, host, build, numerics, threads, first_seen, last_seen FROM workers
             ORDER BY last_seen DESC",
        )
        .fetch_all(&self.read)
        .await?;
        Ok(rows
            .into_iter()
            .map(
                |(id, host, build, numerics, threads, first_seen, last_seen)| WorkerRow {
                    id,
                    host,
                    build,
                    numerics,
                    threads,
                    first_seen,
                    last_seen,
                },
            )
            .collect())
    }
}
