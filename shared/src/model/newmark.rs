//! Implicit Newmark time integration of the reduced model (docs/model.md §3.6,
//! decision D13).
//!
//! The reduced equations are q̈ + C_r q̇ + K_r q = p + Bᵀ f(v), v = v₀ + B q̇, with
//! mass-normalized modes (M_r = I) and Rayleigh damping, so C_r and K_r are diagonal
//! and the Newmark matrix S = I + γΔt C_r + βΔt² K_r is diagonal too: "factoring S
//! once" is storing 1/S. The only nonlinear force of the axial–torsional model is the
//! bit–rock law f(v) at the two bit DOFs v = (u̇_bit, ω_bit). Substituting the
//! Newmark corrector gives a 2×2 equation for the bit speeds,
//!   v = v_free + H f(v),  H = γΔt B S⁻¹ Bᵀ,
//! which is solved by Newton's method with the analytic Jacobian of the law — the
//! "Newton on the bit DOFs only" variant that §3.6 allows, chosen because the plain
//! fixed point on q̈ contracts only if γΔt·∂f/∂u̇·φ_bit² < 1, which fails for the
//! unreduced model (∂f/∂u̇ ≈ 2e7 N s/m). The step is then exactly the implicit
//! Newmark step. When Newton fails (the bit lifting off or landing inside the step),
//! the step is halved, up to `max_halvings` times (D13).
//!
//! Explicit nonlinear forces (the seed preset's impacts, rubbing, f_KE, f_SE and the
//! non-diagonal fluid damping) enter through [`ExplicitForce`]: the predictor + fixed
//! point of §3.6 / D13 on q̈. Each fixed-point iteration evaluates the explicit force
//! at (q^(k), q̇^(k), q̈^(k)) and then solves the step implicitly in the bit law exactly
//! as above (same diagonal S, same Newton); it stops when ‖q̈^(k+1) − q̈^(k)‖ ≤
//! tol‖q̈^(k+1)‖ and, after `max_iter` iterations without that, halves the step. The
//! first iterate is q̈ extrapolated linearly from the last two steps (2q̈ₙ − q̈ₙ₋₁), not
//! q̈ₙ: its error is O(Δt²) instead of O(Δt), so about two steps in three converge on
//! the first evaluation of the explicit forces (on the seed preset at Δt = 5e-5: 1.005
//! evaluations a step over a 250 s realization and 1.34 over the start-up transient of
//! the first second, against 2.0 when starting from q̈ₙ; the accepted states agree
//! to 1e-15 relative, both being converged to the same tolerance). With no
//! explicit force ([`NoExplicitForce`]) the step is the single implicit solve, bit for
//! bit.
//!
//! Nothing is allocated in the step loop: every buffer lives in [`Newmark`].

use super::bit_rock::BitLoad;

/// The reduced linear system the integrator advances.
#[derive(Clone, Debug)]
pub struct ReducedSystem {
    /// K_r = diag(ω_j²).
    pub stiffness: Vec<f64>,
    /// C_r = diag(α + β ω_j²).
    pub damping: Vec<f64>,
    /// Constant modal load p.
    pub load: Vec<f64>,
    /// Rows of B: the bit's axial and rotational speed per unit modal velocity.
    pub bit: [Vec<f64>; 2],
    /// Speeds of the bit not carried by the modes (the imposed rotation Ω).
    pub bit_offset: [f64; 2],
}

impl ReducedSystem {
    /// The number of modal coordinates.
    pub fn n(&self) -> usize {
        self.stiffness.len()
    }
}

/// A nonlinear law acting at the two bit DOFs.
pub trait PointLaw {
    /// The force and torque on the bit, with their Jacobian, at the bit speeds
    /// v = (u̇_bit, ω_bit) (m/s, rad/s).
    fn load(&self, v: [f64; 2]) -> BitLoad;
}

/// Modal forces evaluated explicitly from a trial state inside the Newmark fixed point
/// (docs/model.md §3.6): Φᵀ f(u, u̇, ü) with u = u_S + Φq etc.
pub trait ExplicitForce {
    /// False when there is no explicit force: the step is then the single implicit
    /// solve of the bit law (no fixed point).
    fn is_active(&self) -> bool;
    /// Write the modal force at time `t` and state (q, q̇, q̈) into `out` (length n,
    /// overwritten). Must not allocate.
    fn modal_force(&mut self, t: f64, q: &[f64], qd: &[f64], qdd: &[f64], out: &mut [f64]);
    /// The same force at a trial state of the fixed point, told how the trial was
    /// built from the accepted state (see [`Trial`]) so that a force may update what it
    /// derived from the last state instead of recomputing it. Default: `modal_force`.
    fn trial_force(&mut self, trial: &Trial<'_>, out: &mut [f64]) {
        self.modal_force(trial.t, trial.q, trial.qd, trial.qdd, out);
    }
    /// The (sub)step whose last trial was `trial`'s step ended in the accepted state
    /// `state` (its q̈ is the fixed point's output, not the last trial's). Default:
    /// nothing.
    fn accepted(&mut self, _state: &State) {}
    /// How the last accepted state touches the borehole wall (None: no wall in the
    /// model). Observation only; the integration never asks.
    fn wall_contact(&self) -> Option<WallContact> {
        None
    }
}

