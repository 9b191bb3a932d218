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
    exp_in_range(x)
}

/// [`exp`] for x in (−708, 709), where it is one run of plain arithmetic without a
/// branch: the body a vector unit evaluates lane by lane ([`sum_exp`]), bit for bit the
/// same.
#[inline(always)]
fn exp_in_range(x: f64) -> f64 {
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
    // 2^k with k in [−1022, 1022] here: a normal number, built from its exponent bits
    // (outside the range, where [`exp`] does not come here, any bits: never a panic).
    let scale = f64::from_bits(((k + 1023) as u64).wrapping_shl(52));
    EXP2_J_32[j] * p * scale
}

/// Σᵢ e^{f(xᵢ)} over `xs` in index order, each term bit for bit [`exp`] of f(xᵢ) and
/// the sum the same left-to-right fold as `xs.iter().map(|&x| exp(f(x))).sum()`: the
/// same number, faster. The exponentials of a block are evaluated first, lane by lane in
/// the widest vector unit the CPU has (chosen at run time, `multiversion`; Rust never
/// contracts a product and a sum into an FMA, so every lane rounds as the scalar code
/// does), then added one after the other; an argument outside (−708, 709) gets
/// [`exp`]'s own answer. The kernel densities of the likelihood and its calibration are
/// such sums (docs/performance.md).
#[inline]
pub fn sum_exp(xs: &[f64], f: impl Fn(f64) -> f64 + Copy) -> f64 {
    const BLOCK: usize = 64;
    let mut arg = [0.0; BLOCK];
    let mut term = [0.0; BLOCK];
    let mut sum = -0.0;
    for block in xs.chunks(BLOCK) {
        let (arg, term) = (&mut arg[..block.len()], &mut term[..block.len()]);
        for (a, &x) in arg.iter_mut().zip(block) {
            *a = f(x);
        }
        exp_lanes(arg, term);
        for (t, &a) in term.iter_mut().zip(arg.iter()) {
            if !(a > -708.0 && a < 709.0) {
                *t = exp(a);
            }
        }
        for &t in term.iter() {
            sum += t;
        }
    }
    sum
}

/// `out[i] = exp_in_range(x[i])` for every i, in vector lanes.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn exp_lanes(x: &[f64], out: &mut [f64]) {
    for (o, &x) in out.iter_mut().zip(x) {
        *o = exp_in_range(x);
    }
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

// ---------------------------------------------------------------------------------------
// The digamma and trigamma functions (the Fisher information of the SG+ dispersion,
// `stats::floor`, docs/method.md §7).
//
// Both by the recurrence ψ(x) = ψ(x + 1) − 1/x, ψ₁(x) = ψ₁(x + 1) + 1/x² up to
// x ≥ POLYGAMMA_ASYMPTOTIC, then the asymptotic (Stirling) series in 1/x, whose first
// omitted term there is below 1e-17 of the value. The differences ln x − ψ(x) and
// ψ₁(x) − 1/x, which both vanish as x → ∞, are public too: written from the series they
// keep their relative precision at large x, where the subtraction of the two functions
// would cancel.

/// Where the asymptotic series take over from the recurrence.
const POLYGAMMA_ASYMPTOTIC: f64 = 10.0;

/// ln x − ψ(x) for x ≥ [`POLYGAMMA_ASYMPTOTIC`]: 1/(2x) + Σ_{k=1}^{8} B_{2k}/(2k x^{2k}),
/// in Horner form in 1/x². The first omitted term is 43867/(14364 x¹⁸) < 4e-18 at x = 10.
fn ln_minus_digamma_series(x: f64) -> f64 {
    let r = 1.0 / (x * x);
    0.5 / x
        + r * (1.0 / 12.0
            - r * (1.0 / 120.0
                - r * (1.0 / 252.0
                    - r * (1.0 / 240.0
                        - r * (1.0 / 132.0
                            - r * (691.0 / 32760.0 - r * (1.0 / 12.0 - r * (3617.0 / 8160.0))))))))
}

