//! Jobs: submit, list, status, cancel, the analysis' inputs and the result.

use std::collections::BTreeMap;

use sqlx::Row;

use shared::identification::RealizationOutput;
use shared::model::realization::Record;
use shared::protocol::TaskKind;

use super::codec::{OutputColumns, decode, decode_record, task_kind};
use super::tally::Changes;
use super::{BatchState, JobState, Result, Store, StoreError, now_ms};

/// A job to insert, with its first batches.
#[derive(Clone, Debug)]
pub struct NewJob {
    pub uid: String,
    pub name: String,
    /// The client user who submitted it (docs/api.md: only it may cancel the job).
    pub owner: String,
    /// Its weight in the fair share (docs/api.md, "Fair shares"); not part of the spec.
    pub priority: i64,
    /// The numerics fingerprint the job is pinned to: the coordinator's own.
    pub numerics: String,
    pub spec_json: String,
    pub deltas: Vec<f64>,
    /// Per δ: realizations 0 … planned−1 get batches now.
    pub planned: Vec<usize>,
    pub batches: Vec<NewBatch>,
}

/// A batch to insert: `count` tasks from `first` (a sample batch), or one fixed task.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NewBatch {
    pub kind: TaskKind,
    pub delta_index: i64,
    pub first: i64,
    pub count: i64,
}

#[derive(Clone, Debug)]
pub struct JobRow {
    pub id: i64,
    pub uid: String,
    pub name: String,
    /// Who submitted it; `default` for the jobs stored before jobs had owners
    /// (migrations/0004_job_owner.sql).
    pub owner: String,
    pub state: JobState,
    pub error: Option<String>,
    pub created_at: String,
    pub updated_at: String,
    /// Its realizations and batches were purged, its result kept
    /// (migrations/0007_retention.sql).
    pub realizations_purged: bool,
}

/// One page of `GET /v1/jobs`.
#[derive(Clone, Debug)]
pub struct JobPage {
    pub jobs: Vec<JobRow>,
    /// More jobs follow the last of this page.
    pub more: bool,
}

#[derive(Clone, Debug)]
pub struct DeltaRow {
    pub delta_index: i64,
    pub delta: f64,
    pub planned: i64,
    pub stored: i64,
    pub prefix: i64,
    pub conv: Option<f64>,
    pub n_s: Option<i64>,
    pub n_red: Option<i64>,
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
    pub job: JobRow,
    pub deltas: Vec<DeltaRow>,
    pub realizations_done: i64,
    pub realizations_planned: i64,
    /// The result summary (JSON) once done.
    pub summary: Option<String>,
}

/// What `DELETE /v1/jobs/{id}?purge=true` did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PurgeOutcome {
    /// The job and everything of it removed, or (`kept_result`) its realizations and
    /// batches only.
    Purged {
        id: i64,
        kept_result: bool,
        realizations: u64,
    },
    /// The caller is not the job's owner (the service layer's check, as for cancel).
    NotOwner {
        owner: String,
    },
    /// Still queued, running or analyzing: cancel it first.
    Active(JobState),
    NotFound,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CancelOutcome {
    Cancelled {
        id: i64,
    },
    /// The caller is not the job's owner, who alone may cancel it (docs/api.md). Made by
    /// the service layer's owner check, before the store is asked to change anything.
    NotOwner {
        owner: String,
    },
    NotActive(JobState),
    NotFound,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ResultLookup {
    NotFound,
    NotReady(JobState),
    Ready(String),
}

/// What [`analyze`](shared::identification::analyze) needs, read back from the rows.
pub struct AnalysisInputs {
    /// Per δ: realizations 0 … prefix−1 (the contiguous prefix the prefix rule converged
    /// on) in index order, failed and sticking ones included.
    pub samples: Vec<Vec<RealizationOutput>>,
    pub deterministic: (RealizationOutput, Record),
    /// The synthetic experiments' outputs by experiment index.
    pub experiments: BTreeMap<usize, RealizationOutput>,
    /// The numerics fingerprints of the workers whose uploads completed the job's
    /// batches, sorted.
    pub contributors: Vec<String>,
}

/// The row id and state of job `uid`, read inside the write transaction `tx` that will
/// change it (None: no such job).
async fn job_state(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    uid: &str,
) -> Result<Option<(i64, JobState)>> {
    let Some(row) = sqlx::query("SELECT id, state FROM jobs WHERE uid = ?")
        .bind(uid)
        .fetch_optional(&mut **tx)
        .await?
    else {
        return Ok(None);
    };
    Ok(Some((
        row.try_get("id")?,
        row.try_get::<String, _>("state")?.parse()?,
    )))
}

/// The columns [`job_row`] reads, for every statement that returns jobs.
macro_rules! job_columns {
    () => {
        "id, uid, name, owner, state, error, created_at, updated_at, realizations_purged"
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
    })
}

