//! The explicit nonlinear forces of the `seed` preset (docs/model.md §3.2, §3.4,
//! §4, §5), evaluated in physical coordinates from the modal state and projected with
//! Φᵀ, for the Newmark fixed point ([`ExplicitForce`]):
//!
//! - [`contact`]: borehole impacts and the rubbing torque, node by node (§5, D11);
//! - [`gyroscopic`]: f_KE, at three Gauss points per element (§3.2, D4);
//! - the non-diagonal part of the reduced fluid operators, −Φᵀ(C_f q̇ + K_f,fol q) per
//!   bending plane (§4): C_f (Coriolis, skew, plus the viscous drag c_v) and the
//!   friction follower stiffness are not Rayleigh-diagonal in the modal basis. They are
//!   put on the right-hand side as an explicit linear force so that the Newmark matrix
//!   S stays diagonal and the bit solve stays a 2×2 Newton; the fixed point converges
//!   for them at a rate γΔt‖Φᵀ C_f Φ‖ ≈ 1e-5 per iteration (their modal entries are
//!   ≲ 0.1 s⁻¹), far cheaper than factoring a dense S.
//!
//! - [`finite_strain`]: f_SE, the nonlinear rest of the finite-strain energy beyond
//!   K + K_g (§3.3, §3.4, D2), at three Gauss points per element.
//!
//! [`SeedForceModel`] holds what is built once per model (expansion matrices, Gauss
//! data, gaps, projected fluid matrices); [`SeedForces`] borrows it with the work
//! buffers of one integration, so nothing is allocated in the step loop.
//!
//! The expansion Φq of the two bending planes (2 × 322 rows × 79 modes, three
//! columns u, u̇, ü) was the largest cost of a step. Inside the fixed point it is not
//! recomputed: the trial state is linear in its q̈ (q = q^p + βh²q̈, q̇ = q̇^p + γhq̈),
//! so the planes keep the physical fields (u, u̇, ü) of the last accepted state, form
//! the predictor's fields from them with vector operations, and expand only each new
//! q̈ — none for the first trial, whose q̈ is the extrapolation 2q̈ₙ − q̈ₙ₋₁ of two
//! expanded accelerations, and one column per plane when a step is accepted. The
//! fields equal Φq to rounding; they are recomputed from the modal state every
//! [`RESYNC_STEPS`] accepted steps, and whenever the state stepped from is not the one
//! last accepted here (a new integration, a failed step), so rounding cannot
//! accumulate and the result stays a function of the modal state alone.

pub mod batch;
pub mod contact;
pub mod dense;
pub mod finite_strain;
pub mod gyroscopic;

use std::ops::Range;

use nalgebra::{DMatrix, DVector};

use super::newmark::{ExplicitForce, State, Trial, WallContact};
use contact::Wall;
use finite_strain::{StrainDofs, StrainElement, StrainGroups};
use gyroscopic::GyroPoint;

/// One bending plane in the reduced model: its modal coordinates and the expansion of
/// all nodes' (u, θ) (rows node·2 + component; zero rows for constrained DOFs).
#[derive(Clone, Debug)]
pub struct PlaneExpansion {
    /// The plane's modal coordinates in the reduced system.
    pub modes: Range<usize>,
    /// Φ of the plane on every node (rows node·2 + component, one column per mode).
    pub shapes: DMatrix<f64>,
    /// `shapes` stored row-major, for the projection Φᵀf ([`dense::project_add`]).
    pub shapes_t: Vec<f64>,
    /// Φᵀ C_f Φ, the Coriolis and viscous damping of the fluid (§4; None: fluid off).
    pub fluid_damping: Option<DMatrix<f64>>,
    /// Φᵀ K_f,fol Φ, the friction follower stiffness of the fluid (§4; None: fluid off).
    pub fluid_follower: Option<DMatrix<f64>>,
    /// [−Φᵀ C_f Φ | −Φᵀ K_f,fol Φ] column-major, applied to [q̇; q] in one pass.
    pub fluid: Option<Vec<f64>>,
}

impl PlaneExpansion {
    /// A plane from its expansion and, with the fluid on, its modal fluid operators.
    pub fn new(
        modes: Range<usize>,
        shapes: DMatrix<f64>,
        fluid: Option<(DMatrix<f64>, DMatrix<f64>)>,
    ) -> Self {
        let shapes_t = dense::row_major(shapes.as_slice(), shapes.nrows(), shapes.ncols());
        let stacked = fluid
            .as_ref()
            .map(|(c, k)| c.iter().chain(k.iter()).map(|v| -v).collect::<Vec<f64>>());
        let (fluid_damping, fluid_follower) = fluid.unzip();
        PlaneExpansion {
            modes,
            shapes,
            shapes_t,
            fluid_damping,
            fluid_follower,
            fluid: stacked,
        }
    }
}

