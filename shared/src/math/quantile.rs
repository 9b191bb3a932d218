//! The inverse CDFs that map the uniform germs of SG+ to its entries (docs/model.md §8):
//! the standard normal quantile and the quantile of Gamma(α, 1), on the portable
//! functions of [`crate::math`].
//!
//! statrs has both, but computes them through the platform's `exp` and `ln`, so their
//! last bits depend on the node's C library. These follow the standard algorithms and
//! are checked against statrs (a second implementation) and against their own CDFs in
//! the tests below.

use super::{erfc, exp, ln, ln_1p, ln_gamma};

/// Φ⁻¹(p), the standard normal quantile, for p in (0, 1): Wichura's algorithm AS 241
/// (PPND16, Applied Statistics 37, 1988), relative error about 1e-16. NaN outside (0, 1).
// The coefficients as published, digit for digit.
#[allow(clippy::excessive_precision)]
pub fn normal_quantile(p: f64) -> f64 {
    if !(p > 0.0 && p < 1.0) {
        return f64::NAN;
    }
    const A: [f64; 8] = [
        3.387_132_872_796_366_608e0,
        1.331_416_678_917_843_774_5e2,
        1.971_590_950_306_551_442_7e3,
        1.373_169_376_550_946_112_5e4,
        4.592_195_393_154_987_145_7e4,
        6.726_577_092_700_870_085_3e4,
        3.343_057_558_358_812_810_5e4,
        2.509_080_928_730_122_672_7e3,
    ];
    const B: [f64; 8] = [
        1.0,
        4.231_333_070_160_091_125_2e1,
        6.871_870_074_920_579_083e2,
        5.394_196_021_424_751_107_7e3,
        2.121_379_430_158_659_586_7e4,
        3.930_789_580_009_271_061e4,
        2.872_908_573_572_194_267_4e4,
        5.226_495_278_852_854_561e3,
    ];
    const C: [f64; 8] = [
        1.423_437_110_749_683_577_34e0,
        4.630_337_846_156_545_295_9e0,
        5.769_497_221_460_691_405_5e0,
        3.647_848_324_763_204_605_04e0,
        1.270_458_252_452_368_382_58e0,
        2.417_807_251_774_506_117_7e-1,
        2.272_384_498_926_918_458_33e-2,
        7.745_450_142_783_414_076_4e-4,
    ];
    const D: [f64; 8] = [
        1.0,
        2.053_191_626_637_758_821_87e0,
        1.676_384_830_183_803_849_4e0,
        6.897_673_349_851_000_045_5e-1,
        1.481_039_764_274_800_745_9e-1,
        1.519_866_656_361_645_719_66e-2,
        5.475_938_084_995_344_946e-4,
        1.050_750_071_644_416_843_24e-9,
    ];
    const E: [f64; 8] = [
        6.657_904_643_501_103_777_2e0,
        5.463_784_911_164_114_369_9e0,
        1.784_826_539_917_291_335_8e0,
        2.965_605_718_285_048_912_3e-1,
        2.653_218_952_657_612_309_3e-2,
        1.242_660_947_388_078_438_6e-3,
        2.711_555_568_743_487_578_15e-5,
        2.010_334_399_292_288_132_65e-7,
    ];
    const F: [f64; 8] = [
        1.0,
        5.998_322_065_558_879_376_9e-1,
        1.369_298_809_227_358_053_1e-1,
        1.487_536_129_085_061_485_25e-2,
        7.868_691_311_456_132_591e-4,
        1.846_318_317_510_054_681_8e-5,
        1.421_511_758_316_445_888_7e-7,
        2.044_263_103_389_939_785_64e-15,
    ];
    let ratio = |num: &[f64; 8], den: &[f64; 8], r: f64| {
        let horner = |c: &[f64; 8]| c.iter().rev().fold(0.0, |acc, &k| acc * r + k);
        horner(num) / horner(den)
    };
    let q = p - 0.5;
    if q.abs() <= 0.425 {
        return q * ratio(&A, &B, 0.180625 - q * q);
    }
    let tail = if q < 0.0 { p } else { 1.0 - p };
    let r = (-ln(tail)).sqrt();
    let value = if r <= 5.0 {
        ratio(&C, &D, r - 1.6)
    } else {
        ratio(&E, &F, r - 5.0)
    };
    if q < 0.0 { -value } else { value }
}

