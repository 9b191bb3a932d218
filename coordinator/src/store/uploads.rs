//! Uploads: the outputs of `(batch, attempt)` stored in one transaction with the
//! bookkeeping of their δ, and the bit-for-bit check of duplicates.
//!
//! [`Store::begin_upload`] opens the transaction on a batch its attempt holds; the
//! caller stores the outputs ([`UploadTx::store_outputs`]), reads where the δ's
//! contiguous prefix now stands ([`UploadTx::delta_progress`]), asks the lifecycle
//! ([`crate::lifecycle`]) what follows, applies it ([`UploadTx::apply_delta`],
//! [`UploadTx::move_job`]) and commits. The store decides nothing.

use sqlx::Row;

use shared::identification::Drawn;
use shared::protocol::TaskKind;

use super::codec::EncodedOutput;
use super::jobs::{insert_batch, move_job_in};
use super::leases::{BatchRow, batch_row};
use super::tally::Changes;
use super::{BatchState, JobState, Result, Store, now_ms};
use crate::lifecycle::DeltaDecision;

/// Rows per INSERT statement (SQLite allows 32 766 bound values).
const INSERT_ROWS: usize = 500;

/// One row of the INSERT: its 18 columns, then its stream — the one its job reads for
/// its kind and δ (migrations/0012_streams.sql) — and the numerics of the batch's holder. A realization another job's batch
/// stored in the same stream is a duplicate (`UNIQUE (stream_id, idx)`), compared bit
/// for bit like any other.
const STREAM_ROW: &str = "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?,
     (SELECT stream_id FROM job_streams WHERE job_id = ? AND kind = ? AND delta_index = ?),
     (SELECT numerics FROM batches WHERE id = ?))";

/// Why an upload opened no transaction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotHeld {
    /// This attempt's upload was accepted before (a retried request): nothing is written;
    /// the caller compares the outputs with the stored copies ([`Store::compare_stored`]).
    AlreadyAccepted,
    /// Another attempt holds the batch.
    Stale,
    /// The batch or its job was cancelled (or the job failed).
    Gone,
    /// No such batch.
    NotFound,
}

/// What storing an upload's outputs did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stored {
    /// Rows inserted.
    pub stored: usize,
    /// Outputs already stored (by an earlier attempt or batch).
    pub duplicates: usize,
    /// Duplicates whose bytes differ from the stored copy (kept: the first copy).
    pub mismatches: usize,
}

/// Where a δ's contiguous prefix stands after an upload moved it.
#[derive(Clone, Debug)]
pub struct StoredPrefix {
    /// The δ's value.
    pub delta: f64,
    /// Realizations 0 … planned−1 have batches.
    pub planned: usize,
    /// (conv, failed, stick) of realizations 0 … k−1, all stored, in index order.
    pub drawn: Vec<Drawn>,
}

/// An upload's write transaction (see the module doc); dropped without
/// [`UploadTx::commit`], it writes nothing.
pub struct UploadTx<'s> {
    store: &'s Store,
    tx: sqlx::Transaction<'static, sqlx::Sqlite>,
    /// Uploads pass the writer one at a time (see `Store::bulk`).
    _bulk: tokio::sync::OwnedSemaphorePermit,
    changes: Changes,
    batch: BatchRow,
    job_state: JobState,
    attempt: i64,
    now: i64,
}

