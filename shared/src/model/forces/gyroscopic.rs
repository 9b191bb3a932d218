//! The gyroscopic / inertial coupling f_KE of docs/model.md §3.2 (decision D4).
//!
//! T_g = −∫ρJ θ̇_x θ̇_z θ_y dx (rotation sequence z → y → x, ω₁ ≈ θ̇_x − θ̇_z θ_y), moved to
//! the right-hand side: f_KE = −(d/dt ∂T_g/∂q̇ − ∂T_g/∂q), i.e. per unit length
//! - on θ_x: ρJ(θ̈_z θ_y + θ̇_z θ̇_y),
//! - on θ_z: ρJ(θ̈_x θ_y + θ̇_x θ̇_y),
//! - on θ_y: −ρJ θ̇_x θ̇_z.
//!
//! The densities are evaluated at three Gauss points per element from the interpolated
//! fields — θ_x linear, θ_z = N_θ·d_y on the (u_y, θ_z) element DOFs, θ_y = −(T N_θ)·d_z
//! on the (u_z, θ_y) element DOFs (§2.1: the z plane is the y plane conjugated by
//! T = diag(1, −1, 1, −1) with θ → −θ_y) — and integrated against the same functions.
//! Linearized at θ̇_x = Ω it is the skew gyroscopic pair ±ρJΩθ̇ (tested).

use crate::model::element::BeamShapes;

/// Three-point Gauss–Legendre rule on ξ ∈ [0, 1].
pub const GAUSS_3: [(f64, f64); 3] = [
    (0.5 - 0.387_298_334_620_741_7, 5.0 / 18.0),
    (0.5, 8.0 / 18.0),
    (0.5 + 0.387_298_334_620_741_7, 5.0 / 18.0),
];

/// One Gauss point of an element: the rotation shape functions and the weight
/// ρJ · w · l.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroPoint {
    /// N_θ of the (u_y, θ_z) plane on [v₁, θ₁, v₂, θ₂].
    pub nth: [f64; 4],
    /// Linear shape functions of θ_x, [1 − ξ, ξ].
    pub nlin: [f64; 2],
    /// ρJ · w · l, kg m².
    pub weight: f64,
}

impl GyroPoint {
    /// The three points of an element of length `l`, shear parameter `phi`, and polar
    /// mass moment per length `rho_j` = ρJ.
    pub fn element(rho_j: f64, l: f64, phi: f64) -> [GyroPoint; 3] {
        GAUSS_3.map(|(xi, w)| GyroPoint {
            nth: BeamShapes::at(xi, l, phi).nth,
            nlin: [1.0 - xi, xi],
            weight: rho_j * w * l,
        })
    }
}

/// Element DOF values (displacement, velocity, acceleration) of one bending plane,
/// [u₁, θ₁, u₂, θ₂] each, in that plane's own DOFs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlaneState {
    /// Displacements.
    pub d: [f64; 4],
    /// Velocities.
    pub v: [f64; 4],
    /// Accelerations.
    pub a: [f64; 4],
}

/// Spin speed and acceleration θ̇_x, θ̈_x at the two nodes of an element.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpinState {
    /// θ̇_x = Ω + θ̃̇_x at the two nodes, rad/s.
    pub v: [f64; 2],
    /// θ̈_x at the two nodes, rad/s².
    pub a: [f64; 2],
}

/// Generalized element forces of f_KE: on the y-plane DOFs, the z-plane DOFs and θ_x.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ElementForce {
    /// On [u_y₁, θ_z₁, u_y₂, θ_z₂].
    pub y: [f64; 4],
    /// On [u_z₁, θ_y₁, u_z₂, θ_y₂].
    pub z: [f64; 4],
    /// On θ_x of the two nodes.
    pub x: [f64; 2],
}

