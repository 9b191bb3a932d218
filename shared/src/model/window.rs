//! The observation window of a realization: the interval [t_start, t_end) of the
//! simulated history that is sampled, and its check against the model's time step
//! (docs/method.md §1, step 3; decision D14 of docs/model.md).

use serde::{Deserialize, Serialize};

use super::SimulationError;

/// The observation window [t_start, t_end) sampled at n_t instants t_k = t_start + kΔs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// Start of the window t_i, s (`analysis.t_window[0]`).
    pub t_start: f64,
    /// End of the window t_f, s (`analysis.t_window[1]`); the last sample is at
    /// t_end − Δs.
    pub t_end: f64,
    /// Number of samples n_t (`analysis.n_t`).
    pub n_t: usize,
}

impl Default for Window {
    /// The seed's window (D14): [150, 250] s, 10 000 samples (100 Hz).
    fn default() -> Self {
        Window {
            t_start: 150.0,
            t_end: 250.0,
            n_t: 10_000,
        }
    }
}

impl Window {
    /// The sample interval Δs = (t_f − t_i)/n_t, s.
    pub fn sample_interval(&self) -> f64 {
        (self.t_end - self.t_start) / self.n_t as f64
    }

    /// The sampling rate 1/Δs, Hz.
    pub fn sample_rate(&self) -> f64 {
        1.0 / self.sample_interval()
    }

    /// Check the window against the model's simulated time and step; returns the step
    /// index of the first sample and the stride in steps.
    pub fn steps(&self, t_sim: f64, dt: f64) -> Result<(u64, u64), SimulationError> {
        let bad = |m: String| Err(SimulationError::Window(m));
        if !(self.t_start.is_finite() && self.t_end.is_finite()) || self.t_start < 0.0 {
            return bad(format!(
                "t_window [{}, {}] must be finite and start at t >= 0",
                self.t_start, self.t_end
            ));
        }
        if self.t_end <= self.t_start {
            return bad(format!(
                "t_window [{}, {}] must end after it starts",
                self.t_start, self.t_end
            ));
        }
        if self.t_end > t_sim * (1.0 + 1e-12) {
            return bad(format!(
                "t_window ends at {} s, past the simulated time t_end = {} s",
                self.t_end, t_sim
            ));
        }
        if self.n_t < 16 {
            return bad(format!(
                "n_t = {} is too few samples (need >= 16)",
                self.n_t
            ));
        }
        let whole = |x: f64| (x - x.round()).abs() <= 1e-6 * x.abs().max(1.0);
        let first = self.t_start / dt;
        let stride = self.sample_interval() / dt;
        if !whole(first) || !whole(stride) || stride.round() < 1.0 {
            return bad(format!(
                "the window start ({} s) and the sample interval ({} s) must be whole multiples of dt = {} s",
                self.t_start,
                self.sample_interval(),
                dt
            ));
        }
        Ok((first.round() as u64, stride.round() as u64))
    }
}
