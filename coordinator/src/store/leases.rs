//! The batch queue's leases: claims (by fair share), heartbeats, hand-backs and the
//! expiry of leases whose holder went silent.
//!
//! Every write after a claim is fenced by `(batch id, attempt)`: the claim increments
//! `attempt`, so a holder whose lease expired and whose batch was claimed again writes
//! nothing.

use sqlx::Row;

use shared::protocol::TaskKind;

use super::codec::task_kind;
use super::tally::Changes;
use super::workers::WorkerInfo;
use super::{BatchState, JobState, Result, Store, now_ms};
use crate::lifecycle::{JobEvent, next_state};

/// A batch as stored (a `batches` row): its tasks, its state and its fencing token.
#[derive(Clone, Debug)]
pub struct BatchRow {
    /// The batch id (the `{id}` of the worker protocol's paths).
    pub id: i64,
    /// Its job's row id.
    pub job_id: i64,
    /// What it computes: the deterministic run, an experiment, or samples of one δ.
    pub kind: TaskKind,
    /// Its δ's index (−1 for a fixed task).
    pub delta_index: i64,
    /// Its first realization, or the experiment's index (the `first_index` column).
    pub first: i64,
    /// Its tasks: realizations first … first+count−1 (1 for a fixed task).
    pub count: i64,
    /// Pending, leased, done or cancelled.
    pub state: BatchState,
    /// The fencing token: every claim increments it, and a write carrying another changes nothing.
    pub attempt: i64,
}

impl BatchRow {
    /// The tasks of this batch.
    pub fn tasks(&self) -> Result<Vec<shared::identification::Task>> {
        super::codec::batch_tasks(self.kind, self.delta_index, self.first, self.count)
    }
}

/// A claimed batch.
#[derive(Clone, Debug)]
pub struct Claimed {
    /// The batch, with the attempt this claim took.
    pub batch: BatchRow,
    /// The public id of its job.
    pub job_uid: String,
    /// The job spec, unless the worker said it knows the job.
    pub spec: Option<String>,
    /// When the lease runs out without a heartbeat, Unix ms.
    pub lease_expires_at: i64,
}

/// What a heartbeat of `(batch, attempt)` gets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeartbeatOutcome {
    /// The lease is extended (taken again if it had run out and nobody claimed the batch).
    Continue {
        /// The new end of the lease, Unix ms.
        lease_expires_at: i64,
    },
    /// The batch is done or cancelled, or its job no longer runs: the holder stops.
    Stop,
    /// A later claim took the batch (another attempt): nothing changed.
    Stale,
    /// No such batch.
    NotFound,
}

pub(super) fn batch_row(r: &sqlx::sqlite::SqliteRow) -> Result<BatchRow> {
    Ok(BatchRow {
        id: r.try_get("id")?,
        job_id: r.try_get("job_id")?,
        kind: task_kind(r.try_get("kind")?)?,
        delta_index: r.try_get("delta_index")?,
        first: r.try_get("first_index")?,
        count: r.try_get("count")?,
        state: r.try_get::<String, _>("state")?.parse()?,
        attempt: r.try_get("attempt")?,
    })
}

impl Store {
    /// Put expired leases back in the queue; returns how many expired.
    pub async fn expire_leases(&self, now: i64) -> Result<u64> {
        let mut conn = self.write.acquire().await?;
        let mut changes = Changes::default();
        let expired = expire_in(&mut conn, now, &mut changes).await?;
        self.tally.apply(&changes);
        Ok(expired)
    }

    /// Lease the next batch to `worker` for `lease_ms`: expired leases are first put back
    /// in the queue (their count is returned), then one `UPDATE … RETURNING` takes the
    /// next pending batch by fair share ([`share`](super::share): the owner, then its
    /// job, with the least pass; an owner over `max_share` of the last minute's claims
    /// only when every other owner with work is over it too), increments its attempt,
    /// and the job's and owner's passes advance by the batch's realizations over the
    /// job's priority. Only jobs pinned to a fingerprint of `admitted_json` (a JSON array,
    /// docs/api.md "Numerics") are considered.
    pub async fn claim(
        &self,
        worker: &WorkerInfo,
        known_jobs: &[String],
        lease_ms: i64,
        max_share: f64,
        admitted_json: &str,
    ) -> Result<(Option<Claimed>, u64)> {
        let now = now_ms();
        let expires = now + lease_ms;
        let (sweep, upsert_worker) = self.housekeeping(now, &worker.id);
        let capped = self
            .recent
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .over(now, max_share);
        let capped = serde_json::to_string(&capped).unwrap_or_else(|_| "[]".into());
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let mut changes = Changes::default();
        let expired = if sweep {
            expire_in(&mut tx, now, &mut changes).await?
        } else {
            0
        };
        if upsert_worker {
            super::workers::record_worker(&mut tx, worker, now).await?;
        }
        let lease = Lease {
            worker_id: &worker.id,
            numerics: &worker.numerics,
            now,
            expires,
        };
        let Some(batch) = lease.take_next(&mut tx, admitted_json, &capped).await? else {
            tx.commit().await?;
            self.tally.apply(&changes);
            return Ok((None, expired));
        };
        changes.batches(Some(BatchState::Pending), BatchState::Leased, 1);
        // The lifecycle's queued → running on a claim (a running job stays running).
        let (from, to) = (
            JobState::Queued,
            next_state(JobState::Queued, JobEvent::Claimed),
        );
        let to = to.expect("a queued job can be claimed");
        let started = lease.start_job(&mut tx, batch.job_id, from, to).await?;
        changes.jobs(Some(from), to, started);
        let owner = lease.advance_passes(&mut tx, &batch).await?;
        let (job_uid, spec) = job_for_worker(&mut tx, batch.job_id, known_jobs).await?;
        tx.commit().await?;
        self.tally.apply(&changes);
        // Only a cap reads the last minute's shares: without one, nothing to keep.
        if max_share < 1.0 {
            self.recent
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .add(now, &owner, batch.count);
        }
        Ok((
            Some(Claimed {
                batch,
                job_uid,
                spec,
                lease_expires_at: expires,
            }),
            expired,
        ))
    }

