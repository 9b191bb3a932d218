//! Statistical reduction of the random spectrum by principal component analysis
//! (docs/method.md §3 steps 1–4, seed eqs. 11–15).
//!
//! The n_ω spectrum values are strongly correlated, so the seed (after Soize et al. 2008) maximizes the
//! likelihood of the uncorrelated, standardized PCA coordinates Y_k instead of the joint density of W.
//! This module fixes every convention so that two implementations give the same numbers:
//!
//! - mean M and covariance C with the unbiased 1/(n_s − 1) (§3.1);
//! - eigenvalues sorted decreasing (nalgebra's `SymmetricEigen` returns them unsorted), negatives and
//!   numerical zeros set to exactly 0, each eigenvector's largest-magnitude component positive (§3.2);
//! - N_red = the smallest N with 1 − Σ_{k≤N} λ_k / tr(C) ≤ ε among the strictly positive eigenvalues (§3.3,
//!   eq. 14);
//! - scores y_k = ⟨w − M, X_k⟩/√λ_k for k < N_red (§3.4, eqs. 13 and 15).
//!
//! "Strictly positive" is decided numerically: an eigenvalue counts as positive when it exceeds
//! λ_max·max(n_s, n_ω)·ε_mach (the usual numerical-rank tolerance) *and* its rank is below n_s − 1, since
//! n_s centred samples span at most n_s − 1 directions. Below that tolerance an eigenvalue is rounding
//! noise of either sign; dividing a score by its square root would amplify noise by 10⁷, so such values
//! are reported as 0 and never used.
//!
//! Two formulations give the same nonzero eigenpairs ([`PcaMethod`]):
//! - primal: eigen-decomposition of the n_ω × n_ω covariance C = AᵀA/(n_s − 1), A the centred n_s × n_ω
//!   data;
//! - dual (n_s ≤ n_ω): C has rank ≤ n_s − 1 and its range is the row space of A. With Q (n_ω × n_s) an
//!   orthonormal basis of that space (Householder QR of Aᵀ), C = Q·[(AQ)ᵀ(AQ)/(n_s − 1)]·Qᵀ, so the
//!   eigenpairs of the n_s × n_s matrix B = (AQ)ᵀ(AQ)/(n_s − 1) are (λ_k, u_k) ↔ (λ_k, Q u_k). This is the
//!   Gram-matrix dual written in an orthonormal basis: the textbook form X_k = Aᵀv_k/‖Aᵀv_k‖ (v_k from the
//!   Gram matrix AAᵀ) loses a factor √(λ_max/λ_k) of accuracy on exactly the trailing components that
//!   often decide the maximum of L(δ) (§3.6); this form keeps the accuracy of the primal one.
//!
//! `Auto` uses the dual when n_s ≤ n_ω (cheaper: n_s³ instead of n_ω³), the primal otherwise. Both are
//! deterministic (single-threaded nalgebra, fixed sort with index tie-break): same input, same bytes.

use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

use super::error::AnalysisError;

/// Which eigenproblem [`Pca::fit_with`] solves; both give the same nonzero eigenpairs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PcaMethod {
    /// Dual when n_s ≤ n_ω, primal otherwise.
    #[default]
    Auto,
    /// n_ω × n_ω covariance.
    Primal,
    /// n_s × n_s matrix in an orthonormal basis of the sample space (see the module doc).
    Dual,
}

