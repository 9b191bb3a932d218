//! Assembly of the finite-element matrices by family.
//!
//! The linear prestressed operator does not couple the axial, torsional and the two
//! lateral families (docs/model.md §3.5), so each family is assembled, reduced
//! and integrated as its own block. The axial–torsional model uses the two bar
//! families; the full model adds the lateral ones on the same mesh, with the same
//! assembly loop.

use nalgebra::{DMatrix, DVector};

use super::element::{
    Mat2, Mat4, add4, bar_mass, bar_stiffness, bar_uniform_load, beam_geometric_stiffness,
    beam_mass, beam_rotary_inertia, beam_stiffness, shear_parameter, torsional_geometric_stiffness,
    z_plane,
};
use super::fluid::FluidSection;
use super::geometry::Mesh;
use super::params::ModelParams;

/// A family of degrees of freedom of the 6-DOF-per-node beam.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// u_x, free–free (the top is held by a constant hook force, not a support).
    Axial,
    /// θ_x relative to the imposed rigid rotation Ωt: fixed at the top (Option B of §3.5, D10).
    Torsional,
    /// Bending in the (x, y) plane: (u_y, θ_z) per node, θ_z ≈ ∂u_y/∂x; top clamped,
    /// bit pinned (§7).
    LateralY,
    /// Bending in the (x, z) plane: (u_z, θ_y) per node, θ_y ≈ −∂u_z/∂x; top clamped,
    /// bit pinned (§7).
    LateralZ,
}

impl Family {
    /// DOFs per node: 1 for the bars, 2 (u, θ) for a bending plane.
    pub fn dofs_per_node(self) -> usize {
        match self {
            Family::Axial | Family::Torsional => 1,
            Family::LateralY | Family::LateralZ => 2,
        }
    }
}

/// The assembled matrices of one family on its free DOFs.
#[derive(Clone, Debug)]
pub struct FamilyMatrices {
    /// The family assembled.
    pub family: Family,
    /// The node carried by each free DOF, in order.
    pub nodes: Vec<usize>,
    /// The component of each free DOF at its node: 0 for a bar's only DOF or a bending
    /// plane's displacement u, 1 for a bending plane's rotation θ.
    pub components: Vec<usize>,
    /// The mass matrix on the free DOFs; a bending plane's includes M_f when
    /// [`LateralTerms::fluid_mass`] is set.
    pub mass: DMatrix<f64>,
    /// The stiffness matrix on the free DOFs; a bending plane's includes K_g, the
    /// stabilizer spring and (with [`LateralTerms::fluid_stiffness`]) K_f, a
    /// prestressed torsional family its geometric stiffness N J/A.
    pub stiffness: DMatrix<f64>,
    /// M r on the free DOFs for the unit rigid translation r of the complete
    /// (unconstrained) family (every component-0 DOF = 1): the inertia coupling of a unit
    /// rigid motion, needed for the damping of the imposed rotation. For a bar it is
    /// the row sums of the complete mass matrix.
    pub mass_row_sums: DVector<f64>,
}

/// The complete (unconstrained) matrices of a family with `D` DOFs per node, from the
/// element matrices of each element (`N` = 2D, element DOFs node by node).
fn assemble<const N: usize>(
    mesh: &Mesh,
    element: impl Fn(usize) -> ([[f64; N]; N], [[f64; N]; N]),
) -> (DMatrix<f64>, DMatrix<f64>) {
    let d = N / 2;
    let n = mesh.n_nodes() * d;
    let mut m = DMatrix::zeros(n, n);
    let mut k = DMatrix::zeros(n, n);
    for e in 0..mesh.n_elements() {
        let (me, ke) = element(e);
        for a in 0..N {
            for b in 0..N {
                m[(e * d + a, e * d + b)] += me[a][b];
                k[(e * d + a, e * d + b)] += ke[a][b];
            }
        }
    }
    (m, k)
}