#[inline]
fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// f_KE of one element.
#[inline]
pub fn element_force(
    points: &[GyroPoint; 3],
    y: &PlaneState,
    z: &PlaneState,
    spin: &SpinState,
) -> ElementForce {
    let mut out = ElementForce::default();
    for p in points {
        // θ_y = −(T N_θ)·d_z.
        let nty = [-p.nth[0], p.nth[1], -p.nth[2], p.nth[3]];
        let (tzd, tzdd) = (dot4(&p.nth, &y.v), dot4(&p.nth, &y.a));
        let (ty, tyd) = (dot4(&nty, &z.d), dot4(&nty, &z.v));
        let txd = p.nlin[0] * spin.v[0] + p.nlin[1] * spin.v[1];
        let txdd = p.nlin[0] * spin.a[0] + p.nlin[1] * spin.a[1];
        let m_x = p.weight * (tzdd * ty + tzd * tyd);
        let m_z = p.weight * (txdd * ty + txd * tyd);
        let m_y = -p.weight * txd * tzd;
        for ((oy, oz), (n, ny)) in out.y.iter_mut().zip(&mut out.z).zip(p.nth.iter().zip(&nty)) {
            *oy += n * m_z;
            *oz += ny * m_y;
        }
        out.x[0] += p.nlin[0] * m_x;
        out.x[1] += p.nlin[1] * m_x;
    }
    out
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    /// Linearized at θ̇_x = Ω (θ̈_x = 0, small lateral motion), f_KE = −G u̇ on the
    /// 8 bending DOFs of an element with G skew-symmetric (no work at constant spin):
    /// measured by finite differences in the velocities, max |G + Gᵀ| ≤ 1e-12 max |G|,
    /// and G ≠ 0 (entries ~ ρJΩ l).
    #[test]
    fn linearized_at_constant_spin_is_skew() {
        let (rho_j, l, phi, omega) = (2.0786, 10.0, 5.7e-4, 5.24);
        let pts = GyroPoint::element(rho_j, l, phi);
        let spin = SpinState {
            v: [omega, omega],
            a: [0.0, 0.0],
        };
        // Columns of G: the force per unit velocity of each of the 8 DOFs (exact: the
        // force is linear in the lateral velocities at zero displacement).
        let mut g = [[0.0f64; 8]; 8];
        for c in 0..8 {
            let (mut y, mut z) = (PlaneState::default(), PlaneState::default());
            if c < 4 {
                y.v[c] = 1.0;
            } else {
                z.v[c - 4] = 1.0;
            }
            let f = element_force(&pts, &y, &z, &spin);
            for r in 0..4 {
                g[r][c] = -f.y[r];
                g[r + 4][c] = -f.z[r];
            }
            // No torque on θ_x at zero displacement.
            assert_eq!(f.x, [0.0, 0.0]);
        }
        let gmax = g.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(gmax > 0.1 * rho_j * omega, "{gmax}");
        for r in 0..8 {
            for c in 0..8 {
                assert!((g[r][c] + g[c][r]).abs() <= 1e-12 * gmax, "G[{r}][{c}]");
            }
        }
        // It couples the planes only: y–y and z–z blocks vanish.
        for r in 0..4 {
            for c in 0..4 {
                assert_eq!(g[r][c], 0.0);
                assert_eq!(g[r + 4][c + 4], 0.0);
            }
        }
    }

    /// The θ_x equation: a uniform tilt rate (θ̇_z, θ̇_y) with θ_y gives the torque
    /// ρJ l (θ̈_zθ_y + θ̇_zθ̇_y) split equally on the two nodes.
    #[test]
    fn torque_of_a_uniform_tilt() {
        let (rho_j, l) = (0.1377, 10.0);
        let pts = GyroPoint::element(rho_j, l, 0.0);
        // A uniform rotation field is the rigid rotation [−l/2, 1, l/2, 1] in the y plane
        // (θ_z ≡ 1) and [l/2, 1, −l/2, 1] in the z plane (θ_y ≡ 1, §2.1 sign).
        let ry = [-l / 2.0, 1.0, l / 2.0, 1.0];
        let rz = [l / 2.0, 1.0, -l / 2.0, 1.0];
        let y = PlaneState {
            d: [0.0; 4],
            v: ry.map(|r| 0.2 * r),
            a: ry.map(|r| 0.3 * r),
        };
        let z = PlaneState {
            d: rz.map(|r| 0.01 * r),
            v: rz.map(|r| 0.05 * r),
            a: [0.0; 4],
        };
        let f = element_force(&pts, &y, &z, &SpinState::default());
        let want = rho_j * l * (0.3 * 0.01 + 0.2 * 0.05) / 2.0;
        for v in f.x {
            assert!((v - want).abs() <= 1e-12 * want, "{v} vs {want}");
        }
    }
}