fn output_columns(row: &sqlx::sqlite::SqliteRow) -> Result<OutputColumns> {
    Ok(OutputColumns {
        conv: row.try_get("conv")?,
        g: row.try_get("g")?,
        stats: row.try_get("stats")?,
        spectrum: row.try_get("spectrum")?,
        omega_decimated: row.try_get("omega_decimated")?,
        refined_dt: row.try_get("refined_dt")?,
        stick: row.try_get("stick")?,
        failure: row.try_get("failure")?,
        channels: row.try_get("channels")?,
    })
}

impl Store {
    /// Insert a job, its candidates and its first batches, in one transaction.
    pub async fn create_job(&self, job: &NewJob) -> Result<JobRow> {
        let now = now_ms();
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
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
            "INSERT INTO jobs (uid, name, owner, spec, state, priority, numerics, pass) VALUES (?, ?, ?, ?, 'queued', ?, ?,
                 COALESCE((SELECT MIN(pass) FROM jobs WHERE owner = ? AND state IN ('queued', 'running')), 0))
             RETURNING ", job_columns!()
        ))
        .bind(&job.uid)
        .bind(&job.name)
        .bind(&job.owner)
        .bind(&job.spec_json)
        .bind(job.priority)
        .bind(&job.numerics)
        .bind(&job.owner)
        .fetch_one(&mut *tx)
        .await?;
        let created = job_row(&row)?;
        for (d, (&delta, &planned)) in job.deltas.iter().zip(&job.planned).enumerate() {
            sqlx::query(
                "INSERT INTO job_deltas (job_id, delta_index, delta, planned) VALUES (?, ?, ?, ?)",
            )
            .bind(created.id)
            .bind(d as i64)
            .bind(delta)
            .bind(planned as i64)
            .execute(&mut *tx)
            .await?;
        }
        for b in &job.batches {
            insert_batch(&mut tx, created.id, b, now).await?;
        }
        tx.commit().await?;
        let mut changes = Changes::default();
        changes.jobs(None, JobState::Queued, 1);
        changes.batches(None, BatchState::Pending, job.batches.len() as u64);
        self.tally.apply(&changes);
        Ok(created)
    }

    /// Every job, oldest first.
    pub async fn list_jobs(&self) -> Result<Vec<JobRow>> {
        let rows = sqlx::query(concat!("SELECT ", job_columns!(), " FROM jobs ORDER BY id"))
            .fetch_all(&self.read)
            .await?;
        rows.iter().map(job_row).collect()
    }

    /// A page of jobs, oldest first: at most `limit` after the job `after` (from the
    /// first without it). None when `after` names no job.
    pub async fn list_jobs_page(
        &self,
        after: Option<&str>,
        limit: usize,
    ) -> Result<Option<JobPage>> {
        let after_id = match after {
            None => 0,
            Some(uid) => match self.job_by_uid(uid).await? {
                Some(job) => job.id,
                None => return Ok(None),
            },
        };
        let rows = sqlx::query(concat!(
            "SELECT ",
            job_columns!(),
            " FROM jobs WHERE id > ? ORDER BY id LIMIT ?"
        ))
        .bind(after_id)
        .bind(limit.saturating_add(1).min(i64::MAX as usize) as i64)
        .fetch_all(&self.read)
        .await?;
        let mut jobs = rows.iter().map(job_row).collect::<Result<Vec<_>>>()?;
        let more = jobs.len() > limit;
        jobs.truncate(limit);
        Ok(Some(JobPage { jobs, more }))
    }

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
            "SELECT delta_index, COALESCE(SUM(stick), 0), COUNT(failure) FROM realizations
             WHERE job_id = ? AND kind = ? GROUP BY delta_index",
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
        let realizations_done: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM realizations WHERE job_id = ?")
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

    pub async fn jobs_in_state(&self, state: JobState) -> Result<Vec<i64>> {
        Ok(
            sqlx::query_scalar("SELECT id FROM jobs WHERE state = ? ORDER BY id")
                .bind(state.as_str())
                .fetch_all(&self.read)
                .await?,
        )
    }

    /// Cancel a job that is still active; its open batches are cancelled with it, so
    /// their holders are told to stop at their next heartbeat.
    pub async fn cancel_job(&self, uid: &str) -> Result<CancelOutcome> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let Some((id, state)) = job_state(&mut tx, uid).await? else {
            return Ok(CancelOutcome::NotFound);
        };
        if !state.is_active() {
            return Ok(CancelOutcome::NotActive(state));
        }
        sqlx::query(
            "UPDATE jobs SET state = 'cancelled', updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now') WHERE id = ?",
        )
        .bind(id)
        .execute(&mut *tx)
        .await?;
        let mut changes = Changes::default();
        changes.jobs(Some(state), JobState::Cancelled, 1);
        close_open_batches(&mut tx, id, &mut changes).await?;
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(CancelOutcome::Cancelled { id })
    }

    /// Drop the decimated ω_bit of a done job's sample realizations, except those of δ
    /// #`keep` (δ_opt): after the analysis nothing reads the others. The figures are
    /// drawn from the result, which holds fig. 4's series, and δ_opt's are kept so that
    /// the stored rows still give the whole result again (docs/deploy.md, "The
    /// database"). Written `idx` range by range, each its own short transaction, so that
    /// claims and uploads pass between them. The freed pages go back to the file system
    /// with [`Store::reclaim`]. Returns the rows trimmed.
    pub async fn trim_series(&self, job_id: i64, keep: i64) -> Result<u64> {
        const CHUNK: i64 = 1000;
        let ranges: Vec<(i64, i64)> = sqlx::query_as(
            "SELECT delta_index, max(idx) FROM realizations
             WHERE job_id = ? AND kind = ? AND delta_index <> ? GROUP BY delta_index",
        )
        .bind(job_id)
        .bind(TaskKind::Sample.as_str())
        .bind(keep)
        .fetch_all(&self.read)
        .await?;
        let mut trimmed = 0;
        for (d, last) in ranges {
            for from in (0..=last).step_by(CHUNK as usize) {
                let _bulk = self
                    .bulk
                    .acquire()
                    .await
                    .expect("the bulk semaphore is never closed");
                trimmed += sqlx::query(
                    "UPDATE realizations SET omega_decimated = x''
                     WHERE job_id = ? AND kind = ? AND delta_index = ? AND idx >= ? AND idx < ?
                       AND length(omega_decimated) > 0",
                )
                .bind(job_id)
                .bind(TaskKind::Sample.as_str())
                .bind(d)
                .bind(from)
                .bind(from + CHUNK)
                .execute(&self.write)
                .await?
                .rows_affected();
            }
        }
        Ok(trimmed)
    }

    /// Remove a finished job (done, failed or cancelled) and its δ candidates, batches,
    /// realizations, claims and result; with `keep_result`, only its realizations and
    /// batches, the job then marked `realizations_purged` (its status, result and
    /// figures still served). The counts in memory move by the rows deleted, as for
    /// every other write. The freed pages go back to the file system with
    /// [`Store::reclaim`].
    pub async fn purge_job(&self, uid: &str, keep_result: bool) -> Result<PurgeOutcome> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let Some((id, state)) = job_state(&mut tx, uid).await? else {
            return Ok(PurgeOutcome::NotFound);
        };
        if state.is_active() {
            return Ok(PurgeOutcome::Active(state));
        }
        let mut changes = Changes::default();
        let batches: Vec<(String, i64)> =
            sqlx::query_as("SELECT state, COUNT(*) FROM batches WHERE job_id = ? GROUP BY state")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
        for (batch_state, n) in batches {
            changes.batches_deleted(batch_state.parse()?, n as u64);
        }
        let realizations = sqlx::query("DELETE FROM realizations WHERE job_id = ?")
            .bind(id)
            .execute(&mut *tx)
            .await?
            .rows_affected();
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
        Ok(PurgeOutcome::Purged {
            id,
            kept_result: keep_result,
            realizations,
        })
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

    /// A job fails (a poison batch, an analysis error): its open batches are cancelled.
    pub async fn fail_job(&self, job_id: i64, error: &str) -> Result<bool> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let mut changes = Changes::default();
        let changed = fail_job_in(&mut tx, job_id, error, &mut changes).await?;
        tx.commit().await?;
        self.tally.apply(&changes);
        Ok(changed)
    }

    /// Store the result of an analysed job and mark it done — unless it was cancelled
    /// meanwhile (then nothing changes and this returns false).
    pub async fn finish_job(
        &self,
        job_id: i64,
        summary: &str,
        result: &str,
        per_delta: &[(i64, f64)],
    ) -> Result<bool> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let changed = sqlx::query(
            "UPDATE jobs SET state = 'done', error = NULL, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
             WHERE id = ? AND state = 'analyzing'",
        )
        .bind(job_id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if changed == 0 {
            return Ok(false);
        }
        sqlx::query("INSERT OR REPLACE INTO results (job_id, summary, result) VALUES (?, ?, ?)")
            .bind(job_id)
            .bind(summary)
            .bind(result)
            .execute(&mut *tx)
            .await?;
        for (d, (n_red, log_likelihood)) in per_delta.iter().enumerate() {
            sqlx::query("UPDATE job_deltas SET n_red = ?, log_likelihood = ? WHERE job_id = ? AND delta_index = ?")
                .bind(n_red)
                .bind(log_likelihood)
                .bind(job_id)
                .bind(d as i64)
                .execute(&mut *tx)
                .await?;
        }
        tx.commit().await?;
        let mut changes = Changes::default();
        changes.jobs(Some(JobState::Analyzing), JobState::Done, 1);
        self.tally.apply(&changes);
        Ok(true)
    }

    /// The whole result of a job (JSON), or why there is none.
    pub async fn result(&self, uid: &str) -> Result<ResultLookup> {
        let row = sqlx::query("SELECT j.state, r.result FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.uid = ?")
            .bind(uid)
            .fetch_optional(&self.read)
            .await?;
        let Some(row) = row else {
            return Ok(ResultLookup::NotFound);
        };
        let state: JobState = row.try_get::<String, _>("state")?.parse()?;
        match (state, row.try_get::<Option<String>, _>("result")?) {
            (JobState::Done, Some(result)) => Ok(ResultLookup::Ready(result)),
            (state, _) => Ok(ResultLookup::NotReady(state)),
        }
    }

    /// Read back what the analysis of a job needs: realizations 0 … prefix−1 of every δ
    /// (the contiguous prefix its prefix rule converged on, in index order, with the
    /// failed and sticking ones: `analyze` applies the rule again and picks the usable
    /// ones), the deterministic run with its record, and the experiments by index.
    pub async fn analysis_inputs(&self, job_id: i64) -> Result<AnalysisInputs> {
        let deltas: Vec<(i64, i64, Option<i64>)> = sqlx::query_as(
            "SELECT delta_index, prefix, n_s FROM job_deltas WHERE job_id = ? ORDER BY delta_index",
        )
        .bind(job_id)
        .fetch_all(&self.read)
        .await?;
        let mut samples = Vec::with_capacity(deltas.len());
        for (d, prefix, n_s) in deltas {
            if n_s.is_none() {
                return Err(StoreError::Corrupt(format!(
                    "job {job_id}: δ #{d} has not converged"
                )));
            }
            let rows = sqlx::query(
                "SELECT idx, conv, g, stats, spectrum, omega_decimated, refined_dt, stick, failure, channels
                 FROM realizations WHERE job_id = ? AND kind = ? AND delta_index = ? AND idx < ?
                 ORDER BY idx",
            )
            .bind(job_id)
            .bind(TaskKind::Sample.as_str())
            .bind(d)
            .bind(prefix)
            .fetch_all(&self.read)
            .await?;
            if rows.len() as i64 != prefix {
                return Err(StoreError::Corrupt(format!(
                    "job {job_id}: δ #{d} has {} of the {prefix} realizations of its prefix",
                    rows.len()
                )));
            }
            let mut outputs = Vec::with_capacity(rows.len());
            for (i, r) in rows.iter().enumerate() {
                if r.try_get::<i64, _>("idx")? != i as i64 {
                    return Err(StoreError::Corrupt(format!(
                        "job {job_id}: δ #{d} misses realization {i}"
                    )));
                }
                outputs.push(decode(output_columns(r)?)?);
            }
            samples.push(outputs);
        }
        let fixed = sqlx::query(
            "SELECT kind, idx, conv, g, stats, spectrum, omega_decimated, refined_dt, stick, failure, channels, record
             FROM realizations WHERE job_id = ? AND kind IN (?, ?)",
        )
        .bind(job_id)
        .bind(TaskKind::Deterministic.as_str())
        .bind(TaskKind::Experiment.as_str())
        .fetch_all(&self.read)
        .await?;
        let mut deterministic = None;
        let mut experiments = BTreeMap::new();
        for r in &fixed {
            let output = decode(output_columns(r)?)?;
            match task_kind(r.try_get("kind")?)? {
                TaskKind::Deterministic => {
                    let record: Option<String> = r.try_get("record")?;
                    let record = record.ok_or_else(|| {
                        StoreError::Corrupt(format!(
                            "job {job_id}: deterministic run without record"
                        ))
                    })?;
                    deterministic = Some((output, decode_record(&record)?));
                }
                TaskKind::Experiment | TaskKind::Sample => {
                    let idx: i64 = r.try_get("idx")?;
                    let index = usize::try_from(idx).map_err(|_| {
                        StoreError::Corrupt(format!("job {job_id}: experiment index {idx}"))
                    })?;
                    experiments.insert(index, output);
                }
            }
        }
        let deterministic = deterministic.ok_or_else(|| {
            StoreError::Corrupt(format!("job {job_id}: no deterministic run stored"))
        })?;
        let contributors: Vec<String> = sqlx::query_scalar(
            "SELECT DISTINCT numerics FROM batches
             WHERE job_id = ? AND state = 'done' AND numerics IS NOT NULL ORDER BY numerics",
        )
        .bind(job_id)
        .fetch_all(&self.read)
        .await?;
        Ok(AnalysisInputs {
            samples,
            deterministic,
            experiments,
            contributors,
        })
    }
}

