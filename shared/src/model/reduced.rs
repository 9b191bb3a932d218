//! The built model: everything that does not depend on the realization (mesh,
//! prestress, modal bases, reduced operators, the seed preset's force data), computed
//! once by [`Model::new`] and shared by every realization of a job and every thread of a
//! worker.

use super::ModelError;
use super::{assembly, element, forces, modes, prestress};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::assembly::{Family, FamilyMatrices, LateralTerms};
use super::bit_rock::TuckerWang;
use super::forces::finite_strain::{StrainElement, StrainGroups, StrainSection};
use super::forces::{
    ForceSwitches, PlaneExpansion, SeedForceModel, contact::Wall, gyroscopic::GyroPoint,
};
use super::geometry::Mesh;
use super::modes::FamilyBasis;
use super::newmark::ReducedSystem;
use super::params::{ALL_MODES, ModelParams, Preset};
use super::prestress::Prestress;

/// A built model: everything that does not depend on the realization, computed once
/// and shared by every realization of a job (and by every thread of a worker).
#[derive(Clone, Debug)]
pub struct Model {
    /// The preset built: `seed` or `axial-torsional` (docs/model.md, the presets' table).
    pub preset: Preset,
    /// The parameters it was built with, validated.
    pub params: ModelParams,
    /// The finite-element mesh (D5).
    pub mesh: Mesh,
    /// The static prestressed state u_S, its element forces and the hook load (§3.4).
    pub prestress: Prestress,
    /// Free–free axial modes: the rigid translation and the first flexible ones (§3.5).
    pub axial: FamilyBasis,
    /// Fixed–free torsional modes; in the `seed` preset with `strain_axial_torsion` on,
    /// of the prestressed shaft (with the torsional geometric stiffness N J/A).
    pub torsional: FamilyBasis,
    /// The two bending planes of the `seed` preset (None for `axial-torsional`).
    pub lateral: Option<LateralBases>,
    /// The deterministic bit–rock law (§6); a realization randomizes it with its G_b (§8).
    pub law: TuckerWang,
    /// The reduced equations: axial modes first, then torsional ones, then (seed
    /// preset) the y-plane and the z-plane modes.
    pub system: ReducedSystem,
    /// The explicit nonlinear forces of the seed preset (None for `axial-torsional`).
    pub forces: Option<SeedForceModel>,
    /// Initial modal velocities (the uniform axial speed v0; θ̇ = Ω is the offset; in
    /// the seed preset the D9 lateral velocity on the bottom assembly, projected).
    pub initial_velocity: Vec<f64>,
    /// The axial speed at `x_observe` per unit modal velocity (the bit's own rows are
    /// `system.bit`, valid for displacements and velocities alike).
    pub observe_row: Vec<f64>,
    /// ΦᵀΦ, so that ‖U‖² = qᵀ(ΦᵀΦ)q without rebuilding U (the convergence integrand).
    pub gram: DMatrix<f64>,
}

/// The modal bases of the two bending planes (§3.5), top clamped, bit pinned, with
/// the stabilizer spring, K_g of the prestress and (if on) the fluid added mass. The
/// planes are mirror images (T = diag(1, −1, 1, −1)), so they have the same frequencies.
#[derive(Clone, Debug)]
pub struct LateralBases {
    /// (u_y, θ_z).
    pub y: FamilyBasis,
    /// (u_z, θ_y).
    pub z: FamilyBasis,
}

/// Natural frequencies of the reduced basis by family, in Hz (`worker modes`).
#[derive(Clone, Debug, Serialize)]
pub struct ModeReport {
    /// The preset's name.
    pub preset: &'static str,
    /// The kept flexible axial modes (free–free).
    pub axial: Vec<f64>,
    /// The kept torsional modes (fixed–free, D10).
    pub torsional: Vec<f64>,
    /// The kept flexible modes of one bending plane (both planes are identical).
    pub lateral: Vec<f64>,
    /// The rigid-body modes: the axial translation (in the basis) and the spin (the
    /// imposed rotation Ωt, Option B of §3.5).
    pub rigid: Vec<f64>,
    /// The boundary conditions of each family, in words (§7).
    pub boundary_conditions: serde_json::Value,
}

