//! The modal basis (docs/model.md §3.5): normal modes of each family of the
//! linearized prestressed structure, mass-normalized, lowest first. The reduced model
//! keeps, per family, the rigid-body modes and the first flexible ones (the seed's
//! 3 axial + 4 torsional + 2 rigid, counts being parameters); keeping every mode of a
//! family is the unreduced finite-element model written in modal coordinates.
//!
//! Why by family: the linear prestressed operator does not couple the families
//! (docs/model.md §3.5), so each is a small dense eigenproblem of its own, and
//! mass-normalized modes make the reduced Rayleigh damping diagonal, which keeps the
//! Newmark matrix diagonal.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use super::assembly::{Family, FamilyMatrices};

/// The kept modes of one family.
#[derive(Clone, Debug)]
pub struct FamilyBasis {
    /// The family whose modes these are.
    pub family: Family,
    /// The node of each row of `shapes`.
    pub nodes: Vec<usize>,
    /// The component at its node of each row of `shapes` (0: u or the bar DOF, 1: θ of a
    /// bending plane), as in [`FamilyMatrices::components`].
    pub components: Vec<usize>,
    /// ω_j² of each kept mode, lowest first (0 for a rigid mode).
    pub omega2: Vec<f64>,
    /// Mass-normalized mode shapes, one column per kept mode.
    pub shapes: DMatrix<f64>,
    /// How many leading kept modes are rigid-body modes.
    pub n_rigid: usize,
    /// How many modes the family has in all (its number of free DOFs).
    pub n_available: usize,
}

impl FamilyBasis {
    /// Natural frequencies in Hz of the kept flexible modes.
    pub fn flexible_hz(&self) -> Vec<f64> {
        self.omega2[self.n_rigid..]
            .iter()
            .map(|w2| w2.max(0.0).sqrt() / (2.0 * std::f64::consts::PI))
            .collect()
    }

    /// The number of kept modes, rigid ones included (the family's modal coordinates).
    pub fn n_modes(&self) -> usize {
        self.omega2.len()
    }

    /// The row of a node's first component (a bar's DOF, a bending plane's u) in
    /// `shapes`, if it is free in this family.
    pub fn row_of(&self, node: usize) -> Option<usize> {
        self.row_of_component(node, 0)
    }

    /// The row of component `component` of a node in `shapes`, if it is free.
    pub fn row_of_component(&self, node: usize, component: usize) -> Option<usize> {
        self.nodes
            .iter()
            .zip(&self.components)
            .position(|(&n, &c)| n == node && c == component)
    }

    /// The basis of the mirror bending plane: the (u_z, θ_y) plane is the (u_y, θ_z)
    /// plane conjugated by T = diag(1, −1, 1, −1) (docs/model.md §2.1), so its modes
    /// are these with the rotation rows negated and the same frequencies — exactly,
    /// since negation rounds nothing.
    pub fn mirrored(&self, family: Family) -> FamilyBasis {
        let mut shapes = self.shapes.clone();
        for (r, &c) in self.components.iter().enumerate() {
            if c == 1 {
                shapes.row_mut(r).neg_mut();
            }
        }
        FamilyBasis {
            family,
            shapes,
            ..self.clone()
        }
    }
}

/// Why a family's modal basis cannot be built (docs/model.md §3.5).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModesError {
    /// The family's mass matrix is not positive definite (its Cholesky factor fails
    /// or is singular).
    #[error("the {0:?} mass matrix is not positive definite")]
    MassNotPositive(Family),
    /// A flexible ω² ≤ 0: the prestressed string buckles (D1).
    #[error(
        "the {family:?} stiffness K + K_g of the prestressed string is not positive definite \
         (lowest omega^2 = {omega2:.4e} s^-2): the string buckles under this prestress; lower f_c"
    )]
    NotPositiveDefinite {
        /// The family that buckles.
        family: Family,
        /// Its lowest flexible ω², s⁻².
        omega2: f64,
    },
    /// The eigensolver returned a NaN or infinite eigenvalue.
    #[error("the {0:?} eigenproblem gave non-finite eigenvalues (non-finite matrices?)")]
    NonFinite(Family),
    /// More flexible modes were asked for than the family has free DOFs.
    #[error("{family:?}: {wanted} flexible modes requested but only {available} exist")]
    TooManyModes {
        /// The family.
        family: Family,
        /// The flexible modes requested (`n_*_modes`).
        wanted: usize,
        /// The flexible modes the family has.
        available: usize,
    },
}

/// All eigenpairs of K φ = ω² M φ, ascending, with φᵀMφ = 1, by the Cholesky
/// reduction M = LLᵀ to the standard problem L⁻¹KL⁻ᵀ ψ = ω² ψ.
pub fn generalized_eigen(
    k: &DMatrix<f64>,
    m: &DMatrix<f64>,
    family: Family,
) -> Result<(Vec<f64>, DMatrix<f64>), ModesError> {
    let l = m
        .clone()
        .cholesky()
        .ok_or(ModesError::MassNotPositive(family))?
        .l();
    let li_k = l
        .solve_lower_triangular(k)
        .ok_or(ModesError::MassNotPositive(family))?;
    let a = l
        .solve_lower_triangular(&li_k.transpose())
        .ok_or(ModesError::MassNotPositive(family))?;
    let a = (&a + a.transpose()) * 0.5;
    let eig = SymmetricEigen::new(a);
    // SymmetricEigen returns eigenvalues unsorted.
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let values = order.iter().map(|&i| eig.eigenvalues[i]).collect();
    let psi = eig.eigenvectors.select_columns(&order);
    let lt = l.transpose();
    let mut phi = lt
        .solve_upper_triangular(&psi)
        .ok_or(ModesError::MassNotPositive(family))?;
    // A deterministic sign: the largest-magnitude component of each mode is positive.
    for mut col in phi.column_iter_mut() {
        let imax = col.iamax();
        if col[imax] < 0.0 {
            col.neg_mut();
        }
    }
    Ok((values, phi))
}

