//! Soize's SG+ ensemble of random positive-definite 2×2 matrices
//! (docs/model.md §8, docs/method.md §1).
//!
//! G = LᵀL with L upper triangular, σ = δ/√3, L₁₂ = σU (U standard normal) and
//! L_jj = σ√(2V_j), V_j ~ Gamma(α_j, 1) with the **one-based** shape
//! α_j = 3/(2δ²) + (1 − j)/2. The germs (U, u₁, u₂) are drawn first, δ-free, and
//! mapped through inverse CDFs, so one realization's germs serve every δ (common
//! random numbers) and G(δ) is continuous in δ for a fixed realization.
//! [`realization_matrix`] is the one draw of G_b(δ) for realization i of a stream: the
//! jobs, `worker simulate` and the tests all call it, so a realization has the same
//! G_b wherever it runs.

use super::g_matrix::GMatrix;
use super::streams::{Domain, open_uniform, stream};
use crate::math::quantile::{gamma_quantile, normal_quantile};
use rand::Rng;

/// The admissible upper bound of δ for n = 2: √((n+1)/(n+5)) = √(3/7).
pub fn delta_max() -> f64 {
    (3.0f64 / 7.0).sqrt()
}

/// A dispersion δ known to lie in the open interval (0, √(3/7)).
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
pub struct Dispersion(f64);

/// Why a number is not an admissible dispersion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DispersionError {
    /// δ is not finite or not in (0, √(3/7)) (docs/model.md §8, eq. 6).
    #[error(
        "delta = {0} is outside the admissible interval (0, sqrt(3/7) = 0.6547) of the SG+ ensemble"
    )]
    OutOfRange(f64),
}

impl Dispersion {
    /// The dispersion δ, refused outside (0, √(3/7)).
    pub fn new(delta: f64) -> Result<Self, DispersionError> {
        if delta.is_finite() && delta > 0.0 && delta < delta_max() {
            Ok(Dispersion(delta))
        } else {
            Err(DispersionError::OutOfRange(delta))
        }
    }

    /// δ as a number.
    pub fn value(self) -> f64 {
        self.0
    }
}

/// The δ-free germs of one realization, in their fixed draw order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Germs {
    /// U ~ N(0, 1), for L₁₂.
    pub normal: f64,
    /// u₁, u₂ ~ U(0, 1), mapped to V₁, V₂ by the Gamma inverse CDF.
    pub uniforms: [f64; 2],
}

impl Germs {
    /// Draw the germs: first the normal (by inverse CDF of one uniform), then two
    /// uniforms. Always exactly three draws, whatever δ.
    pub fn draw(rng: &mut impl Rng) -> Self {
        let normal = normal_quantile(open_uniform(rng));
        let uniforms = [open_uniform(rng), open_uniform(rng)];
        Germs { normal, uniforms }
    }

    /// The SG+ matrix of dispersion δ built from these germs.
    pub fn matrix(&self, delta: Dispersion) -> GMatrix {
        let d = delta.value();
        let sigma = d / 3.0f64.sqrt();
        let diag = |j: usize, u: f64| {
            // One-based j: α_j = 3/(2δ²) + (1 − j)/2.
            let shape = 3.0 / (2.0 * d * d) + (1.0 - j as f64) / 2.0;
            // shape > 3 for δ < √(3/7), and u is in (0, 1): the quantile is finite.
            sigma * (2.0 * gamma_quantile(shape, u)).sqrt()
        };
        let l11 = diag(1, self.uniforms[0]);
        let l22 = diag(2, self.uniforms[1]);
        let l12 = sigma * self.normal;
        GMatrix {
            g11: l11 * l11,
            g12: l11 * l12,
            g22: l12 * l12 + l22 * l22,
        }
    }
}

