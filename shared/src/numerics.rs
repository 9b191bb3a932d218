//! The numerics fingerprint: a hash of the bits of a fixed self-test
//! (docs/method.md §1, "The same bits on every node").
//!
//! A result is a pure function of its spec only if every process that computes a part
//! of it computes the same bits. [`crate::math`] removes the node's C library from the
//! arithmetic; what is left to go wrong is the binary itself: a stale build from an
//! older commit, a different compiler or target features, a changed dependency. The
//! crate versions do not show that, so each process runs the same small computation at
//! start — SG+ draws and the quantiles behind them, a short realization of each preset
//! at a coarse step, one spectrum on the seed's grid, and a kernel density of a fixed
//! sample — and hashes the bits of every number it produced. Two processes with the
//! same fingerprint computed the same bits on all of it; the coordinator refuses work
//! from a worker whose fingerprint differs from its own (docs/api.md, "Numerics").
//!
//! The self-test takes about a tenth of a second (most of it building the seed model).

use std::collections::BTreeMap;
use std::sync::OnceLock;

use sha2::{Digest, Sha256};

use crate::math::quantile::{gamma_quantile, normal_quantile};
use crate::model::Model;
use crate::model::params::{ModelParams, ParamValue, Preset};
use crate::model::window::Window;
use crate::random::streams::{Domain, open_uniform, stream};
use crate::random::{GMatrix, realization_matrix, sg_plus::Dispersion};
use crate::stats::kde::{Bandwidth, Kde};
use crate::stats::spectrum::SpectrumPlan;

/// Changes when the self-test's content changes, so that old and new fingerprints never
/// collide by accident.
const SELF_TEST: &str = "drillid-numerics-self-test-1";

/// Hex digits of the fingerprint (64 bits of SHA-256).
pub const FINGERPRINT_LEN: usize = 16;

/// What the self-test computes, before hashing: a perturbation changes one bit of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SelfTest {
    /// The real self-test.
    Exact,
    /// The same with the last bit of its first number flipped: a process whose
    /// arithmetic differs from this build's in one ulp, for the tests of the refusal.
    OneUlpOff,
}

/// The fingerprint of this process's numerics (computed once, then cached).
pub fn fingerprint() -> &'static str {
    static CACHE: OnceLock<String> = OnceLock::new();
    CACHE.get_or_init(|| self_test(SelfTest::Exact))
}

