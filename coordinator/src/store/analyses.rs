//! The analyses of a job beyond its own (migrations/0011_analyses.sql): the same stored
//! realizations under another `analysis` block. Number 0 is the job's own analysis, whose
//! result is the `results` row; these are numbered 1, 2, … in the order they were asked.

use sqlx::Row;

use super::{JobState, Result, Store};

/// An analysis of a job beyond its own, without its result (an `analyses` row).
#[derive(Clone, Debug)]
pub struct AnalysisRow {
    /// 1, 2, … in the order they were asked.
    pub number: i64,
    /// The whole spec it ran (JSON): the job's, its `analysis` block replaced.
    pub spec: String,
    /// Analyzing, done or failed.
    pub state: JobState,
    /// Why it failed.
    pub error: Option<String>,
    /// The user who asked for it.
    pub requested_by: String,
    /// The summary of its result (JSON, as the job view's `result`), once done.
    pub summary: Option<String>,
    /// When it was asked: RFC 3339 UTC.
    pub created_at: String,
    /// When it last changed: RFC 3339 UTC.
    pub updated_at: String,
}

fn analysis_row(row: &sqlx::sqlite::SqliteRow) -> Result<AnalysisRow> {
    Ok(AnalysisRow {
        number: row.try_get("number")?,
        spec: row.try_get("spec")?,
        state: row.try_get::<String, _>("state")?.parse()?,
        error: row.try_get("error")?,
        requested_by: row.try_get("requested_by")?,
        summary: row.try_get("summary")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

/// The columns [`analysis_row`] reads.
macro_rules! analysis_columns {
    () => {
        "number, spec, state, error, requested_by, summary, created_at, updated_at"
    };
}

impl Store {
    /// Store a new analysis of job `job_id` (analyzing) with the whole `spec` it runs,
    /// asked by `by`, numbered after the job's last one — if the job is still in `state`
    /// (done, as the request was decided on) with its realizations. Returns its number;
    /// None when the job moved or was purged meanwhile (nothing stored).
    pub async fn create_analysis(
        &self,
        job_id: i64,
        state: JobState,
        spec: &str,
        by: &str,
    ) -> Result<Option<i64>> {
        let number = sqlx::query_scalar(
            "INSERT INTO analyses (job_id, number, spec, state, requested_by)
             SELECT ?, COALESCE((SELECT MAX(number) FROM analyses WHERE job_id = ?), 0) + 1,
                    ?, 'analyzing', ?
             WHERE EXISTS (SELECT 1 FROM jobs WHERE id = ? AND state = ? AND realizations_purged = 0)
             RETURNING number",
        )
        .bind(job_id)
        .bind(job_id)
        .bind(spec)
        .bind(by)
        .bind(job_id)
        .bind(state.as_str())
        .fetch_optional(&self.write)
        .await?;
        Ok(number)
    }

    /// The analyses of a job beyond its own, by number.
    pub async fn analyses(&self, job_id: i64) -> Result<Vec<AnalysisRow>> {
        let rows = sqlx::query(concat!(
            "SELECT ",
            analysis_columns!(),
            " FROM analyses WHERE job_id = ? ORDER BY number"
        ))
        .bind(job_id)
        .fetch_all(&self.read)
        .await?;
        rows.iter().map(analysis_row).collect()
    }

    /// Analysis `number` of a job, without its result.
    pub async fn analysis(&self, job_id: i64, number: i64) -> Result<Option<AnalysisRow>> {
        let row = sqlx::query(concat!(
            "SELECT ",
            analysis_columns!(),
            " FROM analyses WHERE job_id = ? AND number = ?"
        ))
        .bind(job_id)
        .bind(number)
        .fetch_optional(&self.read)
        .await?;
        row.as_ref().map(analysis_row).transpose()
    }

    /// The whole result (JSON) of analysis `number` of a job, once done.
    pub async fn analysis_result(&self, job_id: i64, number: i64) -> Result<Option<String>> {
        Ok(sqlx::query_scalar(
            "SELECT result FROM analyses WHERE job_id = ? AND number = ? AND state = 'done'",
        )
        .bind(job_id)
        .bind(number)
        .fetch_optional(&self.read)
        .await?
        .flatten())
    }

    /// The analyses still analyzing, as (job row id, number): those a stopped coordinator
    /// left, analysed again at the next start.
    pub async fn analyses_analyzing(&self) -> Result<Vec<(i64, i64)>> {
        Ok(sqlx::query_as(
            "SELECT job_id, number FROM analyses WHERE state = 'analyzing' ORDER BY id",
        )
        .fetch_all(&self.read)
        .await?)
    }

    /// Store the end of an analysis: its summary and result, or why it failed.
    pub async fn finish_analysis(
        &self,
        job_id: i64,
        number: i64,
        outcome: std::result::Result<(&str, &str), &str>,
    ) -> Result<()> {
        let (state, summary, result, error) = match outcome {
            Ok((summary, result)) => (JobState::Done, Some(summary), Some(result), None),
            Err(error) => (JobState::Failed, None, None, Some(error)),
        };
        sqlx::query(
            "UPDATE analyses SET state = ?, summary = ?, result = ?, error = ?,
                 updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
             WHERE job_id = ? AND number = ? AND state = 'analyzing'",
        )
        .bind(state.as_str())
        .bind(summary)
        .bind(result)
        .bind(error)
        .bind(job_id)
        .bind(number)
        .execute(&self.write)
        .await?;
        Ok(())
    }
}
