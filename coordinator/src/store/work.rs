//! The batch queue: claims with a lease, heartbeats, uploads, hand-backs, failures.
//!
//! Every write after a claim is fenced by `(batch id, attempt)`: the claim increments
//! `attempt`, so a holder whose lease expired and whose batch was claimed again writes
//! nothing. An upload also does the bookkeeping of its δ in the same transaction:
//! it advances the contiguous prefix of stored realizations, asks the caller's
//! convergence rule for a plan on that prefix, and either records n_s, enqueues the
//! batches the rule needs next, or fails the job when the δ has run out of usable
//! realizations.

use sqlx::Row;

use shared::identification::{Drawn, Plan};
use shared::protocol::TaskKind;

use super::codec::{EncodedOutput, task_kind};
use super::jobs::{NewBatch, close_open_batches, fail_job_in, insert_batch};
use super::tally::Changes;
use super::{BatchState, JobState, Result, Store, now_ms};

/// Rows per INSERT statement (SQLite allows 32 766 bound values).
const INSERT_ROWS: usize = 500;

/// Who claims.
#[derive(Clone, Debug)]
pub struct WorkerInfo {
    pub id: String,
    pub host: String,
    pub build: String,
    /// Its numerics fingerprint (admitted: a refused worker is never stored).
    pub numerics: String,
    pub threads: i64,
}

#[derive(Clone, Debug)]
pub struct BatchRow {
    pub id: i64,
    pub job_id: i64,
    pub kind: TaskKind,
    pub delta_index: i64,
    pub first: i64,
    pub count: i64,
    pub state: BatchState,
    pub attempt: i64,
}

/// A worker as `GET /v1/workers` shows it.
#[derive(Clone, Debug)]
pub struct WorkerRow {
    pub id: String,
    pub host: String,
    pub build: String,
    pub numerics: String,
    pub threads: i64,
    /// Unix ms.
    pub first_seen: i64,
    pub last_seen: i64,
}