/// The kept basis of a family: `n_rigid` rigid modes (replaced by the exact
/// normalized rigid translation, since the eigensolver only gives it to round-off)
/// followed by `n_flexible` flexible modes (`None`: all of them).
///
/// Every flexible eigenvalue must be > 0: a lowest flexible ω² ≤ 0 means K (+ K_g) is
/// not positive definite on the family's free DOFs — the prestressed string has
/// buckled — and is reported as [`ModesError::NotPositiveDefinite`] rather than as a
/// NaN frequency.
pub fn family_basis(
    fam: &FamilyMatrices,
    n_rigid: usize,
    n_flexible: Option<usize>,
) -> Result<FamilyBasis, ModesError> {
    let (values, phi) = generalized_eigen(&fam.stiffness, &fam.mass, fam.family)?;
    let n_available = values.len();
    if values.iter().any(|v: &f64| !v.is_finite()) {
        return Err(ModesError::NonFinite(fam.family));
    }
    if let Some(&lowest) = values.get(n_rigid)
        && lowest <= 0.0
    {
        return Err(ModesError::NotPositiveDefinite {
            family: fam.family,
            omega2: lowest,
        });
    }
    let available_flexible = n_available - n_rigid;
    let n_flex = n_flexible.unwrap_or(available_flexible);
    if n_flex > available_flexible {
        return Err(ModesError::TooManyModes {
            family: fam.family,
            wanted: n_flex,
            available: available_flexible,
        });
    }
    let kept = n_rigid + n_flex;
    let mut shapes = phi.columns(0, kept).into_owned();
    let mut omega2: Vec<f64> = values[..kept].to_vec();
    if n_rigid == 1 {
        let ones = DVector::from_element(fam.nodes.len(), 1.0);
        let mass = (ones.transpose() * &fam.mass * &ones)[0];
        shapes.set_column(0, &(ones / mass.sqrt()));
        omega2[0] = 0.0;
    }
    Ok(FamilyBasis {
        family: fam.family,
        nodes: fam.nodes.clone(),
        components: fam.components.clone(),
        omega2,
        shapes,
        n_rigid,
        n_available,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{assembly, geometry::Mesh, params::ModelParams};

    fn close(got: &[f64], want: &[f64], tol: f64) {
        assert!(got.len() >= want.len(), "{got:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(((g - w) / w).abs() < tol, "got {got:?}, want {want:?}");
        }
    }

    /// docs/model.md §10.2: free–free axial 1.2006, 2.8768, 4.6608 Hz and
    /// fixed–free torsional 0.2313, 1.1978, 2.3193, 3.4562 Hz, within 0.5 %.
    #[test]
    fn frequencies_of_the_spec() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let ax = family_basis(&assembly::axial(&mesh, &p), 1, Some(4)).unwrap();
        close(&ax.flexible_hz(), &[1.2006, 2.8768, 4.6608, 6.4669], 5e-3);
        assert_eq!(ax.omega2[0], 0.0);
        let to = family_basis(&assembly::torsional(&mesh, &p), 0, Some(5)).unwrap();
        close(
            &to.flexible_hz(),
            &[0.2313, 1.1978, 2.3193, 3.4562, 4.5962],
            5e-3,
        );
    }

    /// Pendulum check of §10.2: k_t = GJ_p/1400, I = ρJ_c L_c + ρJ_p L_p/3 → 0.232 Hz,
    /// an independent estimate of the first torsional mode.
    #[test]
    fn first_torsional_mode_is_the_pendulum() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let to = family_basis(&assembly::torsional(&mesh, &p), 0, Some(1)).unwrap();
        let pipe = mesh.sections[0];
        let collar = mesh.sections[mesh.n_elements() - 1];
        let kt = p.shear_modulus() * pipe.polar / p.l_dp;
        let inertia = p.rho * collar.polar * p.l_dc + p.rho * pipe.polar * p.l_dp / 3.0;
        let f = (kt / inertia).sqrt() / (2.0 * std::f64::consts::PI);
        assert!(
            (to.flexible_hz()[0] - f).abs() / f < 0.01,
            "{} vs {f}",
            to.flexible_hz()[0]
        );
    }

    #[test]
    fn modes_are_mass_orthonormal() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let fam = assembly::axial(&mesh, &p);
        let b = family_basis(&fam, 1, None).unwrap();
        assert_eq!(b.n_modes(), mesh.n_nodes());
        let g = b.shapes.transpose() * &fam.mass * &b.shapes;
        let err = (g - DMatrix::identity(b.n_modes(), b.n_modes())).amax();
        assert!(err < 1e-8, "{err}");
        let k = b.shapes.transpose() * &fam.stiffness * &b.shapes;
        for j in 1..b.n_modes() {
            assert!((k[(j, j)] - b.omega2[j]).abs() < 1e-6 * b.omega2[j]);
        }
    }

    #[test]
    fn too_many_modes_is_an_error() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let e = family_basis(&assembly::torsional(&mesh, &p), 0, Some(500)).unwrap_err();
        assert!(e.to_string().contains("500"));
    }
}
