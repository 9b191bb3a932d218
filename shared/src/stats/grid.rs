//! The likelihood of a whole δ grid, whichever the job chose (docs/method.md §6.4): the
//! per-δ KDE densities of the seed and of the common basis, or the learned summary.
//!
//! Why one type: the analysis (L(δ) of the experiments) and the cross-fit calibration
//! (the same likelihood refitted without a fold of germs) must fit and evaluate exactly
//! the same thing, so both go through [`GridModel::fit`] and [`GridLikelihood`].

use super::calibration::DeltaSamples;
use super::density::{DeltaAnalysis, DeltaDensity, GridLikelihood, Likelihood, densities};
use super::error::AnalysisError;
use super::likelihood::LikelihoodSettings;
use super::summary::{SummaryModel, SummaryReport};

/// A fitted likelihood of every grid δ.
#[derive(Clone, Debug)]
pub enum GridModel {
    /// One KDE density per δ (`seed`, `common_basis`).
    Kde(Vec<DeltaDensity>),
    /// The learned summary (`learned_summary`); boxed, as it holds its basis inline.
    Summary(Box<SummaryModel>),
}

impl GridModel {
    /// Fit the job's likelihood on `samples` (every δ's spectra, and their G_b for the
    /// learned summary).
    pub fn fit(
        deltas: &[f64],
        samples: &[DeltaSamples],
        settings: &LikelihoodSettings,
    ) -> Result<GridModel, AnalysisError> {
        let spectra: Vec<&[Vec<f64>]> = samples.iter().map(|s| s.spectra).collect();
        match settings.likelihood {
            Likelihood::LearnedSummary => {
                let gs: Vec<_> = samples.iter().map(|s| s.gs).collect();
                Ok(GridModel::Summary(Box::new(SummaryModel::fit(
                    deltas,
                    &spectra,
                    &gs,
                    settings.summary,
                    &settings.channels,
                )?)))
            }
            _ => Ok(GridModel::Kde(densities(
                deltas,
                &spectra,
                settings.likelihood,
                settings.eps,
                settings.n_red,
                settings.bandwidth,
            )?)),
        }
    }

    /// The analysis of the experiments at every grid δ.
    pub fn analyses(&self, experiments: &[Vec<f64>]) -> Result<Vec<DeltaAnalysis>, AnalysisError> {
        match self {
            GridModel::Kde(d) => d.iter().map(|x| x.analysis(experiments)).collect(),
            GridModel::Summary(s) => (0..s.n_delta())
                .map(|k| s.analysis(k, experiments))
                .collect(),
        }
    }

    /// The per-δ densities, for the keep-basis and refit calibrations (None for the
    /// learned summary, which has none).
    pub fn densities(&self) -> Option<&[DeltaDensity]> {
        match self {
            GridModel::Kde(d) => Some(d),
            GridModel::Summary(_) => None,
        }
    }

    /// The learned summary's report (None for the KDE likelihoods).
    pub fn summary_report(&self) -> Option<&SummaryReport> {
        match self {
            GridModel::Kde(_) => None,
            GridModel::Summary(s) => Some(s.report()),
        }
    }
}

impl GridLikelihood for GridModel {
    fn n_delta(&self) -> usize {
        match self {
            GridModel::Kde(d) => d.n_delta(),
            GridModel::Summary(s) => s.n_delta(),
        }
    }

    fn log10_record(&self, spectrum: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
        match self {
            GridModel::Kde(d) => d.log10_record(spectrum, out),
            GridModel::Summary(s) => s.log10_record(spectrum, out),
        }
    }
}
