//! The reduced log-likelihood L(δ) and the trial-method optimum δ_opt
//! (docs/method.md §3 steps 4–7, seed eqs. 13–17).
//!
//! For one candidate δ, [`analyze_delta`] takes the n_s simulated spectra (realizations 0 … n_s − 1, as
//! fixed by the convergence rule of §2) and the one experimental spectrum, and computes
//!
//! L(δ) = Σ_{k<N_red} log10 p̂_Yk(y_k^exp),
//!
//! where Y_k are the standardized PCA coordinates of the simulated spectra ([`super::pca`]), p̂_Yk their
//! Gaussian KDE ([`super::kde`]) and y_k^exp the coordinates of the experiment in the same basis. Every
//! per-k term is kept: the trailing components (tiny λ_k) often decide the maximum, and a user must be able
//! to see that (§3.6).
//!
//! What this likelihood is, exactly — and what it is not. The seed evaluates densities of the
//! *standardized* scores y = ⟨w − M, X⟩/√λ without the Jacobian Π_k λ_k^{-1/2} that would turn them into a
//! density of W in the PCA coordinates. This module implements the seed's L as written and does not
//! "fix" it (alternatives are options for later, docs/method.md §3, never silent substitutions).
//! Consequence, tested below: if δ only scales the fluctuations around a δ-independent mean
//! (W = m + δ·ξ), the scores of the experiment are (δ_exp/δ)·ξ_exp, which every unimodal p̂ prefers
//! small, so L(δ) increases with δ and the argmax runs to the upper edge of the grid — such a δ is not
//! identifiable by this L. δ is identified through what the standardization does not remove: the
//! dependence of the mean (and of the shape and basis) on δ, measured in units of the spread. With a mean
//! that moves with δ, the argmax lands near δ_exp, with a bias towards larger δ of relative size about
//! N_red/‖a‖² (a = mean shift per unit δ in standardized units), also tested below. That is why
//! [`Optimum::on_grid_edge`] exists.

use serde::{Deserialize, Serialize};

use super::channels::Channel;
/// What [`analyze_delta`] yields and [`optimum`] reads; built by the density of a δ.
pub use super::density::DeltaAnalysis;
use super::density::{DeltaDensity, Likelihood, check_spectra};
use super::error::AnalysisError;
use super::kde::Bandwidth;
use super::summary::SummarySettings;

/// L(δ) of the experimental spectrum given the simulated spectra at δ (seed eqs. 13–16).
///
/// `spectra` are realizations 0 … n_s − 1 in index order (their order fixes the bits of the result);
/// `pca_eps` is ε of eq. 14; `bandwidth` the KDE rule. Deterministic: same input, same bytes.
///
/// Errors: `NonFinite` (`delta`, `spectra[i][k]`, `experiment[k]`), `TooFewSamples`, `LengthMismatch`,
/// and the PCA's errors (`ZeroVariance`, `InvalidParameter` for ε, `EigenFailed`).
pub fn analyze_delta(
    delta: f64,
    spectra: &[Vec<f64>],
    experiment: &[f64],
    pca_eps: f64,
    bandwidth: Bandwidth,
) -> Result<DeltaAnalysis, AnalysisError> {
    if !delta.is_finite() {
        return Err(AnalysisError::NonFinite {
            what: "delta".into(),
        });
    }
    let n_w = check_spectra(spectra, "spectra")?;
    if experiment.len() != n_w {
        return Err(AnalysisError::LengthMismatch {
            expected: n_w,
            got: experiment.len(),
        });
    }
    DeltaDensity::seed(delta, spectra, pca_eps, bandwidth)?.analysis(&[experiment.to_vec()])
}

/// δ_opt of the trial method (seed eq. 17).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Optimum {
    /// The δ of the largest L(δ).
    pub delta_opt: f64,
    /// Its index in the grid.
    pub index: usize,
    /// The maximum sits on the first or last grid point (of a grid with > 1 point): the true maximum may
    /// lie outside the grid, or L may be monotone (see the module doc).
    pub on_grid_edge: bool,
}

