//! One realization: with G_b drawn for (δ, i) ([`crate::random::realization_matrix`]),
//! integrate the model over 0 … t_f with that G_b fixed, and observe the window
//! (docs/method.md §1, steps 1–3 and 5).
//!
//! Samples are taken exactly at step ends (the sample interval and the window start
//! must be whole numbers of Δt), so no interpolation enters the observation and a
//! halved step cannot move a sample.

use serde::{Deserialize, Serialize};

use super::Model;
use super::SimulationError;
use super::bit_rock::TuckerWang;
use super::lateral::{LateralObserver, LateralRecord};
use super::newmark::{
    ExplicitForce, FixedPoint, Newmark, NoExplicitForce, PointLaw, SolverStats, StepError,
};
use super::window::Window;
use crate::random::GMatrix;

/// The time series of the window (what the seed's figures 1, 2 and 4 need).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// The sample times t_k = t_i + kΔs, s.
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
    /// The bending planes' motion and the wall's contacts (the `seed` preset; absent
    /// from a model without lateral modes, whose record is then what it always was).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lateral: Option<LateralRecord>,
}

impl Record {
    /// Every `k`-th sample (the figures' view), the lateral record as
    /// [`LateralRecord::decimated`] keeps it.
    pub fn decimated(&self, k: usize) -> Record {
        let dec = |v: &Vec<f64>| v.iter().step_by(k.max(1)).copied().collect::<Vec<f64>>();
        Record {
            time: dec(&self.time),
            omega_bit: dec(&self.omega_bit),
            theta_bit: dec(&self.theta_bit),
            bit_displacement: dec(&self.bit_displacement),
            bit_speed: dec(&self.bit_speed),
            speed_at_observe: dec(&self.speed_at_observe),
            wob: dec(&self.wob),
            tob: dec(&self.tob),
            rop: dec(&self.rop),
            lateral: self.lateral.as_ref().map(|l| l.decimated(k)),
        }
    }

    /// Whether the bit sticks or turns backwards in the window: ω_bit ≤ 0 at some sample.
    pub fn sticks(&self) -> bool {
        self.omega_bit.iter().any(|&w| w <= 0.0)
    }
}

/// What `worker simulate --out FILE` writes (docs/api.md, "One run on the command line"): the printed summary, the
/// model's parameters with every default resolved, the window's record and the spectrum
/// of ω_bit; `coordinator figures FILE` draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunFile {
    /// The one-line summary `worker simulate` prints.
    pub summary: serde_json::Value,
    /// Every model parameter by name, defaults resolved, in its unit.
    pub params: std::collections::BTreeMap<String, f64>,
    /// The window's record at the full sample rate.
    pub record: Record,
    /// The frequencies f_k of the spectrum, Hz.
    pub frequencies_hz: Vec<f64>,
    /// W_k, the modulus of the spectrum of ω_bit at each f_k, rad (docs/method.md §1,
    /// step 4).
    pub spectrum: Vec<f64>,
}

