//! Failed attempts of a batch: its worker could not simulate a task, or its upload was
//! refused as invalid. [`Store::begin_failure`] reads what the lifecycle needs to decide
//! ([`crate::lifecycle::after_failure`]: offered again, or the job fails), and
//! [`FailureTx::apply`] writes the decision, in one transaction.

use sqlx::Row;

use shared::protocol::TaskKind;

use super::codec::task_kind;
use super::jobs::move_job_in;
use super::tally::Changes;
use super::{BatchState, JobState, Result, Store, now_ms};
use crate::lifecycle::{FailDecision, FailedAttempt};

/// Why a failure report opened no transaction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NotFailed {
    /// The attempt does not hold the batch (a newer attempt does, or it is done or
    /// cancelled).
    Stale,
    /// No such batch.
    NotFound,
}

/// The batch as stored, for the decision.
#[derive(Clone, Debug)]
pub struct FailingBatch {
    /// Its id.
    pub id: i64,
    /// Its job's row id.
    pub job_id: i64,
    /// What it computes.
    pub kind: TaskKind,
    /// Its δ's index (−1 for a fixed task).
    pub delta_index: i64,
    /// Its δ's value, if it has one.
    pub delta: Option<f64>,
    /// Its first realization (or the experiment's index).
    pub first: i64,
    /// Its tasks.
    pub count: i64,
    /// Its failures so far.
    pub failures: i64,
    /// Their history.
    pub history: Option<String>,
    state: BatchState,
    /// Its job's state.
    pub job_state: JobState,
}

impl FailingBatch {
    /// The lifecycle's input for `attempt` of this batch, failed on `worker_id`
    /// with `error`.
    pub fn attempt<'a>(
        &'a self,
        attempt: i64,
        worker_id: &'a str,
        error: &'a str,
    ) -> FailedAttempt<'a> {
        FailedAttempt {
            batch_id: self.id,
            kind: self.kind,
            delta_index: self.delta_index,
            delta: self.delta,
            first: self.first,
            count: self.count,
            failures_before: self.failures,
            history: self.history.as_deref(),
            attempt,
            worker_id,
            error,
        }
    }
}

/// The write transaction of a failed attempt.
pub struct FailureTx<'s> {
    store: &'s Store,
    tx: sqlx::Transaction<'static, sqlx::Sqlite>,
    /// The batch as stored.
    pub batch: FailingBatch,
}

impl Store {
    /// Open the transaction of a failed `attempt` of `batch_id`, if it holds the batch.
    pub async fn begin_failure(
        &self,
        batch_id: i64,
        attempt: i64,
    ) -> Result<Result<FailureTx<'_>, NotFailed>> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let row = sqlx::query(
            "SELECT b.job_id, b.kind, b.delta_index, b.first_index, b.count, b.attempt, b.state,
                    b.failures, b.last_error, d.delta, j.state AS job_state
             FROM batches b JOIN jobs j ON j.id = b.job_id
                 LEFT JOIN job_deltas d ON d.job_id = b.job_id AND d.delta_index = b.delta_index
             WHERE b.id = ?",
        )
        .bind(batch_id)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(row) = row else {
            return Ok(Err(NotFailed::NotFound));
        };
        let state: BatchState = row.try_get::<String, _>("state")?.parse()?;
        if row.try_get::<i64, _>("attempt")? != attempt || !state.is_open() {
            return Ok(Err(NotFailed::Stale));
        }
        let batch = FailingBatch {
            id: batch_id,
            job_id: row.try_get("job_id")?,
            kind: task_kind(row.try_get("kind")?)?,
            delta_index: row.try_get("delta_index")?,
            delta: row.try_get("delta")?,
            first: row.try_get("first_index")?,
            count: row.try_get("count")?,
            failures: row.try_get("failures")?,
            history: row.try_get("last_error")?,
            state,
            job_state: row.try_get::<String, _>("job_state")?.parse()?,
        };
        Ok(Ok(FailureTx {
            store: self,
            tx,
            batch,
        }))
    }
}

impl FailureTx<'_> {
    /// Write the decision: the batch back in the queue with its history; on its last
    /// allowed failure its δ (a sample batch) failed, and the job moved to `job_to` (the
    /// lifecycle's next state) with the error. Commits.
    pub async fn apply(mut self, decision: &FailDecision, job_to: Option<JobState>) -> Result<()> {
        sqlx::query(
            "UPDATE batches SET state = 'pending', failures = ?, last_error = ?, lease_owner = NULL,
                 lease_expires_at = NULL, updated_at = ?
             WHERE id = ?",
        )
        .bind(decision.failures)
        .bind(&decision.history)
        .bind(now_ms())
        .bind(self.batch.id)
        .execute(&mut *self.tx)
        .await?;
        let mut changes = Changes::default();
        changes.batches(Some(self.batch.state), BatchState::Pending, 1);
        if let Some(failure) = &decision.job_fails {
            let b = &self.batch;
            if failure.delta_failed {
                sqlx::query("UPDATE job_deltas SET error = ? WHERE job_id = ? AND delta_index = ?")
                    .bind(&failure.error)
                    .bind(b.job_id)
                    .bind(b.delta_index)
                    .execute(&mut *self.tx)
                    .await?;
            }
            if let Some(to) = job_to {
                let error = Some(failure.error.as_str());
                move_job_in(&mut self.tx, b.job_id, b.job_state, to, error, &mut changes).await?;
            }
        }
        self.tx.commit().await?;
        self.store.tally.apply(&changes);
        Ok(())
    }
}
