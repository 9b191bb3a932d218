//! The stored realizations of a done job as they are exported (docs/api.md, `GET
//! /v1/jobs/{id}/spectra.npz`): per δ, realizations 0 … prefix−1 (the contiguous prefix
//! its analysis read), in (δ, index) order, read inside one read transaction so that
//! every pass over them sees the same rows.

use futures_util::StreamExt;
use futures_util::stream::BoxStream;
use sqlx::ConnectOptions;
use sqlx::Row;

use shared::job::Reject;
use shared::protocol::TaskKind;
use shared::random::GMatrix;

use super::codec::blob_to_f64s;
use super::{JobState, Result, Store, StoreError};

/// How a realization counts (the job's `sampling.reject`; docs/api.md, `sampling`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RealizationState {
    /// Finished, and kept by the job's rejection rule.
    Usable = 0,
    /// The solver could not finish it at any step.
    Failed = 1,
    /// Finished, left out by `sampling.reject = "stick"` (its bit sticks in the window).
    Rejected = 2,
}

/// What the export's shapes and grids are.
#[derive(Clone, Debug, PartialEq)]
pub struct SpectraShape {
    /// The δ grid, in grid order.
    pub deltas: Vec<f64>,
    /// n_s of each δ (−1 when it has none).
    pub n_s: Vec<i64>,
    /// The realizations exported per δ: its prefix.
    pub counts: Vec<i64>,
    /// The spectrum's frequencies (Hz), from the stored result.
    pub frequencies_hz: Vec<f64>,
    /// The job's rejection rule.
    pub reject: Reject,
}

impl SpectraShape {
    /// Realizations in all.
    pub fn rows(&self) -> u64 {
        self.counts.iter().map(|&c| c.max(0) as u64).sum()
    }
}

/// One realization as exported.
#[derive(Clone, Debug, PartialEq)]
pub struct SpectraRow {
    /// Its δ's index in the grid.
    pub delta_index: i64,
    /// Its realization index i.
    pub idx: i64,
    /// Its G_b.
    pub g: GMatrix,
    /// How it counts.
    pub state: RealizationState,
    /// Its spectrum (empty unless asked for, and for a failed realization).
    pub spectrum: Vec<f64>,
}

/// A done job's realizations, ready to read, or why not.
pub enum SpectraLookup {
    /// No job has that id.
    NotFound,
    /// The job is not done: its state.
    NotReady(JobState),
    /// Its realizations were purged (its result kept).
    Purged,
    /// The reader.
    Ready(Box<SpectraReader>),
}

/// A read transaction over one done job's realizations, on a connection of its own (not
/// one of the read pool's, which a slow client would hold for as long as it takes).
pub struct SpectraReader {
    tx: sqlx::SqliteConnection,
    job_id: i64,
    /// One of the [`EXPORTS_AT_ONCE`](super::database::EXPORTS_AT_ONCE).
    _permit: tokio::sync::OwnedSemaphorePermit,
    /// The shapes and grids.
    pub shape: SpectraShape,
}

/// The frequencies of a stored result (the rest of it skipped).
#[derive(serde::Deserialize)]
struct Frequencies {
    frequencies_hz: Vec<f64>,
}