/// Argmax of L over the δ grid; ties go to the smallest δ.
///
/// Errors: `BadGrid` for an empty or not strictly increasing grid; `NonFinite` for a non-finite δ
/// (`analyses[i].delta`) or a NaN L (`analyses[i].log_likelihood`). L = −∞ is a valid (zero) likelihood.
pub fn optimum(analyses: &[DeltaAnalysis]) -> Result<Optimum, AnalysisError> {
    if analyses.is_empty() {
        return Err(AnalysisError::BadGrid("empty delta grid".into()));
    }
    for (i, a) in analyses.iter().enumerate() {
        if !a.delta.is_finite() {
            return Err(AnalysisError::NonFinite {
                what: format!("analyses[{i}].delta"),
            });
        }
        if a.log_likelihood.is_nan() {
            return Err(AnalysisError::NonFinite {
                what: format!("analyses[{i}].log_likelihood"),
            });
        }
        if i > 0 && a.delta <= analyses[i - 1].delta {
            return Err(AnalysisError::BadGrid(format!(
                "delta grid not strictly increasing at index {i}: {} after {}",
                a.delta,
                analyses[i - 1].delta
            )));
        }
    }
    let mut index = 0;
    for (i, a) in analyses.iter().enumerate().skip(1) {
        // Strict: an equal L keeps the earlier, smaller δ.
        if a.log_likelihood > analyses[index].log_likelihood {
            index = i;
        }
    }
    let n = analyses.len();
    Ok(Optimum {
        delta_opt: analyses[index].delta,
        index,
        on_grid_edge: n > 1 && (index == 0 || index == n - 1),
    })
}

/// Argmax with ties to the smaller δ (as [`optimum`]).
pub fn argmax(l: &[f64]) -> usize {
    let mut best = 0;
    for (k, &v) in l.iter().enumerate().skip(1) {
        if v > l[best] {
            best = k;
        }
    }
    best
}

/// The settings of a likelihood over the grid: which one, and its parameters.
#[derive(Clone, Debug)]
pub struct LikelihoodSettings {
    /// Which likelihood (`analysis.likelihood`, docs/method.md §6.4).
    pub likelihood: Likelihood,
    /// ε of the choice of N_red (`analysis.pca_eps`, method.md §3.3).
    pub eps: f64,
    /// A fixed N instead of ε's (`analysis.n_red`; the common basis only).
    pub n_red: Option<usize>,
    /// The KDE's bandwidth rule (`analysis.bandwidth`, method.md §3.5).
    pub bandwidth: Bandwidth,
    /// The learned summary's P and ridge (`analysis.summary`).
    pub summary: SummarySettings,
    /// The channels whose features follow each record's spectrum (the learned summary
    /// only; empty: ω_bit alone).
    pub channels: Vec<Channel>,
}

