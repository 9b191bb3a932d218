//! The figures of a done job and of its reanalyses (docs/api.md, `GET
//! /v1/jobs/{id}/figures`, `GET /v1/jobs/{id}/analyses/{n}/figures`): drawn from the
//! stored result by [`crate::figures`], the renderer of `coordinator local` and
//! `coordinator figures`, so that all three give the same bytes.
//!
//! Nothing is cached: a request reads the stored result, parses it and draws what it
//! asks for, on a blocking thread. The result of the README's example job (10 δ × 300
//! realizations) is 0.5 MB of JSON; parsing it and drawing its 12 figures takes about
//! 10 ms (`coordinator figures` on it, process start included), which an async worker
//! thread should not spend, and a grid of 200 δ costs proportionally more.

use shared::identification::IdentificationResult;

use super::{Service, ServiceError};
use crate::store::{ResultLookup, StoreError};

/// A figure as the list names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FigureEntry {
    /// The file is `NAME.svg`.
    pub name: &'static str,
    /// Its title, for a list of figures (the job page shows it).
    pub title: String,
}

/// The figures of the jobs of a [`Service`].
pub struct Figures<'a>(pub(super) &'a Service);

impl Service {
    /// The figures of done jobs.
    pub fn figures(&self) -> Figures<'_> {
        Figures(self)
    }
}

impl Figures<'_> {
    /// The names and titles of the figures of analysis `number` of a job (0: its own).
    pub async fn list(&self, id: &str, number: i64) -> Result<Vec<FigureEntry>, ServiceError> {
        self.with_result(id, number, |result| {
            crate::figures::figures(&result)
                .into_iter()
                .map(|f| FigureEntry {
                    name: f.name,
                    title: f.title,
                })
                .collect()
        })
        .await
    }

    /// One figure of analysis `number` of a job (0: its own) as SVG; None when it has no
    /// figure of that name.
    pub async fn svg(
        &self,
        id: &str,
        number: i64,
        name: &str,
    ) -> Result<Option<String>, ServiceError> {
        let name = name.to_string();
        self.with_result(id, number, move |result| {
            crate::figures::figures(&result)
                .into_iter()
                .find(|f| f.name == name)
                .map(|f| f.svg())
        })
        .await
    }

    /// `draw` applied to the stored result of analysis `number` of a job, on a blocking
    /// thread.
    async fn with_result<T: Send + 'static>(
        &self,
        id: &str,
        number: i64,
        draw: impl FnOnce(IdentificationResult) -> T + Send + 'static,
    ) -> Result<T, ServiceError> {
        let text = match self.0.analyses().lookup(id, number).await? {
            ResultLookup::NotFound => return Err(super::jobs::no_job(id)),
            ResultLookup::NotReady(state) => {
                let message = format!(
                    "job {id} is {}: its figures exist once it is done",
                    state.as_str()
                );
                return Err(ServiceError::job_state(state, message));
            }
            ResultLookup::Ready(text) => text,
        };
        let drawn =
            crate::cpu::run(move || serde_json::from_str::<IdentificationResult>(&text).map(draw))
                .await
                .map_err(|e| {
                    StoreError::Corrupt(format!("the stored result does not parse: {e}"))
                })?;
        Ok(drawn)
    }
}
