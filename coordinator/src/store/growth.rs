//! A done job that grows (docs/api.md, "Jobs that grow"): more realizations per δ, more
//! δ candidates, in one transaction. [`Store::begin_growth`] opens it on a done job; the
//! caller places the new δ on the grid ([`GrowthTx::regrid`]), reads where each δ's
//! contiguous prefix stands ([`GrowthTx::stored_prefix`]), asks the lifecycle for each
//! δ ([`crate::lifecycle::Planner::plan_delta`], on the grown spec), applies each
//! decision ([`GrowthTx::apply_delta`]), stores the grown spec ([`GrowthTx::store_spec`])
//! and the job's moves ([`GrowthTx::move_job`]), and commits. The store decides nothing.

use sqlx::Row;

use shared::identification::Drawn;
use shared::protocol::TaskKind;

use super::jobs::{NewStream, insert_batch, insert_stream, move_job_in};
use super::tally::Changes;
use super::uploads::StoredPrefix;
use super::{BatchState, JobState, Result, Store, now_ms};
use crate::lifecycle::DeltaDecision;

/// A growth's write transaction; dropped without [`GrowthTx::commit`], it writes nothing.
pub struct GrowthTx<'s> {
    store: &'s Store,
    tx: sqlx::Transaction<'static, sqlx::Sqlite>,
    changes: Changes,
    job_id: i64,
    now: i64,
}

/// Added to every `delta_index` while the grid is renumbered, so that no two rows share
/// a key on the way (a grid has far fewer δ: `shared::job::limits`).
const SHIFT: i64 = 1 << 40;

impl Store {
    /// Open the write transaction of a growth of job `job_id`, if it is still in `from`
    /// (done) with its realizations, and no reanalysis of it runs. None otherwise
    /// (nothing changed).
    pub async fn begin_growth(&self, job_id: i64, from: JobState) -> Result<Option<GrowthTx<'_>>> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let open: bool = sqlx::query_scalar(
            "SELECT EXISTS (SELECT 1 FROM jobs WHERE id = ? AND state = ? AND realizations_purged = 0)
                AND NOT EXISTS (SELECT 1 FROM analyses WHERE job_id = ? AND state = 'analyzing')",
        )
        .bind(job_id)
        .bind(from.as_str())
        .bind(job_id)
        .fetch_one(&mut *tx)
        .await?;
        if !open {
            return Ok(None);
        }
        Ok(Some(GrowthTx {
            store: self,
            tx,
            changes: Changes::default(),
            job_id,
            now: now_ms(),
        }))
    }
}