fn mode_count(v: f64) -> Option<usize> {
    if v == ALL_MODES {
        None
    } else {
        Some(v as usize)
    }
}

/// The two bending planes while the model is built: their bases and the family matrices
/// the seed's explicit forces and initial velocity still need.
struct LateralPlanes {
    bases: LateralBases,
    y: FamilyMatrices,
    z: FamilyMatrices,
}

impl Model {
    /// Build the model of `preset` with `params` (checked first): the mesh, the static
    /// prestress, the modal bases by family and the reduced operators, once per job.
    pub fn new(preset: Preset, params: ModelParams) -> Result<Model, ModelError> {
        params.validate()?;
        let mesh = Mesh::new(&params);
        let lateral_on = preset == Preset::Seed;
        let fluid_on = lateral_on && params.fluid == 1.0;
        let axial_fam = assembly::axial(&mesh, &params);
        let prestress = static_prestress(&mesh, &params, &axial_fam, fluid_on)?;
        let torsion_fam = if lateral_on && params.strain_axial_torsion == 1.0 {
            assembly::torsional_prestressed(&mesh, &params, &prestress.element_force)
        } else {
            assembly::torsional(&mesh, &params)
        };
        let planes = if lateral_on {
            Some(lateral_planes(&mesh, &params, &prestress, fluid_on)?)
        } else {
            None
        };
        let axial = modes::family_basis(&axial_fam, 1, mode_count(params.n_axial_modes))?;
        let torsional = modes::family_basis(&torsion_fam, 0, mode_count(params.n_torsional_modes))?;

        let lateral = planes.as_ref().map(|p| &p.bases);
        let system = reduced_system(&mesh, &params, &axial, &torsional, lateral, &torsion_fam);
        let initial_velocity = initial_velocity(
            &mesh,
            &params,
            (&axial_fam, &axial),
            &torsional,
            planes.as_ref(),
        );
        let forces = planes.as_ref().map(|p| {
            seed_forces(
                &mesh,
                &params,
                (&axial, &torsional),
                &p.bases,
                (&p.y, &p.z),
                fluid_on,
            )
        });
        let gram = block_gram(&[
            Some(&axial),
            Some(&torsional),
            lateral.map(|b| &b.y),
            lateral.map(|b| &b.z),
        ]);
        let nl = lateral.map_or(0, |b| b.y.n_modes() + b.z.n_modes());
        let obs_node = mesh.nearest_node(params.x_observe);
        let observe_row = concat(
            concat(row(&axial, obs_node), zeros(torsional.n_modes())),
            zeros(nl),
        );
        Ok(Model {
            preset,
            law: TuckerWang::from_params(&params),
            observe_row,
            params,
            mesh,
            prestress,
            axial,
            torsional,
            lateral: planes.map(|p| p.bases),
            system,
            forces,
            initial_velocity,
            gram,
        })
    }

    /// The number of modal coordinates of the reduced model (166 for the seed preset's
    /// defaults, §3.5).
    pub fn n_modes(&self) -> usize {
        self.system.n()
    }

    /// The natural frequencies by family and the boundary conditions (`worker modes`).
    pub fn mode_report(&self) -> ModeReport {
        let mut bc = serde_json::json!({
            "axial": "free-free (constant hook load at the top)",
            "torsional": "fixed-free (rotation Ωt imposed at the top)",
        });
        if self.lateral.is_some() {
            bc["lateral"] = serde_json::json!(
                "per plane: top clamped (u = θ = 0), bit pinned (u = 0), stabilizer spring at x_stab; \
                 K + K_g of the prestress; if fluid = 1 the fluid added mass, the centrifugal K_f and the axial flow load in the prestress"
            );
        }
        ModeReport {
            preset: self.preset.name(),
            axial: self.axial.flexible_hz(),
            torsional: self.torsional.flexible_hz(),
            lateral: self
                .lateral
                .as_ref()
                .map(|b| b.y.flexible_hz())
                .unwrap_or_default(),
            rigid: vec![0.0, 0.0],
            boundary_conditions: bc,
        }
    }
}