/// ψ₁(x) − 1/x for x ≥ [`POLYGAMMA_ASYMPTOTIC`]: 1/(2x²) + Σ_{k=1}^{8} B_{2k}/x^{2k+1}, in
/// Horner form in 1/x². The first omitted term is 43867/(798 x¹⁹) < 6e-18 at x = 10.
fn trigamma_minus_reciprocal_series(x: f64) -> f64 {
    let r = 1.0 / (x * x);
    0.5 * r
        + r / x
            * (1.0 / 6.0
                - r * (1.0 / 30.0
                    - r * (1.0 / 42.0
                        - r * (1.0 / 30.0
                            - r * (5.0 / 66.0
                                - r * (691.0 / 2730.0 - r * (7.0 / 6.0 - r * (3617.0 / 510.0))))))))
}

/// The digamma function ψ(x) = d ln Γ(x)/dx, for x > 0; NaN for x ≤ 0 or NaN.
///
/// ψ(x) = ψ(x + n) − Σ_{k<n} 1/(x + k) with the smallest n that brings x + n to 10 or
/// more, then ψ(z) = ln z − (ln z − ψ(z)) by the series. Within a few ulps of mpmath
/// (tested to 2e-15 relative away from the zero at x ≈ 1.4616, where the error is
/// absolute, about 1e-16).
pub fn digamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    let mut z = x;
    let mut shift = 0.0;
    while z < POLYGAMMA_ASYMPTOTIC {
        shift += 1.0 / z;
        z += 1.0;
    }
    (ln(z) - ln_minus_digamma_series(z)) - shift
}

/// The trigamma function ψ₁(x) = d²ln Γ(x)/dx², for x > 0; NaN for x ≤ 0 or NaN.
///
/// ψ₁(x) = Σ_{k<n} 1/(x + k)² + ψ₁(x + n) with x + n ≥ 10, then the series. Every term is
/// positive: no cancellation (tested to 2e-15 relative against mpmath).
pub fn trigamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    let mut z = x;
    let mut sum = 0.0;
    while z < POLYGAMMA_ASYMPTOTIC {
        sum += 1.0 / (z * z);
        z += 1.0;
    }
    sum + (1.0 / z + trigamma_minus_reciprocal_series(z))
}

/// ln x − ψ(x) for x > 0 (positive, ≈ 1/(2x) for large x), without the cancellation of
/// the difference at large x; NaN for x ≤ 0 or NaN.
pub fn ln_minus_digamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    if x >= POLYGAMMA_ASYMPTOTIC {
        ln_minus_digamma_series(x)
    } else {
        // Below 10 the two differ by more than 1/(2x) > 0.05 and are at most ln 10: at
        // most a few ulps are lost.
        ln(x) - digamma(x)
    }
}

