//! The information floor of δ (docs/method.md §7): the smallest standard deviation any
//! unbiased estimator of δ can have from m records, whatever the likelihood built on the
//! spectra.
//!
//! Why it is computed: the identification (§3, §6) reads δ from bit-speed spectra, and
//! each record carries one draw of G_b. The spectra can hold at most what G_b holds, so
//! the Cramér–Rao bound of δ with G_b itself observed is a floor no unbiased method on
//! the spectra can go below (a biased one only by its bias' slope: the oracle below,
//! biased by ≈ −δ/(12m), measures 3 % under it at m = 10); a measured sd of δ_opt is
//! judged against it. SG+ with n = 2 is
//! Bartlett's decomposition of a Wishart matrix, G ~ W₂(ν, I/ν) with ν = 3/δ², so the
//! floor has a closed form in the trigamma function ψ₁:
//!
//! - log density ln f(G; ν) = (ν − 3)/2 · ln det G − ν/2 · tr G + ν ln(ν/2) − ½ ln π
//!   − ln Γ(ν/2) − ln Γ((ν − 1)/2) ([`wishart_log_density`]), with (ln det G, tr G)
//!   sufficient for ν;
//! - Fisher information per record I(ν) = ¼[ψ₁(ν/2) + ψ₁((ν − 1)/2)] − 1/ν
//!   ([`fisher_information_nu`]);
//! - with |dδ/dν| = δ/(2ν), the floor sd(δ̂) ≥ δ/(2ν√(m I(ν))) ≈ δ/√(6m)
//!   ([`floor_all_g`]): 0.0245 at δ = 0.06 with one record, 0.0077 with ten.
//!
//! A second, higher floor ([`floor_g12`]): the bit-speed spectrum, to first order, sees only
//! G₁₂ = L₁₁L₁₂, nearly N(0, δ²/3); the sd of a centred normal from m draws gives
//! δ/√(2m), √3 times the floor of all of G_b.
//!
//! [`oracle_delta`] is the estimator that reaches the floor: the maximum-likelihood δ from
//! the G's themselves, which a study can compute on synthetic records to see how far
//! the spectra's δ_opt is from what G_b alone would give.
//!
//! Every number goes through `crate::math` (libm, digamma, trigamma): the same bits on
//! every node.

use crate::math::{ln, ln_1p, ln_gamma, ln_minus_digamma, trigamma_minus_reciprocal};
use crate::random::GMatrix;
use serde::{Deserialize, Serialize};

/// The lower end of the bracket of ν in [`oracle_delta`]: the Wishart density needs ν > 1.
const NU_MIN: f64 = 1.0 + 1e-9;
/// The upper end of the bracket of ν in [`oracle_delta`] (δ = √3·10⁻⁶).
const NU_MAX: f64 = 1e12;
/// The most bisection steps of [`oracle_delta`]; the geometric bracket [NU_MIN, NU_MAX]
/// stops shrinking after about 60.
const BISECTION_STEPS: usize = 200;

/// ν = 3/δ², the degrees of freedom of the Wishart law of SG+ with dispersion δ.
fn nu_of(delta: f64) -> f64 {
    3.0 / (delta * delta)
}

/// δ = √(3/ν).
fn delta_of(nu: f64) -> f64 {
    (3.0 / nu).sqrt()
}

/// ln det G − tr G + 2 ≤ 0 (zero only at G = I), written as
/// (ln g₁₁ − g₁₁ + 1) + (ln s − s + 1) − g₁₂²/g₁₁ with the Schur complement
/// s = g₂₂ − g₁₂²/g₁₁ (det G = g₁₁s, tr G = g₁₁ + s + g₁₂²/g₁₁), so that near I, where
/// ln det G and tr G nearly cancel, it keeps its relative precision. None when an entry
/// is not finite or G is not positive definite (g₁₁ ≤ 0 or s ≤ 0).
fn deviation(g: &GMatrix) -> Option<f64> {
    if !g.g11.is_finite() || !g.g12.is_finite() || !g.g22.is_finite() || g.g11 <= 0.0 {
        return None;
    }
    let off = g.g12 * g.g12 / g.g11;
    let s = g.g22 - off;
    if s.is_nan() || s <= 0.0 {
        return None;
    }
    let (a, b) = (g.g11 - 1.0, s - 1.0);
    Some((ln_1p(a) - a) + (ln_1p(b) - b) - off)
}