/// Which explicit forces are on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ForceSwitches {
    /// Impacts and rubbing on the borehole wall (§5, `impacts`).
    pub impacts: bool,
    /// f_KE (§3.2, `gyroscopic`).
    pub gyroscopic: bool,
    /// The non-diagonal fluid terms (§4, `fluid`).
    pub fluid: bool,
    /// The groups of f_SE (§3.3, D2).
    pub strain: StrainGroups,
}

/// The model data of the explicit forces, built once.
#[derive(Clone, Debug)]
pub struct SeedForceModel {
    /// The number of nodes of the mesh.
    pub n_nodes: usize,
    /// The (u_y, θ_z) plane.
    pub y: PlaneExpansion,
    /// The (u_z, θ_y) plane.
    pub z: PlaneExpansion,
    /// The torsional modal coordinates in the reduced system.
    pub torsion_modes: Range<usize>,
    /// θ̃_x of every node per unit torsional modal coordinate (rows = nodes).
    pub torsion_shapes: DMatrix<f64>,
    /// The axial modal coordinates in the reduced system.
    pub axial_modes: Range<usize>,
    /// The dynamic u_x of every node per unit axial modal coordinate (rows = nodes).
    pub axial_shapes: DMatrix<f64>,
    /// The imposed spin Ω (θ̇_x = Ω + θ̃̇_x).
    pub omega: f64,
    /// The wall's stiffness and friction (§5).
    pub wall: Wall,
    /// Gap r_g per node, m (the element below the node's, §5).
    pub gap: Vec<f64>,
    /// Outer diameter D_o per node, m (the element below the node's).
    pub d_o: Vec<f64>,
    /// Gauss points of f_KE per element.
    pub gyro: Vec<[GyroPoint; 3]>,
    /// Gauss points and rigidities of f_SE per element.
    pub strain: Vec<StrainElement>,
    /// The same data, one array per value (see [`batch`]).
    pub batch: batch::ElementBatch,
    /// Which explicit forces are on.
    pub switches: ForceSwitches,
}

impl SeedForceModel {
    /// True when some explicit force can be non-zero: lateral modes exist and a
    /// switch is on, or the axial–torsion strain group is on (it acts without lateral
    /// motion too).
    pub fn is_active(&self) -> bool {
        let s = self.switches;
        let lateral = !self.y.modes.is_empty() || !self.z.modes.is_empty();
        (lateral && (s.impacts || s.gyroscopic || s.fluid || s.strain.any()))
            || s.strain.axial_torsion
    }

    /// The forces of one integration: this model with fresh work buffers.
    pub fn work(&self) -> SeedForces<'_> {
        let nn = self.n_nodes;
        let plane = |p: &PlaneExpansion| PlaneWork {
            state: DMatrix::zeros(p.modes.len(), 3),
            fields: DMatrix::zeros(2 * nn, 3),
            force: DVector::zeros(2 * nn),
            accepted: DMatrix::zeros(2 * nn, 4),
            predicted: DMatrix::zeros(2 * nn, 2),
            trial_acc: DVector::zeros(2 * nn),
            fluid_x: vec![0.0; 2 * p.modes.len()],
        };
        SeedForces {
            model: self,
            y: plane(&self.y),
            z: plane(&self.z),
            t_state: DMatrix::zeros(self.torsion_modes.len(), 3),
            t_fields: DMatrix::zeros(nn, 3),
            t_force: DVector::zeros(nn),
            a_state: DVector::zeros(self.axial_modes.len()),
            a_fields: DVector::zeros(nn),
            a_force: DVector::zeros(nn),
            nodal: batch::NodalFields::new(nn),
            element_forces: batch::ElementForces::new(self.gyro.len()),
            contacts: 0,
            wall_contact: None,
            accepted_serial: None,
            step: (0.0, 0.0),
        }
    }
}

/// Accepted steps between two recomputations of the planes' fields from the modal
/// state (see the module doc).
pub const RESYNC_STEPS: u64 = 1024;

struct PlaneWork {
    /// [q, q̇, q̈] of the plane's modes.
    state: DMatrix<f64>,
    /// [u, u̇, ü] of every physical DOF of the plane.
    fields: DMatrix<f64>,
    /// The physical force on every DOF of the plane.
    force: DVector<f64>,
    /// [u, u̇, ü, ü_prev] of the last accepted state (ü_prev: the state before it).
    accepted: DMatrix<f64>,
    /// [u^p, u̇^p] of the current step's predictor.
    predicted: DMatrix<f64>,
    /// ü of the current trial.
    trial_acc: DVector<f64>,
    /// [q̇; q] of the plane, the right-hand side of the fluid operators.
    fluid_x: Vec<f64>,
}

impl PlaneWork {
    /// The predictor's fields, and the first trial's ü = 2ü − ü_prev, from `accepted`.
    fn predict(&mut self, tr: &Trial<'_>) {
        let rows = self.accepted.nrows();
        for r in 0..rows {
            let (u, v, a, a_prev) = (
                self.accepted[(r, 0)],
                self.accepted[(r, 1)],
                self.accepted[(r, 2)],
                self.accepted[(r, 3)],
            );
            self.predicted[(r, 0)] = u + tr.h * v + tr.c1 * a;
            self.predicted[(r, 1)] = v + tr.c2 * a;
            self.trial_acc[r] = 2.0 * a - a_prev;
        }
    }