/// How the accepted state of a step touches the wall (from [`ExplicitForce::wall_contact`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WallContact {
    /// How many nodes touch the wall (r > r_g, docs/model.md §5).
    pub nodes: usize,
    /// Σ k_ip (r − r_g) over them, N.
    pub force: f64,
}

/// A trial state of the fixed point in a (sub)step of size h from the accepted state
/// `from`: q = q^p + βh² q̈, q̇ = q̇^p + γh q̈ with the predictor q^p = q + h q̇ + c₁ q̈,
/// q̇^p = q̇ + c₂ q̈ of `from`; `first`: q̈ is the extrapolation 2q̈ − q̈_prev of `from`.
pub struct Trial<'a> {
    /// The time at the end of the (sub)step, s.
    pub t: f64,
    /// The trial q = q^p + βh² q̈.
    pub q: &'a [f64],
    /// The trial q̇ = q̇^p + γh q̈.
    pub qd: &'a [f64],
    /// The trial q̈ of this iteration.
    pub qdd: &'a [f64],
    /// The accepted state the (sub)step starts from.
    pub from: &'a State,
    /// Whether this is the first iteration of the (sub)step (q̈ extrapolated).
    pub first: bool,
    /// The (sub)step size h, s.
    pub h: f64,
    /// h²(½ − β), the predictor's coefficient of q̈ in q^p.
    pub c1: f64,
    /// h(1 − γ), the predictor's coefficient of q̈ in q̇^p.
    pub c2: f64,
    /// βh², the corrector's coefficient of q̈ in q.
    pub bh2: f64,
    /// γh, the corrector's coefficient of q̈ in q̇.
    pub gh: f64,
}

/// No explicit force (the axial–torsional model).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoExplicitForce;

impl ExplicitForce for NoExplicitForce {
    fn is_active(&self) -> bool {
        false
    }
    fn modal_force(&mut self, _t: f64, _q: &[f64], _qd: &[f64], _qdd: &[f64], out: &mut [f64]) {
        out.fill(0.0);
    }
}

/// The fixed point of §3.6 / D13: relative tolerance on q̈ and the iterations allowed
/// before the step is halved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixedPoint {
    /// Relative tolerance on ‖q̈^(k+1) − q̈^(k)‖ / ‖q̈^(k+1)‖ (`fixed_point_tol`).
    pub tol: f64,
    /// Iterations allowed before the step is halved (`fixed_point_max_iter`).
    pub max_iter: u32,
}

impl Default for FixedPoint {
    /// D13: 1e-6 relative, at most 50 iterations.
    fn default() -> Self {
        FixedPoint {
            tol: 1e-6,
            max_iter: 50,
        }
    }
}

/// The state of the integrator at one instant.
#[derive(Clone, Debug)]
pub struct State {
    /// Time, s.
    pub t: f64,
    /// Modal displacements q.
    pub q: Vec<f64>,
    /// Modal velocities q̇.
    pub qd: Vec<f64>,
    /// Modal accelerations q̈.
    pub qdd: Vec<f64>,
    /// Bit speeds (u̇, ω) and the law's load there.
    pub v_bit: [f64; 2],
    /// The bit law's force, torque and Jacobian at `v_bit`.
    pub bit: BitLoad,
    /// Bit speeds one step earlier, for the Newton predictor.
    pub v_bit_prev: [f64; 2],
    /// q̈ one step earlier, for the fixed point's first iterate.
    pub qdd_prev: Vec<f64>,
    /// Accepted (sub)steps since the initial state: names the state, so that an
    /// explicit force can tell whether what it derived from "the last accepted state"
    /// is about this one.
    pub serial: u64,
}

/// Counts of what the solver had to do, recorded with each realization.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct SolverStats {
    /// Full steps of size Δt.
    pub n_steps: u64,
    /// Sub-steps taken because a step was halved.
    pub n_halvings: u64,
    /// Evaluations of the bit law by the implicit solve, summed over all (sub)steps.
    pub newton_iterations: u64,
    /// Fixed-point iterations on q̈ (evaluations of the explicit forces), summed over
    /// all (sub)steps, converged or not; 0 when the model has no explicit force.
    #[serde(default)]
    pub fixed_point_iterations: u64,
    /// (Sub)steps whose fixed point did not converge within `max_iter` iterations
    /// (each such step is then halved).
    #[serde(default)]
    pub fixed_point_failures: u64,
}