/// The ν-part of the score: ln(ν/2) + 1 − ½ψ(ν/2) − ½ψ((ν − 1)/2) − 1, written as
/// ½[(ln − ψ)(ν/2) + (ln − ψ)((ν − 1)/2) − ln(1 − 1/ν)], a sum of positive terms
/// (≈ 3/(2ν) for large ν) without cancellation. Decreasing in ν: its derivative is −I(ν).
fn score_of_nu(nu: f64) -> f64 {
    0.5 * (ln_minus_digamma(0.5 * nu) + ln_minus_digamma(0.5 * (nu - 1.0)) - ln_1p(-1.0 / nu))
}

/// ln f(G; ν), the log density of the Wishart law W₂(ν, I/ν) (SG+ with δ = √(3/ν)) at G,
/// with respect to the Lebesgue measure of (g₁₁, g₁₂, g₂₂). −∞ outside the
/// positive-definite cone (where the density is zero); NaN for ν ≤ 1 (no density) or a
/// NaN entry.
pub fn wishart_log_density(g: &GMatrix, nu: f64) -> f64 {
    if nu.is_nan() || nu <= 1.0 || g.g11.is_nan() || g.g12.is_nan() || g.g22.is_nan() {
        return f64::NAN;
    }
    let det = g.g11 * g.g22 - g.g12 * g.g12;
    if !(g.g11 > 0.0 && det > 0.0) {
        return f64::NEG_INFINITY;
    }
    0.5 * (nu - 3.0) * ln(det) - 0.5 * nu * (g.g11 + g.g22) + nu * ln(0.5 * nu)
        - 0.5 * ln(std::f64::consts::PI)
        - ln_gamma(0.5 * nu)
        - ln_gamma(0.5 * (nu - 1.0))
}

/// ∂/∂ν ln f(G; ν), the score of one record:
/// ½ ln det G − ½ tr G + ln(ν/2) + 1 − ½ψ(ν/2) − ½ψ((ν − 1)/2). NaN for ν ≤ 1, a G that is
/// not positive definite or an entry that is not finite.
pub fn score_nu(g: &GMatrix, nu: f64) -> f64 {
    if nu.is_nan() || nu <= 1.0 {
        return f64::NAN;
    }
    match deviation(g) {
        Some(q) => 0.5 * q + score_of_nu(nu),
        None => f64::NAN,
    }
}

/// I(ν) = ¼[ψ₁(ν/2) + ψ₁((ν − 1)/2)] − 1/ν, the Fisher information on ν of one record of
/// G ~ W₂(ν, I/ν) (≈ 3/(2ν²) for large ν). Computed as
/// ¼[(ψ₁ − 1/x)(ν/2) + (ψ₁ − 1/x)((ν − 1)/2)] + 1/(2ν(ν − 1)), positive terms, so it keeps
/// its relative precision at large ν, where the written form cancels. NaN for ν ≤ 1.
pub fn fisher_information_nu(nu: f64) -> f64 {
    if nu.is_nan() || nu <= 1.0 {
        return f64::NAN;
    }
    0.25 * (trigamma_minus_reciprocal(0.5 * nu) + trigamma_minus_reciprocal(0.5 * (nu - 1.0)))
        + 0.5 / (nu * (nu - 1.0))
}

/// The Cramér–Rao floor of sd(δ̂) from m records with all of G_b observed:
/// δ/(2ν√(m I(ν))), ν = 3/δ², exact (the trigamma form of [`fisher_information_nu`]);
/// ≈ δ/√(6m) for small δ. ∞ for m = 0; NaN unless 0 < δ < √3 (ν > 1).
pub fn floor_all_g(delta: f64, m: usize) -> f64 {
    if delta.is_nan() || delta <= 0.0 {
        return f64::NAN;
    }
    let nu = nu_of(delta);
    delta / (2.0 * nu * (m as f64 * fisher_information_nu(nu)).sqrt())
}

/// The floor of sd(δ̂) from m records when only G₁₂ is seen (the bit-speed spectrum, to
/// first order): δ/√(2m). It is the normal approximation of G₁₂ = L₁₁L₁₂: its variance is
/// exactly δ²/3, its law nearly N(0, δ²/3) (kurtosis 3(1 + 2/ν)), and the sd of a centred
/// normal estimated from m draws has the floor σ/√(2m). ∞ for m = 0; NaN unless δ > 0.
pub fn floor_g12(delta: f64, m: usize) -> f64 {
    if delta.is_nan() || delta <= 0.0 {
        return f64::NAN;
    }
    delta / (2.0 * m as f64).sqrt()
}

