//! Gaussian kernel density estimate of one PCA score, evaluated in log space
//! (docs/method.md §3 step 5).
//!
//! Why log space: L(δ) (seed eq. 16) sums log10 p_Yk(y_k^exp), and in the trailing components y_k^exp
//! routinely lies 10 or more bandwidths from every simulated score. The naive
//! p = (1/(n h √2π))·Σ exp(−(y − c_i)²/(2h²)) then underflows to 0 and log p to −∞, which would make L
//! −∞ for every δ and the argmax meaningless. Here
//!
//! ln p(y) = −ln(n h √(2π)) + logsumexp_i(−(y − c_i)²/(2h²)),
//!
//! with the largest exponent factored out, is finite for any finite y (to ~10¹⁵⁰ h).
//!
//! Bandwidth rules ([`Bandwidth`], a job parameter recorded with the result). Both use σ̂, the sample
//! standard deviation with 1/(n − 1) — the same normalization as the PCA covariance, so for PCA scores
//! σ̂ = 1 up to rounding; it is computed, never assumed — and s = (4/(3n))^{1/5} (Silverman's factor for
//! dimension ν = 1: (4/(n(2 + ν)))^{1/(ν+4)}).
//!
//! - `Silverman`: kernel centres c_i = y_i, kernel std h = σ̂·s.
//! - `SoizeCorrected` (Soize & Ghanem 2016, "Data-driven probability concentration and sampling on
//!   manifold", eq. for the modified Silverman bandwidth): ŝ = s/√(s² + (n − 1)/n), kernel std h = ŝ·σ̂,
//!   and the data shrunk by ŝ/s towards their mean: c_i = μ̂ + (ŝ/s)(y_i − μ̂). Soize writes this for
//!   normalized data (μ̂ = 0, σ̂ = 1), where it is exactly docs/method.md's ĥ = h/√(h² + (n − 1)/n) with
//!   centres (ĥ/h)·y_i; the form above is the same estimator made location–scale equivariant. Its point:
//!   the mixture's variance is (ŝ/s)²·σ̂²(n − 1)/n + ŝ²σ̂² = σ̂² exactly, whereas Silverman's KDE inflates
//!   the variance to σ̂²(n − 1)/n + h² (tested below).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::error::AnalysisError;
use crate::math;

/// Bandwidth rule of the kernel density estimate (docs/method.md §3.5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Bandwidth {
    /// h = σ̂·(4/(3n))^{1/5}, centres at the samples.
    Silverman,
    /// Soize's corrected rule: h = ŝσ̂ with ŝ = s/√(s² + (n − 1)/n), centres shrunk by ŝ/s.
    SoizeCorrected,
}

/// Silverman's factor s = (4/(3n))^{1/5} for one dimension.
pub fn silverman_factor(n: usize) -> f64 {
    math::powf(4.0 / (3.0 * n as f64), 0.2)
}

/// A one-dimensional Gaussian KDE, prepared once and evaluated many times.
#[derive(Clone, Debug, PartialEq)]
pub struct Kde {
    centers: Vec<f64>,
    /// The centres in increasing order, for the largest exponent of an evaluation
    /// ([`Kde::log_density`]).
    sorted: Vec<f64>,
    bandwidth: f64,
    inv_bandwidth: f64,
    /// −ln(n h √(2π))
    log_norm: f64,
    sample_mean: f64,
    sample_std: f64,
}

impl Kde {
    /// Prepare the KDE of `samples` with bandwidth `rule`.
    ///
    /// Errors: `TooFewSamples` (n < 2: no sample standard deviation), `NonFinite{what: "samples[i]"}`,
    /// `ZeroVariance` (all samples equal, or equal to rounding).
    pub fn new(samples: &[f64], rule: Bandwidth) -> Result<Kde, AnalysisError> {
        let n = samples.len();
        if n < 2 {
            return Err(AnalysisError::TooFewSamples { n });
        }
        if let Some(i) = samples.iter().position(|x| !x.is_finite()) {
            return Err(AnalysisError::NonFinite {
                what: format!("samples[{i}]"),
            });
        }
        if samples.iter().all(|&x| x == samples[0]) {
            return Err(AnalysisError::ZeroVariance {
                what: format!("all {n} KDE samples are equal"),
            });
        }
        let nf = n as f64;
        let mean = samples.iter().sum::<f64>() / nf;
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (nf - 1.0);
        let std = var.sqrt();
        let scale = samples.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        // Finite samples ⇒ finite std: a plain comparison suffices.
        if std <= 64.0 * f64::EPSILON * scale {
            return Err(AnalysisError::ZeroVariance {
                what: format!("KDE sample std {std:e} is at rounding level"),
            });
        }
        let s = silverman_factor(n);
        let (centers, bandwidth) = match rule {
            Bandwidth::Silverman => (samples.to_vec(), s * std),
            Bandwidth::SoizeCorrected => {
                let s_hat = s / (s * s + (nf - 1.0) / nf).sqrt();
                let shrink = s_hat / s;
                (
                    samples
                        .iter()
                        .map(|&y| mean + shrink * (y - mean))
                        .collect(),
                    s_hat * std,
                )
            }
        };
        let mut sorted = centers.clone();
        sorted.sort_by(f64::total_cmp);
        Ok(Kde {
            log_norm: -math::ln(nf * bandwidth * (2.0 * PI).sqrt()),
            inv_bandwidth: 1.0 / bandwidth,
            sorted,
            centers,
            bandwidth,
            sample_mean: mean,
            sample_std: std,
        })
    }

