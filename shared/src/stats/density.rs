//! The density of the random spectrum at one candidate δ, in reduced coordinates: a PCA
//! basis, the coordinates of the n_s simulated spectra in it, and one Gaussian KDE per
//! coordinate. Both likelihoods of the analysis are built from it, and so is the
//! calibration, which evaluates the same densities with some samples left out.
//!
//! - [`Likelihood::Seed`] (the seed's eqs. 13–16): a basis per δ from that δ's samples,
//!   N_red from ε (eq. 14), standardized scores y_k = ⟨w − M, X_k⟩/√λ_k.
//! - [`Likelihood::CommonBasis`]: one basis from the pooled spectra of every δ, one N for
//!   the whole grid, and per δ the KDE of the unstandardized coordinates
//!   z_k = ⟨w − M_pool, X_k⟩. Every δ's density is then a density on the same space, so
//!   L(δ) values compare across the grid (the seed's standardized scores drop the
//!   Jacobian Π λ_k^{-1/2}, which differs between δ).
//!
//! L(δ) = Σ_e Σ_k log10 p̂_k(c_k^e) over the experiments e (several records add their
//! log-likelihoods) and the components k (docs/method.md §3.6, §6.3, §6.4).
//!
//! What a density yields, [`DeltaAnalysis`], and the choice between the two likelihoods,
//! [`Likelihood`], are defined here, beside the one thing that produces them: the
//! likelihood, the calibration and the job spec then all build on this module, and this
//! module only on the public API of [`super::pca`] and [`super::kde`].

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::error::AnalysisError;
use super::kde::{Bandwidth, Kde};
use super::pca::Pca;

/// The likelihood L(δ) of the analysis (a job's `analysis.likelihood`, docs/api.md;
/// docs/method.md §6.4).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Likelihood {
    /// The seed's eqs. 13–17: a PCA basis and N_red per δ, standardized scores.
    #[default]
    Seed,
    /// One PCA basis of the pooled spectra of every δ, one N for the grid, densities of the
    /// unstandardized coordinates: L(δ) values of the same space at every δ.
    CommonBasis,
    /// What the record says of G_b, learned on the job's realizations (ridge regression
    /// of G_b on the log spectrum's scores), and per δ a Gaussian of that prediction
    /// (`super::summary`).
    LearnedSummary,
    /// The one of the three above whose calibration gives the smallest mean confidence
    /// set on the first half of the folds of germs; it is then calibrated on the other
    /// half, so that the choice does not spend the coverage (docs/method.md §6.8).
    Auto,
}

/// The analysis of one candidate δ (docs/method.md §5: what a result holds for each δ).
///
/// Non-finite floats do not survive JSON (serde_json writes `null`); `log10_terms` is finite for any
/// experiment within ~10¹⁵⁰ bandwidths of the simulations, i.e. always in practice. Serialization is
/// deterministic (same value, same text), but serde_json without its `float_roundtrip` feature may parse
/// the text back 1 ulp off: compare stored results as text, or enable that feature.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaAnalysis {
    /// The candidate δ.
    pub delta: f64,
    /// Number of realizations analysed (0 … n_s − 1).
    pub n_s: usize,
    /// N_red (seed eq. 14).
    pub n_red: usize,
    /// 1 − Σ_{k≤N_red} λ_k / tr(C).
    pub residual: f64,
    /// The strictly positive eigenvalues of the covariance, decreasing.
    pub eigenvalues: Vec<f64>,
    /// y_k^exp, k < N_red (seed eq. 15), of the first experiment (with the common basis:
    /// the unstandardized coordinates z_k).
    pub y_exp: Vec<f64>,
    /// log10 p̂_Yk(y_k^exp), k < N_red, summed over the experiments.
    pub log10_terms: Vec<f64>,
    /// L(δ) = Σ_k `log10_terms[k]` (seed eq. 16), summed in order k = 0, 1, …
    pub log_likelihood: f64,
    /// L_e(δ) of each experiment e (L = Σ_e L_e).
    #[serde(default)]
    pub experiments_log_likelihood: Vec<f64>,
}

/// The density model of one δ.
#[derive(Clone, Debug)]
pub struct DeltaDensity {
    /// The grid δ whose spectra these are.
    pub delta: f64,
    basis: Arc<Pca>,
    /// Coordinates divided by √λ_k (the seed's scores) or not (common basis).
    standardized: bool,
    /// One KDE per component, over the n_s samples in index order.
    kdes: Vec<Kde>,
    n_s: usize,
}