/// Drop the constrained DOFs (global indices node·D + component) of a complete family.
fn restrict(
    family: Family,
    m: DMatrix<f64>,
    k: DMatrix<f64>,
    constrained: &[usize],
) -> FamilyMatrices {
    let d = family.dofs_per_node();
    let dofs: Vec<usize> = (0..m.nrows())
        .filter(|i| !constrained.contains(i))
        .collect();
    let row_sums = DVector::from_iterator(
        dofs.len(),
        dofs.iter().map(|&i| {
            m.row(i)
                .iter()
                .enumerate()
                .filter(|(j, _)| j % d == 0)
                .fold(0.0, |s, (_, v)| s + v)
        }),
    );
    FamilyMatrices {
        family,
        nodes: dofs.iter().map(|i| i / d).collect(),
        components: dofs.iter().map(|i| i % d).collect(),
        mass: m.select_rows(&dofs).select_columns(&dofs),
        stiffness: k.select_rows(&dofs).select_columns(&dofs),
        mass_row_sums: row_sums,
    }
}

/// The axial family: EA and ρA bars, every node free.
pub fn axial(mesh: &Mesh, p: &ModelParams) -> FamilyMatrices {
    let (m, k) = assemble(mesh, |e| {
        let s = mesh.sections[e];
        let l = mesh.element_length(e);
        (
            bar_mass(p.rho * s.area, l),
            bar_stiffness(p.young * s.area, l),
        )
    });
    restrict(Family::Axial, m, k, &[])
}

/// The torsional family: G J and ρJ shafts (G_t = G, decision D3), the top node held
/// (its rotation is the imposed Ωt).
pub fn torsional(mesh: &Mesh, p: &ModelParams) -> FamilyMatrices {
    torsional_with(mesh, p, None)
}

/// The torsional family of the prestressed string: the shafts of [`torsional`] plus the
/// torsional geometric stiffness (N_e J/A)/l of each element's axial force N_e (§2.2,
/// §3.4; tension > 0).
pub fn torsional_prestressed(
    mesh: &Mesh,
    p: &ModelParams,
    element_force: &[f64],
) -> FamilyMatrices {
    torsional_with(mesh, p, Some(element_force))
}

fn torsional_with(mesh: &Mesh, p: &ModelParams, element_force: Option<&[f64]>) -> FamilyMatrices {
    let g = p.shear_modulus();
    let (m, k) = assemble(mesh, |e| {
        let s = mesh.sections[e];
        let l = mesh.element_length(e);
        let mut ke: Mat2 = bar_stiffness(g * s.polar, l);
        if let Some(n) = element_force {
            let kg = torsional_geometric_stiffness(n[e], s.polar, s.area, l);
            for a in 0..2 {
                for b in 0..2 {
                    ke[a][b] += kg[a][b];
                }
            }
        }
        (bar_mass(p.rho * s.polar, l), ke)
    });
    restrict(Family::Torsional, m, k, &[0])
}

/// What enters a lateral family besides the beam itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LateralTerms {
    /// The fluid added mass M_f of §4.
    pub fluid_mass: bool,
    /// The symmetric (centrifugal) fluid stiffness K_f of §4.
    pub fluid_stiffness: bool,
}

/// A lateral family (`LateralY` or `LateralZ`) of the prestressed string (§2.2, §3.4,
/// §5, §7): per element the IIE Timoshenko K_b + K_g(N_e) and M_ρA + M_ρI (+ the fluid
/// M_f and symmetric K_f), the stabilizer spring k_stab on u at x_stab, the top
/// clamped (u = θ = 0) and the bit pinned (u = 0, θ free). The (u_z, θ_y) plane is the
/// (u_y, θ_z) plane conjugated by T = diag(1, −1, 1, −1), so both have the same modes.
pub fn lateral(
    mesh: &Mesh,
    p: &ModelParams,
    family: Family,
    element_force: &[f64],
    terms: LateralTerms,
) -> FamilyMatrices {
    assert!(
        matches!(family, Family::LateralY | Family::LateralZ),
        "lateral() builds a bending plane, not {family:?}"
    );
    let g = p.shear_modulus();
    let (m, mut k) = assemble(mesh, |e| {
        let s = mesh.sections[e];
        let l = mesh.element_length(e);
        let phi = shear_parameter(p.young * s.inertia, p.k_s * g * s.area, l);
        let mut me: Mat4 = add4(
            beam_mass(p.rho * s.area, phi, l),
            beam_rotary_inertia(p.rho * s.inertia, phi, l),
        );
        let mut ke: Mat4 = add4(
            beam_stiffness(p.young * s.inertia, phi, l),
            beam_geometric_stiffness(element_force[e], phi, l),
        );
        let f = FluidSection::new(p, &s);
        if terms.fluid_mass {
            me = add4(me, f.added_mass_matrix(phi, l));
        }
        if terms.fluid_stiffness {
            ke = add4(ke, f.stiffness_symmetric(phi, l));
        }
        match family {
            Family::LateralZ => (z_plane(me), z_plane(ke)),
            _ => (me, ke),
        }
    });
    let stab = mesh.nearest_node(p.x_stab);
    k[(2 * stab, 2 * stab)] += p.k_stab;
    let bit = mesh.n_nodes() - 1;
    restrict(family, m, k, &[0, 1, 2 * bit])
}

