//! Outputs to rows and back. Vectors of f64 are stored as little-endian blobs
//! (`shared::codec`, the bytes the wire carries too; a spectrum of 250 values is 2 000
//! bytes), which keeps every bit: the analysis that reads them back computes exactly
//! what the in-process `identify` computes. The `kind` column holds the serde names of
//! the tasks ([`TaskKind`]).

use shared::codec::bytes_to_f64s;
use shared::identification::{RealizationOutput, Task};
use shared::model::newmark::SolverStats;
use shared::model::realization::Record;
use shared::protocol::{TaskKind, WireOutput};
use shared::random::GMatrix;
use shared::stats::channels::Channels;

use super::{Result, StoreError};

/// A task's output ready for an INSERT: the row key and the encoded columns.
#[derive(Clone, Debug)]
pub struct EncodedOutput {
    /// The task's kind (the `kind` column).
    pub kind: TaskKind,
    /// The δ's index; −1 for the fixed tasks.
    pub delta_index: i64,
    /// The realization index i, the experiment's index, or 0 for the deterministic run.
    pub idx: i64,
    /// conv_i = ∫‖U‖² dt over the window (docs/method.md §1.5; 0 for a failed realization).
    pub conv: f64,
    /// JSON of the GMatrix and of the SolverStats: they follow `shared`'s types as
    /// they grow, exactly (serde_json's float_roundtrip).
    pub g: String,
    /// JSON of the solver's counts (`SolverStats`); see `g`.
    pub stats: String,
    /// The spectrum of ω_bit, n_ω little-endian f64 (empty for a failed realization).
    pub spectrum: Vec<u8>,
    /// ω_bit at every 10th window sample (`FIGURE_DECIMATION`), little-endian f64.
    pub omega_decimated: Vec<u8>,
    /// JSON of the deterministic run's whole record (the figures'); None for other tasks.
    pub record: Option<String>,
    /// The step of a re-run at a finer Δt (None: the model's Δt).
    pub refined_dt: Option<f64>,
    /// ω_bit ≤ 0 in the window.
    pub stick: bool,
    /// Why the solver failed at every step tried (a sample only; its blobs are empty).
    pub failure: Option<String>,
    /// The channels' moments (`Channels::to_values`), empty for none.
    pub channels: Vec<u8>,
}

/// The row key of a task: (kind, delta_index, idx), delta_index −1 for the fixed tasks;
/// idx is the experiment's index for an experiment (and a batch's first_index).
pub fn row_key(task: Task) -> (TaskKind, i64, i64) {
    let kind = TaskKind::of(task);
    match task {
        Task::Deterministic => (kind, -1, 0),
        Task::Experiment { index } => (kind, -1, index as i64),
        Task::Sample { delta_index, index } => (kind, delta_index as i64, index as i64),
    }
}

/// A `kind` column.
pub fn task_kind(text: &str) -> Result<TaskKind> {
    text.parse()
        .map_err(|e: shared::protocol::UnknownTaskKind| StoreError::Corrupt(e.to_string()))
}

/// The tasks of a batch row.
pub fn batch_tasks(kind: TaskKind, delta_index: i64, first: i64, count: i64) -> Result<Vec<Task>> {
    match kind {
        TaskKind::Deterministic => Ok(vec![Task::Deterministic]),
        TaskKind::Experiment if first >= 0 => Ok(vec![Task::Experiment {
            index: first as usize,
        }]),
        TaskKind::Sample if delta_index >= 0 && first >= 0 => Ok((first..first + count)
            .map(|i| Task::Sample {
                delta_index: delta_index as usize,
                index: i as u64,
            })
            .collect()),
        _ => Err(StoreError::Corrupt(format!(
            "batch kind '{kind}' delta_index {delta_index} first_index {first}"
        ))),
    }
}

/// The values of an f64 blob.
pub fn blob_to_f64s(blob: &[u8]) -> Result<Vec<f64>> {
    bytes_to_f64s(blob).map_err(|e| StoreError::Corrupt(format!("an f64 blob: {e}")))
}

/// Encode one output (done outside the write transaction: it is CPU work). The wire
/// form already carries the blobs' bytes.
pub fn encode(task: Task, output: &WireOutput, record: Option<&Record>) -> Result<EncodedOutput> {
    let (kind, delta_index, idx) = row_key(task);
    let record = match record {
        Some(r) => Some(
            serde_json::to_string(r).map_err(|e| StoreError::Corrupt(format!("record: {e}")))?,
        ),
        None => None,
    };
    Ok(EncodedOutput {
        kind,
        delta_index,
        idx,
        conv: output.conv,
        g: json(&output.g, "g")?,
        stats: json(&output.stats, "stats")?,
        spectrum: output.spectrum.bytes().to_vec(),
        omega_decimated: output.omega_decimated.bytes().to_vec(),
        record,
        refined_dt: output.refined_dt,
        stick: output.stick,
        failure: output.failure.clone(),
        channels: output.channels.bytes().to_vec(),
    })
}

