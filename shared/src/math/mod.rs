//! The transcendental functions of every stored number, from the pure-Rust `libm`
//! crate (docs/method.md §1, "The same bits on every node").
//!
//! `f64::exp`, `f64::ln`, `f64::sin` and the like call the platform's C library. Two
//! nodes of a cluster with different glibc versions may round them differently in the
//! last bit, and a realization that depends on them then differs between the nodes: a
//! result would depend on which node ran which batch. `libm` is plain Rust arithmetic
//! on IEEE doubles (a port of musl's libm), so it gives the same bits on every node the
//! same binary runs on. Everything in `shared` that decides a stored number calls the
//! functions here, and a clippy rule (`shared/clippy.toml`) refuses `f64::exp` and its
//! kin elsewhere in the crate.
//!
//! Not here, because they are exact in IEEE arithmetic on every platform: `sqrt`,
//! `abs`, `floor`, `round`, `fract`, `mul_add` (unused) and integer powers (`powi`,
//! multiplications compiled into the binary). The quantiles of the SG+ germs
//! ([`quantile`]) are written on these functions for the same reason: statrs computes
//! them through the platform's `exp` and `ln`.

pub mod quantile;

/// e^x, to within 2 ulps.
///
/// Its own implementation, not `libm::exp`: the kernel densities of the likelihood and its
/// calibration evaluate one exponential per sample and per point, and libm's (FreeBSD's,
/// with a division) costs twice the platform's there (docs/performance.md). This is the
/// table method of the fast C libraries, in plain arithmetic: x = (32k + j)·ln2/32 + r with
/// |r| ≤ ln2/64 (Cody–Waite reduction, ln 2 split in a 32-bit head and a tail so that n·head
/// is exact), e^x = 2^k · 2^{j/32} · e^r, e^r by its Taylor polynomial of degree 6
/// (truncation below 4e-18; Estrin's scheme), 2^{j/32} from a table of the correctly rounded values (made
/// with mpmath at 50 digits). Outside (−708, 709), where the result would overflow or be
/// subnormal, and for NaN it is `libm::exp`.
#[inline]
pub fn exp(x: f64) -> f64 {
    if !(x > -708.0 && x < 709.0) {
        // Far below the smallest subnormal (e^−745.13): 0, at once, for the many far
        // kernels of a density; NaN fails the comparison and goes to libm.
        if x < -746.0 {
            return 0.0;
        }
        return libm::exp(x);
    }
    // n = round(32x/ln 2), to nearest even, by the 1.5·2⁵² shift (exact for |z| < 2⁵¹).
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let z = x * INV_LN2_32;
    let t = z + SHIFT;
    let n = t - SHIFT;
    // The low bits of t are n in two's complement.
    let ni = t.to_bits().wrapping_sub(SHIFT.to_bits()) as i64;
    let r = (x - n * LN2_32_HI) - n * LN2_32_LO;
    let j = (ni & 31) as usize;
    let k = ni >> 5;
    // The degree-6 polynomial in Estrin's form: shorter dependency chains than Horner's,
    // so that the exponentials of a density's sum overlap.
    let r2 = r * r;
    let p = (1.0 + r)
        + r2 * ((0.5 + r * (1.0 / 6.0))
            + r2 * ((1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0)));
    // 2^k with k in [−1022, 1022] here: a normal number, built from its exponent bits.
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    EXP2_J_32[j] * p * scale
}

/// 32/ln 2.
const INV_LN2_32: f64 = 46.166_241_308_446_83;
/// ln 2/32 in two parts: a head of 32 significant bits (n·head is exact for |n| < 2²¹) and
/// the tail (FreeBSD's split of ln 2, divided by 32, which is exact).
const LN2_32_HI: f64 = f64::from_bits(0x3f96_2e42_fee0_0000);
const LN2_32_LO: f64 = f64::from_bits(0x3d9a_39ef_3579_3c76);