/// A claimed batch.
#[derive(Clone, Debug)]
pub struct Claimed {
    pub batch: BatchRow,
    pub job_uid: String,
    /// The job spec, unless the worker said it knows the job.
    pub spec: Option<String>,
    pub lease_expires_at: i64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeartbeatOutcome {
    Continue { lease_expires_at: i64 },
    Stop,
    Stale,
    NotFound,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum UploadOutcome {
    Stored {
        job_id: i64,
        stored: usize,
        duplicates: usize,
        /// Duplicates whose bytes differ from the stored copy (kept: the first copy).
        mismatches: usize,
        /// The job has every realization it needs and is now `analyzing`.
        analysis_ready: bool,
        /// The upload left a δ with too few usable realizations: the job is now `failed`
        /// with this error.
        job_failed: Option<String>,
    },
    /// This attempt's upload was accepted before (a retried request): nothing is written;
    /// the caller compares the outputs with the stored copies ([`Store::compare_stored`]).
    AlreadyAccepted,
    /// Another attempt holds the batch.
    Stale,
    /// The batch or its job was cancelled (or the job failed).
    Gone,
    NotFound,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FailOutcome {
    /// The batch is back in the queue; it has failed this many times.
    Requeued {
        failures: i64,
    },
    /// The batch failed `max_failures` times: its job is `failed` with `error`, which
    /// names the δ (or fixed task), the batch and every failed attempt with its worker.
    JobFailed {
        job_id: i64,
        error: String,
    },
    /// The attempt does not hold the batch (a newer attempt does, or it is done or cancelled).
    Stale,
    NotFound,
}

/// Longest worker id or error text kept in a batch's failure history (both come from
/// workers: untrusted sizes).
const HISTORY_FIELD_CHARS: usize = 300;

fn clip(text: &str, chars: usize) -> String {
    match text.char_indices().nth(chars) {
        Some((end, _)) => format!("{}…", &text[..end]),
        None => text.to_string(),
    }
}

/// The convergence rule, as the store's caller applies it: `decide(delta_index, drawn)`
/// on (conv_i, failed, stick) of realizations 0 … k−1, all present, in index order.
pub type Decide<'a> = &'a (dyn Fn(usize, &[Drawn]) -> Plan + Send + Sync);

fn batch_row(r: &sqlx::sqlite::SqliteRow) -> Result<BatchRow> {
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

/// Batches of `batch_size` realizations covering `from … to−1` of δ `delta_index`.
pub fn sample_batches(
    delta_index: usize,
    from: usize,
    to: usize,
    batch_size: usize,
) -> Vec<NewBatch> {
    (from..to)
        .step_by(batch_size.max(1))
        .map(|first| NewBatch {
            kind: TaskKind::Sample,
            delta_index: delta_index as i64,
            first: first as i64,
            count: (to - first).min(batch_size) as i64,
        })
        .collect()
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
        }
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
        .bind(&capped)
        .bind(&worker.id)
        .bind(expires)
        .bind(now)
        .bind(&worker.numerics)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(row) = row else {
            tx.commit().await?;
            self.tally.apply(&changes);
            return Ok((None, expired));
        };
        let batch = batch_row(&row)?;
        changes.batches(Some(BatchState::Pending), BatchState::Leased, 1);
        let started = sqlx::query(
            "UPDATE jobs SET state = 'running', updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
             WHERE id = ? AND state = 'queued'",
        )
        .bind(batch.job_id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        changes.jobs(Some(JobState::Queued), JobState::Running, started);
        // The passes advance by the realizations claimed over the job's priority.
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
            .bind(now)
            .bind(batch.job_id)
            .bind(&owner)
            .bind(batch.count)
            .execute(&mut *tx)
            .await?;
        // The spec only if the worker does not hold it already.
        let known = serde_json::to_string(known_jobs).unwrap_or_else(|_| "[]".into());
        let row = sqlx::query(
            "SELECT uid, CASE WHEN uid IN (SELECT value FROM json_each(?)) THEN NULL ELSE spec END AS spec
             FROM jobs WHERE id = ?",
        )
        .bind(known)
        .bind(batch.job_id)
        .fetch_one(&mut *tx)
        .await?;
        let job_uid: String = row.try_get("uid")?;
        let spec: Option<String> = row.try_get("spec")?;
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

    /// Store the outputs of `(batch, attempt)` and advance its δ (see the module doc).
    pub async fn upload(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        outputs: &[EncodedOutput],
        decide: Decide<'_>,
        batch_size: usize,
    ) -> Result<UploadOutcome> {
        let _bulk = self
            .bulk
            .acquire()
            .await
            .expect("the bulk semaphore is never closed");
        let now = now_ms();
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let (batch, job_state) = match held_batch(&mut tx, batch_id, attempt).await? {
            Ok(held) => held,
            Err(outcome) => return Ok(outcome),
        };
        let mut changes = Changes::default();
        let upload = Upload {
            batch: &batch,
            attempt,
            worker_id,
            now,
        };
        let stored = upload.insert(&mut tx, outputs).await?;
        changes.realizations(stored as u64);
        let duplicates = outputs.len() - stored;
        // A realization is a pure function of (spec, task): a copy stored before must be
        // bit-identical to this one. Verify every output this upload did not store.
        let mismatches = if duplicates > 0 {
            differing(&mut tx, batch.job_id, outputs, Some((batch_id, attempt))).await?
        } else {
            0
        };
        sqlx::query(
            "UPDATE batches SET state = 'done', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
             WHERE id = ? AND attempt = ?",
        )
        .bind(now)
        .bind(batch_id)
        .bind(attempt)
        .execute(&mut *tx)
        .await?;
        changes.batches(Some(batch.state), BatchState::Done, 1);

        let mut job_failed = None;
        if batch.kind == TaskKind::Sample {
            let delta = Delta {
                job_id: batch.job_id,
                delta_index: batch.delta_index,
                decide,
                batch_size,
            };
            job_failed = delta.advance(&mut tx, stored as i64, &mut changes).await?;
        }
        let analysis_ready = job_failed.is_none()
            && start_analysis_if_ready(&mut tx, batch.job_id, job_state, &mut changes).await?;
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(UploadOutcome::Stored {
            job_id: batch.job_id,
            stored,
            duplicates,
            mismatches,
            analysis_ready,
            job_failed,
        })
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

    /// An attempt of the batch failed — its worker could not simulate a task, or its
    /// upload was refused as invalid: offer the batch again at once, or fail the job after
    /// `max_failures` failures. Each failure is kept in the batch's history
    /// (`last_error`: "attempt N by worker 'W': error; …"), and the job's error quotes it.
    pub async fn fail_batch(
        &self,
        batch_id: i64,
        attempt: i64,
        worker_id: &str,
        error: &str,
        max_failures: i64,
    ) -> Result<FailOutcome> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let row = sqlx::query(
            "SELECT b.job_id, b.kind, b.delta_index, b.first_index, b.count, b.attempt, b.state,
                    b.failures, b.last_error, d.delta
             FROM batches b LEFT JOIN job_deltas d ON d.job_id = b.job_id AND d.delta_index = b.delta_index
             WHERE b.id = ?",
        )
        .bind(batch_id)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(row) = row else {
            return Ok(FailOutcome::NotFound);
        };
        let job_id: i64 = row.try_get("job_id")?;
        let state: BatchState = row.try_get::<String, _>("state")?.parse()?;
        if row.try_get::<i64, _>("attempt")? != attempt || !state.is_open() {
            return Ok(FailOutcome::Stale);
        }
        let failures = row.try_get::<i64, _>("failures")? + 1;
        let entry = format!(
            "attempt {attempt} by worker '{}': {}",
            clip(worker_id, HISTORY_FIELD_CHARS),
            clip(error, HISTORY_FIELD_CHARS)
        );
        let history = match row.try_get::<Option<String>, _>("last_error")? {
            Some(before) if !before.is_empty() => format!("{before}; {entry}"),
            _ => entry,
        };
        sqlx::query(
            "UPDATE batches SET state = 'pending', failures = ?, last_error = ?, lease_owner = NULL,
                 lease_expires_at = NULL, updated_at = ?
             WHERE id = ?",
        )
        .bind(failures)
        .bind(&history)
        .bind(now_ms())
        .bind(batch_id)
        .execute(&mut *tx)
        .await?;
        let mut changes = Changes::default();
        changes.batches(Some(state), BatchState::Pending, 1);
        let outcome = if failures >= max_failures {
            let kind = task_kind(row.try_get("kind")?)?;
            let delta_index: i64 = row.try_get("delta_index")?;
            let first: i64 = row.try_get("first_index")?;
            let what = match kind {
                TaskKind::Sample => {
                    let count: i64 = row.try_get("count")?;
                    let delta: Option<f64> = row.try_get("delta")?;
                    format!(
                        "δ = {} (deltas[{delta_index}]) failed: realizations {first}–{} (batch {batch_id})",
                        delta.map_or("?".to_string(), |d| d.to_string()),
                        first + count - 1
                    )
                }
                TaskKind::Experiment => {
                    format!("the experiment task (experiment #{first}) failed (batch {batch_id})")
                }
                TaskKind::Deterministic => {
                    format!("the {kind} task failed (batch {batch_id})")
                }
            };
            let error = format!("{what} failed on {failures} attempts: {history}");
            if kind == TaskKind::Sample {
                sqlx::query("UPDATE job_deltas SET error = ? WHERE job_id = ? AND delta_index = ?")
                    .bind(&error)
                    .bind(job_id)
                    .bind(delta_index)
                    .execute(&mut *tx)
                    .await?;
            }
            fail_job_in(&mut tx, job_id, &error, &mut changes).await?;
            FailOutcome::JobFailed { job_id, error }
        } else {
            FailOutcome::Requeued { failures }
        };
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(outcome)
    }

    /// How many of `outputs` differ, bit for bit, from the copy stored for the same
    /// (job, kind, δ, i) — a missing copy counts as different. Reads only.
    pub async fn compare_stored(&self, job_id: i64, outputs: &[EncodedOutput]) -> Result<usize> {
        let mut conn = self.read.acquire().await?;
        differing(&mut conn, job_id, outputs, None).await
    }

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

/// Whether a stored decimated ω_bit and an uploaded one agree. An empty stored series
/// next to a full one was trimmed after the job was done ([`Store::trim_series`]) and is
/// not compared: the spectrum, made from the same ω_bit, still is, bit for bit. (A
/// realization that failed has no series, but then its failure text differs too.)
fn series_same(stored: &[u8], uploaded: &[u8]) -> bool {
    stored == uploaded || stored.is_empty()
}

/// How many of `outputs` differ from their stored copies (conv, G_b, solver counts,
/// spectrum, decimated ω_bit unless trimmed, refined Δt, stick, failure text, the
/// record if both have one); `own`: rows stored by this
/// (batch, attempt) are skipped (they are these very outputs).
async fn differing(
    conn: &mut sqlx::SqliteConnection,
    job_id: i64,
    outputs: &[EncodedOutput],
    own: Option<(i64, i64)>,
) -> Result<usize> {
    let mut differing = 0usize;
    for o in outputs {
        let existing = sqlx::query(
            "SELECT conv, g, stats, spectrum, omega_decimated, record, refined_dt, stick, failure,
                    channels, batch_id, attempt FROM realizations
             WHERE job_id = ? AND kind = ? AND delta_index = ? AND idx = ?",
        )
        .bind(job_id)
        .bind(o.kind.as_str())
        .bind(o.delta_index)
        .bind(o.idx)
        .fetch_optional(&mut *conn)
        .await?;
        let Some(existing) = existing else {
            differing += 1;
            continue;
        };
        let key = (
            existing.try_get::<i64, _>("batch_id")?,
            existing.try_get::<i64, _>("attempt")?,
        );
        if own == Some(key) {
            continue;
        }
        let record_same = match (existing.try_get::<Option<String>, _>("record")?, &o.record) {
            (Some(a), Some(b)) => a == *b,
            _ => true,
        };
        let same = existing.try_get::<f64, _>("conv")?.to_bits() == o.conv.to_bits()
            && existing.try_get::<String, _>("g")? == o.g
            && existing.try_get::<String, _>("stats")? == o.stats
            && existing.try_get::<Vec<u8>, _>("spectrum")? == o.spectrum
            && series_same(
                &existing.try_get::<Vec<u8>, _>("omega_decimated")?,
                &o.omega_decimated,
            )
            && existing
                .try_get::<Option<f64>, _>("refined_dt")?
                .map(f64::to_bits)
                == o.refined_dt.map(f64::to_bits)
            && existing.try_get::<bool, _>("stick")? == o.stick
            && existing.try_get::<Option<String>, _>("failure")? == o.failure
            && existing.try_get::<Vec<u8>, _>("channels")? == o.channels
            && record_same;
        if !same {
            differing += 1;
        }
    }
    Ok(differing)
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

/// The batch an upload is for and the state of its job, if `attempt` holds it and both
/// still want outputs; else what the upload gets.
async fn held_batch(
    tx: &mut sqlx::SqliteConnection,
    batch_id: i64,
    attempt: i64,
) -> Result<Result<(BatchRow, JobState), UploadOutcome>> {
    let row = sqlx::query(
        "SELECT b.id, b.job_id, b.kind, b.delta_index, b.first_index, b.count, b.state, b.attempt,
                j.state AS job_state
         FROM batches b JOIN jobs j ON j.id = b.job_id WHERE b.id = ?",
    )
    .bind(batch_id)
    .fetch_optional(&mut *tx)
    .await?;
    let Some(row) = row else {
        return Ok(Err(UploadOutcome::NotFound));
    };
    let batch = batch_row(&row)?;
    let job_state: JobState = row.try_get::<String, _>("job_state")?.parse()?;
    Ok(if batch.attempt != attempt {
        Err(UploadOutcome::Stale)
    } else if batch.state == BatchState::Done {
        Err(UploadOutcome::AlreadyAccepted)
    } else if batch.state == BatchState::Cancelled
        || !matches!(job_state, JobState::Queued | JobState::Running)
    {
        Err(UploadOutcome::Gone)
    } else {
        Ok((batch, job_state))
    })
}

/// Who uploads to which batch, for the rows it inserts.
struct Upload<'a> {
    batch: &'a BatchRow,
    attempt: i64,
    worker_id: &'a str,
    now: i64,
}

impl Upload<'_> {
    /// Insert the outputs that are not stored yet; returns how many were.
    async fn insert(
        &self,
        tx: &mut sqlx::SqliteConnection,
        outputs: &[EncodedOutput],
    ) -> Result<usize> {
        let mut stored = 0usize;
        for chunk in outputs.chunks(INSERT_ROWS) {
            let values =
                vec!["(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"; chunk.len()]
                    .join(", ");
            let sql = format!(
                "INSERT INTO realizations (job_id, kind, delta_index, idx, conv, g, stats, batch_id, attempt,
                     worker_id, stored_at, spectrum, omega_decimated, record, refined_dt, stick, failure, channels)
                 VALUES {values}
                 ON CONFLICT (job_id, kind, delta_index, idx) DO NOTHING"
            );
            // Only placeholders are spliced in: every value is bound.
            let mut insert = sqlx::query(sqlx::AssertSqlSafe(sql));
            for o in chunk {
                insert = insert
                    .bind(self.batch.job_id)
                    .bind(o.kind.as_str())
                    .bind(o.delta_index)
                    .bind(o.idx)
                    .bind(o.conv)
                    .bind(o.g.clone())
                    .bind(o.stats.clone())
                    .bind(self.batch.id)
                    .bind(self.attempt)
                    .bind(self.worker_id.to_string())
                    .bind(self.now)
                    .bind(o.spectrum.clone())
                    .bind(o.omega_decimated.clone())
                    .bind(o.record.clone())
                    .bind(o.refined_dt)
                    .bind(o.stick)
                    .bind(o.failure.clone())
                    .bind(o.channels.clone());
            }
            stored += insert.execute(&mut *tx).await?.rows_affected() as usize;
        }
        Ok(stored)
    }
}

/// Every δ converged and the fixed tasks stored: the job (in `job_state`, queued or
/// running) is now `analyzing`, and its open batches (e.g. speculative ones) are closed.
async fn start_analysis_if_ready(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    job_state: JobState,
    changes: &mut Changes,
) -> Result<bool> {
    let open_deltas: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM job_deltas WHERE job_id = ? AND n_s IS NULL")
            .bind(job_id)
            .fetch_one(&mut *tx)
            .await?;
    if open_deltas > 0 {
        return Ok(false);
    }
    let open_fixed: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM batches WHERE job_id = ? AND delta_index = -1 AND state != 'done'",
    )
    .bind(job_id)
    .fetch_one(&mut *tx)
    .await?;
    if open_fixed > 0 {
        return Ok(false);
    }
    let ready = sqlx::query(
        "UPDATE jobs SET state = 'analyzing', updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
         WHERE id = ? AND state IN ('queued', 'running')",
    )
    .bind(job_id)
    .execute(&mut *tx)
    .await?
    .rows_affected();
    changes.jobs(Some(job_state), JobState::Analyzing, ready);
    // Nothing else of this job is needed.
    close_open_batches(tx, job_id, changes).await?;
    Ok(ready > 0)
}

/// The bookkeeping of one δ after an upload to it (the module doc).
struct Delta<'a> {
    job_id: i64,
    delta_index: i64,
    decide: Decide<'a>,
    batch_size: usize,
}

/// Where a δ stands once its prefix moved.
struct Prefix {
    delta: f64,
    planned: i64,
    /// Realizations 0 … prefix−1 are all stored.
    prefix: i64,
    /// conv(prefix) of the status page: the mean over the finished realizations.
    conv_mean: Option<f64>,
}

impl Delta<'_> {
    /// Advance the contiguous prefix, and if it moved, apply the convergence rule to it —
    /// record n_s, enqueue the batches it needs, or (too few usable realizations within
    /// the cap) mark the δ failed and fail the job, whose error is returned.
    async fn advance(
        &self,
        tx: &mut sqlx::SqliteConnection,
        newly_stored: i64,
        changes: &mut Changes,
    ) -> Result<Option<String>> {
        let Some((p, drawn)) = self.moved_prefix(tx, newly_stored).await? else {
            return Ok(None);
        };
        match (self.decide)(self.delta_index as usize, &drawn) {
            Plan::Converged { n_s, consumed } => {
                self.converged(tx, &p, n_s, consumed, changes).await?;
                Ok(None)
            }
            Plan::NeedMore { up_to } => {
                self.need_more(tx, &p, up_to, changes).await?;
                Ok(None)
            }
            Plan::Exhausted { usable, drawn } => {
                let error = format!(
                    "δ = {} (deltas[{}]) cannot be analysed: only {usable} of its first \
                     {drawn} realizations are usable (the others failed or were rejected by \
                     sampling.reject), fewer than sampling.min_realizations",
                    p.delta, self.delta_index
                );
                sqlx::query(
                    "UPDATE job_deltas SET prefix = ?, conv = ?, error = ? WHERE job_id = ? AND delta_index = ?",
                )
                .bind(p.prefix)
                .bind(p.conv_mean)
                .bind(&error)
                .bind(self.job_id)
                .bind(self.delta_index)
                .execute(&mut *tx)
                .await?;
                fail_job_in(tx, self.job_id, &error, changes).await?;
                Ok(Some(error))
            }
        }
    }