/// The row of a family's basis at `node` (zeros where the node's DOF is constrained).
fn row(b: &FamilyBasis, node: usize) -> Vec<f64> {
    match b.row_of(node) {
        Some(r) => b.shapes.row(r).iter().copied().collect(),
        None => vec![0.0; b.n_modes()],
    }
}

fn zeros(n: usize) -> Vec<f64> {
    vec![0.0; n]
}

fn concat(a: Vec<f64>, b: Vec<f64>) -> Vec<f64> {
    a.into_iter().chain(b).collect()
}

/// The static prestress (§3.4): gravity and, with the fluid on, its axial flow load,
/// balanced by the hook load and the rock's f_c.
fn static_prestress(
    mesh: &Mesh,
    params: &ModelParams,
    axial_fam: &FamilyMatrices,
    fluid_on: bool,
) -> Result<Prestress, ModelError> {
    let mut gravity = assembly::gravity_loads(mesh, params);
    if fluid_on {
        gravity += assembly::fluid_axial_loads(mesh, params);
    }
    let ea: Vec<f64> = mesh
        .sections
        .iter()
        .map(|s| params.young * s.area)
        .collect();
    let lengths: Vec<f64> = (0..mesh.n_elements())
        .map(|e| mesh.element_length(e))
        .collect();
    Ok(prestress::solve(
        axial_fam, &gravity, params.f_c, &ea, &lengths,
    )?)
}

/// The family matrices and modal bases of the two bending planes (§3.5) on the
/// prestressed string.
fn lateral_planes(
    mesh: &Mesh,
    params: &ModelParams,
    prestress: &Prestress,
    fluid_on: bool,
) -> Result<LateralPlanes, ModelError> {
    let terms = LateralTerms {
        fluid_mass: fluid_on,
        fluid_stiffness: fluid_on,
    };
    let n_lat = mode_count(params.n_lateral_modes);
    let fam = |family| assembly::lateral(mesh, params, family, &prestress.element_force, terms);
    let (y, z) = (fam(Family::LateralY), fam(Family::LateralZ));
    // The z plane is the y plane's mirror (§2.1): its basis is the y basis mirrored,
    // the same numbers its own eigenproblem gives (tested) at half the cost, and one
    // expansion matrix then serves both planes (forces/mod.rs).
    let basis_y = modes::family_basis(&y, 0, n_lat)?;
    let bases = LateralBases {
        z: basis_y.mirrored(Family::LateralZ),
        y: basis_y,
    };
    Ok(LateralPlanes { bases, y, z })
}

/// The reduced operators on [axial, torsional, lateral y, lateral z] modes: the
/// diagonal stiffness ω² and Rayleigh damping, the constant loads and the bit's rows.
fn reduced_system(
    mesh: &Mesh,
    params: &ModelParams,
    axial: &FamilyBasis,
    torsional: &FamilyBasis,
    lateral: Option<&LateralBases>,
    torsion_fam: &FamilyMatrices,
) -> ReducedSystem {
    let bit_node = mesh.n_nodes() - 1;
    let (na, nt) = (axial.n_modes(), torsional.n_modes());
    let (ny, nz) = lateral.map_or((0, 0), |b| (b.y.n_modes(), b.z.n_modes()));
    let lateral_omega2: Vec<f64> = lateral
        .map(|b| b.y.omega2.iter().chain(&b.z.omega2).copied().collect())
        .unwrap_or_default();
    let omega2 = concat(
        concat(axial.omega2.clone(), torsional.omega2.clone()),
        lateral_omega2,
    );
    let (alpha, beta) = (params.alpha_damping, params.beta_damping);
    let damping = omega2.iter().map(|w2| alpha + beta * w2).collect();
    // Constant loads: +f_c on the bit (it balances the static reaction, §3.4) and
    // the Rayleigh mass damping of the imposed spin, −αΩ M 1, on the torsional DOFs
    // (damping acts on the total velocity, as with Option A of §3.5). Gravity, the
    // hook load and the fluid's axial load are balanced by the prestress; the
    // lateral planes carry no constant load.
    let bit_axial = row(axial, bit_node);
    let axial_load: Vec<f64> = bit_axial.iter().map(|phi| phi * params.f_c).collect();
    let spin_drag =
        torsional.shapes.transpose() * &torsion_fam.mass_row_sums * (-alpha * params.omega);
    let nl = ny + nz;
    let load = concat(
        concat(axial_load, spin_drag.iter().copied().collect()),
        zeros(nl),
    );
    let bit_torsion = row(torsional, bit_node);
    ReducedSystem {
        stiffness: omega2,
        damping,
        load,
        bit: [
            concat(concat(bit_axial, zeros(nt)), zeros(nl)),
            concat(concat(zeros(na), bit_torsion), zeros(nl)),
        ],
        bit_offset: [0.0, params.omega],
    }
}