/// Check a set of spectra: at least 2, equal lengths, finite (`what[i][k]` names a bad
/// value); returns their length n_ω. Every constructor of a density runs it first, and
/// a caller that must order its own checks (as [`super::likelihood::analyze_delta`]) can
/// run it before.
///
/// Errors: `TooFewSamples`, `LengthMismatch`, `NonFinite{what: "{what}[i][k]"}`.
pub fn check_spectra(spectra: &[Vec<f64>], what: &str) -> Result<usize, AnalysisError> {
    if spectra.len() < 2 {
        return Err(AnalysisError::TooFewSamples { n: spectra.len() });
    }
    let n_w = spectra[0].len();
    for (i, s) in spectra.iter().enumerate() {
        if s.len() != n_w {
            return Err(AnalysisError::LengthMismatch {
                expected: n_w,
                got: s.len(),
            });
        }
        if let Some(k) = s.iter().position(|x| !x.is_finite()) {
            return Err(AnalysisError::NonFinite {
                what: format!("{what}[{i}][{k}]"),
            });
        }
    }
    Ok(n_w)
}

/// The pooled basis of the common-basis likelihood: the PCA of every δ's spectra together,
/// with N from ε on the pooled covariance, or `n_red` when given (at most the number of
/// positive eigenvalues; the residual is recomputed for it).
pub fn pooled_basis(
    spectra: &[&[Vec<f64>]],
    eps: f64,
    n_red: Option<usize>,
) -> Result<Pca, AnalysisError> {
    let pooled: Vec<Vec<f64>> = spectra.iter().flat_map(|s| s.iter().cloned()).collect();
    check_spectra(&pooled, "spectra")?;
    let mut pca = Pca::fit(&pooled, eps)?;
    if let Some(n) = n_red {
        let n = n.min(pca.n_positive).max(1);
        pca.n_red = n;
        let kept: f64 = pca.eigenvalues[..n].iter().sum();
        pca.residual = (1.0 - kept / pca.trace).max(0.0);
    }
    Ok(pca)
}

impl DeltaDensity {
    /// The seed's density at δ: its own PCA (ε of eq. 14) and the KDEs of the standardized
    /// scores of `spectra` (realizations in index order).
    pub fn seed(
        delta: f64,
        spectra: &[Vec<f64>],
        eps: f64,
        bandwidth: Bandwidth,
    ) -> Result<DeltaDensity, AnalysisError> {
        check_spectra(spectra, "spectra")?;
        let basis = Arc::new(Pca::fit(spectra, eps)?);
        Self::build(delta, basis, true, spectra, bandwidth)
    }

    /// The common-basis density at δ: `spectra` in the pooled `basis`, unstandardized.
    pub fn common(
        delta: f64,
        basis: Arc<Pca>,
        spectra: &[Vec<f64>],
        bandwidth: Bandwidth,
    ) -> Result<DeltaDensity, AnalysisError> {
        check_spectra(spectra, "spectra")?;
        Self::build(delta, basis, false, spectra, bandwidth)
    }

    fn build(
        delta: f64,
        basis: Arc<Pca>,
        standardized: bool,
        spectra: &[Vec<f64>],
        bandwidth: Bandwidth,
    ) -> Result<DeltaDensity, AnalysisError> {
        if !delta.is_finite() {
            return Err(AnalysisError::NonFinite {
                what: "delta".into(),
            });
        }
        let n_s = spectra.len();
        let n = basis.n_red;
        let mut d = DeltaDensity {
            delta,
            basis,
            standardized,
            kdes: Vec::new(),
            n_s,
        };
        // Component-major, so that each KDE sees a contiguous slice.
        let mut by_component = vec![0.0; n * n_s];
        let mut row = vec![0.0; n];
        for (i, w) in spectra.iter().enumerate() {
            d.coords_into(w, &mut row)?;
            for (k, &y) in row.iter().enumerate() {
                by_component[k * n_s + i] = y;
            }
        }
        d.kdes = (0..n)
            .map(|k| Kde::new(&by_component[k * n_s..(k + 1) * n_s], bandwidth))
            .collect::<Result<_, _>>()?;
        Ok(d)
    }

    /// Number of components N of the density.
    pub fn n_components(&self) -> usize {
        self.kdes.len()
    }

    /// Number of samples n_s behind each KDE.
    pub fn n_samples(&self) -> usize {
        self.n_s
    }

    /// The PCA basis of the coordinates: this δ's own (seed) or the pooled one.
    pub fn basis(&self) -> &Pca {
        &self.basis
    }

    /// Coordinates of a spectrum: y_k (standardized) or z_k, k < N.
    pub fn coords_into(&self, w: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
        self.basis.scores_into(w, out)?;
        if !self.standardized {
            for (c, l) in out.iter_mut().zip(&self.basis.eigenvalues) {
                *c *= l.sqrt();
            }
        }
        Ok(())
    }

    /// log10 p̂_k(c_k) for every component k, into `out` (length N).
    pub fn log10_terms(&self, coords: &[f64], out: &mut [f64]) {
        for ((o, kde), &c) in out.iter_mut().zip(&self.kdes).zip(coords) {
            *o = kde.log_density(c) / std::f64::consts::LN_10;
        }
    }

