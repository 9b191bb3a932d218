//! A band-limited resampler: a uniformly sampled record evaluated at arbitrary instants
//! (the window's, docs/method.md §4, "A record's resampler") by a Kaiser-windowed sinc.
//!
//! The record has `rate` samples per second from its first sample; the targets are any
//! instants (the job's window, on the simulation's clock, from any offset). Let f_N be the
//! lower of the two Nyquist frequencies, the record's and the targets' (`target_rate` / 2).
//! The filter passes [0, f_p] with f_p = [`PASSBAND`] × f_N and stops [f_N, ∞): content
//! above the targets' Nyquist frequency is removed before it can alias (the
//! anti-alias filter of a rate that goes down), and the record's images above its own
//! Nyquist frequency are removed (the interpolation filter of a rate that goes up). The
//! kernel is the ideal low-pass of cut-off f_c = (f_p + f_N)/2 times a Kaiser window of
//! half-width T:
//!
//! h(τ) = 2f_c sinc(2f_c τ) · I₀(β √(1 − (τ/T)²)) / I₀(β),  |τ| ≤ T,
//!
//! and the value at t is Σ_j h(t − t_j)/rate · x_j over the samples within T of t, divided by the sum of
//! the same weights (so a constant record is returned exactly: the mean of a bit speed, ~10 rad/s, is most of
//! its value). β and T come from Kaiser's design formulas for a stop-band attenuation of [`ATTENUATION_DB`]:
//! β = 0.1102 (A − 8.7), and a length 2T = (A − 7.95) / (14.36 (f_N − f_p)) seconds; the ripple of the pass
//! and stop bands is then about 10^(−A/20). The tests measure both on analytic sinusoids.
//!
//! Why a hand-written evaluator and not a resampling crate (rubato and its kin): those compute their sinc
//! tables with the platform's `f64::sin`, whose last bits depend on the node's C library, and a stored
//! number must not (docs/method.md §1, "The same bits on every node"); and they resample by a fixed ratio
//! from the first sample, where the window's instants fall anywhere on the record's clock. Here the sine is
//! [`crate::math::sin`] (libm) and I₀ is its power series, arithmetic only.

use std::f64::consts::PI;

use crate::math;

/// The passband's edge as a fraction of the lower Nyquist frequency.
pub const PASSBAND: f64 = 0.8;

/// The stop-band attenuation the Kaiser window is designed for, dB.
pub const ATTENUATION_DB: f64 = 200.0;

/// 1/k² for k = 1 … 127 (the Bessel series' ratios, so that its terms cost a multiplication and not a
/// division; each entry is the correctly rounded quotient, the same on every node).
const INV_SQUARES: [f64; 128] = {
    let mut t = [0.0; 128];
    let mut k = 1;
    while k < 128 {
        t[k] = 1.0 / ((k * k) as f64);
        k += 1;
    }
    t
};

/// The modified Bessel function of the first kind, order 0: I₀(x) = Σ_k ((x/2)^k / k!)², summed until a
/// term no longer changes the sum (all terms are positive: no cancellation). For the Kaiser window's
/// arguments, 0 ≤ x ≤ β ≈ 21, at most about 45 terms; the series is cut at 127 terms, which holds every
/// x ≤ 100 to the last bit.
pub fn bessel_i0(x: f64) -> f64 {
    let q = 0.25 * x * x;
    let mut term = 1.0;
    let mut sum = 1.0;
    for inv in &INV_SQUARES[1..] {
        term *= q * inv;
        let next = sum + term;
        if next == sum {
            break;
        }
        sum = next;
    }
    sum
}

/// The filter for a record of `rate` samples per second read at instants `target_rate` apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Resampler {
    /// The record's sample rate, Hz.
    rate: f64,
    /// The passband's edge f_p, Hz.
    passband: f64,
    /// The stop-band's edge, the lower Nyquist frequency f_N, Hz.
    stopband: f64,
    /// The cut-off (f_p + f_N)/2, Hz.
    cutoff: f64,
    /// The kernel's half-width T, s.
    half_width: f64,
    /// The Kaiser window's β.
    beta: f64,
    /// I₀(β).
    i0_beta: f64,
}

