//! The job: its spec (docs/api.md, `POST /v1/jobs` and `coordinator local JOB.json`),
//! its defaults and its validation, and the tasks a validated job simulates.
//!
//! Why one module for all of it: the command line, the service and its workers must
//! agree on what a job means. A [`JobSpec`] is what the user wrote; [`JobSpec::prepare`]
//! checks every field and yields a [`PreparedJob`] with every default resolved and the
//! model built, or a [`JobError`] that names the field at fault, and nothing downstream
//! re-validates. [`PreparedJob::run`] then turns one [`Task`] into its
//! [`RealizationOutput`]: the one function from (spec, task) to numbers, called alike by
//! the in-process `identify()` and by every worker, which is why their results are
//! bit-identical (docs/method.md §1).
//!
//! Files: `spec.rs` (the spec as written, its serde form and defaults), `grid.rs` (the δ
//! grid: a list, or a range that follows the data stage by stage), `racing.rs` (δ that
//! stop at min_realizations once the data exclude them), [`record`] (a measured record from
//! a CSV or TSV file, and `inline_paths`), `prepare.rs`
//! (validation, one named step per part of the spec), `revise.rs` (a stored job's spec
//! under a new analysis block, or grown), `streams.rs` (the keys of the realizations a job
//! could share with another), [`limits`], `error.rs` (the error
//! that names a field, and the JSON parse that produces it), `run.rs` (tasks and their
//! outputs), [`schema`] (what the spec's JSON Schema needs besides its types' derives). This file only names what they define.

mod error;
mod grid;
pub mod limits;
mod prepare;
mod racing;
pub mod record;
mod revise;
mod run;
pub mod schema;
mod spec;
mod streams;

pub use crate::stats::density::Likelihood;
pub use error::{JobError, parse_json};
pub use grid::{
    AdaptSpec, DeltaRange, DeltaValue, Deltas, GridStage, Next, StageOutcome, StageReason,
    StopReason, delta_bound, seed_grid,
};
pub use prepare::{Experiment, PreparedJob};
pub use racing::RacingSpec;
pub use run::{FIGURE_DECIMATION, RealizationOutput, Task, TaskOutcome, run_tasks};
pub use spec::{
    AnalysisSpec, CalibrationFieldSchema, CalibrationSpec, Columns, ExperimentSpec, Experiments,
    JobSpec, ModelSpec, RecordSpec, Reject, SamplingSpec,
};
pub use streams::StreamKeys;