/// The outcome of one simulated history.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Simulation {
    /// The realization's G_b, the bit law's random matrix (docs/model.md §8).
    pub g: GMatrix,
    /// The window's time series.
    pub record: Record,
    /// conv_i = ∫ ‖U‖² dt over the window (rectangle rule on the samples), with U the
    /// response around the prestressed state: u_d and the twist θ − Ωt.
    pub conv: f64,
    /// What the solver had to do.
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
        let law = RealizationLaw { law: self.law, g };
        match &self.forces {
            Some(f) => self.integrate_with(&law, g, window, dt, &mut f.work()),
            None => self.integrate_with(&law, g, window, dt, &mut NoExplicitForce),
        }
    }

    /// The integrator of a realization at step `dt`, with the model's Newmark, halving
    /// and fixed-point settings (D13).
    pub(crate) fn newmark(&self, dt: f64) -> Newmark<'_> {
        let p = &self.params;
        Newmark::new(
            &self.system,
            dt,
            p.newmark_beta,
            p.newmark_gamma,
            p.max_halvings as u32,
        )
        .with_fixed_point(FixedPoint {
            tol: p.fixed_point_tol,
            max_iter: p.fixed_point_max_iter as u32,
        })
    }

    /// The time loop with the bit law `law` (the realization's, or another in a test).
    fn integrate_with(
        &self,
        law: &impl PointLaw,
        g: GMatrix,
        window: &Window,
        dt: f64,
        forces: &mut impl ExplicitForce,
    ) -> Result<Simulation, SimulationError> {
        let p = &self.params;
        let (first, stride) = window.steps(p.t_end, dt)?;
        let last = first + stride * (window.n_t as u64 - 1);
        let mut nm = self.newmark(dt);
        let n = self.n_modes();
        let mut state =
            nm.initial_state_with(vec![0.0; n], self.initial_velocity.clone(), law, forces);
        let mut rec = Record::default();
        let mut lateral = LateralObserver::new(self, window);
        let mut norm2 = Vec::with_capacity(window.n_t);
        let mut next = first;
        let sys = &self.system;
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        for step in 0..=last {
            if step > 0 {
                nm.step_with(&mut state, law, forces)?;
                if let Some(obs) = lateral.as_mut() {
                    obs.step(step >= first, forces.wall_contact());
                }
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
                if let Some(obs) = lateral.as_mut() {
                    obs.sample(&state.q, &state.qd);
                }
                next += stride;
            }
        }
        if rec.omega_bit.iter().any(|w| !w.is_finite()) {
            return Err(StepError::NonFinite { t: window.t_end }.into());
        }
        rec.lateral = lateral.map(LateralObserver::finish);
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
    use crate::model::testing::{Free, seed};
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
        // No bending planes, so the record is what it always was: no lateral key.
        assert!(r.lateral.is_none());
        let json = serde_json::to_value(r).unwrap();
        let keys: Vec<&String> = json.as_object().unwrap().keys().collect();
        assert_eq!(
            keys,
            [
                "bit_displacement",
                "bit_speed",
                "omega_bit",
                "rop",
                "speed_at_observe",
                "theta_bit",
                "time",
                "tob",
                "wob"
            ]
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

    /// The seed preset with a D9 perturbation 50 times the default (v0_lateral = 0.05
    /// m/s), which drives the bottom assembly into the wall over 10–30 s at Δt = 1e-3.
    /// Measured: 19 impacts (onsets over 19 991 steps), contact at 2.25 % of the 2 000
    /// samples, max summed force 69.3 kN, max r/r_g 1.0156 at x = 1460 m (a penetration of
    /// 1.6 % of the gap: 0.56 mm, k_ip = 1e8 N/m).
    /// Checked at every sample: each station's force is k_ip (r − r_g) where r > r_g and 0
    /// elsewhere (no station touches in this run, the contacts lie between them; the sum
    /// over every node is checked by the next test); the summed force is 0 exactly when no node touches, and at least the
    /// force of the node where the envelope peaks; on the collars, where every contact of
    /// this run lies, the rubbing torque is −μ_ip (D_o/2) times the summed force (the spin
    /// ≫ ε, so tanh = 1); the counts over the steps bound those seen at the samples; the
    /// penetration stays below 5 % of the gap.
    #[test]
    #[allow(clippy::disallowed_methods)] // independent values of r, never stored
    fn seed_wall_contact_is_the_wall_law_at_every_sample() {
        let m = seed(&[("v0_lateral", 0.05), ("t_end", 30.0), ("dt", 1e-3)]);
        let w = Window {
            t_start: 10.0,
            t_end: 30.0,
            n_t: 2_000,
        };
        let sim = m.simulate(GMatrix::IDENTITY, &w).unwrap();
        let l = sim
            .record
            .lateral
            .as_ref()
            .expect("the seed preset records its planes");
        let p = &m.params;
        let s = l.summary(w.sample_interval(), p.omega);
        eprintln!("{s:?}, wall {:?}", l.wall);
        assert_eq!(l.stations.len(), 3);
        assert_eq!(
            l.stations.iter().map(|s| s.x).collect::<Vec<_>>(),
            vec![1590.0, p.x_stab, p.x_observe]
        );
        let mut touched = 0;
        for st in &l.stations {
            assert_eq!(st.r.len(), w.n_t);
            for k in 0..w.n_t {
                let r = st.u_y[k].hypot(st.u_z[k]);
                assert!((st.r[k] - r).abs() <= 1e-15 * r.max(1e-300), "r at {k}");
                if st.r[k] > st.gap {
                    touched += 1;
                    let f = p.k_ip * (st.r[k] - st.gap);
                    assert!(
                        (st.contact_force[k] - f).abs() <= 1e-12 * f,
                        "{} at {k}",
                        st.name
                    );
                    assert!(l.contact_force[k] >= st.contact_force[k] * (1.0 - 1e-12));
                } else {
                    assert_eq!(st.contact_force[k], 0.0, "{} at {k}", st.name);
                }
            }
        }
        eprintln!("station samples in contact: {touched}");
        let mut onsets = 0;
        let collar_arm = p.mu_ip * 0.5 * p.d_o_dc;
        for k in 0..w.n_t {
            let (f, n) = (l.contact_force[k], l.nodes_in_contact[k]);
            assert_eq!(f == 0.0, n == 0, "sample {k}: force {f}, nodes {n}");
            assert!(f <= s.max_contact_force * (1.0 + 1e-9));
            if n > 0 {
                assert!(
                    (l.rubbing_torque[k] + collar_arm * f).abs() <= 1e-9 * collar_arm * f,
                    "torque {} against {f} N at {k}",
                    l.rubbing_torque[k]
                );
                if k == 0 || l.nodes_in_contact[k - 1] == 0 {
                    onsets += 1;
                }
            } else {
                assert_eq!(l.rubbing_torque[k], 0.0);
            }
        }
        // The wall is touched, and at the samples no more often than at the steps.
        assert!(
            s.impacts >= 5 && s.impacts as usize >= onsets,
            "{} vs {onsets}",
            s.impacts
        );
        let step_fraction = l.wall.steps_in_contact as f64 / l.wall.steps as f64;
        assert!(
            (s.contact_fraction - step_fraction).abs() < 0.01,
            "{step_fraction}"
        );
        // The envelope's peak is a node pushed into the wall: its force is in that
        // sample's sum.
        let node = l
            .node_x
            .iter()
            .position(|x| *x == s.max_r_over_gap_x)
            .unwrap();
        let peak = p.k_ip * (s.max_r_over_gap - 1.0) * l.gap[node];
        let sampled = l.contact_force.iter().copied().fold(0.0, f64::max);
        assert!(sampled >= peak * (1.0 - 1e-9), "{sampled} < {peak}");
        // Penetration a small fraction of the gap at k_ip = 1e8 N/m.
        assert!(
            s.max_r_over_gap > 1.0 && s.max_r_over_gap < 1.05,
            "{}",
            s.max_r_over_gap
        );
        // Contacts only on the collars (x ≥ l_dp), as the torque check assumed.
        assert!(s.max_r_over_gap_x >= p.l_dp);
        for (x, e) in l.node_x.iter().zip(&l.envelope) {
            assert!(*e <= 1.0 || *x >= p.l_dp, "pipe contact at {x}");
        }
    }

    /// The summed force and the count of the lateral record against an independent
    /// evaluation at every node: the same run stepped by hand (the integration's own
    /// Newmark settings), the displacement of each node from the rows of Φ_y and Φ_z
    /// by plain dot products (the record expands both planes with Φ_y and the mirror),
    /// and Σ k_ip (r − r_g) over the nodes with r > r_g. Checked at every sample of
    /// 10–30 s of the v0_lateral = 0.05 run (457 of 19 991 steps in contact): the same
    /// nodes, the force to 1e-9.
    #[test]
    #[allow(clippy::disallowed_methods)] // independent values of r, never stored
    fn the_recorded_contact_force_is_the_sum_of_the_wall_law_over_the_nodes() {
        use crate::model::lateral::LateralObserver;
        let m = seed(&[("v0_lateral", 0.05), ("t_end", 30.0), ("dt", 1e-3)]);
        let p = &m.params;
        let w = Window {
            t_start: 10.0,
            t_end: 30.0,
            n_t: 2_000,
        };
        let f = m.forces.as_ref().unwrap();
        let mut work = f.work();
        let law = RealizationLaw {
            law: m.law,
            g: GMatrix::IDENTITY,
        };
        let mut nm = m.newmark(p.dt);
        let mut s = nm.initial_state_with(
            vec![0.0; m.n_modes()],
            m.initial_velocity.clone(),
            &law,
            &mut work,
        );
        let mut obs = LateralObserver::new(&m, &w).unwrap();
        let (mut counts, mut forces) = (Vec::new(), Vec::new());
        for step in 1..30_000u64 {
            nm.step_with(&mut s, &law, &mut work).unwrap();
            if step >= 10_000 && step % 10 == 0 {
                obs.sample(&s.q, &s.qd);
                let (mut n, mut force) = (0u32, 0.0);
                for node in 0..f.n_nodes {
                    let at = |pl: &crate::model::forces::PlaneExpansion| -> f64 {
                        pl.shapes
                            .row(2 * node)
                            .iter()
                            .zip(&s.q[pl.modes.clone()])
                            .map(|(a, b)| a * b)
                            .sum()
                    };
                    let r = at(&f.y).hypot(at(&f.z));
                    if r > f.gap[node] {
                        n += 1;
                        force += p.k_ip * (r - f.gap[node]);
                    }
                }
                counts.push(n);
                forces.push(force);
            }
        }
        let l = obs.finish();
        assert_eq!(l.nodes_in_contact, counts);
        let touching = counts.iter().filter(|c| **c > 0).count();
        eprintln!("{touching} of {} samples in contact", counts.len());
        assert!(touching > 10);
        for (k, (a, b)) in l.contact_force.iter().zip(&forces).enumerate() {
            assert!((a - b).abs() <= 1e-9 * b.max(1.0), "sample {k}: {a} vs {b}");
        }
    }

    /// The peak of the spectrum of u_y near the bit (Hann window, a direct DFT on a 1e-5
    /// Hz grid over 0.005–0.205 Hz) when the spinning seed string swings freely from the
    /// D9 perturbation: no bit, no wall, no Rayleigh damping (fluid and f_KE on), 600 s at
    /// Δt = 0.01 s (the bit law is what needs the fine step).
    #[allow(clippy::disallowed_methods)] // the DFT of a test, not a stored number
    fn free_swing_peak_hz(overrides: &[(&str, f64)]) -> (f64, f64) {
        let mut o = vec![
            ("impacts", 0.0),
            ("alpha_damping", 0.0),
            ("beta_damping", 0.0),
            ("t_end", 600.0),
            ("dt", 0.01),
        ];
        o.extend_from_slice(overrides);
        let m = seed(&o);
        let w = Window {
            t_start: 0.0,
            t_end: 600.0,
            n_t: 6_000,
        };
        let f = m.forces.as_ref().unwrap();
        let sim = m
            .integrate_with(&Free, GMatrix::IDENTITY, &w, m.params.dt, &mut f.work())
            .unwrap();
        let l = sim.record.lateral.unwrap();
        assert_eq!(l.wall.max_contact_force, 0.0);
        let u = &l.stations[0].u_y;
        let n = u.len();
        let mean = u.iter().sum::<f64>() / n as f64;
        let hann = |k: usize| 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / n as f64).cos();
        let x: Vec<f64> = (0..n).map(|k| (u[k] - mean) * hann(k)).collect();
        let dt = w.sample_interval();
        let (peak, _) = (0..=20_000)
            .map(|j| 0.005 + 1e-5 * j as f64)
            .map(|fr| {
                let (mut re, mut im) = (0.0, 0.0);
                for (k, v) in x.iter().enumerate() {
                    let (s, c) = (std::f64::consts::TAU * fr * k as f64 * dt).sin_cos();
                    re += v * c;
                    im += v * s;
                }
                (fr, re.hypot(im))
            })
            .fold((0.0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        (peak, m.mode_report().lateral[0])
    }

    /// The free swing of the spinning string keeps the first lateral mode of the
    /// eigenproblem (0.02193 Hz, the near-buckling bottom-assembly mode) within 2 %, with
    /// the axial–lateral group of f_SE off. Measured: 0.02192 Hz (−0.035 %). That group
    /// is what lets the axial load change the bending stiffness, and without the bit the
    /// 100 kN of WOB that compress the bottom assembly are gone: with it on, the swing
    /// is at 0.02623 Hz (+19.6 %), between the mode under WOB and the first mode of the
    /// string without WOB (0.0379 Hz at f_c = 0), the axial motion of the released string
    /// being itself an oscillation. The prestressed mode is the reference for the linear
    /// part only.
    #[test]
    fn free_lateral_vibration_is_at_the_first_lateral_mode() {
        let (peak, first) = free_swing_peak_hz(&[("strain_axial_lateral", 0.0)]);
        eprintln!(
            "u_y near the bit peaks at {peak} Hz; first lateral mode {first} Hz ({:+.3} %)",
            100.0 * (peak / first - 1.0),
        );
        assert!((peak / first - 1.0).abs() < 0.02, "{peak} vs {first}");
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