impl Resampler {
    /// The filter of a record sampled at `rate` Hz read at instants `target_rate` Hz apart (both finite
    /// and > 0).
    pub fn new(rate: f64, target_rate: f64) -> Resampler {
        let stopband = 0.5 * rate.min(target_rate);
        let passband = PASSBAND * stopband;
        let a = ATTENUATION_DB;
        let beta = 0.1102 * (a - 8.7);
        let half_width = (a - 7.95) / (2.0 * 14.36 * (stopband - passband));
        Resampler {
            rate,
            passband,
            stopband,
            cutoff: 0.5 * (passband + stopband),
            half_width,
            beta,
            i0_beta: bessel_i0(beta),
        }
    }

    /// The passband's edge f_p, Hz.
    pub fn passband_hz(&self) -> f64 {
        self.passband
    }

    /// Where the stop-band begins (the lower Nyquist frequency), Hz.
    pub fn stopband_hz(&self) -> f64 {
        self.stopband
    }

    /// How far beyond an instant the record must reach on each side, s: the kernel's half-width
    /// plus one sample.
    pub fn margin_s(&self) -> f64 {
        self.half_width + 1.0 / self.rate
    }

    /// The samples each instant reads: about 2 T × rate (a number: a record's rate is the
    /// user's, and so may be absurd; the job refuses too many, `limits::MAX_RESAMPLE_TAPS`).
    pub fn taps(&self) -> f64 {
        2.0 * self.half_width * self.rate + 1.0
    }

    /// The weights of the instant `x` (in samples of the record from its first one, fractional) into
    /// `weights` (normalized to sum 1), for the samples `first ..` of a record of `n` samples; returns
    /// `first`. Samples beyond the record are left out (the caller checks the margin).
    fn weights(&self, x: f64, n: usize, weights: &mut Vec<f64>) -> usize {
        let reach = self.half_width * self.rate;
        let lo = (x - reach).ceil().max(0.0) as usize;
        let hi = ((x + reach).floor().max(0.0) as usize).min(n - 1);
        weights.clear();
        let two_fc = 2.0 * self.cutoff;
        let mut sum = 0.0;
        for j in lo..=hi {
            let tau = (x - j as f64) / self.rate;
            let u = two_fc * tau;
            let sinc = if u == 0.0 {
                1.0
            } else {
                math::sin(PI * u) / (PI * u)
            };
            let r = tau / self.half_width;
            let w = bessel_i0(self.beta * (1.0 - r * r).max(0.0).sqrt()) / self.i0_beta;
            let h = two_fc * sinc * w / self.rate;
            weights.push(h);
            sum += h;
        }
        for h in weights.iter_mut() {
            *h /= sum;
        }
        lo
    }