/// 2^{j/32}, j = 0 … 31, correctly rounded.
const EXP2_J_32: [f64; 32] = [
    f64::from_bits(0x3ff0000000000000),
    f64::from_bits(0x3ff059b0d3158574),
    f64::from_bits(0x3ff0b5586cf9890f),
    f64::from_bits(0x3ff11301d0125b51),
    f64::from_bits(0x3ff172b83c7d517b),
    f64::from_bits(0x3ff1d4873168b9aa),
    f64::from_bits(0x3ff2387a6e756238),
    f64::from_bits(0x3ff29e9df51fdee1),
    f64::from_bits(0x3ff306fe0a31b715),
    f64::from_bits(0x3ff371a7373aa9cb),
    f64::from_bits(0x3ff3dea64c123422),
    f64::from_bits(0x3ff44e086061892d),
    f64::from_bits(0x3ff4bfdad5362a27),
    f64::from_bits(0x3ff5342b569d4f82),
    f64::from_bits(0x3ff5ab07dd485429),
    f64::from_bits(0x3ff6247eb03a5585),
    f64::from_bits(0x3ff6a09e667f3bcd),
    f64::from_bits(0x3ff71f75e8ec5f74),
    f64::from_bits(0x3ff7a11473eb0187),
    f64::from_bits(0x3ff82589994cce13),
    f64::from_bits(0x3ff8ace5422aa0db),
    f64::from_bits(0x3ff93737b0cdc5e5),
    f64::from_bits(0x3ff9c49182a3f090),
    f64::from_bits(0x3ffa5503b23e255d),
    f64::from_bits(0x3ffae89f995ad3ad),
    f64::from_bits(0x3ffb7f76f2fb5e47),
    f64::from_bits(0x3ffc199bdd85529c),
    f64::from_bits(0x3ffcb720dcef9069),
    f64::from_bits(0x3ffd5818dcfba487),
    f64::from_bits(0x3ffdfc97337b9b5f),
    f64::from_bits(0x3ffea4afa2a490da),
    f64::from_bits(0x3fff50765b6e4540),
];

/// The natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// ln(1 + x), accurate for small x.
#[inline]
pub fn ln_1p(x: f64) -> f64 {
    libm::log1p(x)
}

/// The base-10 logarithm.
#[inline]
pub fn log10(x: f64) -> f64 {
    libm::log10(x)
}

/// x^y for a real exponent.
#[inline]
pub fn powf(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}

/// sin x.
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

/// cos x.
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// (sin x, cos x).
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// tanh x.
#[inline]
pub fn tanh(x: f64) -> f64 {
    libm::tanh(x)
}

/// The angle of (x, y) from the x axis, in (−π, π]: atan2(y, x).
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

/// √(x² + y²) without overflow or underflow in the squares.
#[inline]
pub fn hypot(x: f64, y: f64) -> f64 {
    libm::hypot(x, y)
}

/// ln Γ(x) for x > 0.
#[inline]
pub fn ln_gamma(x: f64) -> f64 {
    libm::lgamma_r(x).0
}

/// The complementary error function.
#[inline]
pub fn erfc(x: f64) -> f64 {
    libm::erfc(x)
}