impl Store {
    /// Open the write transaction of an upload of `(batch, attempt)`, if that attempt
    /// holds the batch and batch and job still want outputs.
    pub async fn begin_upload(
        &self,
        batch_id: i64,
        attempt: i64,
    ) -> Result<Result<UploadTx<'_>, NotHeld>> {
        let bulk = self
            .bulk
            .clone()
            .acquire_owned()
            .await
            .expect("the bulk semaphore is never closed");
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let (batch, job_state) = match held_batch(&mut tx, batch_id, attempt).await? {
            Ok(held) => held,
            Err(refused) => return Ok(Err(refused)),
        };
        Ok(Ok(UploadTx {
            store: self,
            tx,
            _bulk: bulk,
            changes: Changes::default(),
            batch,
            job_state,
            attempt,
            now: now_ms(),
        }))
    }

    /// How many of `outputs` differ, bit for bit, from the copy stored for the same
    /// (job, kind, δ, i) — a missing copy counts as different. Reads only.
    pub async fn compare_stored(&self, job_id: i64, outputs: &[EncodedOutput]) -> Result<usize> {
        let mut conn = self.read.acquire().await?;
        differing(&mut conn, job_id, outputs, None).await
    }
}

impl UploadTx<'_> {
    /// The batch uploaded to.
    pub fn batch(&self) -> &BatchRow {
        &self.batch
    }

    /// The state of its job when the transaction began (queued or running).
    pub fn job_state(&self) -> JobState {
        self.job_state
    }

    /// Insert the outputs not stored yet, compare the others with their stored copies
    /// bit for bit, and mark the batch done.
    pub async fn store_outputs(
        &mut self,
        worker_id: &str,
        outputs: &[EncodedOutput],
    ) -> Result<Stored> {
        let (batch_id, attempt) = (self.batch.id, self.attempt);
        let upload = Upload {
            batch: &self.batch,
            attempt,
            worker_id,
            now: self.now,
        };
        let stored = upload.insert(&mut self.tx, outputs).await?;
        self.changes.realizations(stored as u64);
        let duplicates = outputs.len() - stored;
        // A realization is a pure function of (spec, task): a copy stored before must be
        // bit-identical to this one. Verify every output this upload did not store.
        let mismatches = if duplicates > 0 {
            let own = Some((batch_id, attempt));
            differing(&mut self.tx, self.batch.job_id, outputs, own).await?
        } else {
            0
        };
        sqlx::query(
            "UPDATE batches SET state = 'done', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
             WHERE id = ? AND attempt = ?",
        )
        .bind(self.now)
        .bind(batch_id)
        .bind(attempt)
        .execute(&mut *self.tx)
        .await?;
        self.changes
            .batches(Some(self.batch.state), BatchState::Done, 1);
        Ok(Stored {
            stored,
            duplicates,
            mismatches,
        })
    }

    /// Count the δ's `newly_stored` realizations; if its contiguous prefix moved (and
    /// the δ has not converged), where it stands now.
    pub async fn delta_progress(&mut self, newly_stored: usize) -> Result<Option<StoredPrefix>> {
        let (job_id, d) = (self.batch.job_id, self.batch.delta_index);
        let row = sqlx::query(
            "UPDATE job_deltas SET stored = stored + ? WHERE job_id = ? AND delta_index = ?
             RETURNING delta, planned, prefix, n_s",
        )
        .bind(newly_stored as i64)
        .bind(job_id)
        .bind(d)
        .fetch_one(&mut *self.tx)
        .await?;
        let old_prefix: i64 = row.try_get("prefix")?;
        if row.try_get::<Option<i64>, _>("n_s")?.is_some() {
            return Ok(None);
        }
        let sample = TaskKind::Sample.as_str();
        let beyond: Vec<i64> = sqlx::query_scalar(
            "SELECT idx FROM realizations
             WHERE stream_id = (SELECT stream_id FROM job_streams WHERE job_id = ? AND kind = ? AND delta_index = ?) AND idx >= ?
             ORDER BY idx",
        )
        .bind(job_id)
        .bind(sample)
        .bind(d)
        .bind(old_prefix)
        .fetch_all(&mut *self.tx)
        .await?;
        let moved = beyond
            .iter()
            .zip(old_prefix..)
            .take_while(|(idx, expected)| *idx == expected)
            .count() as i64;
        if moved == 0 {
            return Ok(None);
        }
        let drawn: Vec<Drawn> = sqlx::query_as::<_, (f64, bool, bool)>(
            "SELECT conv, failure IS NOT NULL, stick FROM realizations
             WHERE stream_id = (SELECT stream_id FROM job_streams WHERE job_id = ? AND kind = ? AND delta_index = ?) AND idx < ?
             ORDER BY idx",
        )
        .bind(job_id)
        .bind(sample)
        .bind(d)
        .bind(old_prefix + moved)
        .fetch_all(&mut *self.tx)
        .await?
        .into_iter()
        .map(|(conv, failed, stick)| Drawn {
            conv,
            failed,
            stick,
        })
        .collect();
        Ok(Some(StoredPrefix {
            delta: row.try_get("delta")?,
            planned: row.try_get::<i64, _>("planned")? as usize,
            drawn,
        }))
    }

    /// Apply the lifecycle's decision for the δ of this batch, whose prefix is `p` and
    /// its conv (status page) `conv`: record n_s and stop whoever computes realizations
    /// it will never read; create the batches it needs; or mark it failed (the job's
    /// own state is [`UploadTx::move_job`]'s).
    pub async fn apply_delta(
        &mut self,
        p: &StoredPrefix,
        conv: Option<f64>,
        decision: &DeltaDecision,
    ) -> Result<()> {
        let (job_id, d) = (self.batch.job_id, self.batch.delta_index);
        let prefix = p.drawn.len() as i64;
        match decision {
            DeltaDecision::Converged { n_s, consumed } => {
                sqlx::query(
                    "UPDATE job_deltas SET prefix = ?, conv = ?, n_s = ? WHERE job_id = ? AND delta_index = ?",
                )
                .bind(prefix)
                .bind(conv)
                .bind(*n_s as i64)
                .bind(job_id)
                .bind(d)
                .execute(&mut *self.tx)
                .await?;
                self.cancel_from(*consumed as i64).await
            }
            DeltaDecision::Enqueue { up_to, batches } => {
                for b in batches {
                    insert_batch(&mut self.tx, job_id, b, self.now).await?;
                }
                self.changes
                    .batches(None, BatchState::Pending, batches.len() as u64);
                sqlx::query(
                    "UPDATE job_deltas SET prefix = ?, conv = ?, planned = MAX(planned, ?)
                     WHERE job_id = ? AND delta_index = ?",
                )
                .bind(prefix)
                .bind(conv)
                .bind(*up_to as i64)
                .bind(job_id)
                .bind(d)
                .execute(&mut *self.tx)
                .await?;
                Ok(())
            }
            DeltaDecision::Exhausted { message } => {
                sqlx::query(
                    "UPDATE job_deltas SET prefix = ?, conv = ?, error = ? WHERE job_id = ? AND delta_index = ?",
                )
                .bind(prefix)
                .bind(conv)
                .bind(message)
                .bind(job_id)
                .bind(d)
                .execute(&mut *self.tx)
                .await?;
                Ok(())
            }
        }
    }

    /// Cancel the open sample batches of this δ from realization `consumed` on (never
    /// read once n_s is known), so their holders stop at their next heartbeat.
    async fn cancel_from(&mut self, consumed: i64) -> Result<()> {
        for from in [BatchState::Pending, BatchState::Leased] {
            let cancelled = sqlx::query(
                "UPDATE batches SET state = 'cancelled', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
                 WHERE job_id = ? AND kind = ? AND delta_index = ? AND first_index >= ? AND state = ?",
            )
            .bind(now_ms())
            .bind(self.batch.job_id)
            .bind(TaskKind::Sample.as_str())
            .bind(self.batch.delta_index)
            .bind(consumed)
            .bind(from.as_str())
            .execute(&mut *self.tx)
            .await?
            .rows_affected();
            self.changes
                .batches(Some(from), BatchState::Cancelled, cancelled);
        }
        Ok(())
    }

    /// Whether the job still waits for something: a δ without n_s, or a fixed task not
    /// stored.
    pub async fn work_left(&mut self) -> Result<bool> {
        let job_id = self.batch.job_id;
        let open_deltas: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM job_deltas WHERE job_id = ? AND n_s IS NULL")
                .bind(job_id)
                .fetch_one(&mut *self.tx)
                .await?;
        if open_deltas > 0 {
            return Ok(true);
        }
        let open_fixed: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM batches WHERE job_id = ? AND delta_index = -1 AND state != 'done'",
        )
        .bind(job_id)
        .fetch_one(&mut *self.tx)
        .await?;
        Ok(open_fixed > 0)
    }

    /// Move the job from the state the transaction began with to `to` (the lifecycle's
    /// [`next_state`](crate::lifecycle::next_state)), with its error if it fails; a job
    /// that no longer wants outputs has its open batches cancelled. False: it was no
    /// longer in that state.
    pub async fn move_job(&mut self, to: JobState, error: Option<&str>) -> Result<bool> {
        let (job_id, from) = (self.batch.job_id, self.job_state);
        let moved = move_job_in(&mut self.tx, job_id, from, to, error, &mut self.changes).await?;
        if moved {
            self.job_state = to;
        }
        Ok(moved)
    }

    /// Commit, and move the counts in memory by what was written.
    pub async fn commit(self) -> Result<()> {
        self.tx.commit().await?;
        self.store.tally.apply(&self.changes);
        Ok(())
    }
}