/// A fitted PCA of n_s sample vectors of length n_ω.
#[derive(Clone, Debug, PartialEq)]
pub struct Pca {
    /// M, the sample mean (length n_ω).
    pub mean: Vec<f64>,
    /// All n_ω eigenvalues of C, decreasing; those that are not strictly positive (see the module doc)
    /// are exactly 0.
    pub eigenvalues: Vec<f64>,
    /// n_ω × n_positive: the eigenvectors of the strictly positive eigenvalues, as columns in the same
    /// order, each with its largest-magnitude component positive. Eigenvectors of the zero eigenvalues
    /// are not determined by the data and are not stored.
    pub eigenvectors: DMatrix<f64>,
    /// tr(C), the total variance, computed from the data (Σ_k C_kk), not from the eigenvalues.
    pub trace: f64,
    /// N_red (eq. 14).
    pub n_red: usize,
    /// 1 − Σ_{k≤N_red} λ_k / tr(C), clamped at 0 (rounding can make it −1e-16). When it exceeds ε, even
    /// all positive eigenvalues did not reach the requested accuracy.
    pub residual: f64,
    /// Number of strictly positive eigenvalues (≤ min(n_s − 1, n_ω)).
    pub n_positive: usize,
}

fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

fn eigen(m: DMatrix<f64>) -> Result<SymmetricEigen<f64, nalgebra::Dyn>, AnalysisError> {
    let dim = m.nrows();
    SymmetricEigen::try_new(m, f64::EPSILON, 1000 * dim.max(1))
        .ok_or(AnalysisError::EigenFailed { dim })
}

/// Indices of `vals` by decreasing value; ties keep the lower index first (deterministic).
fn decreasing_order(vals: &[f64]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..vals.len()).collect();
    idx.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]).then(a.cmp(&b)));
    idx
}

/// Check the input of a fit (in the order its errors are documented on [`Pca::fit_with`])
/// and return the largest |x| of the samples, the scale of their rounding errors.
fn check_samples(samples: &[Vec<f64>], eps: f64) -> Result<f64, AnalysisError> {
    let n_s = samples.len();
    if n_s < 2 {
        return Err(AnalysisError::TooFewSamples { n: n_s });
    }
    let n_w = samples[0].len();
    if n_w == 0 {
        return Err(AnalysisError::InvalidParameter(
            "samples have no components".into(),
        ));
    }
    let mut scale = 0.0_f64;
    for (i, s) in samples.iter().enumerate() {
        if s.len() != n_w {
            return Err(AnalysisError::LengthMismatch {
                expected: n_w,
                got: s.len(),
            });
        }
        for (k, &x) in s.iter().enumerate() {
            if !x.is_finite() {
                return Err(AnalysisError::NonFinite {
                    what: format!("samples[{i}][{k}]"),
                });
            }
            scale = scale.max(x.abs());
        }
    }
    if !(eps.is_finite() && (0.0..1.0).contains(&eps)) {
        return Err(AnalysisError::InvalidParameter(format!(
            "PCA accuracy eps must be in [0, 1), got {eps}"
        )));
    }
    if samples.iter().all(|s| s == &samples[0]) {
        return Err(AnalysisError::ZeroVariance {
            what: format!("all {n_s} samples are identical"),
        });
    }
    Ok(scale)
}

/// The sample mean M (§3.1) and the centred n_s × n_ω data A = samples − M.
fn centred(samples: &[Vec<f64>]) -> (Vec<f64>, DMatrix<f64>) {
    let (n_s, n_w) = (samples.len(), samples[0].len());
    let mut mean = vec![0.0; n_w];
    for s in samples {
        for (m, &x) in mean.iter_mut().zip(s) {
            *m += x;
        }
    }
    for m in &mut mean {
        *m /= n_s as f64;
    }
    let a = DMatrix::from_fn(n_s, n_w, |i, k| samples[i][k] - mean[k]);
    (mean, a)
}

/// tr(C) = Σ A²/(n_s − 1) of the centred data; an error when it is at the level that
/// rounding leaves in data of magnitude `scale`.
fn total_variance(a: &DMatrix<f64>, scale: f64) -> Result<f64, AnalysisError> {
    let (n_s, n_w) = a.shape();
    let denom = (n_s - 1) as f64;
    let trace = a.iter().map(|x| x * x).sum::<f64>() / denom;
    // Centring leaves O(ε·scale) residues even for data that are equal up to rounding; a total
    // variance at that level is no variance at all.
    let floor = n_w as f64 * (64.0 * f64::EPSILON * scale).powi(2);
    // Finite samples ⇒ finite trace: a plain comparison suffices.
    if trace <= floor {
        return Err(AnalysisError::ZeroVariance {
            what: format!("total variance {trace:e} is at rounding level"),
        });
    }
    Ok(trace)
}

