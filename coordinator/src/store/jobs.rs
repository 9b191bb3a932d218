//! Jobs: submit, list, status, the moves of a job's state, purge.

use std::collections::BTreeMap;

use sqlx::Row;

use shared::protocol::TaskKind;

use shared::identification::Drawn;

use super::codec::row_key;
use super::tally::Changes;
use super::{BatchState, JobState, Result, Store, now_ms};
use crate::lifecycle::NewBatch;

/// A job to insert, with its streams, its δ as they start and its first batches.
#[derive(Clone, Debug)]
pub struct NewJob {
    /// Its public id, a UUID v7.
    pub uid: String,
    /// The spec's `name`.
    pub name: String,
    /// The client user who submitted it (docs/api.md: only it may cancel the job).
    pub owner: String,
    /// Its weight in the fair share (docs/api.md, "Fair shares"); not part of the spec.
    pub priority: i64,
    /// The numerics fingerprint the job is pinned to: the coordinator's own.
    pub numerics: String,
    /// The validated spec as JSON, every default written out (never the priority).
    pub spec_json: String,
    /// Queued; analyzing when its streams already hold everything; failed (with
    /// `error`) when a δ's stored prefix exhausts it.
    pub state: JobState,
    /// Why it failed at once.
    pub error: Option<String>,
    /// Realizations its streams held before it (stored by other jobs).
    pub reused: i64,
    /// The δ candidates in grid order (position = `delta_index`).
    pub deltas: Vec<NewDelta>,
    /// The stream each (kind, δ) reads (`PreparedJob::stream_keys`).
    pub streams: Vec<NewStream>,
    /// The first batches ([`Planner::plan_start`](crate::lifecycle::Planner::plan_start)).
    pub batches: Vec<NewBatch>,
}

/// A δ of a new job as it starts.
#[derive(Clone, Debug, Default)]
pub struct NewDelta {
    /// The candidate δ.
    pub delta: f64,
    /// Realizations 0 … planned−1 are stored or have batches.
    pub planned: usize,
    /// Realizations its stream holds already, at any index.
    pub stored: usize,
    /// Of them, the contiguous prefix 0 … prefix−1.
    pub prefix: usize,
    /// conv of that prefix.
    pub conv: Option<f64>,
    /// n_s, when that prefix already converged.
    pub n_s: Option<usize>,
    /// Why the δ cannot be analysed, when its stored prefix says so.
    pub error: Option<String>,
}

/// The stream a (kind, δ) of a new job reads (migrations/0012_streams.sql).
#[derive(Clone, Debug)]
pub struct NewStream {
    /// The kind of its realizations.
    pub kind: TaskKind,
    /// Its δ's index on the job's grid (−1 for the fixed tasks).
    pub delta_index: i64,
    /// The stream's key (`shared::job::StreamKeys`).
    pub key: String,
}

/// A stored realization of a stream: its index and what the prefix rule reads of it.
pub type StreamRow = (i64, Drawn);

/// The transaction of a submit ([`Store::begin_submit`]): read what the new job's
/// streams hold ([`SubmitTx::stream_rows`]), let the lifecycle plan on it, insert the
/// job as planned ([`SubmitTx::insert`]) and commit. Dropped without
/// [`SubmitTx::commit`], it writes nothing.
pub struct SubmitTx<'s> {
    store: &'s Store,
    tx: sqlx::Transaction<'static, sqlx::Sqlite>,
    changes: Changes,
}

