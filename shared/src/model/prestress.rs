//! The static prestressed state u_S (docs/model.md §3.4): the string hangs from
//! the top under gravity while the rock pushes the bit up with the constant reaction
//! f_c. The top reaction of that static problem is the hook load F_hook = W − f_c,
//! applied in the dynamic problem as a constant force, so the dynamic unknown is the
//! displacement u_d = u − u_S around this state.

use nalgebra::{DMatrix, DVector};

use super::assembly::FamilyMatrices;

/// The static axial state.
#[derive(Clone, Debug)]
pub struct Prestress {
    /// u_S on every node (u_S = 0 at the top).
    pub displacement: DVector<f64>,
    /// The axial force of each element, tension > 0.
    pub element_force: Vec<f64>,
    /// The hook load, the upward force of the top support: W − f_c.
    pub hook_load: f64,
}

/// Why the static prestress cannot be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PrestressError {
    /// The axial stiffness with the top DOF held is not positive definite (its
    /// Cholesky factorization fails).
    #[error("the axial stiffness with the top held is singular")]
    Singular,
}

/// Solve K u_S = f_g − f_c e_bit with the top axial DOF held.
///
/// `axial` is the free–free axial family (every node), `gravity` the consistent
/// gravity loads, `rigidity` EA of each element and `lengths` its length.
pub fn solve(
    axial: &FamilyMatrices,
    gravity: &DVector<f64>,
    f_c: f64,
    rigidity: &[f64],
    lengths: &[f64],
) -> Result<Prestress, PrestressError> {
    let n = axial.nodes.len();
    let mut load = gravity.clone();
    load[n - 1] -= f_c;
    let free: Vec<usize> = (1..n).collect();
    let k_ff: DMatrix<f64> = axial.stiffness.select_rows(&free).select_columns(&free);
    let f_f = DVector::from_iterator(n - 1, free.iter().map(|&i| load[i]));
    let u_f = k_ff.cholesky().ok_or(PrestressError::Singular)?.solve(&f_f);
    let mut u = DVector::zeros(n);
    u.rows_mut(1, n - 1).copy_from(&u_f);
    // Reaction of the support on the string: r = (K u)₀ − f₀ (positive down).
    let r = (axial.stiffness.row(0) * &u)[0] - load[0];
    let element_force = (0..n - 1)
        .map(|e| rigidity[e] * (u[e + 1] - u[e]) / lengths[e])
        .collect();
    Ok(Prestress {
        displacement: u,
        element_force,
        hook_load: -r,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{assembly, geometry::Mesh, params::ModelParams};

    fn state(p: &ModelParams) -> (Mesh, Prestress) {
        let mesh = Mesh::new(p);
        let a = assembly::axial(&mesh, p);
        let g = assembly::gravity_loads(&mesh, p);
        let ea: Vec<f64> = mesh.sections.iter().map(|s| p.young * s.area).collect();
        let l: Vec<f64> = (0..mesh.n_elements())
            .map(|e| mesh.element_length(e))
            .collect();
        let s = solve(&a, &g, p.f_c, &ea, &l).unwrap();
        (mesh, s)
    }

    /// The static top reaction is W − f_c (docs/model.md §3.4, §10.1).
    #[test]
    fn top_reaction_is_weight_minus_f_c() {
        let p = ModelParams::default();
        let (mesh, s) = state(&p);
        let w = mesh.weight(&p);
        assert!(
            (s.hook_load - (w - p.f_c)).abs() < 1e-6 * w,
            "{} vs {}",
            s.hook_load,
            w - p.f_c
        );
    }

    /// With consistent loads, a linear element's force is the exact N(x) = (weight
    /// below x) − f_c at the element's midpoint, and the bit element is compressed.
    #[test]
    fn element_forces_are_weight_below_minus_f_c() {
        let p = ModelParams::default();
        let (mesh, s) = state(&p);
        for e in 0..mesh.n_elements() {
            let mid = 0.5 * (mesh.x[e] + mesh.x[e + 1]);
            let below: f64 = (0..mesh.n_elements())
                .map(|j| {
                    let (a, b) = (mesh.x[j].max(mid), mesh.x[j + 1].max(mid));
                    p.rho * mesh.sections[j].area * p.gravity * (b - a)
                })
                .sum();
            let exact = below - p.f_c;
            assert!(
                (s.element_force[e] - exact).abs() < 1e-6 * p.f_c,
                "element {e}: {} vs {exact}",
                s.element_force[e]
            );
        }
        assert!(s.element_force[mesh.n_elements() - 1] < 0.0);
    }
}