fn json<T: serde::Serialize>(value: &T, what: &str) -> Result<String> {
    serde_json::to_string(value).map_err(|e| StoreError::Corrupt(format!("{what}: {e}")))
}

/// The columns of a realization row.
pub struct OutputColumns {
    /// conv_i = ∫‖U‖² dt over the window (docs/method.md §1.5).
    pub conv: f64,
    /// JSON of the realization's G_b (`GMatrix`).
    pub g: String,
    /// JSON of the solver's counts (`SolverStats`).
    pub stats: String,
    /// The spectrum of ω_bit, little-endian f64.
    pub spectrum: Vec<u8>,
    /// The decimated ω_bit, little-endian f64; empty once trimmed after the analysis.
    pub omega_decimated: Vec<u8>,
    /// The step of a re-run at a finer Δt, in s (None: the model's Δt).
    pub refined_dt: Option<f64>,
    /// ω_bit ≤ 0 in the window.
    pub stick: bool,
    /// Why the solver failed at every step tried; None when it finished.
    pub failure: Option<String>,
    /// The channels' moments, `Channels::LEN` little-endian f64 (migrations/0010), or empty.
    pub channels: Vec<u8>,
}

/// The output of a realization row, every f64 back bit for bit; a column that does not
/// read back is [`StoreError::Corrupt`].
pub fn decode(c: OutputColumns) -> Result<RealizationOutput> {
    let g: GMatrix =
        serde_json::from_str(&c.g).map_err(|e| StoreError::Corrupt(format!("g: {e}")))?;
    let stats: SolverStats =
        serde_json::from_str(&c.stats).map_err(|e| StoreError::Corrupt(format!("stats: {e}")))?;
    Ok(RealizationOutput {
        spectrum: blob_to_f64s(&c.spectrum)?,
        conv: c.conv,
        omega_decimated: blob_to_f64s(&c.omega_decimated)?,
        g,
        stats,
        refined_dt: c.refined_dt,
        stick: c.stick,
        failure: c.failure,
        channels: decode_channels(&c.channels)?,
    })
}

/// An empty blob is no channels; one of any length but `Channels::LEN` values is corrupt.
fn decode_channels(blob: &[u8]) -> Result<Option<Channels>> {
    if blob.is_empty() {
        return Ok(None);
    }
    let values = blob_to_f64s(blob)?;
    Channels::from_values(&values).map(Some).ok_or_else(|| {
        StoreError::Corrupt(format!(
            "channels: {} values, not {}",
            values.len(),
            Channels::LEN
        ))
    })
}

/// The deterministic run's record, from its `record` column.
pub fn decode_record(text: &str) -> Result<Record> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("record: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blobs_are_the_wire_bytes() {
        let v = vec![0.1, -0.0, f64::MIN_POSITIVE, 1e300, -7.25, f64::EPSILON];
        let wire = shared::protocol::F64s::from_values(&v);
        let back = blob_to_f64s(wire.bytes()).unwrap();
        assert_eq!(
            v.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        assert!(blob_to_f64s(&[0u8; 7]).is_err());
        assert_eq!(decode_channels(&[]).unwrap(), None);
        let c = shared::protocol::F64s::from_values(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(
            decode_channels(c.bytes()).unwrap().map(|c| c.to_values()),
            Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
        );
        assert!(decode_channels(&c.bytes()[..40]).is_err());
    }

    #[test]
    fn batch_tasks_expand_in_index_order() {
        let t = batch_tasks(TaskKind::Sample, 2, 10, 3).unwrap();
        assert_eq!(
            t,
            vec![
                Task::Sample {
                    delta_index: 2,
                    index: 10
                },
                Task::Sample {
                    delta_index: 2,
                    index: 11
                },
                Task::Sample {
                    delta_index: 2,
                    index: 12
                },
            ]
        );
        assert_eq!(
            batch_tasks(TaskKind::Deterministic, -1, 0, 1).unwrap(),
            vec![Task::Deterministic]
        );
        assert_eq!(
            batch_tasks(TaskKind::Experiment, -1, 3, 1).unwrap(),
            vec![Task::Experiment { index: 3 }]
        );
        assert_eq!(
            row_key(Task::Experiment { index: 3 }),
            (TaskKind::Experiment, -1, 3)
        );
        assert!(batch_tasks(TaskKind::Sample, -1, 0, 1).is_err());
        assert_eq!(task_kind("sample").unwrap(), TaskKind::Sample);
        assert!(task_kind("realization").is_err());
    }
}