/// A job as stored, without its spec (a `jobs` row).
#[derive(Clone, Debug)]
pub struct JobRow {
    /// The row id: internal (the logs' `job`); clients see `uid`.
    pub id: i64,
    /// The public id of the API: a UUID v7, or 19 hex digits for older jobs.
    pub uid: String,
    /// The spec's `name`.
    pub name: String,
    /// Who submitted it; `default` for the jobs stored before jobs had owners
    /// (migrations/0004_job_owner.sql).
    pub owner: String,
    /// Where it stands in the lifecycle.
    pub state: JobState,
    /// Why it failed (the δ, the batch's attempts, or the analysis); None otherwise.
    pub error: Option<String>,
    /// When it was submitted: RFC 3339 text, UTC, to the millisecond.
    pub created_at: String,
    /// Its last move of state or purge, RFC 3339 UTC: what `--retain-days` ages it by.
    pub updated_at: String,
    /// Its realizations and batches were purged, its result kept
    /// (migrations/0007_retention.sql).
    pub realizations_purged: bool,
    /// Realizations its streams held when it was submitted: stored by other jobs, not
    /// simulated for it (migrations/0012_streams.sql).
    pub reused: i64,
    /// The numerics fingerprint it is pinned to.
    pub numerics: String,
}

/// Which jobs a list shows, and in which order (docs/api.md, `GET /v1/jobs`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct JobFilter {
    /// Newest first (else oldest first, the default).
    pub newest_first: bool,
    /// Only this owner's jobs.
    pub owner: Option<String>,
    /// Only the jobs in this state.
    pub state: Option<JobState>,
    /// Only the jobs whose name contains this text (case-sensitive).
    pub name: Option<String>,
}

/// One page of `GET /v1/jobs`.
#[derive(Clone, Debug)]
pub struct JobPage {
    /// At most `limit` jobs, in the filter's order.
    pub jobs: Vec<JobRow>,
    /// More jobs follow the last of this page.
    pub more: bool,
}

/// A δ candidate of a job and where its Monte Carlo stands (a `job_deltas` row).
#[derive(Clone, Debug)]
pub struct DeltaRow {
    /// Its position on the job's grid.
    pub delta_index: i64,
    /// The candidate δ.
    pub delta: f64,
    /// Realizations 0 … planned−1 have batches.
    pub planned: i64,
    /// Realizations stored, at any index.
    pub stored: i64,
    /// Realizations 0 … prefix−1 are all stored.
    pub prefix: i64,
    /// conv(prefix) over the finished realizations (docs/method.md §2).
    pub conv: Option<f64>,
    /// The realizations the prefix rule converged with; None until it has.
    pub n_s: Option<i64>,
    /// N_red, from the result once the job is done.
    pub n_red: Option<i64>,
    /// L(δ), from the result once the job is done.
    pub log_likelihood: Option<f64>,
    /// Set when a batch of this δ failed on its last allowed attempt, or when too few of
    /// its realizations were usable.
    pub error: Option<String>,
    /// Stored realizations whose bit speed reached ω_bit ≤ 0 in the window.
    pub stick: i64,
    /// Stored realizations the solver could not finish at any step.
    pub failed: i64,
}

/// What `GET /v1/jobs/{id}` shows.
#[derive(Clone, Debug)]
pub struct JobView {
    /// The job's row.
    pub job: JobRow,
    /// Its δ candidates in grid order.
    pub deltas: Vec<DeltaRow>,
    /// Realizations stored, of every kind (the fixed tasks' included).
    pub realizations_done: i64,
    /// Realizations of its batches not cancelled (never below `realizations_done`).
    pub realizations_planned: i64,
    /// The result summary (JSON) once done.
    pub summary: Option<String>,
}

/// The columns [`job_row`] reads, for every statement that returns jobs.
macro_rules! job_columns {
    () => {
        "id, uid, name, owner, state, error, created_at, updated_at, realizations_purged, reused, numerics"
    };
}

fn job_row(row: &sqlx::sqlite::SqliteRow) -> Result<JobRow> {
    Ok(JobRow {
        id: row.try_get("id")?,
        uid: row.try_get("uid")?,
        name: row.try_get("name")?,
        owner: row.try_get("owner")?,
        state: row.try_get::<String, _>("state")?.parse()?,
        error: row.try_get("error")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
        realizations_purged: row.try_get::<i64, _>("realizations_purged")? != 0,
        reused: row.try_get("reused")?,
        numerics: row.try_get("numerics")?,
    })
}