/// (eigenvalues, eigenvectors as n_ω-long columns) of C = AᵀA/(n_s − 1), unsorted: the
/// n_ω × n_ω eigenproblem.
fn primal_eigenpairs(a: &DMatrix<f64>) -> Result<(Vec<f64>, DMatrix<f64>), AnalysisError> {
    let denom = (a.nrows() - 1) as f64;
    let mut c = a.tr_mul(a);
    c /= denom;
    symmetrize(&mut c);
    let e = eigen(c)?;
    Ok((e.eigenvalues.as_slice().to_vec(), e.eigenvectors))
}

/// The same eigenpairs from the n_s × n_s matrix B = (AQ)ᵀ(AQ)/(n_s − 1), Q an
/// orthonormal basis of the row space of A (see the module doc).
fn dual_eigenpairs(a: &DMatrix<f64>) -> Result<(Vec<f64>, DMatrix<f64>), AnalysisError> {
    let denom = (a.nrows() - 1) as f64;
    // Orthonormal basis of the row space of A: thin Householder QR of Aᵀ (n_ω × n_s, n_s ≤ n_ω
    // or not — QR gives min(n_ω, n_s) orthonormal columns either way).
    let q = a.transpose().qr().q();
    let aq = a * &q;
    let mut b = aq.tr_mul(&aq);
    b /= denom;
    symmetrize(&mut b);
    let e = eigen(b)?;
    let x = &q * &e.eigenvectors;
    Ok((e.eigenvalues.as_slice().to_vec(), x))
}

/// The conventions of §3.2 on unsorted eigenpairs of the covariance of n_s samples: the
/// eigenvalues decreasing (length n_ω, the not strictly positive ones exactly 0, see the
/// module doc) and the eigenvectors of the positive ones, in the same order, each with its
/// largest-magnitude component positive.
fn sorted_positive_basis(
    vals: &[f64],
    vecs: &DMatrix<f64>,
    n_s: usize,
) -> Result<(Vec<f64>, DMatrix<f64>), AnalysisError> {
    let n_w = vecs.nrows();
    let order = decreasing_order(vals);
    let lambda_max = vals[order[0]].max(0.0);
    let rank_tol = lambda_max * n_s.max(n_w) as f64 * f64::EPSILON;
    let rank_cap = (n_s - 1).min(n_w);
    let n_positive = order
        .iter()
        .take(rank_cap)
        .take_while(|&&i| vals[i] > rank_tol)
        .count();
    if n_positive == 0 {
        return Err(AnalysisError::ZeroVariance {
            what: "no eigenvalue of the covariance is above rounding level".into(),
        });
    }

    let mut eigenvalues = vec![0.0; n_w];
    let mut eigenvectors = DMatrix::zeros(n_w, n_positive);
    for (c, &i) in order.iter().take(n_positive).enumerate() {
        eigenvalues[c] = vals[i];
        let col = vecs.column(i);
        // Sign convention: the first component of largest magnitude is positive.
        let mut arg = 0;
        for (k, v) in col.iter().enumerate() {
            if v.abs() > col[arg].abs() {
                arg = k;
            }
        }
        let sign = if col[arg] < 0.0 { -1.0 } else { 1.0 };
        for (dst, &v) in eigenvectors.column_mut(c).iter_mut().zip(col.iter()) {
            *dst = sign * v;
        }
    }
    Ok((eigenvalues, eigenvectors))
}

/// N_red of eq. 14 among the positive eigenvalues `positive` (decreasing) and the
/// residual 1 − Σ_{k≤N_red} λ_k / tr(C), unclamped; if they never reach ε, all of them.
fn reduced_dimension(positive: &[f64], trace: f64, eps: f64) -> (usize, f64) {
    let mut cum = 0.0;
    let mut n_red = positive.len();
    let mut residual = 1.0;
    for (k, &l) in positive.iter().enumerate() {
        cum += l;
        residual = 1.0 - cum / trace;
        if residual <= eps {
            n_red = k + 1;
            break;
        }
    }
    (n_red, residual)
}