    /// The kernel standard deviation h actually used.
    pub fn bandwidth(&self) -> f64 {
        self.bandwidth
    }

    /// The kernel centres (the samples, or the shrunk samples for `SoizeCorrected`).
    pub fn centers(&self) -> &[f64] {
        &self.centers
    }

    /// μ̂, the sample mean.
    pub fn sample_mean(&self) -> f64 {
        self.sample_mean
    }

    /// σ̂, the sample standard deviation (1/(n − 1)).
    pub fn sample_std(&self) -> f64 {
        self.sample_std
    }

    /// Natural log of the density at `y`, by logsumexp. −∞ for infinite `y`, NaN for NaN `y`.
    pub fn log_density(&self, y: f64) -> f64 {
        if y.is_nan() {
            return f64::NAN;
        }
        if y.is_infinite() {
            return f64::NEG_INFINITY;
        }
        let exponent = |c: f64| {
            let z = (y - c) * self.inv_bandwidth;
            -0.5 * z * z
        };
        // The largest exponent is at one of the two centres around y: fl(y − c) is monotone
        // in c, and so is |z| on each side of y, so bisection finds exactly the value a pass
        // over every centre would (tested), and the one pass left is the sum's.
        let i = self.sorted.partition_point(|&c| c < y);
        let top = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| self.sorted.get(j))
            .map(|&c| exponent(c))
            .fold(f64::NEG_INFINITY, f64::max);
        if top == f64::NEG_INFINITY {
            // |y − c| so large that z² overflowed for every centre: the density is 0.
            return f64::NEG_INFINITY;
        }
        let sum = math::sum_exp(&self.centers, |c| exponent(c) - top);
        self.log_norm + top + math::ln(sum)
    }

    /// ln p(y) of the same KDE with the kernels at positions `excluded` (sorted, distinct,
    /// in range) left out and the rest renormalized: the density of the other samples,
    /// with the bandwidth and centres of all n (a leave-out changes h by a factor
    /// ((n − m)/n)^{-1/5} ≈ 1 + m/(5n), which this keeps out). −∞ if every kernel is excluded.
    pub fn log_density_without(&self, y: f64, excluded: &[usize]) -> f64 {
        if excluded.is_empty() {
            return self.log_density(y);
        }
        if y.is_nan() {
            return f64::NAN;
        }
        let n = self.centers.len();
        let kept = n - excluded.len();
        if kept == 0 || y.is_infinite() {
            return f64::NEG_INFINITY;
        }
        let exponent = |c: f64| {
            let z = (y - c) * self.inv_bandwidth;
            -0.5 * z * z
        };
        // The kept kernels as contiguous runs between the excluded positions, so that each
        // pass is a tight loop over a slice.
        let runs = || {
            let mut start = 0;
            excluded.iter().chain(std::iter::once(&n)).map(move |&e| {
                let run = &self.centers[start.min(e)..e];
                start = e + 1;
                run
            })
        };
        let top = runs()
            .flat_map(|r| r.iter())
            .map(|&c| exponent(c))
            .fold(f64::NEG_INFINITY, f64::max);
        if top == f64::NEG_INFINITY {
            return f64::NEG_INFINITY;
        }
        let sum: f64 = runs()
            .map(|r| math::sum_exp(r, |c| exponent(c) - top))
            .sum();
        self.log_norm + math::ln(n as f64 / kept as f64) + top + math::ln(sum)
    }

    /// The density itself (may underflow to 0 far from the data; use `log_density` for likelihoods).
    pub fn density(&self, y: f64) -> f64 {
        math::exp(self.log_density(y))
    }
}