impl GrowthTx<'_> {
    /// Renumber the job's δ onto the grown grid: `places[d]` is the new index of δ #d,
    /// and `added` the (index, value, stream key) of each new δ (no batch yet; its stream
    /// may hold realizations of other jobs). Rows of every table that names a δ by index
    /// move with it.
    pub async fn regrid(&mut self, places: &[usize], added: &[(usize, f64, String)]) -> Result<()> {
        if places.iter().enumerate().any(|(d, &to)| d != to) {
            for table in ["job_deltas", "batches", "realizations", "job_streams"] {
                // `table` is one of the three names above, never a client's text.
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE {table} SET delta_index = delta_index + ? WHERE job_id = ? AND delta_index >= 0"
                )))
                .bind(SHIFT)
                .bind(self.job_id)
                .execute(&mut *self.tx)
                .await?;
                for (d, &to) in places.iter().enumerate() {
                    sqlx::query(sqlx::AssertSqlSafe(format!(
                        "UPDATE {table} SET delta_index = ? WHERE job_id = ? AND delta_index = ?"
                    )))
                    .bind(to as i64)
                    .bind(self.job_id)
                    .bind(d as i64 + SHIFT)
                    .execute(&mut *self.tx)
                    .await?;
                }
            }
        }
        for (d, delta, key) in added {
            sqlx::query(
                "INSERT INTO job_deltas (job_id, delta_index, delta, planned) VALUES (?, ?, ?, 0)",
            )
            .bind(self.job_id)
            .bind(*d as i64)
            .bind(delta)
            .execute(&mut *self.tx)
            .await?;
            let stream = NewStream {
                kind: TaskKind::Sample,
                delta_index: *d as i64,
                key: key.clone(),
            };
            insert_stream(&mut self.tx, self.job_id, &stream).await?;
        }
        Ok(())
    }

    /// Where δ #`d`'s contiguous prefix of stored realizations stands (every row from 0
    /// on without a gap, lookahead rows included), and how far its batches reach.
    pub async fn stored_prefix(&mut self, d: usize) -> Result<StoredPrefix> {
        let row = sqlx::query(
            "SELECT delta, planned FROM job_deltas WHERE job_id = ? AND delta_index = ?",
        )
        .bind(self.job_id)
        .bind(d as i64)
        .fetch_one(&mut *self.tx)
        .await?;
        let rows: Vec<(i64, f64, bool, bool)> = sqlx::query_as(
            "SELECT idx, conv, failure IS NOT NULL, stick FROM realizations
             WHERE stream_id = (SELECT stream_id FROM job_streams WHERE job_id = ? AND kind = ? AND delta_index = ?) ORDER BY idx",
        )
        .bind(self.job_id)
        .bind(TaskKind::Sample.as_str())
        .bind(d as i64)
        .fetch_all(&mut *self.tx)
        .await?;
        let drawn = rows
            .into_iter()
            .zip(0..)
            .take_while(|((idx, ..), expected)| idx == expected)
            .map(|((_, conv, failed, stick), _)| Drawn {
                conv,
                failed,
                stick,
            })
            .collect();
        Ok(StoredPrefix {
            delta: row.try_get("delta")?,
            planned: row.try_get::<i64, _>("planned")? as usize,
            drawn,
        })
    }

    /// Apply the lifecycle's decision for δ #`d` of the grown job, whose prefix is `p`
    /// and its conv `conv`: n_s again (the same, or later when the old bound stopped it);
    /// or its batches — those cancelled once n_s was known offered again up to `up_to`,
    /// then the new ones; or its failure. Returns the batches now pending for it.
    pub async fn apply_delta(
        &mut self,
        d: usize,
        p: &StoredPrefix,
        conv: Option<f64>,
        decision: &DeltaDecision,
    ) -> Result<u64> {
        let (job_id, d) = (self.job_id, d as i64);
        let prefix = p.drawn.len() as i64;
        let (n_s, up_to, error) = match decision {
            DeltaDecision::Converged { n_s, .. } => (Some(*n_s as i64), None, None),
            DeltaDecision::Enqueue { up_to, .. } => (None, Some(*up_to as i64), None),
            DeltaDecision::Exhausted { message } => (None, None, Some(message.as_str())),
        };
        sqlx::query(
            "UPDATE job_deltas SET prefix = ?, conv = ?, n_s = ?, error = ?, n_red = NULL,
                 log_likelihood = NULL, planned = MAX(planned, COALESCE(?, 0))
             WHERE job_id = ? AND delta_index = ?",
        )
        .bind(prefix)
        .bind(conv)
        .bind(n_s)
        .bind(error)
        .bind(up_to)
        .bind(job_id)
        .bind(d)
        .execute(&mut *self.tx)
        .await?;
        let DeltaDecision::Enqueue { up_to, batches } = decision else {
            return Ok(0);
        };
        let reopened = sqlx::query(
            "UPDATE batches SET state = 'pending', updated_at = ?
             WHERE job_id = ? AND kind = ? AND delta_index = ? AND state = 'cancelled' AND first_index < ?",
        )
        .bind(self.now)
        .bind(job_id)
        .bind(TaskKind::Sample.as_str())
        .bind(d)
        .bind(*up_to as i64)
        .execute(&mut *self.tx)
        .await?
        .rows_affected();
        self.changes
            .batches(Some(BatchState::Cancelled), BatchState::Pending, reopened);
        for b in batches {
            insert_batch(&mut self.tx, job_id, b, self.now).await?;
        }
        self.changes
            .batches(None, BatchState::Pending, batches.len() as u64);
        Ok(reopened + batches.len() as u64)
    }

    /// The job's grown spec (JSON) stored under its next revision (workers holding the
    /// old spec get the new one with their next claim) and its old result dropped (a new
    /// one comes with the analysis).
    pub async fn store_spec(&mut self, spec: &str) -> Result<()> {
        sqlx::query("UPDATE jobs SET spec = ?, revision = revision + 1 WHERE id = ?")
            .bind(spec)
            .bind(self.job_id)
            .execute(&mut *self.tx)
            .await?;
        sqlx::query("DELETE FROM results WHERE job_id = ?")
            .bind(self.job_id)
            .execute(&mut *self.tx)
            .await?;
        Ok(())
    }

    /// Move the job from `from` to `to` (the lifecycle's), with `error` if it fails.
    /// False: it was no longer in `from`.
    pub async fn move_job(
        &mut self,
        from: JobState,
        to: JobState,
        error: Option<&str>,
    ) -> Result<bool> {
        move_job_in(
            &mut self.tx,
            self.job_id,
            from,
            to,
            error,
            &mut self.changes,
        )
        .await
    }

    /// Commit, and move the counts in memory by what was written.
    pub async fn commit(self) -> Result<()> {
        self.tx.commit().await?;
        self.store.tally.apply(&self.changes);
        Ok(())
    }
}
