//! The observed random spectrum W of the bit speed (docs/method.md §1 step 4, seed eq. 8).
//!
//! W_k = |∫_{t_i}^{t_f} e^{−i2πf_k t} ω_bit(t) dt|, evaluated by the rectangle rule on the n_t samples
//! x_j = ω_bit(t_i + j/f_s):
//!
//! W_k = (1/f_s)·|Σ_{j<n_t} e^{−i2πf_k j/f_s} x_j|.
//!
//! The phase factor e^{−i2πf_k t_i} of the window start has modulus one, so the sum is taken with the
//! local time t_j = j/f_s and the start time never enters.
//!
//! Why a table of exact twiddles, and why this length: a length-N DFT puts its bins at m·f_s/N, so with
//! N = f_s/Δf the bins are spaced exactly Δf apart and, when f_lo is a whole number of bins m₀, bin m₀ + k
//! *is* f_k. Its twiddle for sample j is e^{−i2π·((m·j) mod N)/N}: one entry of a table of N values, the
//! index found in integer arithmetic, so no phase accumulates rounding over a long window. For the seed
//! (f_s = 100 Hz, Δf = 1.5/249 Hz) N = 16 600 ≥ n_t = 10 000. When N < n_t the samples are folded modulo N
//! (x_j added into slot j mod N), which is exact because e^{−i2πmj/N} has period N in j. When f_s/Δf is not
//! an integer (to 1e-9 relative) or f_lo is not on a bin, [`SpectrumPlan`] falls back to the direct sum with
//! a sine and cosine per term, which is also exported as [`direct_modulus`], the independent check used by
//! the tests.
//!
//! Why not an FFT: only the n_ω = 250 bins of the band are needed, so the table sum costs n_ω·n_t
//! multiply-adds (2.5·10⁶ for the seed grid, about 1 ms; docs/performance.md). An FFT computes all N bins
//! in less, but rustfft makes its twiddles with the platform's `sin` and `cos`, whose last bits depend on
//! the node's C library, and a stored spectrum must not (docs/method.md §1, "The same bits on every node"). The table is made with
//! [`crate::math::sin_cos`]. rustfft stays as a second method in the tests.

use std::f64::consts::PI;
use std::fmt;
use std::sync::Arc;

use multiversion::multiversion;

use super::error::AnalysisError;
use crate::math;

/// Relative tolerance for "f_s/Δf is an integer" and "f_lo is a whole number of bins".
const INTEGER_TOL: f64 = 1e-9;

/// Longest DFT whose twiddle table the plan will allocate (16 M values = 256 MiB); beyond it the direct sum
/// is used.
const MAX_DFT_LEN: usize = 1 << 24;

#[derive(Clone)]
enum Method {
    /// Bins `first_bin + k (mod len)` of a length-`len` DFT are exactly the requested frequencies;
    /// `twiddles[r]` = (cos, −sin)(2πr/len).
    Bins {
        len: usize,
        first_bin: usize,
        twiddles: Arc<[[f64; 2]]>,
    },
    /// O(n_t·n_ω) rectangle-rule sum, see [`direct_modulus`].
    Direct,
}

/// A reusable, thread-safe plan for the spectrum of `n_t` samples on a fixed frequency grid.
///
/// Build it once per job; `modulus` takes `&self`, so one plan can be shared by all worker threads.
#[derive(Clone)]
pub struct SpectrumPlan {
    n_t: usize,
    sample_rate_hz: f64,
    freqs: Vec<f64>,
    method: Method,
}

impl fmt::Debug for SpectrumPlan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut d = f.debug_struct("SpectrumPlan");
        d.field("n_t", &self.n_t)
            .field("sample_rate_hz", &self.sample_rate_hz)
            .field("n_freq", &self.freqs.len());
        match &self.method {
            Method::Bins { len, first_bin, .. } => d
                .field("method", &"bins")
                .field("dft_len", len)
                .field("first_bin", first_bin),
            Method::Direct => d.field("method", &"direct"),
        };
        d.finish()
    }
}