    /// Σ_k log10 p̂_k(c_k) with the samples at positions `excluded` (sorted, distinct) left
    /// out of every KDE: the log-likelihood of a pseudo-experiment against the other germs.
    pub fn log10_without(&self, coords: &[f64], excluded: &[usize]) -> f64 {
        self.kdes
            .iter()
            .zip(coords)
            .map(|(kde, &c)| kde.log_density_without(c, excluded))
            .sum::<f64>()
            / std::f64::consts::LN_10
    }

    /// The analysis of the experiments at this δ: their coordinates, the per-k terms
    /// summed over experiments, L(δ) and each experiment's L_e(δ).
    pub fn analysis(&self, experiments: &[Vec<f64>]) -> Result<DeltaAnalysis, AnalysisError> {
        let n = self.n_components();
        if experiments.is_empty() {
            return Err(AnalysisError::InvalidParameter("no experiment".into()));
        }
        let mut log10_terms = vec![0.0; n];
        let mut terms = vec![0.0; n];
        let mut coords = vec![0.0; n];
        let mut y_exp = Vec::new();
        let mut per_experiment = Vec::with_capacity(experiments.len());
        for (e, w) in experiments.iter().enumerate() {
            if w.len() != self.basis.dim() {
                return Err(AnalysisError::LengthMismatch {
                    expected: self.basis.dim(),
                    got: w.len(),
                });
            }
            if let Some(k) = w.iter().position(|x| !x.is_finite()) {
                return Err(AnalysisError::NonFinite {
                    what: format!("experiment[{k}]"),
                });
            }
            self.coords_into(w, &mut coords)?;
            self.log10_terms(&coords, &mut terms);
            for (t, x) in log10_terms.iter_mut().zip(&terms) {
                *t += x;
            }
            per_experiment.push(terms.iter().sum());
            if e == 0 {
                y_exp = coords.clone();
            }
        }
        Ok(DeltaAnalysis {
            delta: self.delta,
            n_s: self.n_s,
            n_red: n,
            residual: self.basis.residual,
            eigenvalues: self.basis.positive_eigenvalues().to_vec(),
            y_exp,
            log_likelihood: log10_terms.iter().sum(),
            log10_terms,
            experiments_log_likelihood: per_experiment,
        })
    }
}

/// A likelihood over the whole δ grid, record by record: what the analysis and the
/// calibration need of it. Several records add their log-likelihoods (docs/method.md
/// §6.3), so a group of records is judged by the sum of their rows.
pub trait GridLikelihood {
    /// Number of grid δ.
    fn n_delta(&self) -> usize;
    /// log10 L_e(δ_k) of one record (its spectrum) for every grid δ_k, into `out`.
    fn log10_record(&self, spectrum: &[f64], out: &mut [f64]) -> Result<(), AnalysisError>;
}

impl GridLikelihood for Vec<DeltaDensity> {
    fn n_delta(&self) -> usize {
        self.len()
    }

    fn log10_record(&self, spectrum: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
        let n = self
            .iter()
            .map(DeltaDensity::n_components)
            .max()
            .unwrap_or(0);
        let mut coords = vec![0.0; n];
        let mut terms = vec![0.0; n];
        // The common basis is one PCA for every δ: a record's coordinates in it are
        // computed once, not once per δ (the same numbers either way).
        let mut same_as: Option<&DeltaDensity> = None;
        for (o, d) in out.iter_mut().zip(self) {
            let k = d.n_components();
            let known = same_as.is_some_and(|p| {
                Arc::ptr_eq(&p.basis, &d.basis) && p.standardized == d.standardized
            });
            if !known {
                d.coords_into(spectrum, &mut coords[..k])?;
                same_as = Some(d);
            }
            d.log10_terms(&coords[..k], &mut terms[..k]);
            *o = terms[..k].iter().sum();
        }
        Ok(())
    }
}

/// The densities of every δ of a grid under `likelihood`.
pub fn densities(
    deltas: &[f64],
    spectra: &[&[Vec<f64>]],
    likelihood: Likelihood,
    eps: f64,
    n_red: Option<usize>,
    bandwidth: Bandwidth,
) -> Result<Vec<DeltaDensity>, AnalysisError> {
    match likelihood {
        Likelihood::Seed => deltas
            .iter()
            .zip(spectra)
            .map(|(&d, s)| DeltaDensity::seed(d, s, eps, bandwidth))
            .collect(),
        Likelihood::LearnedSummary => Err(AnalysisError::InvalidParameter(
            "the learned-summary likelihood has no per-delta KDE density".into(),
        )),
        Likelihood::Auto => Err(AnalysisError::InvalidParameter(
            "\"auto\" is resolved to a likelihood before any density is fitted".into(),
        )),
        Likelihood::CommonBasis => {
            let basis = Arc::new(pooled_basis(spectra, eps, n_red)?);
            deltas
                .iter()
                .zip(spectra)
                .map(|(&d, s)| DeltaDensity::common(d, basis.clone(), s, bandwidth))
                .collect()
        }
    }
}