/// Initial modal velocities q̇ = Φᵀ M u̇ (mass-normalized modes): the uniform axial speed
/// v0, no torsional one (θ̇ = Ω is the offset), and in the seed preset the D9 lateral
/// velocity u̇_y = v0_lateral on the bottom-assembly nodes (x ≥ l_dp), none in z.
fn initial_velocity(
    mesh: &Mesh,
    params: &ModelParams,
    (axial_fam, axial): (&FamilyMatrices, &FamilyBasis),
    torsional: &FamilyBasis,
    planes: Option<&LateralPlanes>,
) -> Vec<f64> {
    let v0 = DVector::from_element(axial_fam.nodes.len(), params.v0_axial);
    let qd_axial = axial.shapes.transpose() * &axial_fam.mass * v0;
    let mut initial_velocity = concat(
        qd_axial.iter().copied().collect(),
        zeros(torsional.n_modes()),
    );
    if let Some(p) = planes {
        let fy = &p.y;
        let v = DVector::from_iterator(
            fy.nodes.len(),
            fy.nodes.iter().zip(&fy.components).map(|(&n, &c)| {
                if c == 0 && mesh.x[n] >= params.l_dp - 1e-9 {
                    params.v0_lateral
                } else {
                    0.0
                }
            }),
        );
        let qd_y = p.bases.y.shapes.transpose() * &fy.mass * v;
        initial_velocity.extend(qd_y.iter());
        initial_velocity.extend(zeros(p.bases.z.n_modes()));
    }
    initial_velocity
}

/// ΦᵀΦ of the block-diagonal basis [axial, torsional, lateral y, lateral z] (absent
/// families skipped).
fn block_gram(blocks: &[Option<&FamilyBasis>]) -> DMatrix<f64> {
    let n: usize = blocks.iter().flatten().map(|b| b.n_modes()).sum();
    let mut g = DMatrix::zeros(n, n);
    let mut at = 0;
    for b in blocks.iter().flatten() {
        let k = b.n_modes();
        g.view_mut((at, at), (k, k))
            .copy_from(&(b.shapes.transpose() * &b.shapes));
        at += k;
    }
    g
}

/// The expansion of a family's basis to every node: rows node·d + component, zero
/// rows for the constrained DOFs.
fn full_rows(b: &FamilyBasis, n_nodes: usize) -> DMatrix<f64> {
    let d = b.family.dofs_per_node();
    let mut out = DMatrix::zeros(n_nodes * d, b.n_modes());
    for (r, (&node, &c)) in b.nodes.iter().zip(&b.components).enumerate() {
        out.row_mut(node * d + c).copy_from(&b.shapes.row(r));
    }
    out
}