/// `Some(n)` when `x` is within `INTEGER_TOL` (relative, absolute below 1) of the non-negative integer n.
fn near_integer(x: f64) -> Option<usize> {
    if !x.is_finite() || x < -0.5 {
        return None;
    }
    let r = x.round();
    if (x - r).abs() <= INTEGER_TOL * r.max(1.0) && r <= MAX_DFT_LEN as f64 {
        Some(r as usize)
    } else {
        None
    }
}

impl SpectrumPlan {
    /// Plan the spectrum of `n_t` samples taken at `sample_rate_hz`, on the grid
    /// f_k = f_lo + k·Δf, Δf = (f_hi − f_lo)/(n_freq − 1), k = 0 … n_freq − 1.
    ///
    /// Errors: `TooFewSamples` for `n_t == 0`; `InvalidParameter` for a non-positive or non-finite rate;
    /// `BadGrid` for `n_freq < 2`, a non-finite band, `f_lo < 0` or `f_hi ≤ f_lo`.
    pub fn new(
        n_t: usize,
        sample_rate_hz: f64,
        band_hz: (f64, f64),
        n_freq: usize,
    ) -> Result<Self, AnalysisError> {
        if n_t == 0 {
            return Err(AnalysisError::TooFewSamples { n: 0 });
        }
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(AnalysisError::InvalidParameter(format!(
                "sample rate must be finite and > 0, got {sample_rate_hz}"
            )));
        }
        let (f_lo, f_hi) = band_hz;
        if !(f_lo.is_finite() && f_hi.is_finite()) || f_lo < 0.0 || f_hi <= f_lo {
            return Err(AnalysisError::BadGrid(format!(
                "frequency band must satisfy 0 <= f_lo < f_hi (finite), got [{f_lo}, {f_hi}]"
            )));
        }
        if n_freq < 2 {
            return Err(AnalysisError::BadGrid(format!(
                "need at least 2 frequencies to define the step, got {n_freq}"
            )));
        }
        let df = (f_hi - f_lo) / (n_freq - 1) as f64;
        let freqs: Vec<f64> = (0..n_freq).map(|k| f_lo + k as f64 * df).collect();

        let method = match (near_integer(sample_rate_hz / df), near_integer(f_lo / df)) {
            (Some(len), Some(first_bin)) if len >= 1 => Method::Bins {
                len,
                first_bin,
                twiddles: twiddles(len),
            },
            _ => Method::Direct,
        };
        Ok(Self {
            n_t,
            sample_rate_hz,
            freqs,
            method,
        })
    }

    /// The frequency grid f_k (Hz).
    pub fn frequencies(&self) -> &[f64] {
        &self.freqs
    }

    /// Number of samples the plan expects.
    pub fn n_t(&self) -> usize {
        self.n_t
    }

    /// Sample rate f_s (Hz).
    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// Whether the grid lies on the bins of a DFT (false: direct sum fallback).
    pub fn on_bins(&self) -> bool {
        matches!(self.method, Method::Bins { .. })
    }

    /// The DFT length N = f_s/Δf when the grid lies on its bins.
    pub fn dft_len(&self) -> Option<usize> {
        match self.method {
            Method::Bins { len, .. } => Some(len),
            Method::Direct => None,
        }
    }

    /// W_k = |Σ_j e^{−i2πf_k j/f_s} x_j|/f_s for every grid frequency.
    ///
    /// Errors: `LengthMismatch` unless `samples.len() == n_t`; `NonFinite{what: "samples[j]"}`.
    pub fn modulus(&self, samples: &[f64]) -> Result<Vec<f64>, AnalysisError> {
        if samples.len() != self.n_t {
            return Err(AnalysisError::LengthMismatch {
                expected: self.n_t,
                got: samples.len(),
            });
        }
        if let Some(j) = samples.iter().position(|x| !x.is_finite()) {
            return Err(AnalysisError::NonFinite {
                what: format!("samples[{j}]"),
            });
        }
        match &self.method {
            Method::Bins {
                len,
                first_bin,
                twiddles,
            } => {
                let (len, first_bin) = (*len, *first_bin);
                // Fold modulo len when len < n_t (exact, see module doc): one allocation per spectrum.
                let folded;
                let x = if samples.len() > len {
                    let mut buf = vec![0.0; len];
                    for chunk in samples.chunks(len) {
                        for (b, &v) in buf.iter_mut().zip(chunk) {
                            *b += v;
                        }
                    }
                    folded = buf;
                    &folded[..]
                } else {
                    samples
                };
                let fs = self.sample_rate_hz;
                Ok((0..self.freqs.len())
                    .map(|k| {
                        let (re, im) = bin_sum(x, twiddles, (first_bin + k) % len);
                        math::hypot(re, im) / fs
                    })
                    .collect())
            }
            Method::Direct => Ok(direct_modulus(samples, self.sample_rate_hz, &self.freqs)),
        }
    }
}