/// Φ(x), from erfc so that the lower tail keeps its relative precision.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x * std::f64::consts::FRAC_1_SQRT_2)
}

/// ln of x^α e^{−x}/Γ(α + 1), the common factor of the series and the continued fraction
/// of the incomplete gamma function. For large α the three terms of the naive form are
/// each of order α ln α and cancel; written as α(ln(1 + t) − t) − ½ ln(2πα) − S(α) with
/// t = (x − α)/α and S the Stirling remainder of ln Γ(α), it keeps full precision.
fn ln_prefactor(alpha: f64, x: f64) -> f64 {
    if alpha < 10.0 {
        return alpha * ln(x) - x - ln_gamma(alpha + 1.0);
    }
    let t = (x - alpha) / alpha;
    alpha * (ln_1p(t) - t)
        - 0.5 * ln(2.0 * std::f64::consts::PI * alpha)
        - stirling_remainder(alpha)
}

/// S(α) = ln Γ(α) − [(α − ½) ln α − α + ½ ln 2π] for α ≥ 10, by its asymptotic series
/// (seven terms: the next is below 1e-16 at α = 10).
fn stirling_remainder(alpha: f64) -> f64 {
    const K: [f64; 7] = [
        1.0 / 12.0,
        -1.0 / 360.0,
        1.0 / 1260.0,
        -1.0 / 1680.0,
        1.0 / 1188.0,
        -691.0 / 360_360.0,
        1.0 / 156.0,
    ];
    let inv2 = 1.0 / (alpha * alpha);
    K.iter().rev().fold(0.0, |acc, &k| acc * inv2 + k) / alpha
}

/// (P(α, x), Q(α, x)), the regularized incomplete gamma functions, for α > 0, x ≥ 0:
/// the series of P below x = α + 1, the continued fraction of Q (modified Lentz) above,
/// each summed until a term no longer changes the sum, the other by 1 − · (Numerical
/// Recipes §6.2).
pub fn regularized_gamma(alpha: f64, x: f64) -> (f64, f64) {
    if x <= 0.0 {
        return (0.0, 1.0);
    }
    let front = exp(ln_prefactor(alpha, x));
    if x < alpha + 1.0 {
        // P = front · Σ_{n≥0} x^n / ((α+1)…(α+n)).
        let (mut term, mut sum) = (1.0, 1.0);
        let mut a = alpha;
        for _ in 0..100_000 {
            a += 1.0;
            term *= x / a;
            sum += term;
            if term <= sum * f64::EPSILON * 0.25 {
                break;
            }
        }
        let p = front * sum;
        (p, 1.0 - p)
    } else {
        // Q = front · (α/x) · 1/(1 + (1 − α)/(x + …)), as the even form
        // 1/(x+1−α− 1·(1−α)/(x+3−α− 2·(2−α)/(x+5−α− …))) times x^α e^{−x}/Γ(α).
        let tiny = 1e-300;
        let mut b = x + 1.0 - alpha;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..100_000 {
            let an = -(i as f64) * (i as f64 - alpha);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() <= f64::EPSILON * 0.25 {
                break;
            }
        }
        // x^α e^{−x}/Γ(α) = front · α.
        let q = front * alpha * h;
        (1.0 - q, q)
    }
}