    /// `fields` of the trial from the predictor and `trial_acc` (the acceleration
    /// column only when `with_acc`: the z plane's stays zero, as in `modal_force`).
    fn trial_fields(&mut self, tr: &Trial<'_>, with_acc: bool) {
        for r in 0..self.fields.nrows() {
            let a = self.trial_acc[r];
            self.fields[(r, 0)] = self.predicted[(r, 0)] + tr.bh2 * a;
            self.fields[(r, 1)] = self.predicted[(r, 1)] + tr.gh * a;
            if with_acc {
                self.fields[(r, 2)] = a;
            }
        }
    }

    /// `accepted` after the step ended with the physical ü in `trial_acc` (βh², γh of
    /// the step).
    fn accept(&mut self, (bh2, gh): (f64, f64)) {
        for r in 0..self.accepted.nrows() {
            let a = self.trial_acc[r];
            self.accepted[(r, 3)] = self.accepted[(r, 2)];
            self.accepted[(r, 0)] = self.predicted[(r, 0)] + bh2 * a;
            self.accepted[(r, 1)] = self.predicted[(r, 1)] + gh * a;
            self.accepted[(r, 2)] = a;
        }
    }
}

/// The explicit forces of one integration (the model data and work buffers).
pub struct SeedForces<'a> {
    model: &'a SeedForceModel,
    y: PlaneWork,
    z: PlaneWork,
    /// [q, q̇, q̈] of the torsional modes and [θ̃_x, θ̃̇_x, θ̈_x] of every node.
    t_state: DMatrix<f64>,
    t_fields: DMatrix<f64>,
    t_force: DVector<f64>,
    /// Axial modal coordinates, dynamic u_x of every node, and its force.
    a_state: DVector<f64>,
    a_fields: DVector<f64>,
    a_force: DVector<f64>,
    /// The nodal fields and element forces of the batched f_KE and f_SE.
    nodal: batch::NodalFields,
    element_forces: batch::ElementForces,
    /// Nodes in contact at the last evaluation.
    contacts: usize,
    /// The wall's contact at the last accepted state (None: impacts off).
    wall_contact: Option<WallContact>,
    /// The serial of the state the planes' `accepted` fields belong to.
    accepted_serial: Option<u64>,
    /// (βh², γh) of the current step.
    step: (f64, f64),
}

impl SeedForces<'_> {
    /// How many nodes touched the wall at the last evaluation.
    pub fn contacts(&self) -> usize {
        self.contacts
    }

    /// The nonlinear strain energy U_nl = Σ_e ∫W_nl of the modal displacement q at
    /// time t (the potential of f_SE, for energy checks). Uses the work buffers.
    pub fn strain_energy(&mut self, t: f64, q: &[f64]) -> f64 {
        let m = self.model;
        let g = m.switches.strain;
        if !g.any() {
            return 0.0;
        }
        for (p, w) in [(&m.y, &mut self.y), (&m.z, &mut self.z)] {
            load_state(&mut w.state, &p.modes, &[q]);
            expand(&mut w.fields, &p.shapes, &w.state);
        }
        load_state(&mut self.t_state, &m.torsion_modes, &[q]);
        expand(&mut self.t_fields, &m.torsion_shapes, &self.t_state);
        load_state_vec(&mut self.a_state, &m.axial_modes, q);
        self.a_fields.gemv(1.0, &m.axial_shapes, &self.a_state, 0.0);
        (0..m.strain.len())
            .map(|e| {
                finite_strain::element_energy(&m.strain[e], g, &self.strain_dofs(e), m.omega * t)
            })
            .sum()
    }

    fn strain_dofs(&self, e: usize) -> StrainDofs {
        let g4 = |f: &DMatrix<f64>| {
            [
                f[(2 * e, 0)],
                f[(2 * e + 1, 0)],
                f[(2 * e + 2, 0)],
                f[(2 * e + 3, 0)],
            ]
        };
        StrainDofs {
            ux: [self.a_fields[e], self.a_fields[e + 1]],
            y: g4(&self.y.fields),
            z: g4(&self.z.fields),
            tx: [self.t_fields[(e, 0)], self.t_fields[(e + 1, 0)]],
        }
    }
}

impl SeedForceModel {
    /// u_y and u_z of every physical DOF of the planes (rows node·2 + component) at the
    /// modal displacement `q`, as the forces expand them.
    pub fn plane_displacements(&self, q: &[f64], y: &mut [f64], z: &mut [f64]) {
        expand_planes(
            self,
            [y, z],
            [&q[self.y.modes.clone()], &q[self.z.modes.clone()]],
        );
    }
}