    /// Whether this claim should sweep expired leases (at most every 250 ms; the upkeep
    /// loop sweeps every second too) and record the worker (at most every 5 s per worker):
    /// both are writes that most claims can skip.
    fn housekeeping(&self, now: i64, worker_id: &str) -> (bool, bool) {
        let mut h = self.housekeeping.lock().unwrap_or_else(|p| p.into_inner());
        let sweep = now - h.last_sweep_ms >= 250;
        if sweep {
            h.last_sweep_ms = now;
        }
        if h.workers_seen.len() > 100_000 {
            h.workers_seen.clear();
        }
        let upsert = h
            .workers_seen
            .get(worker_id)
            .is_none_or(|t| now - t >= 5_000);
        if upsert {
            h.workers_seen.insert(worker_id.to_string(), now);
        }
        (sweep, upsert)
    }

    /// A batch by id; None when there is none.
    pub async fn batch(&self, batch_id: i64) -> Result<Option<BatchRow>> {
        let row = sqlx::query(
            "SELECT id, job_id, kind, delta_index, first_index, count, state, attempt FROM batches WHERE id = ?",
        )
        .bind(batch_id)
        .fetch_optional(&self.read)
        .await?;
        row.as_ref().map(batch_row).transpose()
    }

    /// Extend the lease of `(batch, attempt)`, or tell its holder to stop.
    pub async fn heartbeat(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        lease_ms: i64,
    ) -> Result<HeartbeatOutcome> {
        let now = now_ms();
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let row = sqlx::query(
            "SELECT b.state, b.attempt, j.state AS job_state FROM batches b JOIN jobs j ON j.id = b.job_id
             WHERE b.id = ?",
        )
        .bind(batch_id)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(row) = row else {
            return Ok(HeartbeatOutcome::NotFound);
        };
        let state: BatchState = row.try_get::<String, _>("state")?.parse()?;
        let job_state: JobState = row.try_get::<String, _>("job_state")?.parse()?;
        if row.try_get::<i64, _>("attempt")? != attempt {
            return Ok(HeartbeatOutcome::Stale);
        }
        let mut changes = Changes::default();
        sqlx::query("UPDATE workers SET last_seen = ? WHERE id = ?")
            .bind(now)
            .bind(worker_id)
            .execute(&mut *tx)
            .await?;
        let outcome = if !matches!(job_state, JobState::Queued | JobState::Running)
            || !state.is_open()
        {
            HeartbeatOutcome::Stop
        } else {
            // Same attempt: nobody else was given the batch, even if the lease ran out
            // and it went back to the queue — the holder takes it again.
            let expires = now + lease_ms;
            sqlx::query(
                "UPDATE batches SET state = 'leased', lease_owner = ?, lease_expires_at = ?, updated_at = ?
                 WHERE id = ? AND attempt = ?",
            )
            .bind(worker_id)
            .bind(expires)
            .bind(now)
            .bind(batch_id)
            .bind(attempt)
            .execute(&mut *tx)
            .await?;
            if state == BatchState::Pending {
                changes.batches(Some(BatchState::Pending), BatchState::Leased, 1);
            }
            HeartbeatOutcome::Continue {
                lease_expires_at: expires,
            }
        };
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(outcome)
    }

    /// Hand back an unstarted (or abandoned) batch: it goes back to the queue at once.
    pub async fn release(&self, batch_id: i64, attempt: i64) -> Result<bool> {
        let released = sqlx::query(
            "UPDATE batches SET state = 'pending', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
             WHERE id = ? AND attempt = ? AND state = 'leased'",
        )
        .bind(now_ms())
        .bind(batch_id)
        .bind(attempt)
        .execute(&self.write)
        .await?
        .rows_affected();
        let mut changes = Changes::default();
        changes.batches(Some(BatchState::Leased), BatchState::Pending, released);
        self.tally.apply(&changes);
        Ok(released > 0)
    }
}