impl Pca {
    /// PCA with the default method ([`PcaMethod::Auto`]) and accuracy ε (`eps`, 1e-4 in the seed).
    pub fn fit(samples: &[Vec<f64>], eps: f64) -> Result<Pca, AnalysisError> {
        Self::fit_with(samples, eps, PcaMethod::Auto)
    }

    /// PCA of `samples` (n_s vectors of equal length n_ω) with accuracy `eps` ∈ [0, 1).
    ///
    /// Errors: `TooFewSamples` (n_s < 2), `InvalidParameter` (n_ω = 0 or bad ε), `LengthMismatch`,
    /// `NonFinite{what: "samples[i][k]"}`, `ZeroVariance` (all samples equal, or equal to rounding),
    /// `EigenFailed`.
    pub fn fit_with(
        samples: &[Vec<f64>],
        eps: f64,
        method: PcaMethod,
    ) -> Result<Pca, AnalysisError> {
        let scale = check_samples(samples, eps)?;
        let (n_s, n_w) = (samples.len(), samples[0].len());
        let (mean, a) = centred(samples);
        let trace = total_variance(&a, scale)?;
        let use_dual = match method {
            PcaMethod::Auto => n_s <= n_w,
            PcaMethod::Primal => false,
            PcaMethod::Dual => true,
        };
        let (vals, vecs) = if use_dual {
            dual_eigenpairs(&a)?
        } else {
            primal_eigenpairs(&a)?
        };
        let (eigenvalues, eigenvectors) = sorted_positive_basis(&vals, &vecs, n_s)?;
        let n_positive = eigenvectors.ncols();
        let (n_red, residual) = reduced_dimension(&eigenvalues[..n_positive], trace, eps);
        Ok(Pca {
            mean,
            eigenvalues,
            eigenvectors,
            trace,
            n_red,
            residual: residual.max(0.0),
            n_positive,
        })
    }

    /// Length n_ω of the vectors this PCA was fitted on.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The strictly positive eigenvalues, decreasing.
    pub fn positive_eigenvalues(&self) -> &[f64] {
        &self.eigenvalues[..self.n_positive]
    }

    /// Standardized scores y_k = ⟨w − M, X_k⟩/√λ_k, k < N_red (eqs. 13, 15).
    pub fn scores(&self, w: &[f64]) -> Result<Vec<f64>, AnalysisError> {
        let mut out = vec![0.0; self.n_red];
        self.scores_into(w, &mut out)?;
        Ok(out)
    }

    /// As [`Pca::scores`], into `out` (length N_red), without allocating.
    ///
    /// Errors: `LengthMismatch` for `w` (expected n_ω) or `out` (expected N_red);
    /// `NonFinite{what: "w[k]"}`.
    pub fn scores_into(&self, w: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
        if w.len() != self.dim() {
            return Err(AnalysisError::LengthMismatch {
                expected: self.dim(),
                got: w.len(),
            });
        }
        if out.len() != self.n_red {
            return Err(AnalysisError::LengthMismatch {
                expected: self.n_red,
                got: out.len(),
            });
        }
        if let Some(k) = w.iter().position(|x| !x.is_finite()) {
            return Err(AnalysisError::NonFinite {
                what: format!("w[{k}]"),
            });
        }
        for (k, y) in out.iter_mut().enumerate() {
            // Columns of a column-major DMatrix are contiguous.
            let dot: f64 = self
                .eigenvectors
                .column(k)
                .iter()
                .zip(w.iter().zip(&self.mean))
                .map(|(x, (wi, mi))| (wi - mi) * x)
                .sum();
            *y = dot / self.eigenvalues[k].sqrt();
        }
        Ok(())
    }
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::stats::test_rng::TestRng;