    /// Each of `columns` (samples of one record at `rate` from `t_first`, all of one length) at each of
    /// `instants` (on the same clock). An instant's weights are computed once for every column.
    pub fn resample(&self, columns: &[&[f64]], t_first: f64, instants: &[f64]) -> Vec<Vec<f64>> {
        let n = columns.first().map_or(0, |c| c.len());
        let mut out: Vec<Vec<f64>> = columns
            .iter()
            .map(|_| Vec::with_capacity(instants.len()))
            .collect();
        if n == 0 {
            return out;
        }
        let mut weights = Vec::with_capacity((self.taps() as usize).min(n) + 2);
        for &t in instants {
            let first = self.weights((t - t_first) * self.rate, n, &mut weights);
            for (column, values) in out.iter_mut().zip(columns) {
                let v: f64 = weights
                    .iter()
                    .zip(&values[first..])
                    .map(|(w, x)| w * x)
                    .sum();
                column.push(v);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The window's instants from `t0`, `n` of them at `rate`.
    fn instants(t0: f64, rate: f64, n: usize) -> Vec<f64> {
        (0..n).map(|k| t0 + k as f64 / rate).collect()
    }

    /// sin(2πft + φ) at `rate` Hz from `t0`, `n` samples.
    fn sine(f: f64, phase: f64, t0: f64, rate: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|k| math::sin(2.0 * PI * f * (t0 + k as f64 / rate) + phase))
            .collect()
    }

    /// The largest |resampled − analytic| of a unit sinusoid of `f` Hz (0 when it is in the stop-band:
    /// then the largest |resampled|), recorded at `rate` from t = 3.1 s and read at 1 000 instants of
    /// `target_rate` from t = 7.0 s.
    fn error(f: f64, rate: f64, target_rate: f64, stop: bool) -> f64 {
        let r = Resampler::new(rate, target_rate);
        let (t0, start, n_t) = (3.1, 7.0, 1000);
        let n = ((start - t0 + n_t as f64 / target_rate + 3.0 * r.margin_s()) * rate) as usize;
        let phase = 0.3 + f;
        let x = sine(f, phase, t0, rate, n);
        let at = instants(start, target_rate, n_t);
        let y = &r.resample(&[&x], t0, &at)[0];
        y.iter()
            .zip(&at)
            .map(|(y, t)| {
                let want = if stop {
                    0.0
                } else {
                    math::sin(2.0 * PI * f * t + phase)
                };
                (y - want).abs()
            })
            .fold(0.0, f64::max)
    }

    /// The values of `v` in scientific notation.
    fn sci(v: &[f64]) -> String {
        v.iter()
            .map(|x| format!("{x:.2e}"))
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// I₀ against values to 16 digits (mpmath at 30 digits).
    #[test]
    fn bessel_i0_has_its_values() {
        for (x, want) in [
            (0.0, 1.0),
            (1.0, 1.266_065_877_752_008_3),
            (5.0, 27.239_871_823_604_447),
            (21.0, 115_513_961.922_158_06),
        ] {
            let got = bessel_i0(x);
            assert!(
                ((got - want) / want).abs() < 1e-14,
                "I0({x}) = {got}, want {want}"
            );
        }
    }

    /// The measured passband ripple and stop-band attenuation (docs/method.md §4): a record at 137 Hz read
    /// at 100 Hz (f_N = 50 Hz, passband to 40 Hz), and one at 40 Hz read at 100 Hz (f_N = 20 Hz, passband
    /// to 16 Hz: there the stop-band is the record's images, tested through the passband's error).
    #[test]
    fn passband_ripple_and_stopband_attenuation_are_measured() {
        let (rate, target) = (137.0, 100.0);
        let r = Resampler::new(rate, target);
        assert_eq!((r.passband_hz(), r.stopband_hz()), (40.0, 50.0));
        let pass: Vec<f64> = [
            0.0, 0.05, 0.23, 1.0, 1.5, 5.0, 10.0, 20.0, 30.0, 35.0, 38.0, 40.0,
        ]
        .iter()
        .map(|&f| error(f, rate, target, false))
        .collect();
        let ripple = pass.iter().copied().fold(0.0, f64::max);
        let stop: Vec<f64> = [50.0, 51.0, 53.0, 55.0, 60.0, 65.0, 68.0]
            .iter()
            .map(|&f| error(f, rate, target, true))
            .collect();
        let leak = stop.iter().copied().fold(0.0, f64::max);
        let ripple_db = 20.0 * math::log10(1.0 + ripple);
        let attenuation_db = -20.0 * math::log10(leak);
        eprintln!(
            "137 Hz -> 100 Hz: passband ripple {ripple:.3e} ({ripple_db:.3e} dB), \
             stop-band attenuation {attenuation_db:.1} dB; per frequency: {} / {}",
            sci(&pass),
            sci(&stop)
        );
        assert!(ripple < 1e-9, "ripple {ripple:e}: {}", sci(&pass));
        assert!(
            attenuation_db >= 190.0,
            "{attenuation_db} dB: {}",
            sci(&stop)
        );
        // Within the analysis band and below 5 Hz, the error is the ripple's, 10^(−A/20).
        assert!(pass[..6].iter().all(|&e| e < 1e-10), "{}", sci(&pass));

        // Up: a 40 Hz record read at 100 Hz; the images at 40 − f Hz must not show.
        let up: Vec<f64> = [0.0, 0.5, 1.5, 5.0, 10.0, 15.0, 16.0]
            .iter()
            .map(|&f| error(f, 40.0, 100.0, false))
            .collect();
        eprintln!("40 Hz -> 100 Hz: largest error per frequency {}", sci(&up));
        assert!(up.iter().all(|&e| e < 1e-9), "{}", sci(&up));
    }

    /// A constant is returned exactly (to rounding): the weights sum to 1.
    #[test]
    fn a_constant_is_returned() {
        let r = Resampler::new(137.0, 100.0);
        let x = vec![10.0; 2000];
        let y = &r.resample(&[&x], 0.5, &instants(2.0, 100.0, 500))[0];
        assert!(y.iter().all(|v| (v - 10.0).abs() < 1e-13), "{y:?}");
    }
}
