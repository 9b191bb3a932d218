//! One realization: with G_b drawn for (δ, i) ([`crate::random::realization_matrix`]),
//! integrate the model over 0 … t_f with that G_b fixed, and observe the window
//! (docs/method.md §1, steps 1–3 and 5).
//!
//! Samples are taken exactly at step ends (the sample interval and the window start
//! must be whole numbers of Δt), so no interpolation enters the observation and a
//! halved step cannot move a sample.

use serde::{Deserialize, Serialize};

use super::Model;
use super::bit_rock::TuckerWang;
use super::newmark::{
    ExplicitForce, FixedPoint, Newmark, NoExplicitForce, PointLaw, SolverStats, StepError,
};
use crate::random::GMatrix;

/// The observation window [t_start, t_end) sampled at n_t instants t_k = t_start + kΔs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Window {
    pub t_start: f64,
    pub t_end: f64,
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

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimulationError {
    #[error("window: {0}")]
    Window(String),
    #[error(transparent)]
    Step(#[from] StepError),
    /// The solve failed at the model's step and at every finer step tried, the last `dt`.
    #[error("{reason}")]
    Unfinished { reason: String, dt: f64 },
}

impl Window {
    pub fn sample_interval(&self) -> f64 {
        (self.t_end - self.t_start) / self.n_t as f64
    }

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

/// The time series of the window (what the seed's figures 1, 2 and 4 need).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub time: Vec<f64>,
    /// ω_bit(t), rad/s — the observation of the identification.
    pub omega_bit: Vec<f64>,
    /// Total rotation of the bit θ_bit = Ωt + twist, rad.
    pub theta_bit: Vec<f64>,
    /// Axial displacement of the bit from the prestressed position, m.
    pub bit_displacement: Vec<f64>,
    /// Axial speed of the bit, m/s.
    pub bit_speed: Vec<f64>,
    /// Axial speed at x_observe (700 m by default), m/s.
    pub speed_at_observe: Vec<f64>,
    /// Weight on bit, N (−f_x).
    pub wob: Vec<f64>,
    /// Torque on bit, N m (−t_x).
    pub tob: Vec<f64>,
    /// Rate of penetration, m/s: the bit's axial speed while it is on bottom, else 0.
    pub rop: Vec<f64>,
}

impl Record {
    /// Whether the bit sticks or turns backwards in the window: ω_bit ≤ 0 at some sample.
    pub fn sticks(&self) -> bool {
        self.omega_bit.iter().any(|&w| w <= 0.0)
    }
}

/// The outcome of one simulated history.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Simulation {
    pub g: GMatrix,
    pub record: Record,
    /// conv_i = ∫ ‖U‖² dt over the window (rectangle rule on the samples), with U the
    /// response around the prestressed state: u_d and the twist θ − Ωt.
    pub conv: f64,
    pub stats: SolverStats,
}

/// The deterministic or random bit law of one realization.
struct RealizationLaw {
    law: TuckerWang,
    g: GMatrix,
}

impl PointLaw for RealizationLaw {
    fn load(&self, v: [f64; 2]) -> super::bit_rock::BitLoad {
        self.law.load(&self.g, v[0], v[1])
    }
}

impl Model {
    /// Integrate 0 … window.t_end with the bit law of matrix `g`, observing the window.
    ///
    /// The `seed` preset integrates its explicit forces (impacts, rubbing, f_KE, f_SE,
    /// the non-diagonal fluid terms) by the fixed point of §3.6; `axial-torsional` has
    /// none and takes the single implicit solve per step.
    pub fn simulate(&self, g: GMatrix, window: &Window) -> Result<Simulation, SimulationError> {
        self.integrate(g, window, self.params.dt)
    }

    /// [`Model::simulate`] with the time step `dt` instead of the model's own (a re-run at
    /// a finer step; the window must still fall on whole steps).
    pub fn simulate_at(
        &self,
        g: GMatrix,
        window: &Window,
        dt: f64,
    ) -> Result<Simulation, SimulationError> {
        self.integrate(g, window, dt)
    }

