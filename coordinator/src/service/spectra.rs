//! A done job's stored realizations as NumPy arrays (docs/api.md, `GET
//! /v1/jobs/{id}/spectra.npz`): an `.npz` made as the rows are read and sent in chunks,
//! never whole in memory.
//!
//! The rows come from one read transaction ([`SpectraReader`]); each per-realization
//! array is one pass over them (the `.npz` holds its arrays one after the other), and
//! only the spectrum's pass reads the spectra. The zip writer ([`crate::npz`]) only
//! appends to a chunk in memory, so it runs on the task that reads the rows; a full
//! chunk is awaited into a bounded channel, which the response body drains: a slow
//! client slows the reads, and one that hangs up ends them.

use futures_util::TryStreamExt;
use tokio::sync::mpsc;

use super::{Service, ServiceError};
use crate::npz::{Chunk, Dtype, NpzWriter};
use crate::store::{SpectraLookup, SpectraReader, StoreError};

/// The bytes sent at a time.
pub const CHUNK_BYTES: usize = 256 << 10;

/// Chunks in flight between the writer and the response body.
const CHUNKS_IN_FLIGHT: usize = 4;

/// The chunks of an export, in order; an error ends the body (the client sees it cut).
pub type NpzChunks = mpsc::Receiver<std::io::Result<Vec<u8>>>;

/// The per-realization arrays, in the file's order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Column {
    DeltaIndex,
    Realization,
    State,
    G,
    Spectrum,
}

impl Column {
    const ALL: [Column; 5] = [
        Column::DeltaIndex,
        Column::Realization,
        Column::State,
        Column::G,
        Column::Spectrum,
    ];

    fn name(self) -> &'static str {
        match self {
            Column::DeltaIndex => "delta_index",
            Column::Realization => "realization",
            Column::State => "state",
            Column::G => "g",
            Column::Spectrum => "spectrum",
        }
    }
}

/// Why a writer stopped early.
enum Stop {
    /// The client hung up: nothing to tell anyone.
    Gone,
    /// The store or the writer failed.
    Failed(String),
}

impl From<StoreError> for Stop {
    fn from(e: StoreError) -> Stop {
        Stop::Failed(e.to_string())
    }
}

impl From<std::io::Error> for Stop {
    fn from(e: std::io::Error) -> Stop {
        Stop::Failed(e.to_string())
    }
}

impl Service {
    /// The `.npz` of the done job `id`'s stored realizations, as chunks made while they
    /// are sent: 404 for no such job, 409 before it is done or once its realizations
    /// were purged.
    pub async fn spectra_npz(&self, id: &str) -> Result<NpzChunks, ServiceError> {
        let reader = match self.store().spectra(id).await? {
            SpectraLookup::NotFound => return Err(super::jobs::no_job(id)),
            SpectraLookup::NotReady(state) => {
                return Err(ServiceError::job_state(
                    state,
                    format!(
                        "job {id} is {}: its spectra are exported once it is done",
                        state.as_str()
                    ),
                ));
            }
            SpectraLookup::Purged => {
                return Err(ServiceError::NotStored {
                    message: format!(
                        "job {id}: its realizations were purged (its result was kept)"
                    ),
                });
            }
            SpectraLookup::Ready(reader) => reader,
        };
        let (tx, rx) = mpsc::channel(CHUNKS_IN_FLIGHT);
        let job = id.to_string();
        tokio::spawn(async move {
            match write_npz(*reader, &tx).await {
                Ok(()) | Err(Stop::Gone) => {}
                Err(Stop::Failed(e)) => {
                    tracing::error!(id = %job, error = %e, "the export of the spectra failed");
                    let _ = tx.send(Err(std::io::Error::other(e))).await;
                }
            }
        });
        Ok(rx)
    }
}

/// Send what waits in `chunk`, if anything.
async fn send(chunk: &Chunk, tx: &mpsc::Sender<std::io::Result<Vec<u8>>>) -> Result<(), Stop> {
    if chunk.is_empty() {
        return Ok(());
    }
    tx.send(Ok(chunk.take())).await.map_err(|_| Stop::Gone)
}

/// Write the whole file from `reader` into `tx`.
async fn write_npz(
    mut reader: SpectraReader,
    tx: &mpsc::Sender<std::io::Result<Vec<u8>>>,
) -> Result<(), Stop> {
    let chunk = Chunk::default();
    let mut npz = NpzWriter::new(chunk.clone());
    let shape = reader.shape.clone();
    npz.array_f64("deltas", &shape.deltas)?;
    npz.array_f64("frequencies_hz", &shape.frequencies_hz)?;
    npz.array_i64("n_s", &shape.n_s)?;
    npz.array_i64("counts", &shape.counts)?;
    let n = shape.rows();
    let n_freq = shape.frequencies_hz.len();
    let failed_row = vec![f64::NAN; n_freq];
    for column in Column::ALL {
        let (dtype, dims) = match column {
            Column::DeltaIndex | Column::Realization => (Dtype::I64, vec![n]),
            Column::State => (Dtype::U8, vec![n]),
            Column::G => (Dtype::F64, vec![n, 3]),
            Column::Spectrum => (Dtype::F64, vec![n, n_freq as u64]),
        };
        npz.begin(column.name(), dtype, &dims)?;
        let mut seen = 0u64;
        let mut rows = reader.rows(column == Column::Spectrum);
        while let Some(row) = rows.try_next().await? {
            seen += 1;
            if seen > n {
                break;
            }
            match column {
                Column::DeltaIndex => npz.i64s(&[row.delta_index])?,
                Column::Realization => npz.i64s(&[row.idx])?,
                Column::State => npz.write(&[row.state as u8])?,
                Column::G => npz.f64s(&[row.g.g11, row.g.g12, row.g.g22])?,
                Column::Spectrum if row.spectrum.is_empty() => npz.f64s(&failed_row)?,
                Column::Spectrum => npz.f64s(&row.spectrum)?,
            }
            if chunk.len() >= CHUNK_BYTES {
                send(&chunk, tx).await?;
            }
        }
        if seen != n {
            return Err(Stop::Failed(format!(
                "{} of the {n} realizations counted were read",
                seen
            )));
        }
    }
    npz.finish()?;
    send(&chunk, tx).await
}