    /// Count the new realizations; if the prefix moved, where it stands and
    /// (conv, failed, stick) of realizations 0 … prefix−1 in index order.
    async fn moved_prefix(
        &self,
        tx: &mut sqlx::SqliteConnection,
        newly_stored: i64,
    ) -> Result<Option<(Prefix, Vec<Drawn>)>> {
        let row = sqlx::query(
            "UPDATE job_deltas SET stored = stored + ? WHERE job_id = ? AND delta_index = ?
             RETURNING delta, planned, prefix, n_s",
        )
        .bind(newly_stored)
        .bind(self.job_id)
        .bind(self.delta_index)
        .fetch_one(&mut *tx)
        .await?;
        let old_prefix: i64 = row.try_get("prefix")?;
        if row.try_get::<Option<i64>, _>("n_s")?.is_some() {
            return Ok(None);
        }
        let sample = TaskKind::Sample.as_str();
        let beyond: Vec<i64> = sqlx::query_scalar(
            "SELECT idx FROM realizations WHERE job_id = ? AND kind = ? AND delta_index = ? AND idx >= ?
             ORDER BY idx",
        )
        .bind(self.job_id)
        .bind(sample)
        .bind(self.delta_index)
        .bind(old_prefix)
        .fetch_all(&mut *tx)
        .await?;
        let mut prefix = old_prefix;
        for idx in beyond {
            if idx != prefix {
                break;
            }
            prefix += 1;
        }
        if prefix == old_prefix {
            return Ok(None);
        }
        let drawn: Vec<Drawn> = sqlx::query_as::<_, (f64, bool, bool)>(
            "SELECT conv, failure IS NOT NULL, stick FROM realizations
             WHERE job_id = ? AND kind = ? AND delta_index = ? AND idx < ?
             ORDER BY idx",
        )
        .bind(self.job_id)
        .bind(sample)
        .bind(self.delta_index)
        .bind(prefix)
        .fetch_all(&mut *tx)
        .await?
        .into_iter()
        .map(|(conv, failed, stick)| Drawn {
            conv,
            failed,
            stick,
        })
        .collect();
        let finished: Vec<f64> = drawn.iter().filter(|d| !d.failed).map(|d| d.conv).collect();
        let conv_mean =
            (!finished.is_empty()).then(|| finished.iter().sum::<f64>() / finished.len() as f64);
        let p = Prefix {
            delta: row.try_get("delta")?,
            planned: row.try_get("planned")?,
            prefix,
            conv_mean,
        };
        Ok(Some((p, drawn)))
    }