impl Store {
    /// Insert a job as planned on empty streams, in one transaction (a job whose
    /// streams may hold realizations is planned inside a [`SubmitTx`]).
    pub async fn create_job(&self, job: &NewJob) -> Result<JobRow> {
        let mut tx = self.begin_submit().await?;
        let row = tx.insert(job).await?;
        tx.commit().await?;
        Ok(row)
    }

    /// Open the transaction of a submit.
    pub async fn begin_submit(&self) -> Result<SubmitTx<'_>> {
        Ok(SubmitTx {
            store: self,
            tx: self.write.begin_with("BEGIN IMMEDIATE").await?,
            changes: Changes::default(),
        })
    }

    /// Every job, oldest first.
    pub async fn list_jobs(&self) -> Result<Vec<JobRow>> {
        let rows = sqlx::query(concat!("SELECT ", job_columns!(), " FROM jobs ORDER BY id"))
            .fetch_all(&self.read)
            .await?;
        rows.iter().map(job_row).collect()
    }

    /// A page of the jobs that pass `filter`, in its order: at most `limit` after the
    /// job `after` (from the first without it). None when `after` names no job.
    pub async fn list_jobs_page(
        &self,
        after: Option<&str>,
        limit: usize,
        filter: &JobFilter,
    ) -> Result<Option<JobPage>> {
        let after_id = match after {
            None if filter.newest_first => i64::MAX,
            None => 0,
            Some(uid) => match self.job_by_uid(uid).await? {
                Some(job) => job.id,
                None => return Ok(None),
            },
        };
        // Ids grow with creation: the order of ids is the order of creation, and the
        // cursor is the last id of the page before.
        let query = if filter.newest_first {
            concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs WHERE id < ?1 AND (?2 IS NULL OR owner = ?2)",
                " AND (?3 IS NULL OR state = ?3) AND (?4 IS NULL OR instr(name, ?4) > 0)",
                " ORDER BY id DESC LIMIT ?5"
            )
        } else {
            concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs WHERE id > ?1 AND (?2 IS NULL OR owner = ?2)",
                " AND (?3 IS NULL OR state = ?3) AND (?4 IS NULL OR instr(name, ?4) > 0)",
                " ORDER BY id LIMIT ?5"
            )
        };
        let rows = sqlx::query(query)
            .bind(after_id)
            .bind(filter.owner.as_deref())
            .bind(filter.state.map(|s| s.as_str()))
            .bind(filter.name.as_deref())
            .bind(limit.saturating_add(1).min(i64::MAX as usize) as i64)
            .fetch_all(&self.read)
            .await?;
        let mut jobs = rows.iter().map(job_row).collect::<Result<Vec<_>>>()?;
        let more = jobs.len() > limit;
        jobs.truncate(limit);
        Ok(Some(JobPage { jobs, more }))
    }

    /// The job of a public id; None when there is none.
    pub async fn job_by_uid(&self, uid: &str) -> Result<Option<JobRow>> {
        let row = sqlx::query(concat!(
            "SELECT ",
            job_columns!(),
            " FROM jobs WHERE uid = ?"
        ))
        .bind(uid)
        .fetch_optional(&self.read)
        .await?;
        row.as_ref().map(job_row).transpose()
    }

    /// The job of a row id; None when there is none.
    pub async fn job_by_id(&self, id: i64) -> Result<Option<JobRow>> {
        let row = sqlx::query(concat!(
            "SELECT ",
            job_columns!(),
            " FROM jobs WHERE id = ?"
        ))
        .bind(id)
        .fetch_optional(&self.read)
        .await?;
        row.as_ref().map(job_row).transpose()
    }

    /// The status of a job, with its candidates and progress.
    pub async fn job_view(&self, uid: &str) -> Result<Option<JobView>> {
        let Some(job) = self.job_by_uid(uid).await? else {
            return Ok(None);
        };
        let rows = sqlx::query(
            "SELECT delta_index, delta, planned, stored, prefix, conv, n_s, n_red, log_likelihood, error
             FROM job_deltas WHERE job_id = ? ORDER BY delta_index",
        )
        .bind(job.id)
        .fetch_all(&self.read)
        .await?;
        // Per δ: (sticking, failed) realizations stored, from the covering index.
        let outcomes: BTreeMap<i64, (i64, i64)> = sqlx::query_as::<_, (i64, i64, i64)>(
            "SELECT js.delta_index, COALESCE(SUM(r.stick), 0), COUNT(r.failure)
             FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id
             WHERE js.job_id = ? AND js.kind = ? GROUP BY js.delta_index",
        )
        .bind(job.id)
        .bind(TaskKind::Sample.as_str())
        .fetch_all(&self.read)
        .await?
        .into_iter()
        .map(|(d, stick, failed)| (d, (stick, failed)))
        .collect();
        let mut deltas = Vec::with_capacity(rows.len());
        for r in &rows {
            let delta_index: i64 = r.try_get("delta_index")?;
            let (stick, failed) = outcomes.get(&delta_index).copied().unwrap_or((0, 0));
            deltas.push(DeltaRow {
                delta_index,
                delta: r.try_get("delta")?,
                planned: r.try_get("planned")?,
                stored: r.try_get("stored")?,
                prefix: r.try_get("prefix")?,
                conv: r.try_get("conv")?,
                n_s: r.try_get("n_s")?,
                n_red: r.try_get("n_red")?,
                log_likelihood: r.try_get("log_likelihood")?,
                error: r.try_get("error")?,
                stick,
                failed,
            });
        }
        let realizations_planned: i64 = sqlx::query_scalar(
            "SELECT COALESCE(SUM(count), 0) FROM batches WHERE job_id = ? AND state != 'cancelled'",
        )
        .bind(job.id)
        .fetch_one(&self.read)
        .await?;
        let realizations_done: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id
             WHERE js.job_id = ?",
        )
        .bind(job.id)
        .fetch_one(&self.read)
        .await?;
        let summary: Option<String> =
            sqlx::query_scalar("SELECT summary FROM results WHERE job_id = ?")
                .bind(job.id)
                .fetch_optional(&self.read)
                .await?;
        Ok(Some(JobView {
            job,
            deltas,
            realizations_done,
            realizations_planned: realizations_planned.max(realizations_done),
            summary,
        }))
    }

    /// The stored spec of a job (JSON) and its public id.
    pub async fn job_spec(&self, job_id: i64) -> Result<Option<(String, String)>> {
        let row = sqlx::query("SELECT uid, spec FROM jobs WHERE id = ?")
            .bind(job_id)
            .fetch_optional(&self.read)
            .await?;
        row.map(|r| Ok((r.try_get("uid")?, r.try_get("spec")?)))
            .transpose()
    }

    /// Pin the jobs stored before jobs had a numerics pin (migration 0006) to `numerics`;
    /// returns how many.
    pub async fn pin_unpinned_jobs(&self, numerics: &str) -> Result<u64> {
        Ok(
            sqlx::query("UPDATE jobs SET numerics = ? WHERE numerics = ''")
                .bind(numerics)
                .execute(&self.write)
                .await?
                .rows_affected(),
        )
    }

    /// The row ids of the jobs in `state`, oldest first.
    pub async fn jobs_in_state(&self, state: JobState) -> Result<Vec<i64>> {
        Ok(
            sqlx::query_scalar("SELECT id FROM jobs WHERE state = ? ORDER BY id")
                .bind(state.as_str())
                .fetch_all(&self.read)
                .await?,
        )
    }

    /// Move job `job_id` from `from` to `to` (a decision of the lifecycle,
    /// [`crate::lifecycle::next_state`]), with `error` if it fails; a job that no longer
    /// wants outputs has its open batches cancelled, so their holders are told to stop at
    /// their next heartbeat. False: the job was no longer in `from` (nothing changed).
    pub async fn move_job(
        &self,
        job_id: i64,
        from: JobState,
        to: JobState,
        error: Option<&str>,
    ) -> Result<bool> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let mut changes = Changes::default();
        let moved = move_job_in(&mut tx, job_id, from, to, error, &mut changes).await?;
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(moved)
    }

    /// Remove a finished job (done, failed or cancelled: `from`, as its purge was decided
    /// on) and its δ candidates, batches, realizations, claims and result; with
    /// `keep_result`, only its realizations and batches, the job then marked
    /// `realizations_purged` (its status, result and figures still served). Returns the
    /// realizations removed; None when the job is no longer in `from`. The counts in
    /// memory move by the rows deleted, as for every other write. The freed pages go back
    /// to the file system with [`Store::reclaim`].
    pub async fn purge_job(
        &self,
        id: i64,
        from: JobState,
        keep_result: bool,
    ) -> Result<Option<u64>> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let state: Option<String> = sqlx::query_scalar("SELECT state FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
        let state = state.map(|s| s.parse::<JobState>()).transpose()?;
        if state != Some(from) {
            return Ok(None);
        }
        let state = from;
        let mut changes = Changes::default();
        let batches: Vec<(String, i64)> =
            sqlx::query_as("SELECT state, COUNT(*) FROM batches WHERE job_id = ? GROUP BY state")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
        for (batch_state, n) in batches {
            changes.batches_deleted(batch_state.parse()?, n as u64);
        }
        let realizations = drop_streams(&mut tx, id).await?;
        changes.realizations_deleted(realizations);
        if keep_result {
            sqlx::query("DELETE FROM batches WHERE job_id = ?")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("DELETE FROM claims WHERE job_id = ?")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query(
                "UPDATE jobs SET realizations_purged = 1, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now') WHERE id = ?",
            )
            .bind(id)
            .execute(&mut *tx)
            .await?;
        } else {
            // job_deltas, batches, claims and results go with it (ON DELETE CASCADE).
            sqlx::query("DELETE FROM jobs WHERE id = ?")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            changes.jobs_deleted(state, 1);
        }
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(Some(realizations))
    }

    /// The finished jobs last changed more than `age` ago, not yet purged (with
    /// `keep_result`, the jobs already purged that way are not listed again): the
    /// retention of `serve --retain-days`.
    pub async fn expired_jobs(
        &self,
        age: std::time::Duration,
        keep_result: bool,
    ) -> Result<Vec<String>> {
        // The times are the text SQLite writes (strftime), so they compare as text.
        let rows = sqlx::query_scalar::<_, String>(
            "SELECT uid FROM jobs
             WHERE state IN ('done', 'failed', 'cancelled')
               AND updated_at < strftime('%Y-%m-%dT%H:%M:%fZ', 'now', ?)
               AND (? = 0 OR realizations_purged = 0)
             ORDER BY id",
        )
        .bind(format!("-{:.3} seconds", age.as_secs_f64()))
        .bind(i64::from(keep_result))
        .fetch_all(&self.read)
        .await?;
        Ok(rows)
    }
}