impl Store {
    /// Open a read transaction over the realizations of the done job `uid`.
    pub async fn spectra(&self, uid: &str) -> Result<SpectraLookup> {
        let permit = self
            .exports
            .clone()
            .acquire_owned()
            .await
            .map_err(|e| StoreError::Corrupt(format!("the exports' semaphore: {e}")))?;
        let mut tx = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&self.path)
            .read_only(true)
            .busy_timeout(std::time::Duration::from_secs(10))
            .connect()
            .await?;
        // Every read below, and every pass of `rows`, sees one snapshot; the connection
        // ends with the reader, and the transaction with it.
        sqlx::query("BEGIN").execute(&mut tx).await?;
        let row = sqlx::query(
            "SELECT j.id, j.state, j.realizations_purged, r.result,
                    json_extract(j.spec, '$.sampling.reject') AS reject
             FROM jobs j LEFT JOIN results r ON r.job_id = j.id WHERE j.uid = ?",
        )
        .bind(uid)
        .fetch_optional(&mut tx)
        .await?;
        let Some(row) = row else {
            return Ok(SpectraLookup::NotFound);
        };
        let state: JobState = row.try_get::<String, _>("state")?.parse()?;
        let result: Option<String> = row.try_get("result")?;
        let result = match (state, result) {
            (JobState::Done, Some(result)) => result,
            (state, _) => return Ok(SpectraLookup::NotReady(state)),
        };
        if row.try_get::<bool, _>("realizations_purged")? {
            return Ok(SpectraLookup::Purged);
        }
        let job_id: i64 = row.try_get("id")?;
        let reject = match row.try_get::<Option<String>, _>("reject")?.as_deref() {
            Some("stick") => Reject::Stick,
            _ => Reject::None,
        };
        let frequencies_hz = serde_json::from_str::<Frequencies>(&result)
            .map_err(|e| StoreError::Corrupt(format!("job {job_id}: result: {e}")))?
            .frequencies_hz;
        let deltas: Vec<(f64, Option<i64>, i64)> = sqlx::query_as(
            "SELECT d.delta, d.n_s,
                    (SELECT COUNT(*) FROM job_streams js JOIN realizations r ON r.stream_id = js.stream_id
                     WHERE js.job_id = d.job_id AND js.kind = ? AND js.delta_index = d.delta_index
                       AND r.idx < d.prefix)
             FROM job_deltas d WHERE d.job_id = ? ORDER BY d.delta_index",
        )
        .bind(TaskKind::Sample.as_str())
        .bind(job_id)
        .fetch_all(&mut tx)
        .await?;
        let shape = SpectraShape {
            deltas: deltas.iter().map(|d| d.0).collect(),
            n_s: deltas.iter().map(|d| d.1.unwrap_or(-1)).collect(),
            counts: deltas.iter().map(|d| d.2).collect(),
            frequencies_hz,
            reject,
        };
        Ok(SpectraLookup::Ready(Box::new(SpectraReader {
            tx,
            job_id,
            _permit: permit,
            shape,
        })))
    }
}

impl SpectraReader {
    /// Every exported realization in (δ, index) order (with its spectrum when
    /// `spectrum`), read as they stream from SQLite: [`SpectraShape::rows`] of them, else
    /// the store is corrupt (the reader counts).
    pub fn rows(&mut self, spectrum: bool) -> BoxStream<'_, Result<SpectraRow>> {
        let sql = if spectrum {
            "SELECT js.delta_index, r.idx, r.g, r.stick, r.failure IS NOT NULL AS failed, r.spectrum
             FROM job_streams js JOIN job_deltas d ON d.job_id = js.job_id AND d.delta_index = js.delta_index
             JOIN realizations r ON r.stream_id = js.stream_id
             WHERE js.job_id = ? AND js.kind = ? AND r.idx < d.prefix ORDER BY js.delta_index, r.idx"
        } else {
            "SELECT js.delta_index, r.idx, r.g, r.stick, r.failure IS NOT NULL AS failed, x'' AS spectrum
             FROM job_streams js JOIN job_deltas d ON d.job_id = js.job_id AND d.delta_index = js.delta_index
             JOIN realizations r ON r.stream_id = js.stream_id
             WHERE js.job_id = ? AND js.kind = ? AND r.idx < d.prefix ORDER BY js.delta_index, r.idx"
        };
        let (job_id, n_freq, reject) = (
            self.job_id,
            self.shape.frequencies_hz.len(),
            self.shape.reject,
        );
        sqlx::query(sql)
            .bind(job_id)
            .bind(TaskKind::Sample.as_str())
            .fetch(&mut self.tx)
            .map(move |r| {
                let r = r?;
                let g: String = r.try_get("g")?;
                let g: GMatrix = serde_json::from_str(&g)
                    .map_err(|e| StoreError::Corrupt(format!("job {job_id}: g: {e}")))?;
                let failed: bool = r.try_get("failed")?;
                let stick: bool = r.try_get("stick")?;
                let state = if failed {
                    RealizationState::Failed
                } else if !reject.keeps(false, stick) {
                    RealizationState::Rejected
                } else {
                    RealizationState::Usable
                };
                let values = blob_to_f64s(r.try_get::<&[u8], _>("spectrum")?)?;
                if spectrum && !failed && values.len() != n_freq {
                    return Err(StoreError::Corrupt(format!(
                        "job {job_id}: a spectrum of {} values, not n_freq = {n_freq}",
                        values.len()
                    )));
                }
                Ok(SpectraRow {
                    delta_index: r.try_get("delta_index")?,
                    idx: r.try_get("idx")?,
                    g,
                    state,
                    spectrum: values,
                })
            })
            .boxed()
    }
}