    /// A fixed orthogonal n × n matrix: product of Householder reflections from fixed vectors.
    fn orthogonal(n: usize) -> DMatrix<f64> {
        let mut q = DMatrix::<f64>::identity(n, n);
        for r in 0..3 {
            let v = nalgebra::DVector::from_fn(n, |i, _| ((i + 1) as f64 * (r as f64 + 0.7)).sin());
            let v = &v / v.norm();
            let h = DMatrix::<f64>::identity(n, n) - 2.0 * &v * v.transpose();
            q = h * q;
        }
        q
    }

    fn gaussian_samples(
        rng: &mut TestRng,
        q: &DMatrix<f64>,
        var: &[f64],
        mean: &[f64],
        n_s: usize,
    ) -> Vec<Vec<f64>> {
        let n = var.len();
        (0..n_s)
            .map(|_| {
                let z: Vec<f64> = var.iter().map(|v| v.sqrt() * rng.normal()).collect();
                (0..n)
                    .map(|i| mean[i] + (0..n).map(|j| q[(i, j)] * z[j]).sum::<f64>())
                    .collect()
            })
            .collect()
    }

    #[test]
    fn recovers_known_covariance_within_statistical_tolerance() {
        let var = [9.0, 4.0, 1.0, 0.01, 0.0001, 0.0];
        let mean = [10.0, -3.0, 0.5, 2.0, 7.0, 1.0];
        let q = orthogonal(6);
        let mut rng = TestRng::new(42);
        let n_s = 20_000;
        let s = gaussian_samples(&mut rng, &q, &var, &mean, n_s);
        let pca = Pca::fit(&s, 1e-3).unwrap();
        // The exactly-zero direction is detected as such (rank 5 < n_ω = 6).
        assert_eq!(pca.n_positive, 5);
        assert_eq!(pca.eigenvalues[5], 0.0);
        // Relative standard error of a sample variance is √(2/n_s) = 1 %: allow 5 %.
        for k in 0..5 {
            let rel = (pca.eigenvalues[k] - var[k]).abs() / var[k];
            assert!(rel < 0.05, "λ_{k} = {} vs {}", pca.eigenvalues[k], var[k]);
            // Eigenvector ∥ column k of Q (up to sign); well-separated eigenvalues ⇒ |cos| ≈ 1.
            let cos: f64 = (0..6).map(|i| pca.eigenvectors[(i, k)] * q[(i, k)]).sum();
            assert!(cos.abs() > 0.99, "k = {k}, cos = {cos}");
        }
        for (got, want) in pca.mean.iter().zip(mean) {
            assert!((got - want).abs() < 0.1, "{got} vs {want}");
        }
        // Residuals: after 3 components (0.0101/14.0101) = 7.2e-4 ≤ 1e-3 < 0.072 after 2.
        assert_eq!(pca.n_red, 3);
        assert!(
            pca.residual > 5e-4 && pca.residual < 1e-3,
            "{}",
            pca.residual
        );
        let pca = Pca::fit(&s, 1e-5).unwrap();
        assert_eq!(pca.n_red, 4); // 1e-4/14.01 = 7.1e-6
        // eps = 0 cannot be reached by rounding: all positive ones, residual says how close.
        let pca = Pca::fit(&s, 0.0).unwrap();
        assert_eq!(pca.n_red, 5);
    }