impl SolverStats {
    /// Add another run's counts to these.
    pub fn add(&mut self, o: &SolverStats) {
        self.n_steps += o.n_steps;
        self.n_halvings += o.n_halvings;
        self.newton_iterations += o.newton_iterations;
        self.fixed_point_iterations += o.fixed_point_iterations;
        self.fixed_point_failures += o.fixed_point_failures;
    }
}

/// Why the integration cannot go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    /// A step still failed (fixed point or bit solve) at the finest sub-step allowed.
    #[error(
        "the implicit bit solve did not converge at t = {t:.6} s even after halving the step {halvings} times"
    )]
    NoConvergence {
        /// The start of the sub-step that failed, s.
        t: f64,
        /// The halvings done before giving up (`max_halvings`).
        halvings: u32,
    },
    /// The state became NaN or infinite (found in the window's record of ω_bit).
    #[error("the state became non-finite at t = {t:.6} s")]
    NonFinite {
        /// The time reported, s: the window's end, where the record is checked.
        t: f64,
    },
}

/// Precomputed operators for one step size h = Δt/2^level.
#[derive(Clone, Debug)]
struct Level {
    h: f64,
    s_inv: Vec<f64>,
    /// H = γh B S⁻¹ Bᵀ.
    h_bit: [[f64; 2]; 2],
}

/// The Newmark integrator with its work buffers.
pub struct Newmark<'a> {
    sys: &'a ReducedSystem,
    beta: f64,
    gamma: f64,
    levels: Vec<Level>,
    qp: Vec<f64>,
    qdp: Vec<f64>,
    a_free: Vec<f64>,
    /// The free velocities q̇^p + γh a of [`Newmark::try_step`], summed into B·q̇.
    vel: Vec<f64>,
    /// Fixed-point work buffers: linear right-hand side, trial state, explicit force,
    /// next iterate.
    r_lin: Vec<f64>,
    q_k: Vec<f64>,
    qd_k: Vec<f64>,
    qdd_k: Vec<f64>,
    qdd_next: Vec<f64>,
    f_ex: Vec<f64>,
    fixed_point: FixedPoint,
    stats: SolverStats,
}

const NEWTON_MAX_ITER: u32 = 60;
const NEWTON_REL_TOL: f64 = 1e-12;
const NEWTON_STEP_TOL: f64 = 1e-9;

impl<'a> Newmark<'a> {
    /// The integrator of `sys` with step `dt` (s) and Newmark's `beta`, `gamma`, with
    /// the operators of every sub-step Δt/2^l, l ≤ `max_halvings`, computed once.
    pub fn new(sys: &'a ReducedSystem, dt: f64, beta: f64, gamma: f64, max_halvings: u32) -> Self {
        let levels = (0..=max_halvings)
            .map(|l| {
                let h = dt / f64::from(1u32 << l);
                let s_inv: Vec<f64> = sys
                    .stiffness
                    .iter()
                    .zip(&sys.damping)
                    .map(|(k, c)| 1.0 / (1.0 + gamma * h * c + beta * h * h * k))
                    .collect();
                let mut h_bit = [[0.0; 2]; 2];
                for (a, row) in h_bit.iter_mut().enumerate() {
                    for (b, entry) in row.iter_mut().enumerate() {
                        *entry = gamma
                            * h
                            * (0..sys.n())
                                .map(|j| sys.bit[a][j] * s_inv[j] * sys.bit[b][j])
                                .sum::<f64>();
                    }
                }
                Level { h, s_inv, h_bit }
            })
            .collect();
        let n = sys.n();
        Newmark {
            sys,
            beta,
            gamma,
            levels,
            qp: vec![0.0; n],
            qdp: vec![0.0; n],
            a_free: vec![0.0; n],
            vel: vec![0.0; n],
            r_lin: vec![0.0; n],
            q_k: vec![0.0; n],
            qd_k: vec![0.0; n],
            qdd_k: vec![0.0; n],
            qdd_next: vec![0.0; n],
            f_ex: vec![0.0; n],
            fixed_point: FixedPoint::default(),
            stats: SolverStats::default(),
        }
    }

    /// Set the fixed-point tolerance and iteration limit (D13 by default).
    pub fn with_fixed_point(mut self, fixed_point: FixedPoint) -> Self {
        self.fixed_point = fixed_point;
        self
    }

    /// What the solver has done so far.
    pub fn stats(&self) -> SolverStats {
        self.stats
    }

