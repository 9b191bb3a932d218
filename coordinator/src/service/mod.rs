//! The service layer: every operation of the client API ([`Jobs`], the reanalyses of
//! done jobs: [`Analyses`], and their figures: [`Figures`]) and of the worker protocol ([`Work`]), and the end of an
//! analysis. The HTTP handlers ([`crate::http`]) only translate requests and answers;
//! they call this layer and nothing below it.
//!
//! The service ([`handle`]) owns the store (the SQL), the scheduler (admission, output
//! checks, the cache of prepared jobs, the lifecycle's planner) and the metrics, and
//! keeps them in step: every decision of the lifecycle ([`crate::lifecycle`]) is asked
//! for here and applied by the store; a job that reaches an end — cancelled, failed,
//! analysed — leaves the prepared-job cache in `Service::job_ended`, whichever
//! operation ended it; every store outcome is counted in the metrics here, and turned
//! into a value or a [`ServiceError`] before it leaves this layer.

pub mod analyses;
pub mod error;
pub mod figures;
pub mod growth;
pub mod handle;
pub mod jobs;
pub mod refused;
pub mod spectra;
pub mod upload;
pub mod waiting;
pub mod work;

pub use analyses::{Analyses, AnalysisEntry};
pub use error::{Refused, ServiceError};
pub use figures::{FigureEntry, Figures};
pub use growth::{Grown, Growth};
pub use handle::{Admitted, Analysed, AnalysisRequest, Computed, ResultSummary, Service, summary};
pub use jobs::Jobs;
pub use refused::{RefusalReason, RefusedWorker};
pub use upload::UploadReport;
pub use waiting::WaitReason;
pub use work::Work;