/// dst = shapes · state, column by column (an all-zero column is not multiplied, so
/// the z plane's unused acceleration column costs nothing).
fn expand(dst: &mut DMatrix<f64>, shapes: &DMatrix<f64>, state: &DMatrix<f64>) {
    for c in 0..state.ncols() {
        expand_column(
            dst.column_mut(c).as_mut_slice(),
            shapes,
            state.column(c).as_slice(),
        );
    }
}

/// The planes' fields from modal columns, both planes in one pass over the y plane's
/// matrix: the z plane is its mirror (docs/model.md §2.1; `Model` builds Φ_z = TΦ_y),
/// so Φ_z q_z is Φ_y q_z with the rotation rows (odd rows) negated — the same numbers
/// as with Φ_z, negation rounding nothing.
fn expand_planes(m: &SeedForceModel, dst: [&mut [f64]; 2], coeffs: [&[f64]; 2]) {
    let [dy, dz] = dst;
    dy.fill(0.0);
    dz.fill(0.0);
    dense::gemv2_add([&mut *dy, &mut *dz], m.y.shapes.as_slice(), coeffs);
    mirror(dz);
}

/// Negate the rotation rows (odd rows: node·2 + 1) of a plane's column: T applied to
/// every node.
fn mirror(col: &mut [f64]) {
    for v in col.iter_mut().skip(1).step_by(2) {
        *v = -*v;
    }
}

/// dst = shapes · coeffs, one column ([`dense::expand`]).
fn expand_column(dst: &mut [f64], shapes: &DMatrix<f64>, coeffs: &[f64]) {
    if coeffs.iter().all(|a| *a == 0.0) {
        dst.fill(0.0);
    } else {
        dense::expand(dst, shapes.as_slice(), coeffs);
    }
}

/// out += shapesᵀ · force (dot products of contiguous columns).
fn project(out: &mut [f64], shapes: &DMatrix<f64>, force: &DVector<f64>) {
    let rows = shapes.nrows();
    let sh = shapes.as_slice();
    let f = force.as_slice();
    for (j, o) in out.iter_mut().enumerate() {
        *o += dot(&sh[j * rows..(j + 1) * rows], f);
    }
}

/// A dot product with eight independent partial sums in a fixed order: a single
/// running sum is bound by the latency of one addition per element (it was 40 % of a
/// seed time step); eight lanes let the additions overlap and vectorize, and the
/// summation order stays the same on every run.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    const LANES: usize = 8;
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    let pairs = [
        acc[0] + acc[4],
        acc[1] + acc[5],
        acc[2] + acc[6],
        acc[3] + acc[7],
    ];
    (pairs[0] + pairs[2]) + (pairs[1] + pairs[3]) + tail
}

fn load_state(dst: &mut DMatrix<f64>, range: &Range<usize>, cols: &[&[f64]]) {
    for (c, src) in cols.iter().enumerate() {
        for (r, j) in range.clone().enumerate() {
            dst[(r, c)] = src[j];
        }
    }
}

fn load_state_vec(dst: &mut DVector<f64>, range: &Range<usize>, src: &[f64]) {
    for (r, j) in range.clone().enumerate() {
        dst[r] = src[j];
    }
}

impl ExplicitForce for SeedForces<'_> {
    fn is_active(&self) -> bool {
        self.model.is_active()
    }

    fn modal_force(&mut self, t: f64, q: &[f64], qd: &[f64], qdd: &[f64], out: &mut [f64]) {
        let m = self.model;
        out.fill(0.0);
        if !m.is_active() {
            return;
        }
        // Physical fields of the bending planes.
        // f_KE needs θ̈_z but not θ̈_y: the z plane's acceleration column stays zero
        // and is skipped by `expand`.
        load_state(&mut self.y.state, &m.y.modes, &[q, qd, qdd]);
        load_state(&mut self.z.state, &m.z.modes, &[q, qd]);
        for (p, w) in [(&m.y, &mut self.y), (&m.z, &mut self.z)] {
            expand(&mut w.fields, &p.shapes, &w.state);
        }
        self.evaluate(t, q, qd, qdd, out);
    }

    fn trial_force(&mut self, tr: &Trial<'_>, out: &mut [f64]) {
        let m = self.model;
        out.fill(0.0);
        if !m.is_active() {
            return;
        }
        if tr.first {
            let s = tr.from;
            if self.accepted_serial != Some(s.serial) || s.serial.is_multiple_of(RESYNC_STEPS) {
                for (c, src) in [&s.q, &s.qd, &s.qdd, &s.qdd_prev].into_iter().enumerate() {
                    expand_planes(
                        m,
                        [
                            self.y.accepted.column_mut(c).as_mut_slice(),
                            self.z.accepted.column_mut(c).as_mut_slice(),
                        ],
                        [&src[m.y.modes.clone()], &src[m.z.modes.clone()]],
                    );
                }
                self.accepted_serial = Some(s.serial);
            }
            self.y.predict(tr);
            self.z.predict(tr);
            self.step = (tr.bh2, tr.gh);
        } else {
            expand_planes(
                m,
                [
                    self.y.trial_acc.as_mut_slice(),
                    self.z.trial_acc.as_mut_slice(),
                ],
                [&tr.qdd[m.y.modes.clone()], &tr.qdd[m.z.modes.clone()]],
            );
        }
        self.y.trial_fields(tr, true);
        self.z.trial_fields(tr, false);
        self.evaluate(tr.t, tr.q, tr.qd, tr.qdd, out);
    }

    fn accepted(&mut self, state: &State) {
        let m = self.model;
        if !m.is_active() || self.accepted_serial.is_none() {
            return;
        }
        expand_planes(
            m,
            [
                self.y.trial_acc.as_mut_slice(),
                self.z.trial_acc.as_mut_slice(),
            ],
            [&state.qdd[m.y.modes.clone()], &state.qdd[m.z.modes.clone()]],
        );
        self.y.accept(self.step);
        self.z.accept(self.step);
        self.accepted_serial = Some(state.serial);
        if m.switches.impacts {
            let (mut nodes, mut force) = (0, 0.0);
            for node in 0..m.n_nodes {
                let (uy, uz) = (
                    self.y.accepted[(2 * node, 0)],
                    self.z.accepted[(2 * node, 0)],
                );
                if let Some((f_n, _)) = m.wall.normal_force(m.gap[node], uy, uz) {
                    nodes += 1;
                    force += f_n;
                }
            }
            self.wall_contact = Some(WallContact { nodes, force });
        }
    }

    fn wall_contact(&self) -> Option<WallContact> {
        self.wall_contact
    }
}