    /// n_s is known: record it, and stop whoever computes realizations from `consumed`
    /// on (they are never read).
    async fn converged(
        &self,
        tx: &mut sqlx::SqliteConnection,
        p: &Prefix,
        n_s: usize,
        consumed: usize,
        changes: &mut Changes,
    ) -> Result<()> {
        sqlx::query(
            "UPDATE job_deltas SET prefix = ?, conv = ?, n_s = ? WHERE job_id = ? AND delta_index = ?",
        )
        .bind(p.prefix)
        .bind(p.conv_mean)
        .bind(n_s as i64)
        .bind(self.job_id)
        .bind(self.delta_index)
        .execute(&mut *tx)
        .await?;
        for from in [BatchState::Pending, BatchState::Leased] {
            let cancelled = sqlx::query(
                "UPDATE batches SET state = 'cancelled', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
                 WHERE job_id = ? AND kind = ? AND delta_index = ? AND first_index >= ? AND state = ?",
            )
            .bind(now_ms())
            .bind(self.job_id)
            .bind(TaskKind::Sample.as_str())
            .bind(self.delta_index)
            .bind(consumed as i64)
            .bind(from.as_str())
            .execute(&mut *tx)
            .await?
            .rows_affected();
            changes.batches(Some(from), BatchState::Cancelled, cancelled);
        }
        Ok(())
    }