/// The continuous δ̂ of a curve L over the grid: the vertex of the parabola through the
/// grid argmax and its two neighbours (Lagrange form, so an uneven grid is fine),
/// which lies between those neighbours. At the grid's edge (or where a value is not
/// finite) δ̂ is the grid argmax itself. Common random
/// numbers make L(δ) vary smoothly between neighbouring δ (every δ sees the same
/// germs), which is what a vertex needs.
pub fn refine(deltas: &[f64], l: &[f64]) -> f64 {
    let k = argmax(l);
    if k == 0 || k + 1 >= l.len() {
        return deltas[k];
    }
    let (x0, x1, x2) = (deltas[k - 1], deltas[k], deltas[k + 1]);
    let (y0, y1, y2) = (l[k - 1], l[k], l[k + 1]);
    if !(y0.is_finite() && y1.is_finite() && y2.is_finite()) {
        return x1;
    }
    // The parabola through the three points: y = a x² + b x + c.
    let d0 = y0 / ((x0 - x1) * (x0 - x2));
    let d1 = y1 / ((x1 - x0) * (x1 - x2));
    let d2 = y2 / ((x2 - x0) * (x2 - x1));
    let a = d0 + d1 + d2;
    let b = -(d0 * (x1 + x2) + d1 * (x0 + x2) + d2 * (x0 + x1));
    if a >= 0.0 {
        // Not concave: y1 ties a neighbour.
        return x1;
    }
    (-b / (2.0 * a)).clamp(x0, x2)
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::stats::kde;
    use crate::stats::pca::Pca;
    use crate::stats::test_rng::TestRng;

    const GRID: [f64; 10] = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.10];
    const DELTA_EXP: f64 = 0.06;
    const N_S: usize = 200;
    const N_W: usize = 50;
    const RANK: usize = 8;
    const EPS: f64 = 1e-4;

    /// A synthetic spectrum family W(δ) = m + δ·(s·v + Σ_j z_j c_j b_j), z_j ~ N(0, 1) i.i.d., with
    /// b_j orthonormal sine patterns, c_j = 0.7^j and v = Σ_j c_j b_j: the fluctuation of coordinate j has
    /// standard deviation δ·c_j and the mean of coordinate j moves by s·δ·c_j, i.e. the mean moves by s
    /// of the fluctuation's standard deviations in every component (a_k = ±s in the module doc's terms).
    /// s = 0 is a pure scale family. Exactly rank 8 in n_ω = 50.
    struct Family {
        m: Vec<f64>,
        patterns: Vec<Vec<f64>>,
        shift: Vec<f64>,
    }

    impl Family {
        fn new(s: f64) -> Self {
            let n = N_W as f64;
            let m = (0..N_W)
                .map(|k| 10.0 + 5.0 * (-((k as f64 - 20.0) / 6.0).powi(2)).exp())
                .collect();
            let patterns: Vec<Vec<f64>> = (0..RANK)
                .map(|j| {
                    let c = 0.7_f64.powi(j as i32);
                    (0..N_W)
                        .map(|k| {
                            let arg = std::f64::consts::PI * (j + 1) as f64 * (k as f64 + 0.5) / n;
                            c * (2.0 / n).sqrt() * arg.sin()
                        })
                        .collect()
                })
                .collect();
            let shift = (0..N_W)
                .map(|k| s * patterns.iter().map(|p| p[k]).sum::<f64>())
                .collect();
            Family { m, patterns, shift }
        }

        fn draw(&self, delta: f64, rng: &mut TestRng) -> Vec<f64> {
            let z: Vec<f64> = (0..RANK).map(|_| rng.normal()).collect();
            (0..N_W)
                .map(|k| {
                    let fluct: f64 = z.iter().zip(&self.patterns).map(|(z, p)| z * p[k]).sum();
                    self.m[k] + delta * (self.shift[k] + fluct)
                })
                .collect()
        }

        /// Realization i has its own stream, the same at every δ (common random numbers, §1).
        fn spectra(&self, delta: f64) -> Vec<Vec<f64>> {
            (0..N_S)
                .map(|i| self.draw(delta, &mut TestRng::new(0xA5A5_0000 + i as u64)))
                .collect()
        }

        /// The experiment's stream is outside the simulations' seed domain.
        fn experiment(&self, seed: u64) -> Vec<f64> {
            self.draw(DELTA_EXP, &mut TestRng::new(0xE000_0000_0000_0000 ^ seed))
        }

        fn curve(&self, exp: &[f64], bw: Bandwidth) -> Vec<DeltaAnalysis> {
            GRID.iter()
                .map(|&d| analyze_delta(d, &self.spectra(d), exp, EPS, bw).unwrap())
                .collect()
        }
    }

    fn analysis(delta: f64, l: f64) -> DeltaAnalysis {
        DeltaAnalysis {
            delta,
            n_s: 2,
            n_red: 0,
            residual: 0.0,
            eigenvalues: vec![],
            y_exp: vec![],
            log10_terms: vec![],
            log_likelihood: l,
            experiments_log_likelihood: vec![l],
        }
    }

    #[test]
    fn terms_are_the_kde_of_the_pca_scores() {
        let fam = Family::new(5.0);
        let spectra = fam.spectra(0.04);
        let exp = fam.experiment(1);
        let a = analyze_delta(0.04, &spectra, &exp, EPS, Bandwidth::Silverman).unwrap();
        let pca = Pca::fit(&spectra, EPS).unwrap();
        assert_eq!(a.n_s, N_S);
        assert_eq!(a.n_red, pca.n_red);
        assert_eq!(a.eigenvalues.len(), RANK); // exactly rank 8 data
        assert_eq!(a.y_exp, pca.scores(&exp).unwrap());
        assert_eq!(a.log10_terms.len(), a.n_red);
        let scores: Vec<Vec<f64>> = spectra.iter().map(|w| pca.scores(w).unwrap()).collect();
        for k in 0..a.n_red {
            let yk: Vec<f64> = scores.iter().map(|y| y[k]).collect();
            let want = kde::log_density(&yk, a.y_exp[k], Bandwidth::Silverman) / 10f64.ln();
            assert!((a.log10_terms[k] - want).abs() < 1e-12, "k = {k}");
        }
        assert_eq!(a.log_likelihood, a.log10_terms.iter().sum::<f64>());
    }

    #[test]
    fn mean_that_moves_with_delta_is_identified_near_delta_exp() {
        // s = 5: the mean moves 5·δ standard deviations per component; expected bias ≈ N_red/‖a‖² =
        // 8/200 = 4 % upwards, below half a grid step at δ_exp = 0.06.
        let fam = Family::new(5.0);
        for bw in [Bandwidth::Silverman, Bandwidth::SoizeCorrected] {
            for seed in 1..=5 {
                let curve = fam.curve(&fam.experiment(seed), bw);
                let opt = optimum(&curve).unwrap();
                assert!(
                    (opt.delta_opt - DELTA_EXP).abs() <= 0.01 + 1e-12,
                    "{bw:?} seed {seed}: δ_opt = {}",
                    opt.delta_opt
                );
                assert!(!opt.on_grid_edge);
            }
        }
    }

    #[test]
    fn pure_scale_family_is_not_identifiable_by_the_seed_likelihood() {
        // With a δ-independent mean and common random numbers, the simulated scores are the same at every
        // δ and the experiment's scores scale exactly as δ_exp/δ: L only sees |y_exp| shrink as δ grows.
        let fam = Family::new(0.0);
        let exp = fam.experiment(3);
        let curve = fam.curve(&exp, Bandwidth::Silverman);
        // Exactly: y_k^exp(δ) = (δ_exp/δ)·ξ_k − ζ_k (ζ_k from the sample mean of the fluctuations), so
        // δ·y_k^exp(δ) is affine in δ: its second differences on the uniform grid vanish.
        for w in curve.windows(3) {
            assert_eq!(w[0].n_red, w[1].n_red);
            for k in 0..w[0].n_red {
                let g = |a: &DeltaAnalysis| a.delta * a.y_exp[k];
                let d2 = g(&w[0]) - 2.0 * g(&w[1]) + g(&w[2]);
                assert!(d2.abs() < 1e-9 * g(&w[1]).abs().max(1e-3), "k = {k}: {d2}");
            }
        }
        // Here L(δ) is even strictly increasing over the whole grid.
        let l = ll(&curve);
        assert!(l.windows(2).all(|p| p[1] > p[0]), "L(δ) = {l:?}");
        let opt = optimum(&curve).unwrap();
        assert_eq!(opt.index, GRID.len() - 1);
        assert!(opt.on_grid_edge);

        // What the missing Jacobian would do (computed here for the record, not part of the method):
        // L_J = L − ½·Σ_k log10 λ_k is the density of W in PCA coordinates and does peak near δ_exp.
        let lj: Vec<DeltaAnalysis> = curve
            .iter()
            .map(|a| {
                let jac: f64 = a.eigenvalues[..a.n_red].iter().map(|l| l.log10()).sum();
                analysis(a.delta, a.log_likelihood - 0.5 * jac)
            })
            .collect();
        let opt_j = optimum(&lj).unwrap();
        assert!(
            (opt_j.delta_opt - DELTA_EXP).abs() <= 0.02 + 1e-12,
            "Jacobian-corrected δ_opt = {}",
            opt_j.delta_opt
        );
    }

    fn ll(curve: &[DeltaAnalysis]) -> Vec<f64> {
        curve.iter().map(|a| a.log_likelihood).collect()
    }

    #[test]
    fn analyze_delta_is_bit_for_bit_deterministic() {
        let fam = Family::new(5.0);
        let spectra = fam.spectra(0.05);
        let exp = fam.experiment(9);
        for bw in [Bandwidth::Silverman, Bandwidth::SoizeCorrected] {
            let a = analyze_delta(0.05, &spectra, &exp, EPS, bw).unwrap();
            let b = analyze_delta(0.05, &spectra, &exp, EPS, bw).unwrap();
            let bits = |d: &DeltaAnalysis| -> Vec<u64> {
                d.eigenvalues
                    .iter()
                    .chain(&d.y_exp)
                    .chain(&d.log10_terms)
                    .chain([&d.log_likelihood, &d.residual])
                    .map(|x| x.to_bits())
                    .collect()
            };
            assert_eq!(bits(&a), bits(&b));
            let json = serde_json::to_string(&a).unwrap();
            assert_eq!(json, serde_json::to_string(&b).unwrap());
        }
    }

    #[test]
    fn rejects_bad_input_with_the_right_error() {
        let fam = Family::new(5.0);
        let spectra = fam.spectra(0.05);
        let exp = fam.experiment(1);
        let run = |d: f64, s: &[Vec<f64>], e: &[f64]| {
            analyze_delta(d, s, e, EPS, Bandwidth::Silverman).unwrap_err()
        };
        let mut short = spectra.clone();
        short[3].pop();
        assert_eq!(
            run(0.05, &short, &exp),
            AnalysisError::LengthMismatch {
                expected: N_W,
                got: N_W - 1
            }
        );
        assert_eq!(
            run(0.05, &spectra, &exp[..N_W - 2]),
            AnalysisError::LengthMismatch {
                expected: N_W,
                got: N_W - 2
            }
        );
        let mut nan = spectra.clone();
        nan[4][7] = f64::NAN;
        assert_eq!(
            run(0.05, &nan, &exp),
            AnalysisError::NonFinite {
                what: "spectra[4][7]".into()
            }
        );
        let mut exp_inf = exp.clone();
        exp_inf[2] = f64::NEG_INFINITY;
        assert_eq!(
            run(0.05, &spectra, &exp_inf),
            AnalysisError::NonFinite {
                what: "experiment[2]".into()
            }
        );
        assert_eq!(
            run(f64::NAN, &spectra, &exp),
            AnalysisError::NonFinite {
                what: "delta".into()
            }
        );
        assert_eq!(
            run(0.05, &spectra[..1], &exp),
            AnalysisError::TooFewSamples { n: 1 }
        );
        // δ = 0 simulated as if random: every spectrum is the same.
        assert!(matches!(
            run(0.0, &fam.spectra(0.0), &exp),
            AnalysisError::ZeroVariance { .. }
        ));
        assert!(matches!(
            analyze_delta(0.05, &spectra, &exp, 2.0, Bandwidth::Silverman),
            Err(AnalysisError::InvalidParameter(_))
        ));
    }

    #[test]
    fn optimum_argmax_ties_and_edges() {
        let c = |ls: &[f64]| -> Vec<DeltaAnalysis> {
            ls.iter()
                .enumerate()
                .map(|(i, &l)| analysis(0.01 * (i + 1) as f64, l))
                .collect()
        };
        let o = optimum(&c(&[-5.0, -2.0, -1.0, -3.0])).unwrap();
        assert_eq!((o.index, o.on_grid_edge), (2, false));
        assert!((o.delta_opt - 0.03).abs() < 1e-15);
        // Ties go to the smallest δ.
        let o = optimum(&c(&[-5.0, -1.0, -3.0, -1.0])).unwrap();
        assert_eq!(o.index, 1);
        // Edges.
        assert_eq!(
            optimum(&c(&[-1.0, -2.0, -3.0])).unwrap(),
            Optimum {
                delta_opt: 0.01,
                index: 0,
                on_grid_edge: true
            }
        );
        assert!(optimum(&c(&[-3.0, -2.0, -1.0])).unwrap().on_grid_edge);
        assert!(
            optimum(&c(&[f64::NEG_INFINITY, -2.0, -1.0]))
                .unwrap()
                .on_grid_edge
        );
        // One point: trivially the maximum, not an edge.
        assert!(!optimum(&c(&[-1.0])).unwrap().on_grid_edge);
        // All −∞: still a (first) argmax.
        assert_eq!(optimum(&c(&[f64::NEG_INFINITY; 3])).unwrap().index, 0);
    }

    #[test]
    fn optimum_rejects_bad_grids() {
        assert!(matches!(optimum(&[]), Err(AnalysisError::BadGrid(_))));
        let g = [analysis(0.02, -1.0), analysis(0.02, -2.0)];
        assert!(matches!(optimum(&g), Err(AnalysisError::BadGrid(_))));
        let g = [analysis(0.03, -1.0), analysis(0.02, -2.0)];
        assert!(matches!(optimum(&g), Err(AnalysisError::BadGrid(_))));
        let g = [analysis(0.01, -1.0), analysis(0.02, f64::NAN)];
        assert_eq!(
            optimum(&g),
            Err(AnalysisError::NonFinite {
                what: "analyses[1].log_likelihood".into()
            })
        );
        let g = [analysis(f64::NAN, -1.0)];
        assert_eq!(
            optimum(&g),
            Err(AnalysisError::NonFinite {
                what: "analyses[0].delta".into()
            })
        );
    }

    /// On a curve that is a parabola the vertex is found exactly, on an even or an uneven
    /// grid; at the grid's edge, δ̂ is the edge.
    #[test]
    fn refine_finds_the_vertex_of_a_parabola() {
        let l: Vec<f64> = GRID
            .iter()
            .map(|d| -3.0 * (d - 0.0537).powi(2) + 7.0)
            .collect();
        assert!((refine(&GRID, &l) - 0.0537).abs() < 1e-12);
        let uneven: [f64; 6] = [0.01, 0.015, 0.03, 0.06, 0.065, 0.1];
        let l: Vec<f64> = uneven.iter().map(|d| -(d - 0.04).powi(2)).collect();
        assert!((refine(&uneven, &l) - 0.04).abs() < 1e-12);
        let rising: Vec<f64> = GRID.to_vec();
        assert_eq!(refine(&GRID, &rising), 0.10);
        // A tie between two grid values: the vertex lies midway.
        let tie = [0.0, 1.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0, -6.0];
        assert_eq!(argmax(&tie), 1);
        assert!((refine(&GRID, &tie) - 0.025).abs() < 1e-12);
    }
}