    /// The consistent initial state with explicit forces: q̈(0) from the equations of
    /// motion at (q₀, q̇₀), the explicit force's dependence on q̈ resolved by the same
    /// fixed point as a step (at most `max_iter` evaluations; the last iterate is kept).
    pub fn initial_state_with(
        &mut self,
        q: Vec<f64>,
        qd: Vec<f64>,
        law: &impl PointLaw,
        forces: &mut impl ExplicitForce,
    ) -> State {
        let mut state = self.initial_state(q, qd, law);
        if !forces.is_active() {
            return state;
        }
        let base = state.qdd.clone();
        for _ in 0..self.fixed_point.max_iter {
            forces.modal_force(0.0, &state.q, &state.qd, &state.qdd, &mut self.f_ex);
            let mut diff: f64 = 0.0;
            let mut norm: f64 = 0.0;
            for ((qdd, b), f) in state.qdd.iter_mut().zip(&base).zip(&self.f_ex) {
                let a = b + f;
                diff += (a - *qdd).powi(2);
                norm += a * a;
                *qdd = a;
            }
            if diff <= (self.fixed_point.tol * self.fixed_point.tol) * norm {
                break;
            }
        }
        // No history yet: the first step's first iterate is q̈(0).
        state.qdd_prev.copy_from_slice(&state.qdd);
        state
    }

    /// The consistent initial state: q̈(0) from the equations of motion at (q₀, q̇₀).
    pub fn initial_state(&self, q: Vec<f64>, qd: Vec<f64>, law: &impl PointLaw) -> State {
        let sys = self.sys;
        let v_bit = bit_speeds(sys, &qd);
        let bit = law.load(v_bit);
        let qdd: Vec<f64> = (0..sys.n())
            .map(|j| {
                sys.load[j] - sys.damping[j] * qd[j] - sys.stiffness[j] * q[j]
                    + sys.bit[0][j] * bit.f_x
                    + sys.bit[1][j] * bit.t_x
            })
            .collect();
        State {
            t: 0.0,
            q,
            qd,
            qdd_prev: qdd.clone(),
            qdd,
            serial: 0,
            v_bit,
            bit,
            v_bit_prev: v_bit,
        }
    }

    /// Advance `state` by one step Δt (halving it if needed).
    pub fn step(&mut self, state: &mut State, law: &impl PointLaw) -> Result<(), StepError> {
        self.step_with(state, law, &mut NoExplicitForce)
    }

    /// Advance `state` by one step Δt with explicit forces (predictor + fixed point of
    /// §3.6), halving the step when the fixed point or the bit solve fails.
    pub fn step_with(
        &mut self,
        state: &mut State,
        law: &impl PointLaw,
        forces: &mut impl ExplicitForce,
    ) -> Result<(), StepError> {
        let t0 = state.t;
        self.advance(state, law, forces, 0)?;
        self.stats.n_steps += 1;
        state.t = t0 + self.levels[0].h;
        Ok(())
    }

    fn advance(
        &mut self,
        state: &mut State,
        law: &impl PointLaw,
        forces: &mut impl ExplicitForce,
        level: usize,
    ) -> Result<(), StepError> {
        let ok = if forces.is_active() {
            self.try_step_fixed_point(state, law, forces, level)
        } else {
            self.try_step(state, law, level)
        };
        if ok {
            return Ok(());
        }
        if level + 1 >= self.levels.len() {
            return Err(StepError::NoConvergence {
                t: state.t,
                halvings: level as u32,
            });
        }
        let h = self.levels[level + 1].h;
        for _ in 0..2 {
            self.advance(state, law, forces, level + 1)?;
            state.t += h;
            self.stats.n_halvings += 1;
        }
        state.t -= 2.0 * h;
        Ok(())
    }