/// The maximum-likelihood δ̂ from m observed matrices G (the "oracle" that sees G_b
/// itself): the root in ν of the mean score
/// ½ mean(ln det G) − ½ mean(tr G) + ln(ν/2) + 1 − ½ψ(ν/2) − ½ψ((ν − 1)/2),
/// which is decreasing in ν (its derivative is −I(ν)), then δ̂ = √(3/ν̂).
///
/// The root is bracketed in ν ∈ [1 + 1e-9, 1e12] and found by bisection at the geometric
/// midpoint √(lo·hi), at most 200 steps and until the bracket stops shrinking: a fixed
/// sequence of operations, the same bits everywhere. If the score does not change sign in
/// the bracket, the root lies at an end and that end's δ is returned: δ = √3·10⁻⁶ when
/// the G's are (almost) all the identity (the score is still positive at ν = 10¹²), and
/// δ = √(3/(1 + 1e-9)) ≈ √3 — outside the SG+ range (0, √(3/7)): this is the
/// unconstrained Wishart estimate — when they are so far from E\[G\] = I (entries of order
/// 10⁹) that the score is negative already at ν = 1 + 1e-9.
///
/// None for an empty slice, or if one G has an entry that is not finite or is not
/// positive definite.
pub fn oracle_delta(gs: &[GMatrix]) -> Option<f64> {
    if gs.is_empty() {
        return None;
    }
    let mut sum = 0.0;
    for g in gs {
        sum += deviation(g)?;
    }
    let half_mean = 0.5 * (sum / gs.len() as f64);
    let score = |nu: f64| half_mean + score_of_nu(nu);
    let (mut lo, mut hi) = (NU_MIN, NU_MAX);
    if score(lo) <= 0.0 {
        return Some(delta_of(lo));
    }
    if score(hi) >= 0.0 {
        return Some(delta_of(hi));
    }
    for _ in 0..BISECTION_STEPS {
        let mid = (lo * hi).sqrt();
        if mid <= lo || mid >= hi {
            break;
        }
        if score(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(delta_of((lo * hi).sqrt()))
}

/// The two floors of sd(δ̂) at one δ for a number of records.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Floor {
    /// The true dispersion δ.
    pub delta: f64,
    /// The number of records m.
    pub records: usize,
    /// The Cramér–Rao floor with all of G_b observed ([`floor_all_g`]).
    pub all_g: f64,
    /// The floor with only G₁₂ observed ([`floor_g12`]).
    pub g12: f64,
}

/// The floors at each δ for m records, in the order of `deltas`.
pub fn floors(deltas: &[f64], m: usize) -> Vec<Floor> {
    deltas
        .iter()
        .map(|&delta| Floor {
            delta,
            records: m,
            all_g: floor_all_g(delta, m),
            g12: floor_g12(delta, m),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::sg_plus::{Dispersion, Germs};
    use crate::random::streams::{Domain, stream};

    /// Draw `n` matrices of SG+(δ) with the crate's own sampler, realization i of the
    /// simulation stream of `seed`.
    fn draws(delta: f64, seed: u64, first: u64, n: usize) -> Vec<GMatrix> {
        let d = Dispersion::new(delta).unwrap();
        (0..n as u64)
            .map(|i| Germs::draw(&mut stream(Domain::Simulation, seed, first + i)).matrix(d))
            .collect()
    }

    /// Sample mean and sd (1/(n − 1)).
    fn mean_sd(x: &[f64]) -> (f64, f64) {
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
        (mean, var.sqrt())
    }

    /// The density integrates to 1 over the positive-definite cone, by the midpoint rule
    /// on g₁₁, g₂₂ ∈ (0, 6) and g₁₂ = t√(g₁₁g₂₂), t ∈ (−1, 1) (240 nodes each), at δ = 0.3
    /// (ν = 33.3) and δ = 0.5 (ν = 12). The integrand is smooth and vanishes to high order
    /// at the cone's boundary, and the diagonal entries are χ²_ν/ν, so the box leaves out
    /// 2·P(χ²₁₂ > 72) ≈ 1e-10 at ν = 12 (at g = 4 it would be 6.2e-6, which the rule
    /// measures: 0.99999375). Measured 1 ± 1e-12 at δ = 0.3, 1 + 4.5e-10 at δ = 0.5; tested
    /// to 1e-7. The grid does not know the normalizing
    /// constant, so it checks ν ln(ν/2) − ½ ln π − ln Γ(ν/2) − ln Γ((ν − 1)/2).
    #[test]
    fn density_integrates_to_one() {
        let n = 240;
        let top = 6.0;
        for delta in [0.3, 0.5] {
            let nu = nu_of(delta);
            let h = top / n as f64;
            let mut total = 0.0;
            for i in 0..n {
                let g11 = (i as f64 + 0.5) * h;
                for j in 0..n {
                    let g22 = (j as f64 + 0.5) * h;
                    let half_width = (g11 * g22).sqrt();
                    let dt = 2.0 / n as f64;
                    let mut line = 0.0;
                    for k in 0..n {
                        let t = -1.0 + (k as f64 + 0.5) * dt;
                        let g = GMatrix {
                            g11,
                            g12: t * half_width,
                            g22,
                        };
                        line += crate::math::exp(wishart_log_density(&g, nu));
                    }
                    total += line * dt * half_width;
                }
            }
            total *= h * h;
            eprintln!("delta {delta}: integral of the density {total:.12}");
            assert!(
                (total - 1.0).abs() < 1e-7,
                "delta {delta}: integral {total}"
            );
        }
    }

    /// Over 2·10⁵ draws of the crate's SG+ sampler at δ = 0.3 and 0.06, the score has mean
    /// 0 (within 4 standard errors √(I/n)) and variance I(ν) (within 4 standard errors
    /// √((μ₄ − s⁴)/n), μ₄ the sample fourth central moment): the density, its score and
    /// the information are those of the law the jobs draw from.
    #[test]
    fn score_has_mean_zero_and_variance_the_information() {
        let n = 200_000;
        for (delta, seed) in [(0.3, 71), (0.06, 72)] {
            let nu = nu_of(delta);
            let info = fisher_information_nu(nu);
            let s: Vec<f64> = draws(delta, seed, 0, n)
                .iter()
                .map(|g| score_nu(g, nu))
                .collect();
            let nf = n as f64;
            let mean = s.iter().sum::<f64>() / nf;
            let var = s.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (nf - 1.0);
            let m4 = s.iter().map(|v| (v - mean).powi(4)).sum::<f64>() / nf;
            let se_mean = (info / nf).sqrt();
            let se_var = ((m4 - var * var) / nf).sqrt();
            eprintln!(
                "delta {delta}: mean score {:.2} s.e., variance/I = {:.5} ({:.2} s.e.)",
                mean / se_mean,
                var / info,
                (var - info) / se_var
            );
            assert!(mean.abs() < 4.0 * se_mean, "delta {delta}: mean {mean}");
            assert!(
                (var - info).abs() < 4.0 * se_var,
                "delta {delta}: variance {var} against I = {info}"
            );
        }
    }

    /// The analytic score is ∂/∂ν of the log density (a fourth-order central difference,
    /// h = ν/1000, to 1e-9 of max(|score|, 1e-3)), and I(ν) is −∂/∂ν of the score (the same
    /// difference, to 1e-7 relative): digamma against ln Γ, trigamma against digamma.
    #[test]
    fn score_and_information_are_the_derivatives() {
        let gs = [
            GMatrix::IDENTITY,
            GMatrix {
                g11: 1.2,
                g12: 0.3,
                g22: 0.8,
            },
            GMatrix {
                g11: 0.95,
                g12: -0.04,
                g22: 1.07,
            },
            GMatrix {
                g11: 3.0,
                g12: 1.5,
                g22: 0.9,
            },
        ];
        let d4 = |f: &dyn Fn(f64) -> f64, x: f64, h: f64| {
            (8.0 * (f(x + h) - f(x - h)) - (f(x + 2.0 * h) - f(x - 2.0 * h))) / (12.0 * h)
        };
        let (mut worst_score, mut worst_info) = (0.0f64, 0.0f64);
        for nu in [2.5, 7.0, 33.3, 833.3, 7500.0] {
            let h = nu / 1000.0;
            for g in &gs {
                let fd = d4(&|v| wishart_log_density(g, v), nu, h);
                let s = score_nu(g, nu);
                let err = (fd - s).abs() / s.abs().max(1e-3);
                worst_score = worst_score.max(err);
                assert!(err < 1e-9, "nu {nu}, {g:?}: difference {fd}, score {s}");
            }
            let fd = -d4(&score_of_nu, nu, h);
            let info = fisher_information_nu(nu);
            worst_info = worst_info.max((fd / info - 1.0).abs());
            assert!(
                (fd / info - 1.0).abs() < 1e-7,
                "nu {nu}: -d score/d nu {fd}, I {info}"
            );
        }
        eprintln!(
            "score vs d ln f/d nu: worst {worst_score:.1e}; I vs -d score/d nu: worst {worst_info:.1e}"
        );
    }

    /// floor_all_g(0.06, 1) ≈ 0.0245 and (0.06, 10) ≈ 0.0077 within 3 %; ≈ δ/√(6m) for small
    /// δ (to δ², the order of the correction); √m scaling exact; floor_g12 = δ/√(2m)
    /// (0.042 and 0.0134 at δ = 0.06).
    #[test]
    fn floors_have_their_values() {
        let near = |a: f64, b: f64, rel: f64| (a / b - 1.0).abs() < rel;
        assert!(near(floor_all_g(0.06, 1), 0.0245, 0.03));
        assert!(near(floor_all_g(0.06, 10), 0.0077, 0.03));
        assert!(near(floor_g12(0.06, 1), 0.042, 0.03));
        assert!(near(floor_g12(0.06, 10), 0.0134, 0.03));
        for delta in [0.001, 0.01, 0.02, 0.06, 0.1] {
            for m in [1, 3, 10] {
                let approx = delta / (6.0 * m as f64).sqrt();
                let f = floor_all_g(delta, m);
                assert!(
                    near(f, approx, delta * delta),
                    "delta {delta}, m {m}: {f} vs {approx}"
                );
                assert!(near(f * (m as f64).sqrt(), floor_all_g(delta, 1), 1e-14));
            }
        }
        assert!(floor_all_g(0.06, 0).is_infinite());
        assert!(floor_all_g(0.0, 1).is_nan() && floor_all_g(2.0, 1).is_nan());
        assert!(floor_g12(-0.1, 1).is_nan());
    }

    /// floors() lists floor_all_g and floor_g12 at each δ; its JSON field names. Prints
    /// the table at δ = 0.02 … 0.10 for one and ten records.
    #[test]
    fn floors_table() {
        let deltas = [0.02, 0.04, 0.06, 0.08, 0.10];
        for m in [1, 10] {
            let table = floors(&deltas, m);
            assert_eq!(table.len(), deltas.len());
            for (row, &delta) in table.iter().zip(&deltas) {
                assert_eq!(row.delta, delta);
                assert_eq!(row.records, m);
                assert_eq!(row.all_g, floor_all_g(delta, m));
                assert_eq!(row.g12, floor_g12(delta, m));
                eprintln!(
                    "m {m:>2}  delta {delta:.2}  all_g {:.5}  g12 {:.5}",
                    row.all_g, row.g12
                );
            }
        }
        let json = serde_json::to_value(floors(&[0.06], 10)).unwrap();
        let row = &json[0];
        assert_eq!(row["delta"], 0.06);
        assert_eq!(row["records"], 10);
        assert!(row["all_g"].is_f64() && row["g12"].is_f64());
    }

    /// The oracle reaches the floor: on 2000 replications of m = 10 draws at δ = 0.06 from
    /// the crate's sampler (simulation stream of seed 2024, realizations 10r … 10r + 9),
    /// sd(δ̂) is within 10 % of floor_all_g(0.06, 10) and mean(δ̂) within 0.002 of 0.06.
    ///
    /// The seeds are fixed, so the test is deterministic; the tolerances are set so that
    /// another seed would not fail it either. The sd of 2000 values has a relative
    /// standard error of ≈ 1/√(2·2000) = 1.6 %. Near G = I, δ̂ ≈ δ√(χ²₃ₘ/(3m)), whose sd
    /// is the floor δ/√(6m) times 1 − 1/(24m) + …: the expected ratio is ≈ 0.996 (measured
    /// 0.972, −1.5 standard errors), and 10 % is six standard errors away from it. The
    /// mean's standard error is 0.0077/√2000 ≈ 1.7e-4 and the bias about −δ/(12m) = −5e-4
    /// (measured −8.5e-4): 0.002 is again more than six standard errors beyond.
    ///
    /// The control: the same sd against the floor of one record, 0.0245, is off by a factor
    /// of √10 ≈ 3.2, far beyond the 10 % — the check can tell m = 1 from m = 10.
    #[test]
    fn oracle_reaches_the_floor() {
        let (delta, m, reps) = (0.06, 10, 2000);
        let all = draws(delta, 2024, 0, m * reps);
        let estimates: Vec<f64> = all.chunks(m).map(|gs| oracle_delta(gs).unwrap()).collect();
        let (mean, sd) = mean_sd(&estimates);
        let floor = floor_all_g(delta, m);
        eprintln!(
            "oracle: mean {mean:.5}, sd {sd:.5}, floor {floor:.5} (ratio {:.4})",
            sd / floor
        );
        assert!((sd / floor - 1.0).abs() < 0.10, "sd {sd} vs floor {floor}");
        assert!((mean - delta).abs() < 0.002, "mean {mean}");
        // Control: the one-record floor is far from what ten records give.
        let floor_one = floor_all_g(delta, 1);
        assert!(
            (sd / floor_one - 1.0).abs() > 0.5,
            "sd {sd} vs one-record floor {floor_one}"
        );
    }

    /// The G₁₂-only estimator √(3·mean G₁₂²) on the same kind of replications has the sd
    /// of floor_g12 (within 10 %, the same reasoning as above), √3 times the oracle's.
    #[test]
    fn g12_only_estimator_reaches_its_floor() {
        let (delta, m, reps) = (0.06, 10, 2000);
        let all = draws(delta, 2025, 0, m * reps);
        let estimates: Vec<f64> = all
            .chunks(m)
            .map(|gs| (3.0 * gs.iter().map(|g| g.g12 * g.g12).sum::<f64>() / m as f64).sqrt())
            .collect();
        let (mean, sd) = mean_sd(&estimates);
        let floor = floor_g12(delta, m);
        eprintln!("G12 only: mean {mean:.5}, sd {sd:.5}, floor {floor:.5}");
        assert!((sd / floor - 1.0).abs() < 0.10, "sd {sd} vs floor {floor}");
        assert!((sd / floor_all_g(delta, m) - 1.0).abs() > 0.4);
    }

    /// The oracle's answer on exact cases: every G = I gives the upper end of the bracket
    /// (δ = √3·10⁻⁶); and one more check that bisection finds the root: the mean score at
    /// ν̂ is zero to rounding and changes sign across it.
    #[test]
    fn oracle_root_and_bracket_ends() {
        let at_identity = oracle_delta(&[GMatrix::IDENTITY; 3]).unwrap();
        assert_eq!(at_identity, delta_of(NU_MAX));
        let gs = draws(0.1, 9, 0, 5);
        let d = oracle_delta(&gs).unwrap();
        let nu = nu_of(d);
        let mean_score = |v: f64| gs.iter().map(|g| score_nu(g, v)).sum::<f64>() / 5.0;
        assert!(mean_score(nu * (1.0 - 1e-9)) > 0.0 && mean_score(nu * (1.0 + 1e-9)) < 0.0);
        assert!(mean_score(nu).abs() < 1e-15, "{}", mean_score(nu));
        // Records so far from E[G] = I that even ν = 1 + 1e-9 fits them better: the lower
        // end, δ ≈ √3.
        let huge = GMatrix {
            g11: 1e10,
            g12: 0.0,
            g22: 1e10,
        };
        assert_eq!(oracle_delta(&[huge]).unwrap(), delta_of(NU_MIN));
        // A nearly singular record is still inside the bracket: a large, finite δ̂.
        let flat = GMatrix {
            g11: 1.0,
            g12: 1.0 - 1e-12,
            g22: 1.0,
        };
        let high = oracle_delta(&[flat]).unwrap();
        assert!(high > 0.5 && high < delta_of(NU_MIN), "{high}");
    }

    /// None for no records, for a matrix that is not positive definite and for one with
    /// an entry that is not finite.
    #[test]
    fn oracle_refuses_what_has_no_likelihood() {
        assert_eq!(oracle_delta(&[]), None);
        let bad = [
            GMatrix {
                g11: 1.0,
                g12: 2.0,
                g22: 1.0,
            },
            GMatrix {
                g11: -1.0,
                g12: 0.0,
                g22: -1.0,
            },
            GMatrix {
                g11: 1.0,
                g12: 1.0,
                g22: 1.0,
            },
            GMatrix {
                g11: f64::NAN,
                g12: 0.0,
                g22: 1.0,
            },
            GMatrix {
                g11: f64::INFINITY,
                g12: 0.0,
                g22: 1.0,
            },
        ];
        for g in bad {
            assert_eq!(oracle_delta(&[GMatrix::IDENTITY, g]), None, "{g:?}");
        }
        assert_eq!(
            wishart_log_density(&bad[0], 10.0),
            f64::NEG_INFINITY,
            "outside the cone"
        );
        assert!(wishart_log_density(&GMatrix::IDENTITY, 1.0).is_nan());
        assert!(score_nu(&bad[1], 10.0).is_nan());
    }
}