impl SubmitTx<'_> {
    /// The realizations stored for the stream `key`, by index: none for a stream no job
    /// has read yet.
    pub async fn stream_rows(&mut self, key: &str) -> Result<Vec<StreamRow>> {
        let rows: Vec<(i64, f64, bool, bool)> = sqlx::query_as(
            "SELECT r.idx, r.conv, r.failure IS NOT NULL, r.stick
             FROM streams s JOIN realizations r ON r.stream_id = s.id
             WHERE s.key = ? ORDER BY r.idx",
        )
        .bind(key)
        .fetch_all(&mut *self.tx)
        .await?;
        Ok(rows
            .into_iter()
            .map(|(idx, conv, failed, stick)| {
                (
                    idx,
                    Drawn {
                        conv,
                        failed,
                        stick,
                    },
                )
            })
            .collect())
    }

    /// Insert the job, its δ as planned, its streams and its first batches.
    pub async fn insert(&mut self, job: &NewJob) -> Result<JobRow> {
        let now = now_ms();
        let tx = &mut *self.tx;
        // An owner coming back after a pause starts at the least pass of the owners still
        // competing, and a job at the least pass of its owner's active jobs: neither
        // banks the time it was away (store/share.rs).
        sqlx::query(
            "INSERT INTO owners (owner, pass) VALUES (?, COALESCE(
                 (SELECT MIN(o.pass) FROM owners o WHERE EXISTS (SELECT 1 FROM jobs j
                      WHERE j.owner = o.owner AND j.state IN ('queued', 'running'))), 0))
             ON CONFLICT (owner) DO UPDATE SET pass = MAX(pass, excluded.pass)",
        )
        .bind(&job.owner)
        .execute(&mut *tx)
        .await?;
        let row = sqlx::query(concat!(
            "INSERT INTO jobs (uid, name, owner, spec, state, error, reused, priority, numerics, pass)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?,
                 COALESCE((SELECT MIN(pass) FROM jobs WHERE owner = ? AND state IN ('queued', 'running')), 0))
             RETURNING ", job_columns!()
        ))
        .bind(&job.uid)
        .bind(&job.name)
        .bind(&job.owner)
        .bind(&job.spec_json)
        .bind(job.state.as_str())
        .bind(&job.error)
        .bind(job.reused)
        .bind(job.priority)
        .bind(&job.numerics)
        .bind(&job.owner)
        .fetch_one(&mut *tx)
        .await?;
        let created = job_row(&row)?;
        for (d, delta) in job.deltas.iter().enumerate() {
            sqlx::query(
                "INSERT INTO job_deltas (job_id, delta_index, delta, planned, stored, prefix, conv, n_s, error)
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(created.id)
            .bind(d as i64)
            .bind(delta.delta)
            .bind(delta.planned as i64)
            .bind(delta.stored as i64)
            .bind(delta.prefix as i64)
            .bind(delta.conv)
            .bind(delta.n_s.map(|n| n as i64))
            .bind(&delta.error)
            .execute(&mut *tx)
            .await?;
        }
        for stream in &job.streams {
            insert_stream(&mut *tx, created.id, stream).await?;
        }
        for b in &job.batches {
            insert_batch(&mut *tx, created.id, b, now).await?;
        }
        self.changes.jobs(None, job.state, 1);
        self.changes
            .batches(None, BatchState::Pending, job.batches.len() as u64);
        Ok(created)
    }

    /// Commit, and move the counts in memory by what was written.
    pub async fn commit(self) -> Result<()> {
        self.tx.commit().await?;
        self.store.tally.apply(&self.changes);
        Ok(())
    }
}