/// Put every expired lease back in the queue.
async fn expire_in(
    conn: &mut sqlx::SqliteConnection,
    now: i64,
    changes: &mut Changes,
) -> Result<u64> {
    let expired = sqlx::query(
        "UPDATE batches SET state = 'pending', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
         WHERE state = 'leased' AND lease_expires_at < ?",
    )
    .bind(now)
    .bind(now)
    .execute(&mut *conn)
    .await?
    .rows_affected();
    changes.batches(Some(BatchState::Leased), BatchState::Pending, expired);
    Ok(expired)
}

/// A claim being made: who takes the lease, and until when.
struct Lease<'a> {
    worker_id: &'a str,
    numerics: &'a str,
    now: i64,
    expires: i64,
}

impl Lease<'_> {
    /// Lease the next pending batch by fair share (see [`Store::claim`]) among the jobs
    /// pinned to an admitted fingerprint, owners in `capped` last; None when none waits.
    async fn take_next(
        &self,
        tx: &mut sqlx::SqliteConnection,
        admitted_json: &str,
        capped: &str,
    ) -> Result<Option<BatchRow>> {
        let row = sqlx::query(
            "WITH runnable AS (
                 SELECT j.id, j.owner, j.pass FROM jobs j
                 WHERE j.state IN ('queued', 'running')
                   AND j.numerics IN (SELECT value FROM json_each(?))
                   AND EXISTS (SELECT 1 FROM batches b WHERE b.state = 'pending' AND b.job_id = j.id)),
             chosen AS (
                 SELECT r.id FROM runnable r LEFT JOIN owners o ON o.owner = r.owner
                 ORDER BY r.owner IN (SELECT value FROM json_each(?)), COALESCE(o.pass, 0), r.owner,
                          r.pass, r.id
                 LIMIT 1)
             UPDATE batches SET state = 'leased', attempt = attempt + 1, lease_owner = ?, lease_expires_at = ?,
                 updated_at = ?, numerics = ?
             WHERE id = (SELECT id FROM batches WHERE state = 'pending' AND job_id = (SELECT id FROM chosen)
                         ORDER BY first_index, delta_index, id LIMIT 1)
             RETURNING id, job_id, kind, delta_index, first_index, count, state, attempt",
        )
        .bind(admitted_json)
        .bind(capped)
        .bind(self.worker_id)
        .bind(self.expires)
        .bind(self.now)
        .bind(self.numerics)
        .fetch_optional(&mut *tx)
        .await?;
        row.as_ref().map(batch_row).transpose()
    }

    /// A job in `from` (queued) whose first batch is claimed moves to `to` (running,
    /// docs/api.md's states); returns 1 if it was in `from`.
    async fn start_job(
        &self,
        tx: &mut sqlx::SqliteConnection,
        job_id: i64,
        from: JobState,
        to: JobState,
    ) -> Result<u64> {
        Ok(sqlx::query(
            "UPDATE jobs SET state = ?, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
             WHERE id = ? AND state = ?",
        )
        .bind(to.as_str())
        .bind(job_id)
        .bind(from.as_str())
        .execute(&mut *tx)
        .await?
        .rows_affected())
    }

    /// The job's and its owner's passes advance by the realizations claimed over the
    /// job's priority, and the claim is logged for the shares of the last minute.
    /// Returns the owner.
    async fn advance_passes(
        &self,
        tx: &mut sqlx::SqliteConnection,
        batch: &BatchRow,
    ) -> Result<String> {
        let (owner, step): (String, f64) = sqlx::query_as(
            "UPDATE jobs SET pass = pass + CAST(? AS REAL) / priority WHERE id = ?
             RETURNING owner, CAST(? AS REAL) / priority",
        )
        .bind(batch.count)
        .bind(batch.job_id)
        .bind(batch.count)
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query(
            "INSERT INTO owners (owner, pass) VALUES (?, ?)
             ON CONFLICT (owner) DO UPDATE SET pass = pass + excluded.pass",
        )
        .bind(&owner)
        .bind(step)
        .execute(&mut *tx)
        .await?;
        sqlx::query("INSERT INTO claims (at, job_id, owner, realizations) VALUES (?, ?, ?, ?)")
            .bind(self.now)
            .bind(batch.job_id)
            .bind(&owner)
            .bind(batch.count)
            .execute(&mut *tx)
            .await?;
        Ok(owner)
    }
}

/// The id a worker knows a claimed batch's job by — its public id, followed by `~rN`
/// once it has grown N times (its spec changed: a worker that holds the old spec must
/// not reuse it) — and its spec unless the worker said it holds that one already.
async fn job_for_worker(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    known_jobs: &[String],
) -> Result<(String, Option<String>)> {
    let known = serde_json::to_string(known_jobs).unwrap_or_else(|_| "[]".into());
    let row = sqlx::query(
        "SELECT key, CASE WHEN key IN (SELECT value FROM json_each(?)) THEN NULL ELSE spec END AS spec
         FROM (SELECT uid || CASE WHEN revision > 0 THEN '~r' || revision ELSE '' END AS key, spec
               FROM jobs WHERE id = ?)",
    )
    .bind(known)
    .bind(job_id)
    .fetch_one(&mut *tx)
    .await?;
    Ok((row.try_get("key")?, row.try_get("spec")?))
}