#[cfg(test)]
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    /// The table is 2^{j/32} (against libm's exp2 to 1 ulp; exactly √2 at j = 16), and exp
    /// is within 2 ulps of libm's on 2·10⁵ points of (−708, 709) and exact at 0, with the
    /// special values of libm's outside.
    #[test]
    fn exp_is_within_two_ulps() {
        let ulps = |a: f64, b: f64| (a - b).abs() / (b.abs() * f64::EPSILON);
        for (j, &v) in EXP2_J_32.iter().enumerate() {
            assert!(
                ulps(v, libm::exp2(j as f64 / 32.0)) <= 1.0,
                "2^({j}/32) = {v}"
            );
        }
        assert_eq!(EXP2_J_32[16], 2f64.sqrt());
        assert_eq!(exp(0.0), 1.0);
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let x = -708.0 + 1417.0 * (i as f64 + 0.5) / 200_000.0;
            worst = worst.max(ulps(exp(x), libm::exp(x)));
            let small = (i as f64 - 1e5) * 1e-7;
            let negative = -(i as f64) * 1e-3;
            worst = worst.max(ulps(exp(negative), libm::exp(negative)));
            worst = worst.max(ulps(exp(small), libm::exp(small)));
        }
        eprintln!("exp: worst {worst:.2} ulps from libm");
        assert!(worst <= 2.0, "worst {worst} ulps");
        assert!(exp(f64::NAN).is_nan());
        assert_eq!(exp(f64::INFINITY), f64::INFINITY);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(710.0), f64::INFINITY);
        assert_eq!(exp(-740.0), libm::exp(-740.0));
        assert_eq!(exp(-746.5), libm::exp(-746.5));
        assert_eq!(exp(-1e300), 0.0);
        assert!(exp(-708.0 + 1e-9) >= f64::MIN_POSITIVE);
    }

    /// erfc against mpmath at 20 digits (statrs' erfc is off by 1e-13 near −2).
    #[test]
    #[allow(clippy::excessive_precision)]
    fn erfc_matches_mpmath() {
        for (x, want) in [
            (0.5, 0.479_500_122_186_953_46),
            (1.0, 0.157_299_207_050_285_13),
            (2.0, 0.004_677_734_981_047_265_8),
            (3.0, 2.209_049_699_858_544_1e-5),
            (5.0, 1.537_459_794_428_034_9e-12),
            (-1.0, 1.842_700_792_949_714_9),
            (-0.3, 1.328_626_759_459_127_4),
            (26.0, 5.663_192_408_856_142_8e-296),
        ] {
            let got = erfc(x);
            assert!(
                (got / want - 1.0).abs() < 4e-16,
                "erfc({x}) = {got:e}, mpmath {want:e}"
            );
        }
    }

    /// The wrappers agree with the platform's functions to a few ulps (they are two
    /// implementations of the same functions; the bits may differ, the values may not).
    #[test]
    fn agree_with_the_platform_to_a_few_ulps() {
        let close = |a: f64, b: f64, what: &str, x: f64| {
            let tol = 4.0 * f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
            assert!(
                (a - b).abs() <= tol,
                "{what}({x}): libm {a:e}, platform {b:e}"
            );
        };
        // statrs is a third implementation, accurate to about 1e-13 (absolute near the
        // zeros of ln Γ at 1 and 2).
        let near = |a: f64, b: f64, what: &str, x: f64| {
            let tol = 1e-12 * a.abs().max(b.abs()).max(1.0);
            assert!(
                (a - b).abs() <= tol,
                "{what}({x}): libm {a:e}, statrs {b:e}"
            );
        };
        for i in 1..2000 {
            let x = (i as f64) * 0.0137 - 13.0;
            close(exp(x), x.exp(), "exp", x);
            close(sin(x), x.sin(), "sin", x);
            close(cos(x), x.cos(), "cos", x);
            close(sin_cos(x).0, x.sin(), "sin_cos.0", x);
            close(sin_cos(x).1, x.cos(), "sin_cos.1", x);
            close(tanh(x), x.tanh(), "tanh", x);
            close(hypot(x, 0.3 * x + 1.0), x.hypot(0.3 * x + 1.0), "hypot", x);
            let y = x.abs() + 1e-3;
            close(ln(y), y.ln(), "ln", y);
            close(ln_1p(y), y.ln_1p(), "ln_1p", y);
            close(log10(y), y.log10(), "log10", y);
            close(powf(y, 0.2), y.powf(0.2), "powf", y);
            near(
                ln_gamma(y),
                statrs::function::gamma::ln_gamma(y),
                "ln_gamma",
                y,
            );
        }
    }
}