/// (cos, −sin)(2πr/n) for r < n: the twiddles e^{−i2πr/n} of a length-n DFT.
fn twiddles(n: usize) -> Arc<[[f64; 2]]> {
    (0..n)
        .map(|r| {
            let (s, c) = math::sin_cos(2.0 * PI * (r as f64 / n as f64));
            [c, -s]
        })
        .collect()
}

/// Samples per block of [`bin_sum`].
const BLOCK: usize = 64;

/// Lanes of the block sums.
const LANES: usize = 8;

/// Σ_j x_j e^{−i2π·m·j/n} as (re, im), with n = `twiddles.len()` and m < n, in blocks of [`BLOCK`]
/// samples: with j = bB + t, e^{−i2πmj/n} = e^{−i2πm·bB/n}·e^{−i2πmt/n}, so each block is two dot products
/// of its samples with the same B twiddles `twiddles[(m·t) mod n]` (contiguous, in lanes the compiler
/// vectorizes), turned by the block's twiddle `twiddles[(m·bB) mod n]`. Every index is integer
/// arithmetic, so no phase accumulates rounding; the order of every sum is fixed, so the result is the
/// same on every machine. Compiled for the widest vector unit the CPU has, chosen at run time (as the
/// seed step's dense products, docs/performance.md): the lanes are the source's, so the bytes are the
/// same at every width.
#[multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn bin_sum(x: &[f64], twiddles: &[[f64; 2]], m: usize) -> (f64, f64) {
    let n = twiddles.len();
    let mut cos = [0.0f64; BLOCK];
    let mut sin = [0.0f64; BLOCK];
    let mut idx = 0usize;
    for t in 0..BLOCK {
        [cos[t], sin[t]] = twiddles[idx];
        idx = (idx + m) % n;
    }
    // (m·B) mod n, the step of the block twiddle's index.
    let block_step = (m * BLOCK) % n;
    let (mut re, mut im) = (0.0f64, 0.0f64);
    let mut block_idx = 0usize;
    for chunk in x.chunks(BLOCK) {
        let (a, b) = block_dot(chunk, &cos, &sin);
        let [c, d] = twiddles[block_idx];
        re += a * c - b * d;
        im += a * d + b * c;
        block_idx += block_step;
        if block_idx >= n {
            block_idx -= n;
        }
    }
    (re, im)
}

/// (Σ_t x_t cos_t, Σ_t x_t sin_t) over the block, in [`LANES`] lanes summed in a fixed order.
#[inline(always)]
fn block_dot(x: &[f64], cos: &[f64; BLOCK], sin: &[f64; BLOCK]) -> (f64, f64) {
    let mut a = [0.0f64; LANES];
    let mut b = [0.0f64; LANES];
    let whole = x.len() / LANES * LANES;
    for ((xs, cs), ss) in x[..whole]
        .chunks_exact(LANES)
        .zip(cos.chunks_exact(LANES))
        .zip(sin.chunks_exact(LANES))
    {
        for l in 0..LANES {
            a[l] += xs[l] * cs[l];
            b[l] += xs[l] * ss[l];
        }
    }
    for t in whole..x.len() {
        a[0] += x[t] * cos[t];
        b[0] += x[t] * sin[t];
    }
    let fold = |v: [f64; LANES]| ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]));
    (fold(a), fold(b))
}

