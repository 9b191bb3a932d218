//! Assembly of the finite-element matrices by family.
//!
//! The linear prestressed operator does not couple the axial, torsional and the two
//! lateral families (drillstring-model.md §3.5), so each family is assembled, reduced
//! and integrated as its own block. The axial–torsional model uses the two bar
//! families; the full model adds the lateral ones on the same mesh, with the same
//! assembly loop.

use nalgebra::{DMatrix, DVector};

use super::element::{Mat2, bar_mass, bar_stiffness, bar_uniform_load};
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
}

/// The assembled matrices of one family on its free DOFs, one DOF per node.
#[derive(Clone, Debug)]
pub struct FamilyMatrices {
    pub family: Family,
    /// The node carried by each free DOF, in order.
    pub nodes: Vec<usize>,
    pub mass: DMatrix<f64>,
    pub stiffness: DMatrix<f64>,
    /// Row sums of the complete (unconstrained) mass matrix on the free DOFs: the
    /// inertia coupling of a unit rigid motion, needed for the damping of the imposed
    /// rotation.
    pub mass_row_sums: DVector<f64>,
}

/// Assemble a bar-like family (one DOF per node, linear elements) from the element
/// matrices of each element, then drop the constrained nodes.
fn assemble_bar(
    mesh: &Mesh,
    element: impl Fn(usize) -> (Mat2, Mat2),
    constrained: &[usize],
) -> (Vec<usize>, DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let n = mesh.n_nodes();
    let mut m = DMatrix::zeros(n, n);
    let mut k = DMatrix::zeros(n, n);
    for e in 0..mesh.n_elements() {
        let (me, ke) = element(e);
        for a in 0..2 {
            for b in 0..2 {
                m[(e + a, e + b)] += me[a][b];
                k[(e + a, e + b)] += ke[a][b];
            }
        }
    }
    let nodes: Vec<usize> = (0..n).filter(|i| !constrained.contains(i)).collect();
    let row_sums = DVector::from_iterator(nodes.len(), nodes.iter().map(|&i| m.row(i).sum()));
    let m_f = m.select_rows(&nodes).select_columns(&nodes);
    let k_f = k.select_rows(&nodes).select_columns(&nodes);
    (nodes, m_f, k_f, row_sums)
}

/// The axial family: EA and ρA bars, every node free.
pub fn axial(mesh: &Mesh, p: &ModelParams) -> FamilyMatrices {
    let (nodes, mass, stiffness, mass_row_sums) = assemble_bar(
        mesh,
        |e| {
            let s = mesh.sections[e];
            let l = mesh.element_length(e);
            (
                bar_mass(p.rho * s.area, l),
                bar_stiffness(p.young * s.area, l),
            )
        },
        &[],
    );
    FamilyMatrices {
        family: Family::Axial,
        nodes,
        mass,
        stiffness,
        mass_row_sums,
    }
}

/// The torsional family: G J and ρJ shafts (G_t = G, decision D3), the top node held
/// (its rotation is the imposed Ωt).
pub fn torsional(mesh: &Mesh, p: &ModelParams) -> FamilyMatrices {
    let g = p.shear_modulus();
    let (nodes, mass, stiffness, mass_row_sums) = assemble_bar(
        mesh,
        |e| {
            let s = mesh.sections[e];
            let l = mesh.element_length(e);
            (bar_mass(p.rho * s.polar, l), bar_stiffness(g * s.polar, l))
        },
        &[0],
    );
    FamilyMatrices {
        family: Family::Torsional,
        nodes,
        mass,
        stiffness,
        mass_row_sums,
    }
}

/// Consistent gravity loads on every axial DOF (+x is down), in air (D6: no buoyancy).
pub fn gravity_loads(mesh: &Mesh, p: &ModelParams) -> DVector<f64> {
    let mut f = DVector::zeros(mesh.n_nodes());
    for e in 0..mesh.n_elements() {
        let q = p.rho * mesh.sections[e].area * p.gravity;
        let fe = bar_uniform_load(q, mesh.element_length(e));
        f[e] += fe[0];
        f[e + 1] += fe[1];
    }
    f
}

#[cfg(test)]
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
}