pub(super) async fn insert_batch(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    b: &NewBatch,
    now: i64,
) -> Result<()> {
    sqlx::query(
        "INSERT INTO batches (job_id, kind, delta_index, first_index, count, state, created_at, updated_at)
         VALUES (?, ?, ?, ?, ?, 'pending', ?, ?)",
    )
    .bind(job_id)
    .bind(b.kind.as_str())
    .bind(b.delta_index)
    .bind(b.first)
    .bind(b.count)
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

/// Fail a job that is still active (its open batches are cancelled); false when it had
/// already ended.
pub(super) async fn fail_job_in(
    tx: &mut sqlx::SqliteConnection,
    job_id: i64,
    error: &str,
    changes: &mut Changes,
) -> Result<bool> {
    let state: Option<String> = sqlx::query_scalar("SELECT state FROM jobs WHERE id = ?")
        .bind(job_id)
        .fetch_optional(&mut *tx)
        .await?;
    let Some(state) = state.map(|s| s.parse::<JobState>()).transpose()? else {
        return Ok(false);
    };
    if !state.is_active() {
        return Ok(false);
    }
    sqlx::query(
        "UPDATE jobs SET state = 'failed', error = ?, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
         WHERE id = ?",
    )
    .bind(error)
    .bind(job_id)
    .execute(&mut *tx)
    .await?;
    changes.jobs(Some(state), JobState::Failed, 1);
    close_open_batches(tx, job_id, changes).await?;
    Ok(true)
}