/// The fluid operators of a bending plane that the modes do not contain (§4, D12): the
/// damping C_f (Coriolis, skew, plus the viscous drag c_v) and the friction follower
/// stiffness K_f,fol (non-symmetric), on the same free DOFs as [`lateral`]; both
/// enter the equations on the left-hand side, (… + C_f u̇ + K_f,fol u = …).
pub fn lateral_fluid_operators(
    mesh: &Mesh,
    p: &ModelParams,
    family: Family,
) -> (DMatrix<f64>, DMatrix<f64>) {
    assert!(
        matches!(family, Family::LateralY | Family::LateralZ),
        "lateral_fluid_operators() is for a bending plane, not {family:?}"
    );
    let g = p.shear_modulus();
    let (c, k) = assemble(mesh, |e| {
        let s = mesh.sections[e];
        let l = mesh.element_length(e);
        let phi = shear_parameter(p.young * s.inertia, p.k_s * g * s.area, l);
        let f = FluidSection::new(p, &s);
        let (ce, ke) = (f.damping(phi, l), f.follower_stiffness(phi, l));
        match family {
            Family::LateralZ => (z_plane(ce), z_plane(ke)),
            _ => (ce, ke),
        }
    });
    let bit = mesh.n_nodes() - 1;
    let m = restrict(family, c, k, &[0, 1, 2 * bit]);
    (m.mass, m.stiffness)
}

/// Consistent gravity loads on every axial DOF (+x is down): the weight in air, or the
/// buoyed weight (ρ − ρ_f) A g per length when `buoyancy` is on (D6, off by default).
pub fn gravity_loads(mesh: &Mesh, p: &ModelParams) -> DVector<f64> {
    let density = if p.buoyancy == 1.0 {
        p.rho - p.rho_f
    } else {
        p.rho
    };
    distributed_axial_loads(mesh, |e| density * mesh.sections[e].area * p.gravity)
}

/// Consistent nodal loads on the axial DOFs of the uniform load q(e) per length on each
/// element (+x down).
pub fn distributed_axial_loads(mesh: &Mesh, q: impl Fn(usize) -> f64) -> DVector<f64> {
    let mut f = DVector::zeros(mesh.n_nodes());
    for e in 0..mesh.n_elements() {
        let fe = bar_uniform_load(q(e), mesh.element_length(e));
        f[e] += fe[0];
        f[e + 1] += fe[1];
    }
    f
}