    /// [`Model::simulate`], re-run from t = 0 at Δt/2, Δt/4, … up to `max_refinements`
    /// times while the solve fails — the same sequence wherever it runs, so the outcome stays
    /// a pure function of (model, g, window). Returns the history and the finer step it
    /// took (None at the model's Δt); `Unfinished` when every step failed.
    pub fn simulate_refined(
        &self,
        g: GMatrix,
        window: &Window,
    ) -> Result<(Simulation, Option<f64>), SimulationError> {
        let mut dt = self.params.dt;
        let mut refinements = 0;
        loop {
            match self.simulate_at(g, window, dt) {
                Ok(sim) => return Ok((sim, (refinements > 0).then_some(dt))),
                Err(SimulationError::Step(e)) => {
                    if refinements < self.params.max_refinements as u32 {
                        refinements += 1;
                        dt *= 0.5;
                        continue;
                    }
                    return Err(SimulationError::Unfinished {
                        reason: format!(
                            "{e} (at dt = {dt:e} s, after {refinements} re-runs at half the step)"
                        ),
                        dt,
                    });
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// The integration itself, with the explicit forces of the model if it has any.
    pub(crate) fn integrate(
        &self,
        g: GMatrix,
        window: &Window,
        dt: f64,
    ) -> Result<Simulation, SimulationError> {
        match &self.forces {
            Some(f) => self.integrate_with(g, window, dt, &mut f.work()),
            None => self.integrate_with(g, window, dt, &mut NoExplicitForce),
        }
    }

    fn integrate_with(
        &self,
        g: GMatrix,
        window: &Window,
        dt: f64,
        forces: &mut impl ExplicitForce,
    ) -> Result<Simulation, SimulationError> {
        let p = &self.params;
        let (first, stride) = window.steps(p.t_end, dt)?;
        let last = first + stride * (window.n_t as u64 - 1);
        let law = RealizationLaw { law: self.law, g };
        let mut nm = Newmark::new(
            &self.system,
            dt,
            p.newmark_beta,
            p.newmark_gamma,
            p.max_halvings as u32,
        )
        .with_fixed_point(FixedPoint {
            tol: p.fixed_point_tol,
            max_iter: p.fixed_point_max_iter as u32,
        });
        let n = self.n_modes();
        let mut state =
            nm.initial_state_with(vec![0.0; n], self.initial_velocity.clone(), &law, forces);
        let mut rec = Record::default();
        let mut norm2 = Vec::with_capacity(window.n_t);
        let mut next = first;
        let sys = &self.system;
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        for step in 0..=last {
            if step > 0 {
                nm.step_with(&mut state, &law, forces)?;
            }
            if step == next {
                let t = step as f64 * dt;
                let b = state.bit;
                rec.time.push(t);
                rec.omega_bit.push(state.v_bit[1]);
                rec.theta_bit.push(p.omega * t + dot(&sys.bit[1], &state.q));
                rec.bit_displacement.push(dot(&sys.bit[0], &state.q));
                rec.bit_speed.push(state.v_bit[0]);
                rec.speed_at_observe.push(dot(&self.observe_row, &state.qd));
                rec.wob.push(-b.f_x);
                rec.tob.push(-b.t_x);
                rec.rop.push(if b.on_bottom { state.v_bit[0] } else { 0.0 });
                let q = nalgebra::DVectorView::from_slice(&state.q, n);
                norm2.push(q.dot(&(&self.gram * q)));
                next += stride;
            }
        }
        if rec.omega_bit.iter().any(|w| !w.is_finite()) {
            return Err(StepError::NonFinite { t: window.t_end }.into());
        }
        let conv = norm2.iter().sum::<f64>() * window.sample_interval();
        Ok(Simulation {
            g,
            record: rec,
            conv,
            stats: nm.stats(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::{ModelParams, ParamValue, Preset};
    use std::collections::BTreeMap;

    fn model(overrides: &[(&str, ParamValue)]) -> Model {
        let o: BTreeMap<String, ParamValue> = overrides
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect();
        let p = ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap();
        Model::new(Preset::AxialTorsional, p).unwrap()
    }

    fn num(v: f64) -> ParamValue {
        ParamValue::Number(v)
    }

    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len() as f64
    }

    /// docs/model.md §10.1 on the seed's set-up (Δt = 5e-5, window 150–250 s):
    /// the top rotation is imposed, so the bit turns at Ω on average; the hook load
    /// is constant, so the rock carries f_c on average.
    #[test]
    fn deterministic_run_keeps_the_exact_invariants() {
        let m = model(&[]);
        let w = Window::default();
        let sim = m.simulate(GMatrix::IDENTITY, &w).unwrap();
        let r = &sim.record;
        let omega = mean(&r.omega_bit);
        let wob = mean(&r.wob);
        assert!(
            (omega - m.params.omega).abs() < 0.01 * m.params.omega,
            "mean omega_bit {omega}"
        );
        assert!(
            (wob - m.params.f_c).abs() < 0.01 * m.params.f_c,
            "mean WOB {wob}"
        );
        // The string drills: the bit moves down on average and never stops turning
        // (the stable, no-stick regime the seed considers).
        assert!(mean(&r.rop) > 0.0);
        assert!(r.omega_bit.iter().all(|w| *w > 0.0));
        assert_eq!(
            sim.stats.n_steps,
            (w.t_end / m.params.dt).round() as u64 - 200
        );
        // Mean ROP is the same at every depth: the bit and x = 700 m move together.
        let drift_700 = mean(&r.speed_at_observe);
        assert!(
            (drift_700 - mean(&r.bit_speed)).abs() < 0.02 * mean(&r.bit_speed),
            "{drift_700}"
        );
    }

    /// §10.1 on the `seed` preset (all lateral families and explicit forces on), over a
    /// window short enough for a test: deterministic run at Δt = 5e-4 (the Δt study of
    /// ARCHITECTURE.md puts its spectrum within 1e-3 of Δt = 5e-5), window 20–60 s (about
    /// nine periods of the 0.23 Hz torsional oscillation). Measured: mean ω_bit 5.23876
    /// rad/s (−0.02 % of Ω; ω_bit swings over [2.07, 8.52] rad/s), mean WOB 99 999.0 N
    /// (−0.001 % of f_c). Asserted: 1 % and 0.1 %. The mean of ω_bit over a window is
    /// Ω + Δθ̃/T exactly, so a drift of the twist (a wrong torque balance) fails it.
    #[test]
    fn seed_deterministic_run_keeps_the_exact_invariants() {
        let o: BTreeMap<String, ParamValue> = [("t_end", 60.0), ("dt", 5e-4)]
            .iter()
            .map(|(k, v)| (k.to_string(), ParamValue::Number(*v)))
            .collect();
        let m = Model::new(
            Preset::Seed,
            ModelParams::for_preset(Preset::Seed, &o).unwrap(),
        )
        .unwrap();
        let w = Window {
            t_start: 20.0,
            t_end: 60.0,
            n_t: 4_000,
        };
        let sim = m.simulate(GMatrix::IDENTITY, &w).unwrap();
        let r = &sim.record;
        let (omega, wob) = (mean(&r.omega_bit), mean(&r.wob));
        eprintln!(
            "seed: mean omega_bit {omega}, mean WOB {wob}, {:?}",
            sim.stats
        );
        assert!(
            (omega - m.params.omega).abs() < 0.01 * m.params.omega,
            "mean omega_bit {omega}"
        );
        assert!(
            (wob - m.params.f_c).abs() < 1e-3 * m.params.f_c,
            "mean WOB {wob}"
        );
        // It oscillates (the self-excited torsional mode), drills and never sticks.
        let (lo, hi) = r
            .omega_bit
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(lo > 0.0 && hi - lo > 1.0, "omega_bit in [{lo}, {hi}]");
        assert!(mean(&r.rop) > 0.0);
        assert_eq!(sim.stats.fixed_point_failures, 0);
    }

    /// A window past the simulated time, or off the time grid, is refused by name.
    #[test]
    fn bad_windows_are_refused() {
        let m = model(&[("t_end", num(100.0))]);
        let e = m
            .simulate(
                GMatrix::IDENTITY,
                &Window {
                    t_start: 50.0,
                    t_end: 150.0,
                    n_t: 1000,
                },
            )
            .unwrap_err();
        assert!(e.to_string().contains("past the simulated time"), "{e}");
        let e = m
            .simulate(
                GMatrix::IDENTITY,
                &Window {
                    t_start: 50.0,
                    t_end: 100.0,
                    n_t: 3333,
                },
            )
            .unwrap_err();
        assert!(e.to_string().contains("multiples of dt"), "{e}");
    }
}