/// G_b of realization `index`: the identity for the deterministic model (`delta` None),
/// else the SG+ matrix of dispersion δ from the germs of the stream (domain, seed, index)
/// (docs/method.md §1.1).
pub fn realization_matrix(
    delta: Option<Dispersion>,
    domain: Domain,
    seed: u64,
    index: u64,
) -> GMatrix {
    match delta {
        None => GMatrix::IDENTITY,
        Some(d) => Germs::draw(&mut stream(domain, seed, index)).matrix(d),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments(delta: f64, n: usize) -> ([f64; 3], [f64; 3], f64) {
        let d = Dispersion::new(delta).unwrap();
        let mut sum = [0.0; 3];
        let mut sum2 = [0.0; 3];
        let mut frob = 0.0;
        for i in 0..n {
            let g = Germs::draw(&mut stream(Domain::Simulation, 11, i as u64)).matrix(d);
            assert!(
                g.is_positive_definite(),
                "draw {i} not positive definite: {g:?}"
            );
            let v = [g.g11, g.g12, g.g22];
            for k in 0..3 {
                sum[k] += v[k];
                sum2[k] += v[k] * v[k];
            }
            frob += (g.g11 - 1.0).powi(2) + 2.0 * g.g12 * g.g12 + (g.g22 - 1.0).powi(2);
        }
        let nf = n as f64;
        let mean = sum.map(|s| s / nf);
        let mut std = [0.0; 3];
        for k in 0..3 {
            std[k] = ((sum2[k] / nf - mean[k] * mean[k]) * nf / (nf - 1.0)).sqrt();
        }
        (mean, std, (frob / nf / 2.0).sqrt())
    }

    /// E[G] = I, std(G₁₁) = √(2/3)δ, std(G₁₂) = δ/√3 within 3 standard errors, on
    /// 10⁵ draws, at δ = 0.06 and 0.3 (docs/model.md §8).
    #[test]
    fn moments_match_theory() {
        let n = 100_000;
        for &delta in &[0.06, 0.3] {
            let (mean, std, est) = moments(delta, n);
            let s11 = (2.0f64 / 3.0).sqrt() * delta;
            let s12 = delta / 3.0f64.sqrt();
            let se = |s: f64| 3.0 * s / (n as f64).sqrt();
            assert!(
                (mean[0] - 1.0).abs() < se(s11),
                "delta {delta}: E[G11] = {}",
                mean[0]
            );
            assert!(
                mean[1].abs() < se(s12),
                "delta {delta}: E[G12] = {}",
                mean[1]
            );
            assert!(
                (mean[2] - 1.0).abs() < se(s11),
                "delta {delta}: E[G22] = {}",
                mean[2]
            );
            // Standard error of a sample std ≈ s/√(2n) (normal approximation).
            let se_std = |s: f64| 3.0 * s / (2.0 * n as f64).sqrt();
            assert!(
                (std[0] - s11).abs() < se_std(s11),
                "delta {delta}: std G11 {} vs {s11}",
                std[0]
            );
            assert!(
                (std[1] - s12).abs() < se_std(s12),
                "delta {delta}: std G12 {} vs {s12}",
                std[1]
            );
            assert!(
                (std[2] - s11).abs() < se_std(s11),
                "delta {delta}: std G22 {} vs {s11}",
                std[2]
            );
            assert!(
                (est - delta).abs() < 0.02 * delta,
                "delta {delta}: estimated {est}"
            );
        }
    }

    /// The off-by-one shape of some public generators (0-based j in the 1-based
    /// formula) would bias E[G22] upward by ≈ δ²/3: the test above would see it at
    /// δ = 0.3 (bias 0.03 ≫ 3 s.e. ≈ 0.0023). Check here that the bias is that large,
    /// so the moment test really can tell the two formulas apart.
    #[test]
    fn off_by_one_shape_would_be_detected() {
        let d = 0.3f64;
        let sigma2 = d * d / 3.0;
        let right = sigma2 * 2.0 * (3.0 / (2.0 * d * d) - 0.5) + sigma2;
        let wrong = sigma2 * 2.0 * (3.0 / (2.0 * d * d)) + sigma2;
        assert!((right - 1.0).abs() < 1e-12);
        assert!((wrong - 1.0).abs() > 10.0 * 3.0 * 0.245 / (1e5f64).sqrt());
    }

    #[test]
    fn same_seed_and_index_give_the_same_matrix() {
        let d = Dispersion::new(0.06).unwrap();
        let a = Germs::draw(&mut stream(Domain::Simulation, 5, 42)).matrix(d);
        let b = Germs::draw(&mut stream(Domain::Simulation, 5, 42)).matrix(d);
        assert_eq!(a, b);
        let c = Germs::draw(&mut stream(Domain::Simulation, 5, 43)).matrix(d);
        assert_ne!(a, c);
    }

    /// For a fixed realization G(δ) is continuous in δ and tends to I as δ → 0.
    #[test]
    fn matrix_is_continuous_in_delta() {
        let germs = Germs::draw(&mut stream(Domain::Simulation, 5, 7));
        let mut prev = germs.matrix(Dispersion::new(0.01).unwrap());
        let mut d = 0.01;
        while d < 0.5 {
            let next_d = d + 1e-4;
            let next = germs.matrix(Dispersion::new(next_d).unwrap());
            let jump = (next.g11 - prev.g11).abs()
                + (next.g12 - prev.g12).abs()
                + (next.g22 - prev.g22).abs();
            assert!(jump < 1e-2, "jump {jump} at delta {d}");
            prev = next;
            d = next_d;
        }
        let tiny = germs.matrix(Dispersion::new(1e-6).unwrap());
        assert!(
            (tiny.g11 - 1.0).abs() < 1e-4 && tiny.g12.abs() < 1e-4 && (tiny.g22 - 1.0).abs() < 1e-4
        );
    }

    /// δ → 0 reproduces the deterministic model bit for bit (G = I exactly).
    #[test]
    fn delta_zero_is_the_deterministic_model() {
        assert_eq!(
            realization_matrix(None, Domain::Simulation, 1, 5),
            GMatrix::IDENTITY
        );
    }

    #[test]
    fn delta_out_of_range_is_an_error() {
        for bad in [0.0, -0.1, 0.66, f64::NAN, f64::INFINITY] {
            let e = Dispersion::new(bad).unwrap_err();
            assert!(e.to_string().contains("delta"));
        }
        assert!(Dispersion::new(0.65).is_ok());
    }
}