/// The data of the explicit forces of the seed preset (see [`forces`]).
#[allow(clippy::too_many_arguments)]
fn seed_forces(
    mesh: &Mesh,
    p: &ModelParams,
    (axial, torsional): (&FamilyBasis, &FamilyBasis),
    lat: &LateralBases,
    (fy, fz): (&FamilyMatrices, &FamilyMatrices),
    fluid_on: bool,
) -> SeedForceModel {
    let (na, nt) = (axial.n_modes(), torsional.n_modes());
    let nn = mesh.n_nodes();
    let ne = mesh.n_elements();
    let (ny, nz) = (lat.y.n_modes(), lat.z.n_modes());
    let y0 = na + nt;
    let plane = |b: &FamilyBasis, fam: &FamilyMatrices, modes: std::ops::Range<usize>| {
        let fluid = fluid_on.then(|| {
            let (c, k) = assembly::lateral_fluid_operators(mesh, p, fam.family);
            let project = |a: &DMatrix<f64>| b.shapes.transpose() * a * &b.shapes;
            (project(&c), project(&k))
        });
        PlaneExpansion::new(modes, full_rows(b, nn), fluid)
    };
    let section_of_node = |i: usize| mesh.sections[i.min(ne - 1)];
    let g = p.shear_modulus();
    let gyro: Vec<[GyroPoint; 3]> = (0..ne)
        .map(|e| {
            let s = mesh.sections[e];
            let l = mesh.element_length(e);
            let phi = element::shear_parameter(p.young * s.inertia, p.k_s * g * s.area, l);
            GyroPoint::element(p.rho * s.polar, l, phi)
        })
        .collect();
    let strain: Vec<StrainElement> = (0..ne)
        .map(|e| {
            let s = mesh.sections[e];
            let l = mesh.element_length(e);
            let phi = element::shear_parameter(p.young * s.inertia, p.k_s * g * s.area, l);
            let (ro, ri) = (0.5 * s.d_o, 0.5 * s.d_i);
            let j6 = std::f64::consts::PI / 3.0 * (ro.powi(6) - ri.powi(6));
            let section = StrainSection {
                ea: p.young * s.area,
                ei: p.young * s.inertia,
                ej: p.young * s.polar,
                ej6: p.young * j6,
                ksga: p.k_s * g * s.area,
            };
            StrainElement::new(section, l, phi)
        })
        .collect();
    SeedForceModel {
        n_nodes: nn,
        y: plane(&lat.y, fy, y0..y0 + ny),
        z: plane(&lat.z, fz, y0 + ny..y0 + ny + nz),
        axial_modes: 0..na,
        axial_shapes: full_rows(axial, nn),
        torsion_modes: na..na + nt,
        torsion_shapes: full_rows(torsional, nn),
        omega: p.omega,
        wall: Wall {
            k_ip: p.k_ip,
            mu_ip: p.mu_ip,
            eps: p.rub_eps,
        },
        gap: (0..nn)
            .map(|i| 0.5 * (p.d_ch - section_of_node(i).d_o))
            .collect(),
        d_o: (0..nn).map(|i| section_of_node(i).d_o).collect(),
        batch: forces::batch::ElementBatch::new(&gyro, &strain),
        gyro,
        strain,
        switches: ForceSwitches {
            impacts: p.impacts == 1.0,
            gyroscopic: p.gyroscopic == 1.0,
            fluid: fluid_on,
            strain: StrainGroups {
                axial_lateral: p.strain_axial_lateral == 1.0,
                axial_torsion: p.strain_axial_torsion == 1.0,
                torsion_bending: p.strain_torsion_bending == 1.0,
                rotated: p.strain_form == 1.0,
            },
        },
    }
}

impl Family {
    /// The family's name in snake case: `axial`, `torsional`, `lateral_y` or `lateral_z`.
    pub fn name(self) -> &'static str {
        match self {
            Family::Axial => "axial",
            Family::Torsional => "torsional",
            Family::LateralY => "lateral_y",
            Family::LateralZ => "lateral_z",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::ParamValue;
    use crate::model::window::Window;
    use crate::random::GMatrix;
    use std::collections::BTreeMap;

    fn params(preset: Preset, overrides: &[(&str, f64)]) -> ModelParams {
        let o: BTreeMap<String, ParamValue> = overrides
            .iter()
            .map(|(k, v)| (k.to_string(), ParamValue::Number(*v)))
            .collect();
        ModelParams::for_preset(preset, &o).unwrap()
    }

    fn seed(overrides: &[(&str, f64)]) -> Result<Model, ModelError> {
        Model::new(Preset::Seed, params(Preset::Seed, overrides))
    }

    fn close(what: &str, got: &[f64], want: &[f64], tol: f64) {
        assert!(got.len() >= want.len(), "{what}: {got:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(
                ((g - w) / w).abs() < tol,
                "{what}: got {:?}, want {want:?} within {tol}",
                &got[..want.len()]
            );
        }
    }