impl SeedForces<'_> {
    /// The nodal arrays of the batched element forces from the fields.
    fn gather(&mut self) {
        let m = self.model;
        let nd = &mut self.nodal;
        let split = |f: &DMatrix<f64>, c: usize, out: &mut [Vec<f64>; 2]| {
            let col = f.column(c);
            let [u, th] = out;
            for (n, (u, th)) in u.iter_mut().zip(th.iter_mut()).enumerate() {
                *u = col[2 * n];
                *th = col[2 * n + 1];
            }
        };
        for (c, out) in nd.y.iter_mut().enumerate() {
            split(&self.y.fields, c, out);
        }
        for (c, out) in nd.z.iter_mut().enumerate() {
            split(&self.z.fields, c, out);
        }
        for n in 0..m.n_nodes {
            nd.spin_v[n] = m.omega + self.t_fields[(n, 1)];
            nd.spin_a[n] = self.t_fields[(n, 2)];
            nd.tx[n] = self.t_fields[(n, 0)];
            nd.ux[n] = self.a_fields[n];
        }
    }

    /// Add the element forces of the last batch to the nodes, element by element in
    /// ascending order (the order of the element-by-element loop); `axial`: f_SE,
    /// which also acts on u_x.
    fn scatter(&mut self, axial: bool) {
        let f = &self.element_forces;
        for e in 0..f.y[0].len() {
            for i in 0..4 {
                self.y.force[2 * e + i] += f.y[i][e];
                self.z.force[2 * e + i] += f.z[i][e];
            }
            if axial {
                self.a_force[e] += f.ux[0][e];
                self.a_force[e + 1] += f.ux[1][e];
            }
            self.t_force[e] += f.tx[0][e];
            self.t_force[e + 1] += f.tx[1][e];
        }
    }

    /// The modal force from the planes' `fields` (already set) and the modal state
    /// of the other families, added into `out`.
    fn evaluate(&mut self, t: f64, q: &[f64], qd: &[f64], qdd: &[f64], out: &mut [f64]) {
        let m = self.model;
        let sw = m.switches;
        self.y.force.fill(0.0);
        self.z.force.fill(0.0);
        // The spin.
        load_state(&mut self.t_state, &m.torsion_modes, &[q, qd, qdd]);
        expand(&mut self.t_fields, &m.torsion_shapes, &self.t_state);
        self.t_force.fill(0.0);
        // Impacts and rubbing, node by node.
        self.contacts = 0;
        if sw.impacts {
            for node in 0..m.n_nodes {
                let (uy, uz) = (self.y.fields[(2 * node, 0)], self.z.fields[(2 * node, 0)]);
                let spin = m.omega + self.t_fields[(node, 1)];
                if let Some(c) = m.wall.node(m.gap[node], m.d_o[node], uy, uz, spin) {
                    self.contacts += 1;
                    self.y.force[2 * node] += c.f_y;
                    self.z.force[2 * node] += c.f_z;
                    self.t_force[node] += c.t_x;
                }
            }
        }
        // f_KE and f_SE at the Gauss points, all elements at once (`batch`); the cos/sin
        // form of f_SE element by element.
        let strain_batched = !(sw.strain.rotated && sw.strain.torsion_bending);
        if sw.strain.any() {
            load_state_vec(&mut self.a_state, &m.axial_modes, q);
            self.a_fields.gemv(1.0, &m.axial_shapes, &self.a_state, 0.0);
            self.a_force.fill(0.0);
        }
        if sw.gyroscopic || (sw.strain.any() && strain_batched) {
            self.gather();
        }
        if sw.gyroscopic {
            batch::gyroscopic(&m.batch, &self.nodal, &mut self.element_forces);
            self.scatter(false);
        }
        if sw.strain.any() {
            if strain_batched {
                batch::finite_strain(&m.batch, sw.strain, &self.nodal, &mut self.element_forces);
                self.scatter(true);
            } else {
                for (e, el) in m.strain.iter().enumerate() {
                    let d = self.strain_dofs(e);
                    let f = finite_strain::element_force(el, sw.strain, &d, m.omega * t);
                    for i in 0..4 {
                        self.y.force[2 * e + i] += f.y[i];
                        self.z.force[2 * e + i] += f.z[i];
                    }
                    self.a_force[e] += f.ux[0];
                    self.a_force[e + 1] += f.ux[1];
                    self.t_force[e] += f.tx[0];
                    self.t_force[e + 1] += f.tx[1];
                }
            }
            project(
                &mut out[m.axial_modes.clone()],
                &m.axial_shapes,
                &self.a_force,
            );
        }
        // Φ_zᵀ f_z = Φ_yᵀ(T f_z) (see `expand_planes`): both planes in one pass.
        mirror(self.z.force.as_mut_slice());
        {
            let (lo, hi) = out.split_at_mut(m.z.modes.start);
            dense::project2_add(
                [&mut lo[m.y.modes.clone()], &mut hi[..m.z.modes.len()]],
                &m.y.shapes_t,
                [self.y.force.as_slice(), self.z.force.as_slice()],
            );
        }
        for (p, w) in [(&m.y, &mut self.y), (&m.z, &mut self.z)] {
            let n = p.modes.len();
            let o = &mut out[p.modes.clone()];
            if let (true, Some(fl)) = (sw.fluid, &p.fluid) {
                w.fluid_x[..n].copy_from_slice(&qd[p.modes.clone()]);
                w.fluid_x[n..].copy_from_slice(&q[p.modes.clone()]);
                dense::gemv_add(o, fl, &w.fluid_x);
            }
        }
        project(
            &mut out[m.torsion_modes.clone()],
            &m.torsion_shapes,
            &self.t_force,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::PlaneExpansion;
    use crate::model::Model;
    use crate::model::bit_rock::BitLoad;
    use crate::model::newmark::{FixedPoint, Newmark, PointLaw};
    use crate::model::params::{ModelParams, ParamValue, Preset};
    use crate::model::testing::{Free, seed};
    use crate::model::window::Window;
    use crate::random::GMatrix;
    use std::collections::BTreeMap;

    /// The reduced seed system: 1 + 3 axial, 4 torsional, 79 + 79 lateral modes; a
    /// y-plane mode touches only (u_y, θ_z), and the D9 perturbation starts only y-plane
    /// modes (and, through the axial v0, the axial ones).
    #[test]
    fn reduced_seed_system_has_the_lateral_families() {
        let m = seed(&[]);
        assert_eq!(m.n_modes(), 4 + 4 + 79 + 79);
        let f = m.forces.as_ref().unwrap();
        assert_eq!((f.y.modes.clone(), f.z.modes.clone()), (8..87, 87..166));
        assert_eq!(f.y.shapes.nrows(), 2 * 161);
        // The bit and the top are held laterally; the expansion has zero rows there.
        assert!(f.y.shapes.row(0).iter().all(|v| *v == 0.0));
        assert!(f.y.shapes.row(2 * 160).iter().all(|v| *v == 0.0));
        // Gaps: pipe, collar from the junction node on.
        assert!((f.gap[139] - 0.0865).abs() < 1e-12 && (f.gap[140] - 0.0357).abs() < 1e-12);
        let qd = &m.initial_velocity;
        assert!(qd[8..87].iter().any(|v| v.abs() > 1e-6));
        assert!(qd[87..166].iter().all(|v| *v == 0.0));
        assert!(qd[4..8].iter().all(|v| *v == 0.0));
        // The projection reproduces the D9 field on the bottom assembly: u̇_y(1500 m).
        let row = f.y.shapes.row(2 * 150);
        let v: f64 = row.iter().zip(&qd[8..87]).map(|(a, b)| a * b).sum();
        assert!((v - 1e-3).abs() < 5e-5, "u_y' at 1500 m: {v}");
        // Lateral modes carry no bit coupling and no constant load.
        assert!(m.system.bit[0][8..].iter().all(|v| *v == 0.0));
        assert!(m.system.load[8..].iter().all(|v| *v == 0.0));
        // The fluid's modal damping is not diagonal (hence explicit), and small: the
        // fixed point contracts it by γΔt·max|C_r| per iteration.
        let c = f.y.fluid_damping.as_ref().unwrap();
        assert!(c[(0, 1)].abs() > 1e-6 * c[(0, 0)].abs());
        let k = f.y.fluid_follower.as_ref().unwrap();
        eprintln!(
            "max |Phi^T C_f Phi| {:e} 1/s, max |Phi^T K_fol Phi| {:e} 1/s^2",
            c.amax(),
            k.amax()
        );
        assert!(c.amax() < 0.1, "{}", c.amax());
    }

    /// With the bending planes off (n_lateral_modes = 0) and the fluid and the
    /// axial–torsion strain group off, the seed preset integrates exactly the
    /// axial–torsional model: the same record, bit for bit.
    #[test]
    fn seed_without_lateral_families_is_the_axial_torsional_model() {
        let over = [
            ("n_lateral_modes", 0.0),
            ("fluid", 0.0),
            ("strain_axial_torsion", 0.0),
            ("t_end", 20.0),
            ("dt", 1e-4),
        ];
        let s = seed(&over);
        assert!(!s.forces.as_ref().unwrap().is_active());
        let o: BTreeMap<String, ParamValue> = over[3..]
            .iter()
            .map(|(k, v)| (k.to_string(), ParamValue::Number(*v)))
            .collect();
        let a = Model::new(
            Preset::AxialTorsional,
            ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap(),
        )
        .unwrap();
        let w = Window {
            t_start: 10.0,
            t_end: 20.0,
            n_t: 1000,
        };
        let g = GMatrix::IDENTITY;
        let (rs, ra) = (
            s.integrate(g, &w, s.params.dt).unwrap(),
            a.simulate(g, &w).unwrap(),
        );
        assert_eq!(rs.record, ra.record);
        assert_eq!(rs.conv, ra.conv);
        assert_eq!(rs.stats, ra.stats);
    }

    fn energy(m: &Model, q: &[f64], qd: &[f64]) -> f64 {
        let s = &m.system;
        (0..s.n())
            .map(|j| 0.5 * qd[j] * qd[j] + 0.5 * s.stiffness[j] * q[j] * q[j] - s.load[j] * q[j])
            .sum()
    }

    /// Undamped (α = β = 0), no bit, no impacts, no fluid: 2 s of free vibration from
    /// the initial state (axial v0, spin Ω, the D9 lateral velocity) at Δt = 5e-5 with
    /// f_KE and f_SE on. Measured: largest relative drift of the energy (kinetic,
    /// quadratic and U_nl) over the run 3.9e-7 of E₀ = 1.07 J (the gyroscopic force is
    /// skew at constant spin, f_SE derives from U_nl, and the spin barely varies);
    /// asserted below 1e-6.
    #[test]
    fn undamped_free_vibration_keeps_its_energy() {
        let m = seed(&[
            ("alpha_damping", 0.0),
            ("beta_damping", 0.0),
            ("impacts", 0.0),
            ("fluid", 0.0),
        ]);
        let fm = m.forces.as_ref().unwrap();
        let mut work = fm.work();
        let mut nm =
            Newmark::new(&m.system, 5e-5, 0.25, 0.5, 4).with_fixed_point(FixedPoint::default());
        let mut s = nm.initial_state_with(
            vec![0.0; m.n_modes()],
            m.initial_velocity.clone(),
            &Free,
            &mut work,
        );
        let e0 = energy(&m, &s.q, &s.qd) + work.strain_energy(s.t, &s.q);
        let mut drift: f64 = 0.0;
        let mut u_nl: f64 = 0.0;
        for _ in 0..40_000 {
            nm.step_with(&mut s, &Free, &mut work).unwrap();
            let u = work.strain_energy(s.t, &s.q);
            u_nl = u_nl.max(u.abs());
            drift = drift.max((energy(&m, &s.q, &s.qd) + u - e0).abs() / e0);
        }
        eprintln!("E0 {e0:e} J, max |U_nl| {u_nl:e} J");
        eprintln!("energy drift {drift:e}, stats {:?}", nm.stats());
        assert!(drift < 1e-6, "relative energy drift {drift}");
        // The gyroscopic coupling moves the z plane, which started at rest.
        assert!(s.qd[87..].iter().any(|v| v.abs() > 0.0));
    }

    /// The planes' fields carried across steps (module doc) equal the expansion of the
    /// modal state: after 3 000 steps (two resyncs) a trial built from the accepted
    /// state gives the force `modal_force` gives at the same (q, q̇, q̈), to rounding
    /// (measured 3e-16 relative; asserted 1e-9), for the first trial and a later one.
    #[test]
    fn carried_fields_give_the_force_of_the_modal_state() {
        use crate::model::newmark::{ExplicitForce, Trial};
        let m = seed(&[]);
        let fm = m.forces.as_ref().unwrap();
        let mut work = fm.work();
        let law = Bit(&m);
        let h = m.params.dt;
        let mut nm = Newmark::new(&m.system, h, 0.25, 0.5, 10);
        let mut s = nm.initial_state_with(
            vec![0.0; m.n_modes()],
            m.initial_velocity.clone(),
            &law,
            &mut work,
        );
        for _ in 0..3_000 {
            nm.step_with(&mut s, &law, &mut work).unwrap();
        }
        let n = m.n_modes();
        let (c1, c2, bh2, gh) = (0.25 * h * h, 0.5 * h, 0.25 * h * h, 0.5 * h);
        let mut qdd: Vec<f64> = (0..n).map(|j| 2.0 * s.qdd[j] - s.qdd_prev[j]).collect();
        for first in [true, false] {
            let q: Vec<f64> = (0..n)
                .map(|j| s.q[j] + h * s.qd[j] + c1 * s.qdd[j] + bh2 * qdd[j])
                .collect();
            let qd: Vec<f64> = (0..n)
                .map(|j| s.qd[j] + c2 * s.qdd[j] + gh * qdd[j])
                .collect();
            let trial = Trial {
                t: s.t + h,
                q: &q,
                qd: &qd,
                qdd: &qdd,
                from: &s,
                first,
                h,
                c1,
                c2,
                bh2,
                gh,
            };
            let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
            work.trial_force(&trial, &mut a);
            work.modal_force(s.t + h, &q, &qd, &qdd, &mut b);
            let scale = b.iter().fold(0.0f64, |x, v| x.max(v.abs()));
            let err = a
                .iter()
                .zip(&b)
                .fold(0.0f64, |x, (p, r)| x.max((p - r).abs()));
            eprintln!("first {first}: max |trial - modal| {err:e} of {scale:e}");
            assert!(scale > 0.0 && err <= 1e-9 * scale, "{err} vs {scale}");
            // A later trial: another q̈, expanded afresh.
            for v in qdd.iter_mut() {
                *v *= 1.001;
            }
        }
    }

    /// The deterministic bit law (G = I).
    struct Bit<'a>(&'a Model);
    impl PointLaw for Bit<'_> {
        fn load(&self, v: [f64; 2]) -> BitLoad {
            self.0.law.load(&GMatrix::IDENTITY, v[0], v[1])
        }
    }

    /// A deterministic seed run (all forces on, Δt = 5e-5, 0–2 s): finite, the fixed
    /// point converges in 1–2 iterations a step (1.3 on average over this start-up: the first iterate,
    /// extrapolated from the last two steps' q̈, is often already within 1e-6), lateral
    /// motion appears from the D9 perturbation in y and, through f_KE
    /// and the fluid terms, in z (measured over 0–2 s: max |u_y| 2.26e-3 m, max |u_z|
    /// 5.5e-7 m, no wall contact).
    #[test]
    fn deterministic_seed_run_moves_laterally() {
        let m = seed(&[("t_end", 2.0)]);
        let w = Window {
            t_start: 1.0,
            t_end: 2.0,
            n_t: 100,
        };
        let t0 = std::time::Instant::now();
        let sim = m.simulate(GMatrix::IDENTITY, &w).unwrap();
        let wall = t0.elapsed().as_secs_f64();
        let st = sim.stats;
        eprintln!(
            "seed 2 s: {} steps, {:.1} us/step, stats {st:?}",
            st.n_steps,
            1e6 * wall / st.n_steps as f64
        );
        assert!(sim.record.omega_bit.iter().all(|v| v.is_finite()));
        assert!(st.fixed_point_iterations > st.n_steps);
        assert!(st.fixed_point_iterations <= 3 * st.n_steps);
        assert!(sim.conv.is_finite() && sim.conv > 0.0);

        // The same run stepped by hand, to look at the lateral planes.
        let fm = m.forces.as_ref().unwrap();
        let mut work = fm.work();
        let law = Bit(&m);
        let mut nm = Newmark::new(&m.system, 5e-5, 0.25, 0.5, 10);
        let mut s = nm.initial_state_with(
            vec![0.0; m.n_modes()],
            m.initial_velocity.clone(),
            &law,
            &mut work,
        );
        let (mut uy, mut uz, mut contacts) = (0.0f64, 0.0f64, 0usize);
        for k in 0..40_000 {
            nm.step_with(&mut s, &law, &mut work).unwrap();
            contacts = contacts.max(work.contacts());
            if k % 100 == 99 {
                for node in 0..fm.n_nodes {
                    let at = |p: &PlaneExpansion| -> f64 {
                        let r = p.shapes.row(2 * node);
                        r.iter()
                            .zip(&s.q[p.modes.clone()])
                            .map(|(a, b)| a * b)
                            .sum()
                    };
                    uy = uy.max(at(&fm.y).abs());
                    uz = uz.max(at(&fm.z).abs());
                }
            }
        }
        eprintln!("max |u_y| {uy:e} m, max |u_z| {uz:e} m, contacts {contacts}");
        assert!(uy > 1e-4, "no lateral motion in y: {uy}");
        assert!(uz > 0.0 && uz < uy, "z plane: {uz}");
    }
}