    /// The rule needs realizations up to `up_to`: enqueue what has no batch yet.
    async fn need_more(
        &self,
        tx: &mut sqlx::SqliteConnection,
        p: &Prefix,
        up_to: usize,
        changes: &mut Changes,
    ) -> Result<()> {
        let up_to = up_to as i64;
        let now = now_ms();
        if up_to > p.planned {
            let batches = sample_batches(
                self.delta_index as usize,
                p.planned as usize,
                up_to as usize,
                self.batch_size,
            );
            for b in &batches {
                insert_batch(tx, self.job_id, b, now).await?;
            }
            changes.batches(None, BatchState::Pending, batches.len() as u64);
        }
        sqlx::query(
            "UPDATE job_deltas SET prefix = ?, conv = ?, planned = MAX(planned, ?)
             WHERE job_id = ? AND delta_index = ?",
        )
        .bind(p.prefix)
        .bind(p.conv_mean)
        .bind(up_to)
        .bind(self.job_id)
        .bind(self.delta_index)
        .execute(&mut *tx)
        .await?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_batches_cover_the_range_and_clip_the_last() {
        let b = sample_batches(1, 20, 45, 10);
        let spans: Vec<(i64, i64)> = b.iter().map(|b| (b.first, b.count)).collect();
        assert_eq!(spans, vec![(20, 10), (30, 10), (40, 5)]);
        assert!(sample_batches(0, 10, 10, 10).is_empty());
    }

    #[test]
    fn failure_history_fields_are_clipped_on_char_boundaries() {
        assert_eq!(clip("short", 10), "short");
        assert_eq!(clip("δδδδ", 2), "δδ…");
        assert_eq!(
            clip(&"x".repeat(1000), HISTORY_FIELD_CHARS).chars().count(),
            301
        );
    }
}