    /// One Newmark step of size h = levels[level].h; false (state untouched) when the
    /// bit solve does not converge.
    ///
    /// This is the whole step of the axial–torsional preset besides the bit law, so its
    /// loops are written for the compiler: every slice is cut to n once (no bounds check
    /// inside a loop), and the free velocities are computed element by element into
    /// `vel` before B·vel is summed in a loop of its own, so that the element-wise loop
    /// carries no chain of additions from one mode to the next. Each value is the same
    /// expression of the same operands as before and B·vel is still summed over
    /// j = 0, 1, … in order: the same bits (docs/performance.md, "The axial–torsional
    /// step").
    fn try_step(&mut self, state: &mut State, law: &impl PointLaw, level: usize) -> bool {
        let sys = self.sys;
        let lv = &self.levels[level];
        let (h, beta, gamma) = (lv.h, self.beta, self.gamma);
        let c1 = h * h * (0.5 - beta);
        let c2 = h * (1.0 - gamma);
        let gh = gamma * h;
        let n = sys.n();
        let (load, damping, stiffness) = (&sys.load[..n], &sys.damping[..n], &sys.stiffness[..n]);
        let (b0, b1, s_inv) = (&sys.bit[0][..n], &sys.bit[1][..n], &lv.s_inv[..n]);
        {
            let (q, qd, qdd) = (&state.q[..n], &state.qd[..n], &state.qdd[..n]);
            let (qp, qdp) = (&mut self.qp[..n], &mut self.qdp[..n]);
            let (a_free, vel) = (&mut self.a_free[..n], &mut self.vel[..n]);
            for j in 0..n {
                let p = q[j] + h * qd[j] + c1 * qdd[j];
                let pd = qd[j] + c2 * qdd[j];
                let r = load[j] - damping[j] * pd - stiffness[j] * p;
                let a = r * s_inv[j];
                qp[j] = p;
                qdp[j] = pd;
                a_free[j] = a;
                vel[j] = pd + gh * a;
            }
        }
        let mut v_free = sys.bit_offset;
        for ((b0, b1), vel) in b0.iter().zip(b1).zip(&self.vel[..n]) {
            v_free[0] += b0 * vel;
            v_free[1] += b1 * vel;
        }
        // Newton starts from the linear extrapolation of the last two steps (exact to
        // O(h²); at a halved level the extrapolation uses the last sub-step's slope
        // scaled, which is still a good guess).
        let start = [
            2.0 * state.v_bit[0] - state.v_bit_prev[0],
            2.0 * state.v_bit[1] - state.v_bit_prev[1],
        ];
        let Some((v, bit, iters)) = solve_bit(law, v_free, lv.h_bit, start) else {
            return false;
        };
        if !(v[0].is_finite() && v[1].is_finite()) {
            return false;
        }
        self.stats.newton_iterations += u64::from(iters);
        let bh2 = beta * h * h;
        let (f_x, t_x) = (bit.f_x, bit.t_x);
        let (qp, qdp, a_free) = (&self.qp[..n], &self.qdp[..n], &self.a_free[..n]);
        let (q, qd, qdd) = (&mut state.q[..n], &mut state.qd[..n], &mut state.qdd[..n]);
        for j in 0..n {
            // The corrector of `correct`, on slices of length n.
            let a = a_free[j] + s_inv[j] * (b0[j] * f_x + b1[j] * t_x);
            qdd[j] = a;
            q[j] = qp[j] + bh2 * a;
            qd[j] = qdp[j] + gh * a;
        }
        accept_bit(state, v, bit);
        state.serial += 1;
        true
    }
}

impl Newmark<'_> {
    /// One step of size h = levels[level].h by the fixed point of §3.6 on q̈, each
    /// iteration solving the bit law implicitly; false (state untouched) when the bit
    /// solve fails or the fixed point does not converge in `max_iter` iterations.
    fn try_step_fixed_point(
        &mut self,
        state: &mut State,
        law: &impl PointLaw,
        forces: &mut impl ExplicitForce,
        level: usize,
    ) -> bool {
        let sys = self.sys;
        let n = sys.n();
        let lv = &self.levels[level];
        let (h, beta, gamma) = (lv.h, self.beta, self.gamma);
        let (c1, c2) = (h * h * (0.5 - beta), h * (1.0 - gamma));
        let (bh2, gh) = (beta * h * h, gamma * h);
        let t_new = state.t + h;
        for j in 0..n {
            let qp = state.q[j] + h * state.qd[j] + c1 * state.qdd[j];
            let qdp = state.qd[j] + c2 * state.qdd[j];
            self.qp[j] = qp;
            self.qdp[j] = qdp;
            self.r_lin[j] = sys.load[j] - sys.damping[j] * qdp - sys.stiffness[j] * qp;
        }
        // First iterate: q̈ extrapolated from the last two steps (see the module doc).
        for j in 0..n {
            self.qdd_k[j] = 2.0 * state.qdd[j] - state.qdd_prev[j];
        }
        let mut start = [
            2.0 * state.v_bit[0] - state.v_bit_prev[0],
            2.0 * state.v_bit[1] - state.v_bit_prev[1],
        ];
        let tol2 = self.fixed_point.tol * self.fixed_point.tol;
        for k in 0..self.fixed_point.max_iter {
            self.stats.fixed_point_iterations += 1;
            for j in 0..n {
                self.q_k[j] = self.qp[j] + bh2 * self.qdd_k[j];
                self.qd_k[j] = self.qdp[j] + gh * self.qdd_k[j];
            }
            let trial = Trial {
                t: t_new,
                q: &self.q_k,
                qd: &self.qd_k,
                qdd: &self.qdd_k,
                from: state,
                first: k == 0,
                h,
                c1,
                c2,
                bh2,
                gh,
            };
            forces.trial_force(&trial, &mut self.f_ex);
            let mut v_free = sys.bit_offset;
            for j in 0..n {
                let a = (self.r_lin[j] + self.f_ex[j]) * lv.s_inv[j];
                let vel = self.qdp[j] + gh * a;
                v_free[0] += sys.bit[0][j] * vel;
                v_free[1] += sys.bit[1][j] * vel;
                self.a_free[j] = a;
            }
            let Some((v, bit, iters)) = solve_bit(law, v_free, lv.h_bit, start) else {
                return false;
            };
            if !(v[0].is_finite() && v[1].is_finite()) {
                return false;
            }
            self.stats.newton_iterations += u64::from(iters);
            let (mut diff, mut norm) = (0.0f64, 0.0f64);
            for j in 0..n {
                let a = self.a_free[j]
                    + lv.s_inv[j] * (sys.bit[0][j] * bit.f_x + sys.bit[1][j] * bit.t_x);
                diff += (a - self.qdd_k[j]).powi(2);
                norm += a * a;
                self.qdd_next[j] = a;
            }
            std::mem::swap(&mut self.qdd_k, &mut self.qdd_next);
            if !(diff.is_finite() && norm.is_finite()) {
                return false;
            }
            if diff <= tol2 * norm {
                state.qdd_prev.copy_from_slice(&state.qdd);
                for j in 0..n {
                    correct(state, &self.qp, &self.qdp, j, self.qdd_k[j], bh2, gh);
                }
                accept_bit(state, v, bit);
                state.serial += 1;
                forces.accepted(state);
                return true;
            }
            start = v;
        }
        self.stats.fixed_point_failures += 1;
        false
    }
}