/// Whether `s` has the shape of a fingerprint: 16 lowercase hex digits.
pub fn is_fingerprint(s: &str) -> bool {
    s.len() == FINGERPRINT_LEN && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

/// Run the self-test and hash its numbers: 16 hex digits.
pub fn self_test(mode: SelfTest) -> String {
    let mut numbers = Vec::with_capacity(1_000);
    portable_functions(&mut numbers);
    sg_plus_draws(&mut numbers);
    spectrum(&mut numbers);
    kde(&mut numbers);
    if mode == SelfTest::OneUlpOff {
        numbers[0] = f64::from_bits(numbers[0].to_bits() ^ 1);
    }
    let mut hash = Sha256::new();
    hash.update(SELF_TEST.as_bytes());
    for x in &numbers {
        hash.update(x.to_le_bytes());
    }
    for preset in [Preset::AxialTorsional, Preset::Seed] {
        hash.update(short_realization(preset));
    }
    hash.finalize()[..FINGERPRINT_LEN / 2]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Each function of [`crate::math`] at a few arguments, the hard ones included (large
/// arguments of sin and cos, the subnormal range of exp).
fn portable_functions(out: &mut Vec<f64>) {
    use crate::math;
    for x in [-745.1f64, -3.7, -0.2, 1e-300, 0.7, 2.5, 33.0, 1e6, 1e22] {
        out.extend([
            math::exp(x.min(709.0)),
            math::sin(x),
            math::cos(x),
            math::tanh(x),
        ]);
        let (s, c) = math::sin_cos(x);
        out.extend([s, c, math::hypot(x, 0.3), math::erfc(x.clamp(-10.0, 30.0))]);
        let y = x.abs();
        out.extend([
            math::ln(y),
            math::ln_1p(y),
            math::log10(y),
            math::powf(y, 0.2),
        ]);
        out.push(math::ln_gamma(y.clamp(1e-3, 1e6)));
    }
}

/// G_b of realizations 0–3 at three δ, and the two quantiles in both tails.
fn sg_plus_draws(out: &mut Vec<f64>) {
    for delta in [0.02, 0.06, 0.3] {
        let d = Dispersion::new(delta).expect("admissible");
        for i in 0..4 {
            let g = realization_matrix(Some(d), Domain::Simulation, 1, i);
            out.extend([g.g11, g.g12, g.g22]);
        }
    }
    for u in [1e-12, 0.3, 0.5, 0.97, 1.0 - 1e-9] {
        out.push(normal_quantile(u));
        out.push(gamma_quantile(416.0 + 2.0 / 3.0, u));
        out.push(gamma_quantile(3.5, u));
    }
}

/// One random realization of `preset` at Δt = 1 ms over 0–0.6 s (window 0.1–0.6 s,
/// 50 samples), as JSON.
fn short_realization(preset: Preset) -> Vec<u8> {
    let params: BTreeMap<String, ParamValue> = [
        ("dt", ParamValue::Number(1e-3)),
        ("t_end", ParamValue::Number(0.6)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let p = ModelParams::for_preset(preset, &params).expect("the self-test's parameters are valid");
    let model = Model::new(preset, p).expect("the self-test's model builds");
    let g = GMatrix {
        g11: 1.05,
        g12: -0.03,
        g22: 0.96,
    };
    let window = Window {
        t_start: 0.1,
        t_end: 0.6,
        n_t: 50,
    };
    let sim = model
        .simulate(g, &window)
        .expect("the self-test's realization runs");
    // Its JSON (floats printed to round-trip, so bit for bit): every recorded series,
    // conv_i and the solver counts, and whatever a record gains later.
    serde_json::to_vec(&sim).expect("a simulation serializes")
}

/// The spectrum of 10 000 uniform numbers on the seed's grid (100 Hz, 250 frequencies
/// of [0, 1.5] Hz: the bins of a length-16 600 DFT).
fn spectrum(out: &mut Vec<f64>) {
    let mut rng = stream(Domain::Simulation, 0x5e1f, 0);
    let x: Vec<f64> = (0..10_000).map(|_| open_uniform(&mut rng)).collect();
    let plan = SpectrumPlan::new(10_000, 100.0, (0.0, 1.5), 250).expect("the seed grid");
    out.extend(plan.modulus(&x).expect("finite samples"));
}

/// ln p(y) of the Gaussian KDE of 300 normal numbers, both bandwidth rules, at 9 points.
fn kde(out: &mut Vec<f64>) {
    let mut rng = stream(Domain::Simulation, 0x5e1f, 1);
    let sample: Vec<f64> = (0..300)
        .map(|_| normal_quantile(open_uniform(&mut rng)))
        .collect();
    for rule in [Bandwidth::Silverman, Bandwidth::SoizeCorrected] {
        let kde = Kde::new(&sample, rule).expect("a valid sample");
        for k in -4..=4 {
            out.push(kde.log_density(k as f64 * 0.9));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fingerprint_is_stable_and_shaped() {
        let a = self_test(SelfTest::Exact);
        assert!(is_fingerprint(&a), "{a}");
        assert_eq!(a, self_test(SelfTest::Exact));
        assert_eq!(a, fingerprint());
    }

    /// The control: one ulp in one number changes the fingerprint.
    #[test]
    fn one_ulp_changes_the_fingerprint() {
        assert_ne!(self_test(SelfTest::Exact), self_test(SelfTest::OneUlpOff));
    }

    #[test]
    fn shapes() {
        assert!(is_fingerprint("0123456789abcdef"));
        for bad in [
            "0123456789ABCDEF",
            "0123456789abcde",
            "0123456789abcdefa",
            "g123456789abcdef",
            "",
        ] {
            assert!(!is_fingerprint(bad), "{bad}");
        }
    }
}