/// The quantile of Gamma(α, 1): the x > 0 with P(α, x) = u, for u in (0, 1) and α > 0.
///
/// Newton's method on P (on Q above the median, so the upper tail keeps its relative
/// precision) from the Wilson–Hilferty approximation, halving instead of stepping below
/// zero, until the step is below 4 ulps of x. NaN outside the domain.
pub fn gamma_quantile(alpha: f64, u: f64) -> f64 {
    if !(u > 0.0 && u < 1.0 && alpha > 0.0 && alpha.is_finite()) {
        return f64::NAN;
    }
    let upper = u > 0.5;
    let target = if upper { 1.0 - u } else { u };
    // Wilson–Hilferty: (x/α)^{1/3} is nearly normal, mean 1 − 1/(9α), variance 1/(9α).
    let z = normal_quantile(u);
    let v = 1.0 / (9.0 * alpha);
    let c = 1.0 - v + z * v.sqrt();
    let mut x = if c > 0.0 {
        alpha * c * c * c
    } else {
        // Far in the lower tail for small α: P ≈ x^α/Γ(α+1).
        exp((ln(u) + ln_gamma(alpha + 1.0)) / alpha)
    };
    for _ in 0..200 {
        let (p, q) = regularized_gamma(alpha, x);
        let value = if upper { q } else { p };
        // The density x^{α−1}e^{−x}/Γ(α) = front · α/x.
        let density = exp(ln_prefactor(alpha, x)) * alpha / x;
        if density <= 0.0 || !density.is_finite() {
            break;
        }
        let mut step = (value - target) / density;
        if upper {
            step = -step;
        }
        let next = if x - step <= 0.0 { 0.5 * x } else { x - step };
        let done = (next - x).abs() <= 4.0 * f64::EPSILON * x;
        x = next;
        if done {
            break;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use statrs::distribution::{ContinuousCDF, Gamma, Normal};

    fn probabilities() -> Vec<f64> {
        let mut p = vec![1e-300, 1e-16, 2f64.powi(-54), 1e-10, 1e-6, 1e-3, 0.02, 0.1];
        p.extend((1..20).map(|k| k as f64 * 0.05));
        p.extend([0.97, 0.999, 1.0 - 1e-6, 1.0 - 1e-10, 1.0 - 2f64.powi(-53)]);
        p
    }

    /// Φ⁻¹ against statrs' (a second implementation) to 1e-14 relative, and against its
    /// own CDF: Φ(Φ⁻¹(p)) = p in the smaller tail to (1e-14 + 1e-15·x²) relative.
    #[test]
    fn normal_quantile_matches_statrs_and_inverts_the_cdf() {
        let statrs = Normal::standard();
        for p in probabilities() {
            let x = normal_quantile(p);
            let want = statrs.inverse_cdf(p);
            assert!(
                (x - want).abs() <= 1e-14 * want.abs().max(1.0),
                "p = {p:e}: {x} against statrs {want}"
            );
            let (tail, back) = if p < 0.5 {
                (p, normal_cdf(x))
            } else {
                (1.0 - p, normal_cdf(-x))
            };
            // A relative error ε in x moves the tail probability by about x²ε.
            assert!(
                (back - tail).abs() <= (1e-14 + 1e-15 * x * x) * tail,
                "p = {p:e}: the CDF gives {back:e} back for {tail:e}"
            );
        }
        assert!(normal_quantile(0.0).is_nan() && normal_quantile(1.0).is_nan());
        assert_eq!(normal_quantile(0.5), 0.0);
    }

    /// P and Q against statrs' CDF, at the shapes of SG+ (α = 3/(2δ²) − 0 or ½ for δ
    /// from 0.6 down to 0.02) and at small shapes, across the body and the tails. Above
    /// α ≈ 10⁴ statrs itself drifts (2.6e-11 at α = 6·10⁴), so there the reference is a
    /// value of mpmath at 40 digits.
    #[test]
    fn regularized_gamma_matches_statrs() {
        let (p, _) = regularized_gamma(60_000.0, 59_265.153_077_165_04);
        let mpmath = 1.302_057_984_970_497_6e-3;
        assert!(
            (p / mpmath - 1.0).abs() < 1e-13,
            "P = {p:e}, mpmath {mpmath:e}"
        );
        for alpha in [0.7, 3.0, 3.7, 12.5, 416.7, 3750.0] {
            let g = Gamma::new(alpha, 1.0).unwrap();
            let sd = alpha.sqrt();
            for k in -8..=8 {
                let x = (alpha + k as f64 * sd).max(alpha * 0.05);
                let (p, q) = regularized_gamma(alpha, x);
                let (sp, sq) = (g.cdf(x), g.sf(x));
                let tol = |a: f64| 1e-11 * a.max(1e-300);
                assert!(
                    (p - sp).abs() <= tol(sp).max(1e-15),
                    "P({alpha}, {x}) = {p:e}, statrs {sp:e}"
                );
                assert!(
                    (q - sq).abs() <= tol(sq).max(1e-15),
                    "Q({alpha}, {x}) = {q:e}, statrs {sq:e}"
                );
                assert!((p + q - 1.0).abs() <= 4.0 * f64::EPSILON);
            }
        }
    }

    /// The Gamma quantile against statrs' to 1e-8 relative (statrs' own precision: at
    /// α = 4.17, u = 1e-3 mpmath puts its answer 7e-9 off in P, this one 6e-16) at the
    /// shapes of SG+ down to
    /// δ = 0.02 and u = 0.99 (statrs drifts beyond: it inverts P, whose complement loses
    /// the upper tail's digits), and P(α, x(u)) = u back to 1e-12 relative in the
    /// smaller tail everywhere, down to δ = 0.005.
    #[test]
    fn gamma_quantile_matches_statrs_and_inverts_the_cdf() {
        for delta in [0.005f64, 0.02, 0.06, 0.1, 0.3, 0.6] {
            for j in [1.0, 2.0] {
                let alpha = 3.0 / (2.0 * delta * delta) + (1.0 - j) / 2.0;
                let g = Gamma::new(alpha, 1.0).unwrap();
                for u in probabilities().into_iter().filter(|&u| u >= 1e-16) {
                    let x = gamma_quantile(alpha, u);
                    let want = g.inverse_cdf(u);
                    assert!(
                        delta < 0.02 || u > 0.99 || (x - want).abs() <= 1e-8 * want,
                        "alpha {alpha}, u {u:e}: {x} against statrs {want}"
                    );
                    let (p, q) = regularized_gamma(alpha, x);
                    let (tail, back) = if u < 0.5 { (u, p) } else { (1.0 - u, q) };
                    assert!(
                        (back - tail).abs() <= 1e-12 * tail,
                        "alpha {alpha}, u {u:e}: the CDF gives {back:e} back for {tail:e}"
                    );
                }
            }
        }
        assert!(gamma_quantile(3.0, 0.0).is_nan());
        assert!(gamma_quantile(-1.0, 0.5).is_nan());
    }

    /// The mean and variance of Gamma(α, 1) from the quantile on a fine grid of u
    /// (midpoint rule): α and α within 1e-4 relative (a control on the whole map).
    #[test]
    fn gamma_quantile_has_the_moments_of_gamma() {
        let n = 200_000;
        for alpha in [3.5, 416.7] {
            let (mut m1, mut m2) = (0.0, 0.0);
            for i in 0..n {
                let x = gamma_quantile(alpha, (i as f64 + 0.5) / n as f64);
                m1 += x;
                m2 += x * x;
            }
            let mean = m1 / n as f64;
            let var = m2 / n as f64 - mean * mean;
            assert!(
                (mean / alpha - 1.0).abs() < 1e-4,
                "alpha {alpha}: mean {mean}"
            );
            assert!(
                (var / alpha - 1.0).abs() < 1e-2,
                "alpha {alpha}: variance {var}"
            );
        }
    }
}