/// Job `job_id` reads the stream `s.key` for its (kind, δ), the stream made if no job
/// had it.
pub(super) async fn insert_stream(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    s: &NewStream,
) -> Result<()> {
    sqlx::query("INSERT INTO streams (key) VALUES (?) ON CONFLICT (key) DO NOTHING")
        .bind(&s.key)
        .execute(&mut *tx)
        .await?;
    sqlx::query(
        "INSERT INTO job_streams (job_id, kind, delta_index, stream_id)
         VALUES (?, ?, ?, (SELECT id FROM streams WHERE key = ?))",
    )
    .bind(job_id)
    .bind(s.kind.as_str())
    .bind(s.delta_index)
    .bind(&s.key)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Job `id` stops reading its streams: the rows it stored that another job reads are
/// credited to that job (the reader of the lowest id), the others deleted, and a stream
/// no job reads any more goes too. Returns the rows deleted.
async fn drop_streams(tx: &mut sqlx::SqliteConnection, id: i64) -> Result<u64> {
    sqlx::query(
        "UPDATE realizations SET (job_id, delta_index) = (
             SELECT js.job_id, js.delta_index FROM job_streams js
             WHERE js.stream_id = realizations.stream_id AND js.job_id <> ? ORDER BY js.job_id LIMIT 1)
         WHERE job_id = ? AND stream_id IN (SELECT stream_id FROM job_streams WHERE job_id <> ?)",
    )
    .bind(id)
    .bind(id)
    .bind(id)
    .execute(&mut *tx)
    .await?;
    let deleted = sqlx::query("DELETE FROM realizations WHERE job_id = ?")
        .bind(id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
    let streams: Vec<i64> =
        sqlx::query_scalar("DELETE FROM job_streams WHERE job_id = ? RETURNING stream_id")
            .bind(id)
            .fetch_all(&mut *tx)
            .await?;
    for stream in streams {
        sqlx::query(
            "DELETE FROM streams WHERE id = ? AND NOT EXISTS (SELECT 1 FROM job_streams WHERE stream_id = ?)",
        )
        .bind(stream)
        .bind(stream)
        .execute(&mut *tx)
        .await?;
    }
    Ok(deleted)
}

pub(super) async fn insert_batch(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    b: &NewBatch,
    now: i64,
) -> Result<()> {
    let (kind, delta_index, first, count) = match *b {
        NewBatch::Fixed(task) => {
            let (kind, delta_index, first) = row_key(task);
            (kind, delta_index, first, 1)
        }
        NewBatch::Samples {
            delta_index,
            first,
            count,
        } => (
            TaskKind::Sample,
            delta_index as i64,
            first as i64,
            count as i64,
        ),
    };
    sqlx::query(
        "INSERT INTO batches (job_id, kind, delta_index, first_index, count, state, created_at, updated_at)
         VALUES (?, ?, ?, ?, ?, 'pending', ?, ?)",
    )
    .bind(job_id)
    .bind(kind.as_str())
    .bind(delta_index)
    .bind(first)
    .bind(count)
    .bind(now)
    .bind(now)
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// Cancel every pending or leased batch of a job.
pub(super) async fn close_open_batches(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    changes: &mut Changes,
) -> Result<()> {
    for from in [BatchState::Pending, BatchState::Leased] {
        let closed = sqlx::query(
            "UPDATE batches SET state = 'cancelled', lease_owner = NULL, lease_expires_at = NULL, updated_at = ?
             WHERE job_id = ? AND state = ?",
        )
        .bind(now_ms())
        .bind(job_id)
        .bind(from.as_str())
        .execute(&mut *tx)
        .await?
        .rows_affected();
        changes.batches(Some(from), BatchState::Cancelled, closed);
    }
    Ok(())
}

/// Move a job from `from` to `to` inside `tx` (see [`Store::move_job`]); false when it
/// was no longer in `from`.
pub(super) async fn move_job_in(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    from: JobState,
    to: JobState,
    error: Option<&str>,
    changes: &mut Changes,
) -> Result<bool> {
    let moved = sqlx::query(
        "UPDATE jobs SET state = ?, error = COALESCE(?, error),
             updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
         WHERE id = ? AND state = ?",
    )
    .bind(to.as_str())
    .bind(error)
    .bind(job_id)
    .bind(from.as_str())
    .execute(&mut *tx)
    .await?
    .rows_affected();
    changes.jobs(Some(from), to, moved);
    if moved > 0 && !to.wants_outputs() {
        close_open_batches(tx, job_id, changes).await?;
    }
    Ok(moved > 0)
}