/// Whether a stored decimated ω_bit and an uploaded one agree. An empty stored series
/// next to a full one was trimmed after the job was done (by earlier versions, which kept
/// δ_opt's only; [`Store::series_trimmed`]) and is not compared: the spectrum, made from the same ω_bit, still is, bit for bit. (A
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
             WHERE stream_id = (SELECT stream_id FROM job_streams WHERE job_id = ? AND kind = ? AND delta_index = ?) AND idx = ?",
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

/// The batch an upload is for and the state of its job, if `attempt` holds it and both
/// still want outputs; else what the upload gets.
async fn held_batch(
    tx: &mut sqlx::SqliteConnection,
    batch_id: i64,
    attempt: i64,
) -> Result<Result<(BatchRow, JobState), NotHeld>> {
    let row = sqlx::query(
        "SELECT b.id, b.job_id, b.kind, b.delta_index, b.first_index, b.count, b.state, b.attempt,
                j.state AS job_state
         FROM batches b JOIN jobs j ON j.id = b.job_id WHERE b.id = ?",
    )
    .bind(batch_id)
    .fetch_optional(&mut *tx)
    .await?;
    let Some(row) = row else {
        return Ok(Err(NotHeld::NotFound));
    };
    let batch = batch_row(&row)?;
    let job_state: JobState = row.try_get::<String, _>("job_state")?.parse()?;
    Ok(if batch.attempt != attempt {
        Err(NotHeld::Stale)
    } else if batch.state == BatchState::Done {
        Err(NotHeld::AlreadyAccepted)
    } else if batch.state == BatchState::Cancelled
        || !matches!(job_state, JobState::Queued | JobState::Running)
    {
        Err(NotHeld::Gone)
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
            let values = vec![STREAM_ROW; chunk.len()].join(", ");
            let sql = format!(
                "INSERT INTO realizations (job_id, kind, delta_index, idx, conv, g, stats, batch_id, attempt,
                     worker_id, stored_at, spectrum, omega_decimated, record, refined_dt, stick, failure, channels,
                     stream_id, numerics)
                 VALUES {values}
                 ON CONFLICT DO NOTHING"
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
                    .bind(o.channels.clone())
                    .bind(self.batch.job_id)
                    .bind(o.kind.as_str())
                    .bind(o.delta_index)
                    .bind(self.batch.id);
            }
            stored += insert.execute(&mut *tx).await?.rows_affected() as usize;
        }
        Ok(stored)
    }
}
