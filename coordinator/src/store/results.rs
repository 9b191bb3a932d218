//! Results: what the analysis of a job reads back (the converged prefix of every δ, the
//! fixed tasks) and the result it stores.

use std::collections::BTreeMap;

use sqlx::Row;

use shared::identification::RealizationOutput;
use shared::model::realization::Record;
use shared::protocol::TaskKind;

use super::codec::{OutputColumns, decode, decode_record, task_kind};
use super::tally::Changes;
use super::{JobState, Result, Store, StoreError};

/// The stored result of a job, or why there is none.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ResultLookup {
    /// No job has that id.
    NotFound,
    /// The job has no result (yet): its state.
    NotReady(JobState),
    /// The whole result (JSON), as stored.
    Ready(String),
}

/// The deterministic run with its record, and the synthetic experiments by index.
type FixedOutputs = (
    (RealizationOutput, Record),
    BTreeMap<usize, RealizationOutput>,
);

/// What [`analyze`](shared::identification::analyze) needs, read back from the rows.
pub struct AnalysisInputs {
    /// Per δ: realizations 0 … prefix−1 (the contiguous prefix the prefix rule converged
    /// on) in index order, failed and sticking ones included.
    pub samples: Vec<Vec<RealizationOutput>>,
    /// The deterministic run's output and its whole record.
    pub deterministic: (RealizationOutput, Record),
    /// The synthetic experiments' outputs by experiment index.
    pub experiments: BTreeMap<usize, RealizationOutput>,
    /// The numerics fingerprints of the workers whose uploads stored the rows of the job's
    /// streams (whichever job's batches they were), sorted.
    pub contributors: Vec<String>,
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
    /// Whether some finished sample of a job lost its decimated ω_bit: done jobs of
    /// earlier versions kept it for δ_opt only. Such a job cannot be reanalysed or grown,
    /// since a new δ_opt's figures would miss their series.
    pub async fn series_trimmed(&self, job_id: i64) -> Result<bool> {
        Ok(sqlx::query_scalar(
            "SELECT EXISTS (SELECT 1 FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id
                 WHERE js.job_id = ? AND js.kind = ? AND r.failure IS NULL AND length(r.omega_decimated) = 0)",
        )
        .bind(job_id)
        .bind(TaskKind::Sample.as_str())
        .fetch_one(&self.read)
        .await?)
    }

    /// Store the result of an analysed job and move it from `from` to `to` (the
    /// lifecycle's analysing → done) — unless it left `from` meanwhile, cancelled (then
    /// nothing changes and this returns false).
    pub async fn finish_job(
        &self,
        job_id: i64,
        (from, to): (JobState, JobState),
        summary: &str,
        result: &str,
        per_delta: &[(i64, f64)],
    ) -> Result<bool> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let changed = sqlx::query(
            "UPDATE jobs SET state = ?, error = NULL, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
             WHERE id = ? AND state = ?",
        )
        .bind(to.as_str())
        .bind(job_id)
        .bind(from.as_str())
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
        changes.jobs(Some(from), to, 1);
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
            let outputs = self.prefix_outputs(job_id, d, prefix).await?;
            samples.push(outputs);
        }
        let (deterministic, experiments) = self.fixed_outputs(job_id).await?;
        let contributors: Vec<String> = sqlx::query_scalar(
            "SELECT DISTINCT r.numerics FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id
             WHERE js.job_id = ? AND r.numerics IS NOT NULL ORDER BY r.numerics",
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

    /// Realizations 0 … prefix−1 of δ #`d`, in index order, every one present.
    async fn prefix_outputs(
        &self,
        job_id: i64,
        d: i64,
        prefix: i64,
    ) -> Result<Vec<RealizationOutput>> {
        let rows = sqlx::query(
            "SELECT idx, conv, g, stats, spectrum, omega_decimated, refined_dt, stick, failure, channels
             FROM realizations WHERE stream_id = (SELECT stream_id FROM job_streams WHERE job_id = ? AND kind = ? AND delta_index = ?) AND idx < ?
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
        Ok(outputs)
    }

    /// The deterministic run with its record, and the experiments by index.
    async fn fixed_outputs(&self, job_id: i64) -> Result<FixedOutputs> {
        let fixed = sqlx::query(
            "SELECT js.kind AS kind, r.idx, r.conv, r.g, r.stats, r.spectrum, r.omega_decimated, r.refined_dt,
                    r.stick, r.failure, r.channels, r.record
             FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id
             WHERE js.job_id = ? AND js.kind IN (?, ?)",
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
        Ok((deterministic, experiments))
    }
}