/// ψ₁(x) − 1/x for x > 0 (positive, ≈ 1/(2x²) for large x), without the cancellation of
/// the difference at large x; NaN for x ≤ 0 or NaN.
pub fn trigamma_minus_reciprocal(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    if x >= POLYGAMMA_ASYMPTOTIC {
        trigamma_minus_reciprocal_series(x)
    } else {
        // Below 10 the difference is more than 1/(2x²) ≥ 0.005 and at least a twentieth
        // of ψ₁(x): at most a few ulps ×20 are lost.
        trigamma(x) - 1.0 / x
    }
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

    /// The lanes' sum is the scalar fold, bit for bit: sums of every length around the
    /// block (0 … 200), arguments across (−800, 720) with the ends (NaN, ±∞, the edges of
    /// the fast range) among them, and a transform applied as the kernel densities do.
    /// The control: the same terms added in another order (two halves) differ in the bits
    /// for many of the sums, so an equality here is not the sum being insensitive to its
    /// order.
    #[test]
    fn sum_exp_is_the_scalar_fold_bit_for_bit() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let ends = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -708.0,
            709.0,
            -707.999,
            708.999,
            0.0,
            -0.0,
        ];
        let mut reordered = 0;
        for n in 0..=200usize {
            let xs: Vec<f64> = (0..n)
                .map(|i| {
                    if i % 37 == 5 {
                        ends[i % ends.len()]
                    } else {
                        -800.0 + 1520.0 * next()
                    }
                })
                .collect();
            let top = 3.25;
            let f = |c: f64| {
                let z = (0.7 - c) * 0.125;
                -0.5 * z * z - top
            };
            let scalar: f64 = xs.iter().map(|&x| exp(f(x))).sum();
            let lanes = sum_exp(&xs, f);
            assert_eq!(
                lanes.to_bits(),
                scalar.to_bits(),
                "n = {n}: {lanes} vs {scalar}"
            );
            let plain: f64 = xs.iter().map(|&x| exp(x)).sum();
            let lanes = sum_exp(&xs, |x| x);
            assert!(
                lanes.to_bits() == plain.to_bits() || (lanes.is_nan() && plain.is_nan()),
                "n = {n}: {lanes} vs {plain}"
            );
            let small: Vec<f64> = xs.iter().map(|&x| f(x)).collect();
            let half = small.len() / 2;
            let pairwise = small[..half].iter().map(|&x| exp(x)).sum::<f64>()
                + small[half..].iter().map(|&x| exp(x)).sum::<f64>();
            reordered += usize::from(pairwise.to_bits() != scalar.to_bits());
        }
        // 32 of the 201 do here: a sum in another order would fail the test that often.
        assert!(
            reordered >= 20,
            "only {reordered} of 201 sums change with their order"
        );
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

    /// ψ and ψ₁ against mpmath (40 digits, at the f64 value of each x) to 2e-15
    /// relative, on both sides of the switch to the series at x = 10 and far beyond.
    #[test]
    #[allow(clippy::excessive_precision)]
    fn polygamma_matches_mpmath() {
        for (x, psi, psi1) in [
            (1e-8, -1.0000000057721564636e+8, 10000000000000001.226),
            (0.001, -1000.5755719318102797, 1000001.6425331958273),
            (0.1, -10.423754940411076232, 101.4332991507927477),
            (0.5, -1.9635100260214234794, 4.9348022005446793094),
            (1.0, -0.57721566490153286061, 1.6449340668482264365),
            (2.5, 0.70315664064524318723, 0.49035775610023486497),
            (7.3, 1.9178203356379860723, 0.14679576813142710199),
            (9.99, 2.250700372831201122, 0.10527695014824178439),
            (10.0, 2.2517525890667211076, 0.10516633568168574612),
            (33.25, 3.4889418035209386936, 0.030531979535421604308),
            (416.5, 6.0306855010308669494, 0.002403844996301152917),
            (1e4, 9.2102903711428494036, 0.00010000500016666666633),
            (1e8, 18.420680738952365464, 1.0000000050000000167e-8),
            (1e12, 27.631021115928048208, 1.0000000000005e-12),
        ] {
            let (d, t) = (digamma(x), trigamma(x));
            assert!(
                (d / psi - 1.0).abs() < 2e-15,
                "digamma({x}) = {d:e}, mpmath {psi:e}"
            );
            assert!(
                (t / psi1 - 1.0).abs() < 2e-15,
                "trigamma({x}) = {t:e}, mpmath {psi1:e}"
            );
        }
        // At the zero x₀ of ψ the error can only be absolute: ψ(x₀) = −1.367e-16 (mpmath).
        assert!(digamma(1.461_632_144_968_362_2).abs() < 5e-16);
    }

    /// The closed forms: ψ(1) = −γ, ψ(½) = −γ − 2 ln 2, ψ₁(1) = π²/6, ψ₁(½) = π²/2 (to 8
    /// ulps); the recurrences ψ(x + 1) = ψ(x) + 1/x and ψ₁(x + 1) = ψ₁(x) − 1/x² (to 4e-15
    /// relative); NaN outside x > 0.
    #[test]
    fn polygamma_closed_forms_and_recurrence() {
        use std::f64::consts::{LN_2, PI};
        const EULER_GAMMA: f64 = 0.577_215_664_901_532_9;
        let ulps = |a: f64, b: f64| (a - b).abs() / (b.abs() * f64::EPSILON);
        let closed = [
            ulps(digamma(1.0), -EULER_GAMMA),
            ulps(digamma(0.5), -EULER_GAMMA - 2.0 * LN_2),
            ulps(trigamma(1.0), PI * PI / 6.0),
            ulps(trigamma(0.5), PI * PI / 2.0),
        ];
        eprintln!("closed forms: {closed:?} ulps");
        // ψ(1) = ln 10 − (ln − ψ)(10) − H₉ loses ≈ log₂(2.8/0.58) bits to the cancellation.
        assert!(closed.iter().all(|&u| u <= 8.0), "{closed:?}");
        for x in [
            0.013, 0.37, 1.0, 2.9, 8.5, 9.5, 9.999, 10.0, 17.25, 480.0, 3e5,
        ] {
            let (d0, d1) = (digamma(x), digamma(x + 1.0));
            assert!(
                ((d1 - d0) - 1.0 / x).abs() <= 4e-15 * d0.abs().max(d1.abs()),
                "digamma recurrence at {x}: {d0} → {d1}"
            );
            let (t0, t1) = (trigamma(x), trigamma(x + 1.0));
            assert!(
                (t0 - (t1 + 1.0 / (x * x))).abs() <= 4e-15 * t0,
                "trigamma recurrence at {x}: {t0} → {t1}"
            );
        }
        for bad in [0.0, -0.5, -3.0, f64::NAN, f64::NEG_INFINITY] {
            assert!(digamma(bad).is_nan() && trigamma(bad).is_nan());
            assert!(ln_minus_digamma(bad).is_nan() && trigamma_minus_reciprocal(bad).is_nan());
        }
        assert_eq!(trigamma(f64::INFINITY), 0.0);
    }

    /// ψ against statrs (Algorithm AS 103, a second implementation, about 1e-15), to
    /// 1e-12 relative (absolute below |ψ| = 1, across the zero near 1.46), on 3000
    /// points of (1e-5, 3000) (measured 2.9e-15); ψ₁ against the eighth-order central
    /// difference of ψ with the step h = x/100, to 1e-12 relative (measured 1.6e-13; the difference is
    /// good to a few 1e-13: rounding ≈ 2·ulp(ψ)/h, truncation h⁸|ψ⁽⁹⁾|/630, at most
    /// 9!/(630·100⁸) = 6e-14 relative where ψ ≈ −1/x).
    #[test]
    fn digamma_matches_statrs_and_trigamma_its_derivative() {
        let mut worst_statrs = 0.0f64;
        let mut worst_derivative = 0.0f64;
        for i in 0..3000 {
            let x = 1e-5 * (3e8f64).powf(i as f64 / 2999.0);
            let (d, want) = (digamma(x), statrs::function::gamma::digamma(x));
            worst_statrs = worst_statrs.max((d - want).abs() / want.abs().max(1.0));
            let h = x / 100.0;
            let f = |k: f64| digamma(x + k * h);
            // The eighth-order central difference.
            let derivative = ((4.0 / 5.0) * (f(1.0) - f(-1.0)) - (1.0 / 5.0) * (f(2.0) - f(-2.0))
                + (4.0 / 105.0) * (f(3.0) - f(-3.0))
                - (1.0 / 280.0) * (f(4.0) - f(-4.0)))
                / h;
            let t = trigamma(x);
            worst_derivative = worst_derivative.max((t / derivative - 1.0).abs());
        }
        eprintln!(
            "digamma vs statrs: worst {worst_statrs:.1e}; trigamma vs dψ/dx: worst {worst_derivative:.1e}"
        );
        assert!(worst_statrs <= 1e-12, "digamma vs statrs {worst_statrs:e}");
        assert!(
            worst_derivative <= 1e-12,
            "trigamma vs the derivative of digamma {worst_derivative:e}"
        );
    }

    /// ln x − ψ(x) and ψ₁(x) − 1/x: equal to the plain differences where those do not
    /// cancel (to 1e-14 relative below 10, 1e-12 up to 100), and to the leading terms
    /// 1/(2x) + 1/(12x²) and 1/(2x²) + 1/(6x³) at large x, where the plain differences
    /// have lost every digit.
    #[test]
    fn differences_without_cancellation() {
        for x in [0.02, 0.7, 3.0, 9.9, 10.0, 12.5, 40.0, 99.0] {
            let tol = if x < 10.0 { 1e-14 } else { 1e-12 };
            let a = ln_minus_digamma(x);
            assert!((a / (ln(x) - digamma(x)) - 1.0).abs() < tol, "x = {x}: {a}");
            let b = trigamma_minus_reciprocal(x);
            assert!(
                (b / (trigamma(x) - 1.0 / x) - 1.0).abs() < tol,
                "x = {x}: {b}"
            );
        }
        for x in [1e6, 1e9, 1e13] {
            let a = ln_minus_digamma(x);
            assert!((a / (0.5 / x + 1.0 / (12.0 * x * x)) - 1.0).abs() < 1e-15);
            let b = trigamma_minus_reciprocal(x);
            assert!((b / (0.5 / (x * x) + 1.0 / (6.0 * x * x * x)) - 1.0).abs() < 1e-15);
        }
    }
}