    /// The flexible lateral frequencies (one plane) of the prestressed string, built
    /// from the parts: `fluid_mass` adds M_f; `fluid_flow` adds the centrifugal K_f and
    /// the axial flow load in the prestress (both on in the `seed` preset with fluid = 1).
    fn lateral_hz(
        p: &ModelParams,
        fluid_mass: bool,
        fluid_flow: bool,
    ) -> Result<Vec<f64>, modes::ModesError> {
        let mesh = Mesh::new(p);
        let axial = assembly::axial(&mesh, p);
        let mut load = assembly::gravity_loads(&mesh, p);
        if fluid_flow {
            load += assembly::fluid_axial_loads(&mesh, p);
        }
        let ea: Vec<f64> = mesh.sections.iter().map(|s| p.young * s.area).collect();
        let l: Vec<f64> = (0..mesh.n_elements())
            .map(|e| mesh.element_length(e))
            .collect();
        let s = prestress::solve(&axial, &load, p.f_c, &ea, &l).unwrap();
        let terms = LateralTerms {
            fluid_mass,
            fluid_stiffness: fluid_flow,
        };
        let fam = assembly::lateral(&mesh, p, Family::LateralY, &s.element_force, terms);
        Ok(modes::family_basis(&fam, 0, None)?.flexible_hz())
    }

    /// `worker modes --preset seed` against docs/model.md §10.2:
    /// torsional fixed–free and axial free–free within 0.5 % (measured: torsional
    /// 0.23150, 1.19881, 2.32120, 3.45908 Hz, +0.09 % at most — the torsional geometric
    /// stiffness N J/A of the prestress; axial 1.20061, 2.87680, 4.66076 Hz); lateral
    /// first frequency with fluid 0.0223 Hz within 3 % (measured 0.021928 Hz, −1.7 %:
    /// the spec's value has added mass only, see `lateral_table_of_the_spec`) and the
    /// 79th per plane near 2.34 Hz (measured 2.3414 Hz; asserted within 1 %).
    #[test]
    fn seed_modes_of_the_spec() {
        let m = seed(&[]).unwrap();
        let r = m.mode_report();
        assert_eq!(r.preset, "seed");
        close(
            "torsional",
            &r.torsional,
            &[0.2313, 1.1978, 2.3193, 3.4562],
            5e-3,
        );
        close("axial", &r.axial, &[1.2006, 2.8768, 4.6608], 5e-3);
        assert_eq!(r.torsional.len(), 4);
        assert_eq!(r.axial.len(), 3);
        assert_eq!(r.lateral.len(), 79);
        close("lateral 1st", &r.lateral, &[0.0223], 0.03);
        close("lateral 79th", &r.lateral[78..], &[2.34], 0.01);
        // The two planes are mirror images: the z basis is the y basis mirrored, and
        // that is exactly what the z plane's own eigenproblem gives (bit for bit: the
        // Cholesky factor and the eigensolver only carry the signs of T through).
        let lat = m.lateral.as_ref().unwrap();
        assert_eq!(lat.y.n_available, 2 * 161 - 3);
        let terms = LateralTerms {
            fluid_mass: true,
            fluid_stiffness: true,
        };
        let own = assembly::lateral(
            &m.mesh,
            &m.params,
            Family::LateralZ,
            &m.prestress.element_force,
            terms,
        );
        let own = modes::family_basis(&own, 0, Some(79)).unwrap();
        assert_eq!(own.omega2, lat.z.omega2);
        assert_eq!(own.shapes, lat.z.shapes);
        assert_eq!(
            (&own.nodes, &own.components),
            (&lat.z.nodes, &lat.z.components)
        );
        assert_eq!(lat.z.family, Family::LateralZ);
        for (r, &c) in lat.y.components.iter().enumerate() {
            let sign = if c == 1 { -1.0 } else { 1.0 };
            assert_eq!(lat.z.shapes.row(r), lat.y.shapes.row(r) * sign);
        }
    }