/// The O(n_t·n_ω) rectangle-rule sum W(f) = |Σ_j e^{−i2πf j/f_s} x_j|/f_s at each `freqs` value.
///
/// Independent of the FFT path (it is the check the tests use). The phase is reduced to one turn before
/// the sine/cosine (2π·frac(f·j/f_s)) so it stays accurate for long windows. No validation: non-finite
/// input gives non-finite output; use [`SpectrumPlan::modulus`] for checked input.
pub fn direct_modulus(samples: &[f64], sample_rate_hz: f64, freqs: &[f64]) -> Vec<f64> {
    freqs
        .iter()
        .map(|&f| {
            let cycles_per_sample = f / sample_rate_hz;
            let (mut re, mut im) = (0.0_f64, 0.0_f64);
            for (j, &x) in samples.iter().enumerate() {
                let turns = (cycles_per_sample * j as f64).fract();
                let (s, c) = math::sin_cos(2.0 * PI * turns);
                re += x * c;
                im -= x * s;
            }
            math::hypot(re, im) / sample_rate_hz
        })
        .collect()
}

#[cfg(test)]
// The test signals and closed forms are computed with the platform's functions: they are
// independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::stats::test_rng::TestRng;
    use rustfft::num_complex::Complex;

    const N_T: usize = 10_000;
    const FS: f64 = 100.0;

    fn seed_plan() -> SpectrumPlan {
        SpectrumPlan::new(N_T, FS, (0.0, 1.5), 250).expect("seed grid is valid")
    }

    /// max_k |a_k − b_k| / max_k |b_k|
    fn rel_err(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        a.iter()
            .zip(b)
            .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()))
            / scale
    }

    /// Closed-form Dirichlet sum D(ν) = Σ_{j<n} e^{−i2πνj/f_s}
    /// = e^{−iπν(n−1)/f_s}·sin(πνn/f_s)/sin(πν/f_s), = n when ν/f_s is an integer.
    fn dirichlet(nu: f64, n: usize, fs: f64) -> Complex<f64> {
        let x = nu / fs;
        if (x - x.round()).abs() < 1e-15 {
            return Complex::new(n as f64, 0.0);
        }
        let amp = (PI * x * n as f64).sin() / (PI * x).sin();
        Complex::from_polar(amp, -PI * x * (n as f64 - 1.0))
    }

    /// Exact finite-sum transform of A·cos(2πf₀t + φ) sampled at t_j = j/f_s:
    /// (A/(2f_s))·|e^{iφ}D(f − f₀) + e^{−iφ}D(f + f₀)|.
    fn cosine_closed_form(a: f64, f0: f64, phi: f64, freqs: &[f64]) -> Vec<f64> {
        freqs
            .iter()
            .map(|&f| {
                let z = Complex::from_polar(1.0, phi) * dirichlet(f - f0, N_T, FS)
                    + Complex::from_polar(1.0, -phi) * dirichlet(f + f0, N_T, FS);
                a / (2.0 * FS) * z.norm()
            })
            .collect()
    }

    fn cosine(a: f64, f0: f64, phi: f64) -> Vec<f64> {
        (0..N_T)
            .map(|j| a * (2.0 * PI * f0 * j as f64 / FS + phi).cos())
            .collect()
    }

    #[test]
    fn seed_grid_lies_on_the_bins_of_a_dft_of_length_16600() {
        let plan = seed_plan();
        assert!(plan.on_bins());
        assert_eq!(plan.dft_len(), Some(16_600));
        let f = plan.frequencies();
        assert_eq!(f.len(), 250);
        assert_eq!(f[0], 0.0);
        assert!((f[249] - 1.5).abs() < 1e-14);
        assert!((f[83] - 0.5).abs() < 1e-14);
    }

    /// The table sum against rustfft's FFT of the zero-padded samples (a second method,
    /// with its own twiddles): the same bins to 1e-12 of the largest.
    #[test]
    fn bin_sums_match_rustfft() {
        let plan = seed_plan();
        let mut rng = TestRng::new(0xff7);
        let x: Vec<f64> = (0..N_T).map(|_| 5.0 + rng.normal()).collect();
        let n = plan.dft_len().unwrap();
        let mut buf: Vec<Complex<f64>> = (0..n)
            .map(|j| Complex::new(x.get(j).copied().unwrap_or(0.0), 0.0))
            .collect();
        rustfft::FftPlanner::new()
            .plan_fft_forward(n)
            .process(&mut buf);
        let fft: Vec<f64> = (0..plan.frequencies().len())
            .map(|k| buf[k].norm() / FS)
            .collect();
        let e = rel_err(&plan.modulus(&x).unwrap(), &fft);
        assert!(e < 1e-12, "relative error {e}");
    }

    #[test]
    fn bin_sums_match_direct_sum_on_random_data() {
        let plan = seed_plan();
        let mut rng = TestRng::new(0x5eed);
        let x: Vec<f64> = (0..N_T)
            .map(|j| {
                let t = j as f64 / FS;
                5.0 + (2.0 * PI * 0.31 * t).sin()
                    + 0.3 * (0.011 * (j as f64).powi(2)).cos()
                    + 0.5 * rng.normal()
            })
            .collect();
        let bins = plan.modulus(&x).unwrap();
        let direct = direct_modulus(&x, FS, plan.frequencies());
        let e = rel_err(&bins, &direct);
        assert!(e < 1e-9, "relative error {e}");
    }

    #[test]
    fn sinusoid_on_bin_gives_half_amplitude_times_duration() {
        // f₀ = 83·Δf = 0.5 Hz: f₀T = 50 and 2f₀T = 100 are integers, so the finite sum is exactly A·T/2
        // at f₀ and exactly 0 at f = 0 (both Dirichlet side terms vanish).
        let plan = seed_plan();
        let (a, f0) = (2.5, plan.frequencies()[83]);
        let w = plan.modulus(&cosine(a, f0, 0.0)).unwrap();
        let t = N_T as f64 / FS;
        assert!(
            ((w[83] - a * t / 2.0) / (a * t / 2.0)).abs() < 1e-9,
            "{}",
            w[83]
        );
        assert!(w[0] < 1e-9 * a * t, "W(0) = {}", w[0]);
        let exact = cosine_closed_form(a, f0, 0.0, plan.frequencies());
        let e = rel_err(&w, &exact);
        assert!(e < 1e-9, "relative error {e}");
    }

    #[test]
    fn off_bin_sinusoid_matches_dirichlet_closed_form() {
        let plan = seed_plan();
        let (a, f0, phi) = (1.7, 0.3217, 0.9);
        let w = plan.modulus(&cosine(a, f0, phi)).unwrap();
        let exact = cosine_closed_form(a, f0, phi, plan.frequencies());
        let e = rel_err(&w, &exact);
        assert!(e < 1e-9, "relative error {e}");
    }

    #[test]
    fn constant_gives_c_times_duration_at_zero() {
        let plan = seed_plan();
        let c = 5.24;
        let w = plan.modulus(&vec![c; N_T]).unwrap();
        let t = N_T as f64 / FS;
        assert!(((w[0] - c * t) / (c * t)).abs() < 1e-12, "{}", w[0]);
    }

    #[test]
    fn nonzero_f_lo_on_a_bin_uses_the_bins() {
        // Δf = 0.05 Hz, N = 50/0.05 = 1000, f_lo = 10 bins.
        let plan = SpectrumPlan::new(1500, 50.0, (0.5, 2.0), 31).unwrap();
        assert_eq!(plan.dft_len(), Some(1000));
        let mut rng = TestRng::new(7);
        let x: Vec<f64> = (0..1500).map(|_| rng.normal() + 1.0).collect();
        let e = rel_err(
            &plan.modulus(&x).unwrap(),
            &direct_modulus(&x, 50.0, plan.frequencies()),
        );
        assert!(e < 1e-9, "relative error {e}");
    }

    #[test]
    fn short_dft_folds_samples_exactly() {
        // Δf = 1 Hz ⇒ N = 100 < n_t = 1000: folding modulo N.
        let plan = SpectrumPlan::new(1000, 100.0, (0.0, 10.0), 11).unwrap();
        assert_eq!(plan.dft_len(), Some(100));
        let mut rng = TestRng::new(11);
        let x: Vec<f64> = (0..1000).map(|_| rng.normal()).collect();
        let e = rel_err(
            &plan.modulus(&x).unwrap(),
            &direct_modulus(&x, 100.0, plan.frequencies()),
        );
        assert!(e < 1e-9, "relative error {e}");
    }

    #[test]
    fn non_integer_length_or_off_bin_start_falls_back_to_direct_sum() {
        let mut rng = TestRng::new(3);
        let x: Vec<f64> = (0..2000).map(|_| rng.normal()).collect();
        // f_s/Δf = 100·249/1.4 is not an integer.
        let p1 = SpectrumPlan::new(2000, 100.0, (0.0, 1.4), 250).unwrap();
        // N = 100/0.01 = 10 000 is an integer, but f_lo = 0.5 bin.
        let p2 = SpectrumPlan::new(2000, 100.0, (0.005, 0.995), 100).unwrap();
        for p in [p1, p2] {
            assert!(!p.on_bins(), "{p:?}");
            assert_eq!(
                p.modulus(&x).unwrap(),
                direct_modulus(&x, 100.0, p.frequencies())
            );
        }
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let plan = seed_plan();
        assert_eq!(
            plan.modulus(&vec![0.0; N_T - 1]),
            Err(AnalysisError::LengthMismatch {
                expected: N_T,
                got: N_T - 1
            })
        );
        let mut x = vec![0.0; N_T];
        x[17] = f64::NAN;
        assert_eq!(
            plan.modulus(&x),
            Err(AnalysisError::NonFinite {
                what: "samples[17]".into()
            })
        );
        assert_eq!(
            SpectrumPlan::new(0, FS, (0.0, 1.5), 250).unwrap_err(),
            AnalysisError::TooFewSamples { n: 0 }
        );
        assert!(matches!(
            SpectrumPlan::new(N_T, 0.0, (0.0, 1.5), 250),
            Err(AnalysisError::InvalidParameter(_))
        ));
        assert!(matches!(
            SpectrumPlan::new(N_T, f64::NAN, (0.0, 1.5), 250),
            Err(AnalysisError::InvalidParameter(_))
        ));
        for (band, n) in [
            ((0.0, 1.5), 1),
            ((1.5, 0.0), 250),
            ((-0.1, 1.5), 250),
            ((0.0, f64::INFINITY), 250),
        ] {
            assert!(
                matches!(
                    SpectrumPlan::new(N_T, FS, band, n),
                    Err(AnalysisError::BadGrid(_))
                ),
                "{band:?} {n}"
            );
        }
    }

    #[test]
    fn plan_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>(_: &T) {}
        let plan = seed_plan();
        assert_send_sync(&plan);
        // And it really is usable from several threads at once.
        let x: Vec<f64> = (0..N_T).map(|j| (j as f64 * 0.01).sin()).collect();
        let reference = plan.modulus(&x).unwrap();
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..4)
                .map(|_| s.spawn(|| plan.modulus(&x).unwrap()))
                .collect();
            for h in handles {
                assert_eq!(h.join().unwrap(), reference);
            }
        });
    }
}