/// ln p(y) of the Gaussian KDE of `samples` with bandwidth `rule`.
///
/// Returns NaN when the samples cannot define a KDE (fewer than 2, non-finite, zero variance);
/// [`Kde::new`] says why. For many evaluations on the same samples build a [`Kde`] once.
pub fn log_density(samples: &[f64], y: f64, rule: Bandwidth) -> f64 {
    Kde::new(samples, rule).map_or(f64::NAN, |k| k.log_density(y))
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::stats::test_rng::TestRng;

    const RULES: [Bandwidth; 2] = [Bandwidth::Silverman, Bandwidth::SoizeCorrected];

    fn normals(seed: u64, n: usize) -> Vec<f64> {
        let mut rng = TestRng::new(seed);
        (0..n).map(|_| 0.3 + 1.7 * rng.normal()).collect()
    }

    /// The bisection for the largest exponent gives the very bits of a pass over every
    /// centre: ln p(y) equals, bit for bit, the two-pass logsumexp written out here, at
    /// centres, between them, far outside, and at ties.
    #[test]
    fn the_bisected_maximum_is_the_full_passes() {
        let reference = |k: &Kde, y: f64| {
            let e = |c: f64| {
                let z = (y - c) * k.inv_bandwidth;
                -0.5 * z * z
            };
            let top = k
                .centers
                .iter()
                .map(|&c| e(c))
                .fold(f64::NEG_INFINITY, f64::max);
            if top == f64::NEG_INFINITY {
                return f64::NEG_INFINITY;
            }
            let sum: f64 = k.centers.iter().map(|&c| math::exp(e(c) - top)).sum();
            k.log_norm + top + math::ln(sum)
        };
        let mut x = normals(5, 300);
        x.extend([0.25, 0.25, -0.25, 1e-3, 4.0]);
        for rule in RULES {
            let k = Kde::new(&x, rule).unwrap();
            let mut rng = TestRng::new(9);
            let mut ys: Vec<f64> = (0..2000).map(|_| 8.0 * rng.normal()).collect();
            ys.extend(k.centers().iter().copied());
            ys.extend(k.centers().iter().map(|c| c + 1e-15));
            ys.extend([0.0, 1e6, -1e6, 1e154, -1e300, f64::MAX, -f64::MAX]);
            for y in ys {
                let (a, b) = (k.log_density(y), reference(&k, y));
                assert_eq!(a.to_bits(), b.to_bits(), "y = {y}: {a} vs {b}");
            }
        }
    }

    /// Leaving kernels out equals the KDE of the other centres with the same bandwidth.
    #[test]
    fn leaving_kernels_out_is_the_density_of_the_others() {
        let x = normals(11, 40);
        for rule in RULES {
            let k = Kde::new(&x, rule).unwrap();
            let excluded = [0usize, 7, 39];
            for y in [-3.0, 0.1, 2.5, 40.0] {
                let h = k.bandwidth();
                let kept: Vec<f64> = k
                    .centers()
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| !excluded.contains(i))
                    .map(|(_, &c)| c)
                    .collect();
                let direct = (kept
                    .iter()
                    .map(|c| (-(y - c).powi(2) / (2.0 * h * h)).exp())
                    .sum::<f64>()
                    / (kept.len() as f64 * h * (2.0 * PI).sqrt()))
                .ln();
                let got = k.log_density_without(y, &excluded);
                if direct.is_finite() {
                    assert!(
                        (got - direct).abs() < 1e-12 * direct.abs().max(1.0),
                        "{y}: {got} {direct}"
                    );
                } else {
                    assert!(got.is_finite() && got < -100.0, "{y}: {got}");
                }
            }
            assert_eq!(k.log_density_without(0.3, &[]), k.log_density(0.3));
        }
    }

    fn naive_log_density(k: &Kde, y: f64) -> f64 {
        let h = k.bandwidth();
        let n = k.centers().len() as f64;
        let p: f64 = k
            .centers()
            .iter()
            .map(|c| (-(y - c).powi(2) / (2.0 * h * h)).exp())
            .sum::<f64>()
            / (n * h * (2.0 * PI).sqrt());
        p.ln()
    }

    #[test]
    fn bandwidths_follow_their_formulas() {
        // {−1, 1}: μ̂ = 0, σ̂ = √2, n = 2, s = (2/3)^{1/5}.
        let x = [-1.0, 1.0];
        let s = (2.0_f64 / 3.0).powf(0.2);
        let k = Kde::new(&x, Bandwidth::Silverman).unwrap();
        assert!((k.sample_std() - 2.0_f64.sqrt()).abs() < 1e-15);
        assert!((k.bandwidth() - 2.0_f64.sqrt() * s).abs() < 1e-15);
        assert_eq!(k.centers(), &x);
        let k = Kde::new(&x, Bandwidth::SoizeCorrected).unwrap();
        let s_hat = s / (s * s + 0.5).sqrt();
        assert!((k.bandwidth() - 2.0_f64.sqrt() * s_hat).abs() < 1e-15);
        assert!((k.centers()[1] - s_hat / s).abs() < 1e-15);
        assert!((k.centers()[0] + s_hat / s).abs() < 1e-15);
    }

    #[test]
    fn soize_rule_preserves_mean_and_variance_silverman_inflates_it() {
        let x = normals(1, 200);
        for rule in RULES {
            let k = Kde::new(&x, rule).unwrap();
            let n = x.len() as f64;
            let c = k.centers();
            let m = c.iter().sum::<f64>() / n;
            // Mixture variance: variance of the centres (1/n) + h².
            let var = c.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n + k.bandwidth().powi(2);
            let target = k.sample_std().powi(2);
            assert!((m - k.sample_mean()).abs() < 1e-13);
            match rule {
                Bandwidth::SoizeCorrected => assert!((var - target).abs() < 1e-12 * target),
                Bandwidth::Silverman => assert!(var > target * 1.05, "{var} vs {target}"),
            }
        }
    }

    #[test]
    fn density_integrates_to_one() {
        let x = normals(2, 200);
        for rule in RULES {
            let k = Kde::new(&x, rule).unwrap();
            let h = k.bandwidth();
            let lo = x.iter().cloned().fold(f64::INFINITY, f64::min) - 20.0 * h;
            let hi = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + 20.0 * h;
            let m = ((hi - lo) / (h / 50.0)).ceil() as usize;
            let dy = (hi - lo) / m as f64;
            let mut integral = 0.5 * (k.density(lo) + k.density(hi));
            for i in 1..m {
                integral += k.density(lo + i as f64 * dy);
            }
            integral *= dy;
            assert!((integral - 1.0).abs() < 1e-6, "{rule:?}: {integral}");
        }
    }

    #[test]
    fn far_point_is_finite_and_matches_the_nearest_kernel_closed_form() {
        // {−1, 1}, y = 1 + 50h: the far kernel is exp(−(100/h + 2/h²)) ≈ 1e-34 times the near one, below
        // f64 resolution, so ln p = −ln(2h√(2π)) − 50²/2 exactly (to rounding).
        let x = [-1.0, 1.0];
        for rule in RULES {
            let k = Kde::new(&x, rule).unwrap();
            let h = k.bandwidth();
            let c = k.centers()[1];
            for y in [c + 50.0 * h, -c - 50.0 * h] {
                let got = k.log_density(y);
                let exact = -(2.0 * h * (2.0 * PI).sqrt()).ln() - 1250.0;
                assert!(got.is_finite());
                assert!(
                    (got - exact).abs() < 1e-12 * exact.abs(),
                    "{got} vs {exact}"
                );
                // The naive sum underflows: exactly the failure the log-space form avoids.
                assert_eq!(naive_log_density(&k, y), f64::NEG_INFINITY);
            }
        }
    }

    #[test]
    fn equals_the_naive_sum_where_it_does_not_underflow() {
        let x = normals(3, 150);
        for rule in RULES {
            let k = Kde::new(&x, rule).unwrap();
            for i in 0..=200 {
                let y = -8.0 + 0.08 * i as f64;
                let (a, b) = (k.log_density(y), naive_log_density(&k, y));
                assert!(b.is_finite());
                assert!(
                    (a - b).abs() < 1e-12 * b.abs().max(1.0),
                    "y = {y}: {a} vs {b}"
                );
            }
            assert_eq!(log_density(&x, 0.7, rule), k.log_density(0.7));
        }
    }

    #[test]
    fn non_finite_y_and_bad_samples() {
        let x = normals(4, 10);
        let k = Kde::new(&x, Bandwidth::Silverman).unwrap();
        assert!(k.log_density(f64::NAN).is_nan());
        assert_eq!(k.log_density(f64::INFINITY), f64::NEG_INFINITY);
        assert_eq!(k.log_density(1e200), f64::NEG_INFINITY);
        assert_eq!(
            Kde::new(&[1.0], Bandwidth::Silverman),
            Err(AnalysisError::TooFewSamples { n: 1 })
        );
        assert!(matches!(
            Kde::new(&[2.0; 5], Bandwidth::Silverman),
            Err(AnalysisError::ZeroVariance { .. })
        ));
        assert_eq!(
            Kde::new(&[1.0, 2.0, f64::NAN], Bandwidth::SoizeCorrected),
            Err(AnalysisError::NonFinite {
                what: "samples[2]".into()
            })
        );
        assert!(log_density(&[], 0.0, Bandwidth::Silverman).is_nan());
        assert!(log_density(&[2.0; 5], 0.0, Bandwidth::SoizeCorrected).is_nan());
    }

    #[test]
    fn bandwidth_rule_serializes_in_snake_case() {
        assert_eq!(
            serde_json::to_string(&Bandwidth::SoizeCorrected).unwrap(),
            "\"soize_corrected\""
        );
        assert_eq!(
            serde_json::to_string(&Bandwidth::Silverman).unwrap(),
            "\"silverman\""
        );
        let b: Bandwidth = serde_json::from_str("\"soize_corrected\"").unwrap();
        assert_eq!(b, Bandwidth::SoizeCorrected);
    }
}