    /// The lateral rows of §10.2 (f_c = 100 kN, no buoyancy) are those of the structure
    /// with the fluid added mass only — no centrifugal K_f and no axial flow load in the
    /// prestress (with them, the default, the first mode is 1.7 % lower). Measured with
    /// fluid mass: 0.022313, 0.035495, 0.071101, 0.084521, 0.106697, 0.142262 Hz, 79th
    /// 2.34404; without fluid: 0.028811, 0.046182, 0.092508, 0.109138, 0.138822,
    /// 0.185092 Hz, 79th 3.04960. Asserted within 0.5 % (the spec rounds to 3 digits).
    #[test]
    fn lateral_table_of_the_spec() {
        let p = ModelParams::default();
        let with = lateral_hz(&p, true, false).unwrap();
        close(
            "with fluid mass",
            &with,
            &[0.0223, 0.0355, 0.0711, 0.0845, 0.1067, 0.1422],
            5e-3,
        );
        close("79th with fluid mass", &with[78..], &[2.34], 5e-3);
        let without = lateral_hz(&p, false, false).unwrap();
        close(
            "without fluid",
            &without,
            &[0.0288, 0.0462, 0.0925, 0.1091, 0.1388, 0.1851],
            5e-3,
        );
        close("79th without fluid", &without[78..], &[3.05], 5e-3);
        // The `seed` preset with fluid = 0 is the no-fluid structure.
        let r = seed(&[("fluid", 0.0)]).unwrap().mode_report();
        for (a, b) in r.lateral.iter().zip(&without) {
            assert!((a - b).abs() <= 1e-9 * b, "{a} vs {b}");
        }
    }

    /// Raising f_c drives the first lateral frequency to 0 (bottom-assembly buckling):
    /// bisection on f_c for the loss of positive definiteness of K + K_g (10 N
    /// resolution). Measured: 114.80 kN for the `seed` default (fluid terms on, no
    /// buoyancy), 115.35 kN for the structure alone (§10.2: ≈ 115 kN without buoyancy),
    /// 104.07 kN with buoyancy (§10.2: ≈ 104 kN). Near the limit f₁ ∝ √(f_crit − f_c):
    /// 0.0182 Hz at 10 kN, 0.0059 Hz at 1 kN below it.
    #[test]
    fn bottom_assembly_buckling_load() {
        let critical = |buoyancy: f64, flow: bool| {
            let mut p = ModelParams {
                buoyancy,
                ..ModelParams::default()
            };
            let (mut lo, mut hi) = (100e3, 130e3);
            p.f_c = lo;
            assert!(lateral_hz(&p, true, flow).is_ok());
            p.f_c = hi;
            assert!(lateral_hz(&p, true, flow).is_err());
            while hi - lo > 10.0 {
                let mid = 0.5 * (lo + hi);
                p.f_c = mid;
                match lateral_hz(&p, true, flow) {
                    Ok(hz) => {
                        assert!(hz[0] > 0.0 && hz[0].is_finite());
                        lo = mid
                    }
                    Err(modes::ModesError::NotPositiveDefinite { family, omega2 }) => {
                        assert_eq!(family, Family::LateralY);
                        assert!(omega2 <= 0.0);
                        hi = mid
                    }
                    Err(e) => panic!("{e}"),
                }
            }
            p.f_c = lo - 1e3;
            let near = lateral_hz(&p, true, flow).unwrap()[0];
            (lo, near)
        };
        let (seed_default, near) = critical(0.0, true);
        assert!((100e3..130e3).contains(&seed_default), "{seed_default}");
        assert!((seed_default - 114.80e3).abs() < 100.0, "{seed_default}");
        assert!(near < 0.01, "1 kN below buckling: {near} Hz");
        let (structure, _) = critical(0.0, false);
        assert!((structure - 115e3).abs() < 0.01 * 115e3, "{structure}");
        let (buoyed, _) = critical(1.0, false);
        assert!((buoyed - 104e3).abs() < 0.01 * 104e3, "{buoyed}");
    }