    #[test]
    fn exact_pattern_has_analytic_eigenvalues() {
        // Samples m ± a e₁, m ± b e₂ (n_s = 4, n_ω = 5): C = (2a² e₁e₁ᵀ + 2b² e₂e₂ᵀ)/3.
        let (a, b) = (3.0, 1.0);
        let m = [1.0, 2.0, 3.0, 4.0, 5.0];
        let mut s = vec![m.to_vec(); 4];
        s[0][0] += a;
        s[1][0] -= a;
        s[2][1] += b;
        s[3][1] -= b;
        for method in [PcaMethod::Primal, PcaMethod::Dual] {
            let pca = Pca::fit_with(&s, 0.2, method).unwrap();
            let (l1, l2) = (2.0 * a * a / 3.0, 2.0 * b * b / 3.0);
            assert!((pca.eigenvalues[0] - l1).abs() < 1e-13 * l1, "{method:?}");
            assert!((pca.eigenvalues[1] - l2).abs() < 1e-13 * l1, "{method:?}");
            assert_eq!(&pca.eigenvalues[2..], &[0.0, 0.0, 0.0], "{method:?}");
            assert_eq!(pca.n_positive, 2);
            assert!((pca.trace - (l1 + l2)).abs() < 1e-13);
            assert_eq!(pca.mean, m.to_vec());
            // Vectors are +e₁, +e₂ (sign convention).
            assert!((pca.eigenvectors[(0, 0)] - 1.0).abs() < 1e-13);
            assert!((pca.eigenvectors[(1, 1)] - 1.0).abs() < 1e-13);
            // Residual after one component: (2/3)/(20/3) = 0.1 ≤ 0.2.
            assert_eq!(pca.n_red, 1);
            assert!((pca.residual - 0.1).abs() < 1e-13);
            let pca = Pca::fit_with(&s, 0.05, method).unwrap();
            assert_eq!(pca.n_red, 2);
            assert_eq!(pca.residual, 0.0);
            // Scores of the patterns: ±a/√λ₁ = ±√(3/2) on the first axis.
            let y = pca.scores(&s[0]).unwrap();
            assert!((y[0] - 1.5_f64.sqrt()).abs() < 1e-13 && y[1].abs() < 1e-13);
        }
    }

    #[test]
    fn scores_of_the_samples_are_standardized() {
        let var: Vec<f64> = (0..8).map(|k| 4.0 * 0.5_f64.powi(k)).collect();
        let q = orthogonal(8);
        let mut rng = TestRng::new(9);
        let s = gaussian_samples(&mut rng, &q, &var, &[5.0; 8], 300);
        let pca = Pca::fit(&s, 1e-3).unwrap();
        let n = s.len() as f64;
        let ys: Vec<Vec<f64>> = s.iter().map(|w| pca.scores(w).unwrap()).collect();
        for j in 0..pca.n_red {
            for k in 0..pca.n_red {
                let mean_j: f64 = ys.iter().map(|y| y[j]).sum::<f64>() / n;
                let cov: f64 = ys.iter().map(|y| y[j] * y[k]).sum::<f64>() / (n - 1.0);
                let want = if j == k { 1.0 } else { 0.0 };
                assert!(mean_j.abs() < 1e-10, "mean of y_{j} = {mean_j}");
                assert!((cov - want).abs() < 1e-10, "cov(y_{j}, y_{k}) = {cov}");
            }
        }
    }

    #[test]
    fn dual_equals_primal() {
        // n_s = 60 < n_ω = 80, with a decaying spectrum so that many components matter.
        let n_w = 80;
        let var: Vec<f64> = (0..n_w).map(|k| (-(k as f64) / 6.0).exp()).collect();
        let q = orthogonal(n_w);
        let mut rng = TestRng::new(2024);
        let s = gaussian_samples(&mut rng, &q, &var, &vec![1.0; n_w], 60);
        let p = Pca::fit_with(&s, 1e-4, PcaMethod::Primal).unwrap();
        let d = Pca::fit_with(&s, 1e-4, PcaMethod::Dual).unwrap();
        assert_eq!(
            Pca::fit(&s, 1e-4).unwrap(),
            d,
            "Auto must pick the dual here"
        );
        assert_eq!(p.n_positive, 59);
        assert_eq!(d.n_positive, 59);
        assert_eq!(p.n_red, d.n_red);
        assert_eq!(p.mean, d.mean);
        assert_eq!(p.trace, d.trace);
        let lmax = p.eigenvalues[0];
        for k in 0..n_w {
            assert!(
                (p.eigenvalues[k] - d.eigenvalues[k]).abs() < 1e-12 * lmax,
                "λ_{k}: {} vs {}",
                p.eigenvalues[k],
                d.eigenvalues[k]
            );
        }
        // Eigenvectors agree to ε·λ_max/gap; all these sample eigenvalues are distinct.
        for k in 0..p.n_red {
            let diff = (p.eigenvectors.column(k) - d.eigenvectors.column(k)).amax();
            let gap = (0..p.n_positive)
                .filter(|&j| j != k)
                .map(|j| (p.eigenvalues[j] - p.eigenvalues[k]).abs())
                .fold(f64::INFINITY, f64::min);
            assert!(diff < 1e-12 * lmax / gap, "X_{k}: diff {diff}, gap {gap}");
        }
        let w = &s[7];
        let (yp, yd) = (p.scores(w).unwrap(), d.scores(w).unwrap());
        for (a, b) in yp.iter().zip(&yd) {
            assert!((a - b).abs() < 1e-8, "{a} vs {b}");
        }
    }