/// The axial flow load of §4 (drag and pressure drop of the annular flow, upward) as
/// consistent nodal loads.
pub fn fluid_axial_loads(mesh: &Mesh, p: &ModelParams) -> DVector<f64> {
    distributed_axial_loads(mesh, |e| {
        FluidSection::new(p, &mesh.sections[e]).axial_load()
    })
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    #[test]
    fn assembled_mass_is_the_string_mass() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let a = axial(&mesh, &p);
        let total = a.mass.sum();
        // Masses of §1: pipe 61 318 kg + collars 57 278 kg.
        assert!(
            (total - (61_318.0 + 57_278.0)).abs() / total < 1e-4,
            "{total}"
        );
        // A rigid translation costs no strain energy.
        let ones = DVector::from_element(a.nodes.len(), 1.0);
        assert!((&a.stiffness * ones).amax() < 1e-3);
        let t = torsional(&mesh, &p);
        assert_eq!(t.nodes.len(), mesh.n_nodes() - 1);
        assert_eq!(t.nodes[0], 1);
        let g = gravity_loads(&mesh, &p);
        assert!((g.sum() - mesh.weight(&p)).abs() < 1e-6 * mesh.weight(&p));
    }

    /// A bending plane: 2 DOFs per node, the top clamped (u, θ) and the bit pinned (u;
    /// θ free), the stabilizer spring k_stab alone on u at x_stab, the (u_z, θ_y) plane
    /// equal to T (u_y, θ_z) T, symmetric matrices, and K_g following the prestress.
    #[test]
    fn lateral_family_structure() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let n_el = mesh.n_elements();
        let force = vec![-5e4; n_el];
        let terms = LateralTerms {
            fluid_mass: true,
            fluid_stiffness: true,
        };
        let y = lateral(&mesh, &p, Family::LateralY, &force, terms);
        let bit = mesh.n_nodes() - 1;
        assert_eq!(y.nodes.len(), 2 * mesh.n_nodes() - 3);
        assert_eq!((y.nodes[0], y.components[0]), (1, 0));
        assert_eq!((y.nodes[1], y.components[1]), (1, 1));
        let last = y.nodes.len() - 1;
        assert_eq!((y.nodes[last], y.components[last]), (bit, 1));
        assert_eq!((y.nodes[last - 1], y.components[last - 1]), (bit - 1, 1));
        for m in [&y.mass, &y.stiffness] {
            assert!((m - m.transpose()).amax() < 1e-9 * m.amax());
        }
        let no_stab = ModelParams {
            k_stab: 0.0,
            ..p.clone()
        };
        let y0 = lateral(&mesh, &no_stab, Family::LateralY, &force, terms);
        let d = &y.stiffness - &y0.stiffness;
        let stab_row = y
            .nodes
            .iter()
            .zip(&y.components)
            .position(|(&n, &c)| n == 140 && c == 0)
            .unwrap();
        assert_eq!(d[(stab_row, stab_row)], p.k_stab);
        assert_eq!(d.abs().sum(), p.k_stab);
        let z = lateral(&mesh, &p, Family::LateralZ, &force, terms);
        let t = DVector::from_iterator(
            y.nodes.len(),
            y.components
                .iter()
                .map(|&c| if c == 1 { -1.0 } else { 1.0 }),
        );
        let tt = DMatrix::from_diagonal(&t);
        assert!((&tt * &y.stiffness * &tt - &z.stiffness).amax() < 1e-9 * y.stiffness.amax());
        assert!((&tt * &y.mass * &tt - &z.mass).amax() < 1e-12 * y.mass.amax());
        // More tension, more lateral stiffness: K(N + ΔN) − K(N) = K_g(ΔN) ⪰ 0, and it
        // does not touch the mass.
        let stiffer = lateral(&mesh, &p, Family::LateralY, &vec![5e4; n_el], terms);
        assert_eq!(stiffer.mass, y.mass);
        let dk = &stiffer.stiffness - &y.stiffness;
        let v = DVector::from_fn(y.nodes.len(), |i, _| ((i as f64) * 0.37).sin());
        assert!(v.dot(&(&dk * &v)) > 0.0);
    }

    /// The fluid's added mass is ρ_fA_i + χρ_fA_o per length on the lateral
    /// displacements only: on an interior pipe node, the rigid-translation row sum
    /// (M r)_u grows from ρA l to (ρA + ρ_fA_i + χρ_fA_o) l, and K is unchanged.
    #[test]
    fn fluid_added_mass_is_per_length_mass() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let force = vec![0.0; mesh.n_elements()];
        let on = LateralTerms {
            fluid_mass: true,
            fluid_stiffness: false,
        };
        let off = LateralTerms {
            fluid_mass: false,
            fluid_stiffness: false,
        };
        let a = lateral(&mesh, &p, Family::LateralY, &force, on);
        let b = lateral(&mesh, &p, Family::LateralY, &force, off);
        assert_eq!(a.stiffness, b.stiffness);
        let row = |f: &FamilyMatrices, node: usize| {
            let i = f
                .nodes
                .iter()
                .zip(&f.components)
                .position(|(&n, &c)| n == node && c == 0)
                .unwrap();
            f.mass_row_sums[i]
        };
        let fl = FluidSection::new(&p, &mesh.sections[0]);
        let pipe_node = 50;
        let l = mesh.element_length(0);
        let added = row(&a, pipe_node) - row(&b, pipe_node);
        assert!(
            (added - fl.added_mass() * l).abs() < 1e-9 * added,
            "{added}"
        );
        let beam = row(&b, pipe_node);
        let rho_a = p.rho * mesh.sections[0].area;
        assert!((beam - rho_a * l).abs() < 1e-9 * beam, "{beam}");
    }
}