    /// Past the buckling load the model refuses to build, naming the family and the
    /// cause, instead of producing NaN frequencies.
    #[test]
    fn buckled_string_is_a_clear_error() {
        let e = seed(&[("f_c", 120e3)]).unwrap_err();
        assert!(
            matches!(
                e,
                ModelError::Modes(modes::ModesError::NotPositiveDefinite {
                    family: Family::LateralY,
                    ..
                })
            ),
            "{e}"
        );
        let text = e.to_string();
        assert!(
            text.contains("buckles") && text.contains("LateralY"),
            "{text}"
        );
        // The axial–torsional model has no lateral families and still builds.
        let p = params(Preset::AxialTorsional, &[("f_c", 120e3)]);
        assert!(Model::new(Preset::AxialTorsional, p).is_ok());
    }

    /// The seed preset simulates with its explicit forces through the fixed point
    /// (0.5 s at Δt = 1e-4; the counters say so), deterministically.
    #[test]
    fn seed_preset_simulates_deterministically() {
        let m = seed(&[("t_end", 0.5), ("dt", 1e-4)]).unwrap();
        let w = Window {
            t_start: 0.0,
            t_end: 0.5,
            n_t: 50,
        };
        let a = m.simulate(GMatrix::IDENTITY, &w).unwrap();
        let b = m.simulate(GMatrix::IDENTITY, &w).unwrap();
        assert_eq!(a, b);
        // At least one evaluation of the explicit forces per step, and some steps
        // iterate (the extrapolated first iterate is not always within 1e-6).
        assert!(a.stats.fixed_point_iterations > a.stats.n_steps);
        assert_eq!(a.stats.fixed_point_failures, 0);
        assert!(a.record.omega_bit.iter().all(|v| v.is_finite()));
    }

    /// With its fluid and its axial–torsion finite-strain group off, the seed preset's
    /// axial and torsional bases and prestress are bit for bit those of `axial-torsional`
    /// (same assembly, same modal reduction); the axial–torsional model has no lateral
    /// family.
    #[test]
    fn seed_without_extras_has_the_axial_torsional_bases() {
        let s = seed(&[("fluid", 0.0), ("strain_axial_torsion", 0.0)]).unwrap();
        let a = Model::new(Preset::AxialTorsional, ModelParams::default()).unwrap();
        assert!(a.lateral.is_none() && a.mode_report().lateral.is_empty());
        assert_eq!(s.axial.omega2, a.axial.omega2);
        assert_eq!(s.torsional.omega2, a.torsional.omega2);
        assert_eq!(s.torsional.shapes, a.torsional.shapes);
        assert_eq!(s.prestress.element_force, a.prestress.element_force);
        // The reduced system starts with the same axial and torsional blocks; the
        // lateral modes follow.
        assert_eq!(s.system.stiffness[..a.n_modes()], a.system.stiffness[..]);
        // With the default switches the torsional modes see N J/A (tension stiffens):
        // +0.09 % on the first mode.
        let d = seed(&[]).unwrap();
        let (f0, f1) = (a.torsional.flexible_hz()[0], d.torsional.flexible_hz()[0]);
        assert!(f1 > f0 && (f1 - f0) / f0 < 2e-3, "{f0} -> {f1}");
        // The fluid's axial flow load (upward drag, ≈ −1.87 kN) lowers the hook load.
        let w = d.mesh.weight(&d.params);
        let drag = w - d.params.f_c - d.prestress.hook_load;
        assert!((drag - 1870.4).abs() < 1.0, "{drag}");
    }
}
