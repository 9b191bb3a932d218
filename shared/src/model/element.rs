//! Element matrices. The axial bar and the torsion shaft use linear shape functions
//! (drillstring-model.md §2.1: u_x and θ_x are linear on the element), giving the
//! classical consistent 2×2 matrices of §2.2.

/// A 2×2 element matrix on the element's two nodes.
pub type Mat2 = [[f64; 2]; 2];

/// Stiffness of a linear bar or shaft of rigidity `rigidity` (EA or GJ) and length l.
pub fn bar_stiffness(rigidity: f64, l: f64) -> Mat2 {
    let k = rigidity / l;
    [[k, -k], [-k, k]]
}

/// Consistent mass of a linear bar or shaft of density per length `density` (ρA or ρJ).
pub fn bar_mass(density: f64, l: f64) -> Mat2 {
    let m = density * l / 6.0;
    [[2.0 * m, m], [m, 2.0 * m]]
}

/// Consistent nodal loads of a uniform distributed load q over length l.
pub fn bar_uniform_load(q: f64, l: f64) -> [f64; 2] {
    [q * l / 2.0, q * l / 2.0]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A free bar element has one rigid mode: K·[1,1] = 0 and the mass of a rigid
    /// translation is ρAl.
    #[test]
    fn bar_rigid_mode() {
        let k = bar_stiffness(3.0, 2.0);
        let m = bar_mass(5.0, 2.0);
        for row in k {
            assert_eq!(row[0] + row[1], 0.0);
        }
        let total: f64 = m.iter().flatten().sum();
        assert!((total - 10.0).abs() < 1e-12);
    }
}