/// The Newmark corrector of mode j: q̈ = a, q = q^p + βh² a, q̇ = q̇^p + γh a.
#[inline]
fn correct(state: &mut State, qp: &[f64], qdp: &[f64], j: usize, a: f64, bh2: f64, gh: f64) {
    state.qdd[j] = a;
    state.q[j] = qp[j] + bh2 * a;
    state.qd[j] = qdp[j] + gh * a;
}

/// Record the bit speeds and load of the accepted step (keeping the previous speeds
/// for the next Newton predictor).
#[inline]
fn accept_bit(state: &mut State, v: [f64; 2], bit: BitLoad) {
    state.v_bit_prev = state.v_bit;
    state.v_bit = v;
    state.bit = bit;
}

/// The bit speeds v = v₀ + B q̇.
pub fn bit_speeds(sys: &ReducedSystem, qd: &[f64]) -> [f64; 2] {
    let mut v = sys.bit_offset;
    for (j, qdj) in qd.iter().enumerate() {
        v[0] += sys.bit[0][j] * qdj;
        v[1] += sys.bit[1][j] * qdj;
    }
    v
}

/// Solve v = v_free + H f(v) by Newton from `start` (the previous step's speeds),
/// with a backtracking line search on the scaled residual so that a full step that
/// overshoots the contact switch is shortened instead of diverging. Converged when
/// the residual is at round-off level; the load returned is the one evaluated at the
/// solution, so the contact state is always consistent with it (an off-bottom
/// solution is v = v_free with f = 0).
fn solve_bit(
    law: &impl PointLaw,
    v_free: [f64; 2],
    hm: [[f64; 2]; 2],
    start: [f64; 2],
) -> Option<([f64; 2], BitLoad, u32)> {
    let residual = |v: [f64; 2], b: &BitLoad| {
        [
            v[0] - v_free[0] - (hm[0][0] * b.f_x + hm[0][1] * b.t_x),
            v[1] - v_free[1] - (hm[1][0] * b.f_x + hm[1][1] * b.t_x),
        ]
    };
    // Residuals are compared in units of the speeds involved.
    let scale = [
        v_free[0].abs().max(start[0].abs()).max(1e-12),
        v_free[1].abs().max(start[1].abs()).max(1e-12),
    ];
    let merit = |g: [f64; 2]| (g[0] / scale[0]).powi(2) + (g[1] / scale[1]).powi(2);
    let mut v = if start[0].is_finite() && start[1].is_finite() {
        start
    } else {
        v_free
    };
    let mut b = law.load(v);
    let mut g = residual(v, &b);
    let mut evaluations = 1;
    for _ in 0..NEWTON_MAX_ITER {
        let tol = |k: usize| NEWTON_REL_TOL * (v[k].abs() + v_free[k].abs()) + 1e-300;
        if g[0].abs() <= tol(0) && g[1].abs() <= tol(1) {
            return Some((v, b, evaluations));
        }
        // J = I − H ∂f/∂v.
        let jf = b.jacobian;
        let j00 = 1.0 - (hm[0][0] * jf[0][0] + hm[0][1] * jf[1][0]);
        let j01 = -(hm[0][0] * jf[0][1] + hm[0][1] * jf[1][1]);
        let j10 = -(hm[1][0] * jf[0][0] + hm[1][1] * jf[1][0]);
        let j11 = 1.0 - (hm[1][0] * jf[0][1] + hm[1][1] * jf[1][1]);
        let det = j00 * j11 - j01 * j10;
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let dv = [
            (j11 * g[0] - j01 * g[1]) / det,
            (-j10 * g[0] + j00 * g[1]) / det,
        ];
        // A full step this small lands at round-off distance from the root: take it
        // and update the load by its linearization (exact to O(|dv|²) ≈ 1e-20) rather
        // than evaluating the law once more.
        let tiny = |k: usize| dv[k].abs() <= NEWTON_STEP_TOL * (v[k].abs() + v_free[k].abs());
        if tiny(0) && tiny(1) {
            let v_new = [v[0] - dv[0], v[1] - dv[1]];
            let mut lin = b;
            lin.f_x -= jf[0][0] * dv[0] + jf[0][1] * dv[1];
            lin.t_x -= jf[1][0] * dv[0] + jf[1][1] * dv[1];
            return Some((v_new, lin, evaluations));
        }
        let m0 = merit(g);
        let mut lambda = 1.0;
        loop {
            let trial = [v[0] - lambda * dv[0], v[1] - lambda * dv[1]];
            let tb = law.load(trial);
            let tg = residual(trial, &tb);
            evaluations += 1;
            if merit(tg) < m0 || lambda < 1e-6 {
                v = trial;
                b = tb;
                g = tg;
                break;
            }
            lambda *= 0.5;
        }
    }
    None
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    /// A law that is linear viscous: f = −c v (a dashpot at the bit).
    struct Dashpot(f64);
    impl PointLaw for Dashpot {
        fn load(&self, v: [f64; 2]) -> BitLoad {
            BitLoad {
                f_x: -self.0 * v[0],
                t_x: 0.0,
                jacobian: [[-self.0, 0.0], [0.0, 0.0]],
                on_bottom: true,
            }
        }
    }

    fn oscillator(omega: f64, zeta: f64, bit: f64) -> ReducedSystem {
        ReducedSystem {
            stiffness: vec![omega * omega],
            damping: vec![2.0 * zeta * omega],
            load: vec![0.0],
            bit: [vec![bit], vec![0.0]],
            bit_offset: [0.0, 0.0],
        }
    }

    /// An undamped oscillator: Newmark's average acceleration keeps the energy exactly
    /// and its phase error is the known (ωΔt)²/12 per radian.
    #[test]
    fn undamped_oscillator_conserves_energy_and_has_known_phase_error() {
        let w = 2.0 * std::f64::consts::PI;
        let sys = oscillator(w, 0.0, 0.0);
        let dt = 1e-3;
        let mut nm = Newmark::new(&sys, dt, 0.25, 0.5, 0);
        let law = Dashpot(0.0);
        let mut s = nm.initial_state(vec![1.0], vec![0.0], &law);
        let n = 10_000; // 10 periods
        for _ in 0..n {
            nm.step(&mut s, &law).unwrap();
        }
        let e = 0.5 * s.qd[0] * s.qd[0] + 0.5 * w * w * s.q[0] * s.q[0];
        assert!((e - 0.5 * w * w).abs() < 1e-9 * w * w, "energy {e}");
        // Numerical frequency: tan(ω̃Δt/2) = ωΔt/2.
        let wt = 2.0 * (w * dt / 2.0).atan() / dt;
        let exact = (wt * s.t).cos();
        assert!((s.q[0] - exact).abs() < 1e-6, "{} vs {exact}", s.q[0]);
    }

    /// A dashpot at the bit, solved implicitly, matches the same oscillator with the
    /// dashpot's damping put into C_r: the implicit bit solve is exact.
    #[test]
    fn implicit_bit_force_equals_linear_damping() {
        let w = 3.0;
        let c = 0.8;
        let with_bit = oscillator(w, 0.0, 1.0);
        let linear = oscillator(w, c / (2.0 * w), 0.0);
        let mut a = Newmark::new(&with_bit, 1e-2, 0.25, 0.5, 0);
        let mut b = Newmark::new(&linear, 1e-2, 0.25, 0.5, 0);
        let (la, lb) = (Dashpot(c), Dashpot(0.0));
        let mut sa = a.initial_state(vec![1.0], vec![0.5], &la);
        let mut sb = b.initial_state(vec![1.0], vec![0.5], &lb);
        for _ in 0..1000 {
            a.step(&mut sa, &la).unwrap();
            b.step(&mut sb, &lb).unwrap();
        }
        assert!(
            (sa.q[0] - sb.q[0]).abs() < 1e-12,
            "{} vs {}",
            sa.q[0],
            sb.q[0]
        );
        // And it is damped like the exact solution e^{−ζωt} to the discretization error.
        let zeta = c / (2.0 * w);
        let env = (1.0f64 + (0.5 / w).powi(2)).sqrt() * (-zeta * w * sa.t).exp();
        assert!(sa.q[0].abs() <= env * 1.01);
    }

    /// A linear explicit force −c_ex q̇ − k_ex q through the fixed point.
    struct Linear {
        c: f64,
        k: f64,
        active: bool,
    }
    impl ExplicitForce for Linear {
        fn is_active(&self) -> bool {
            self.active
        }
        fn modal_force(&mut self, _t: f64, q: &[f64], qd: &[f64], _qdd: &[f64], out: &mut [f64]) {
            out[0] = -self.c * qd[0] - self.k * q[0];
        }
    }

    /// An active explicit force that is identically zero converges in two iterations
    /// and gives the single implicit solve bit for bit (the fixed point adds nothing).
    #[test]
    fn zero_explicit_force_is_the_implicit_step_bit_for_bit() {
        let sys = oscillator(3.0, 0.05, 1.0);
        let law = Dashpot(0.7);
        let mut a = Newmark::new(&sys, 1e-2, 0.25, 0.5, 0);
        let mut b = Newmark::new(&sys, 1e-2, 0.25, 0.5, 0);
        let mut sa = a.initial_state(vec![1.0], vec![0.5], &law);
        let mut zero = Linear {
            c: 0.0,
            k: 0.0,
            active: true,
        };
        let mut sb = b.initial_state_with(vec![1.0], vec![0.5], &law, &mut zero);
        for _ in 0..500 {
            a.step(&mut sa, &law).unwrap();
            b.step_with(&mut sb, &law, &mut zero).unwrap();
        }
        assert_eq!(sa.q, sb.q);
        assert_eq!(sa.qd, sb.qd);
        assert_eq!(a.stats().fixed_point_iterations, 0);
        assert_eq!(b.stats().fixed_point_iterations, 2 * 500);
    }

    /// A linear force put on the right-hand side and iterated to convergence is the
    /// implicit step of the oscillator with that force in C_r, K_r, to the fixed-point
    /// tolerance (measured: max |Δq| 2.2e-9 over 10 s with tol = 1e-6, 2–4 iterations a
    /// step; asserted < 1e-7).
    #[test]
    fn explicit_linear_force_converges_to_the_implicit_solution() {
        let (w, c_ex, k_ex) = (3.0, 0.4, 2.0);
        let explicit = oscillator(w, 0.0, 0.0);
        let w2 = (w * w + k_ex).sqrt();
        let implicit = oscillator(w2, c_ex / (2.0 * w2), 0.0);
        let law = Dashpot(0.0);
        let mut a = Newmark::new(&explicit, 1e-2, 0.25, 0.5, 0);
        let mut b = Newmark::new(&implicit, 1e-2, 0.25, 0.5, 0);
        let mut f = Linear {
            c: c_ex,
            k: k_ex,
            active: true,
        };
        let mut sa = a.initial_state_with(vec![1.0], vec![0.0], &law, &mut f);
        let mut sb = b.initial_state(vec![1.0], vec![0.0], &law);
        let mut err: f64 = 0.0;
        for _ in 0..1000 {
            a.step_with(&mut sa, &law, &mut f).unwrap();
            b.step(&mut sb, &law).unwrap();
            err = err.max((sa.q[0] - sb.q[0]).abs());
        }
        assert!(err < 1e-7, "max |dq| {err}");
        let per_step = a.stats().fixed_point_iterations as f64 / 1000.0;
        assert!((2.0..=5.0).contains(&per_step), "{per_step}");
        assert_eq!(a.stats().fixed_point_failures, 0);
    }

    /// A fixed point that cannot contract (explicit stiffness far beyond 1/(βh²)) is
    /// counted as failed and halved until it contracts.
    #[test]
    fn stalled_fixed_point_halves_the_step() {
        let sys = oscillator(1.0, 0.0, 0.0);
        let law = Dashpot(0.0);
        // The iteration factor is βh²k: 2.5 at h = 0.1 (diverges), 0.625 at h = 0.05.
        let mut nm = Newmark::new(&sys, 0.1, 0.25, 0.5, 4);
        let mut f = Linear {
            c: 0.0,
            k: 1e3,
            active: true,
        };
        let mut s = nm.initial_state_with(vec![1.0], vec![0.0], &law, &mut f);
        nm.step_with(&mut s, &law, &mut f).unwrap();
        let st = nm.stats();
        assert_eq!(st.fixed_point_failures, 1, "{st:?}");
        assert_eq!(st.n_halvings, 2, "{st:?}");
        assert!((s.t - 0.1).abs() < 1e-15);
    }

    /// A law that never converges forces halving, which is counted, then an error.
    #[test]
    fn halving_is_counted_and_bounded() {
        struct Nan;
        impl PointLaw for Nan {
            fn load(&self, _v: [f64; 2]) -> BitLoad {
                BitLoad {
                    f_x: f64::NAN,
                    t_x: 0.0,
                    jacobian: [[0.0; 2]; 2],
                    on_bottom: true,
                }
            }
        }
        let sys = oscillator(1.0, 0.0, 1.0);
        let mut nm = Newmark::new(&sys, 1e-2, 0.25, 0.5, 2);
        let mut s = nm.initial_state(vec![0.0], vec![0.0], &Dashpot(0.0));
        let e = nm.step(&mut s, &Nan).unwrap_err();
        assert!(
            matches!(e, StepError::NoConvergence { halvings: 2, .. }),
            "{e}"
        );
    }
}