    #[test]
    fn fit_is_bit_for_bit_deterministic() {
        let q = orthogonal(30);
        let var: Vec<f64> = (0..30).map(|k| 1.0 / (1.0 + k as f64).powi(2)).collect();
        let mut rng = TestRng::new(5);
        let s = gaussian_samples(&mut rng, &q, &var, &[0.0; 30], 20);
        for method in [PcaMethod::Primal, PcaMethod::Dual] {
            let a = Pca::fit_with(&s, 1e-4, method).unwrap();
            let b = Pca::fit_with(&s, 1e-4, method).unwrap();
            let bits = |p: &Pca| -> Vec<u64> {
                p.eigenvalues
                    .iter()
                    .chain(p.eigenvectors.iter())
                    .chain(&p.mean)
                    .map(|x| x.to_bits())
                    .collect()
            };
            assert_eq!(bits(&a), bits(&b));
        }
    }

    #[test]
    fn zero_variance_is_a_clear_error() {
        let s = vec![vec![0.1, 0.2, 0.3]; 7];
        assert!(matches!(
            Pca::fit(&s, 1e-4),
            Err(AnalysisError::ZeroVariance { .. })
        ));
        // Equal to rounding only: still no variance.
        let mut s2 = s.clone();
        s2[3][1] = f64::from_bits(0.2_f64.to_bits() + 1);
        assert!(matches!(
            Pca::fit(&s2, 1e-4),
            Err(AnalysisError::ZeroVariance { .. })
        ));
    }

    #[test]
    fn bad_input_is_an_error() {
        let ok = vec![vec![1.0, 2.0], vec![2.0, 1.0], vec![0.0, 0.5]];
        assert_eq!(
            Pca::fit(&ok[..1], 1e-4),
            Err(AnalysisError::TooFewSamples { n: 1 })
        );
        let mut bad = ok.clone();
        bad[2].push(3.0);
        assert_eq!(
            Pca::fit(&bad, 1e-4),
            Err(AnalysisError::LengthMismatch {
                expected: 2,
                got: 3
            })
        );
        let mut nan = ok.clone();
        nan[1][0] = f64::NAN;
        assert_eq!(
            Pca::fit(&nan, 1e-4),
            Err(AnalysisError::NonFinite {
                what: "samples[1][0]".into()
            })
        );
        for eps in [-1e-4, 1.0, f64::NAN] {
            assert!(matches!(
                Pca::fit(&ok, eps),
                Err(AnalysisError::InvalidParameter(_))
            ));
        }
        assert!(matches!(
            Pca::fit(&[vec![], vec![]], 1e-4),
            Err(AnalysisError::InvalidParameter(_))
        ));
        let pca = Pca::fit(&ok, 1e-4).unwrap();
        assert_eq!(
            pca.scores(&[1.0]),
            Err(AnalysisError::LengthMismatch {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(
            pca.scores(&[1.0, f64::INFINITY]),
            Err(AnalysisError::NonFinite {
                what: "w[1]".into()
            })
        );
    }
}
