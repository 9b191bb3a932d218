//! Element matrices. The axial bar and the torsion shaft use linear shape functions
//! (docs/model.md §2.1: u_x and θ_x are linear on the element), giving the
//! classical consistent 2×2 matrices of §2.2.
//!
//! Bending uses the two-node Timoshenko beam with the interdependent interpolation
//! (IIE) of §2.1: per bending plane the element DOFs are [v₁, θ₁, v₂, θ₂] with θ ≈ ∂v/∂x
//! (the (u_y, θ_z) plane); the (u_z, θ_y) plane, where θ_y ≈ −∂u_z/∂x, uses the same
//! matrices conjugated by T = diag(1, −1, 1, −1) ([`z_plane`]). The closed forms are
//! those of §2.2; the tests integrate the shape functions numerically against them.
//!
//! Why the IIE beam: its shape functions solve the static Timoshenko equations exactly
//! for any shear parameter Φ and reduce to Hermite's at Φ = 0 (docs/model.md §2.1), so
//! shear is carried without a locking correction.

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

/// A 4×4 element matrix of one bending plane, DOFs [v₁, θ₁, v₂, θ₂].
pub type Mat4 = [[f64; 4]; 4];

/// The shear parameter Φ = 12 EI / (k_s G A l²) of the IIE Timoshenko element.
pub fn shear_parameter(ei: f64, ksga: f64, l: f64) -> f64 {
    12.0 * ei / (ksga * l * l)
}

/// The IIE shape functions of §2.1 and their x-derivatives at ξ = s/l ∈ [0, 1]:
/// v(s) = N_v·d, θ(s) = N_θ·d for d = [v₁, θ₁, v₂, θ₂].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamShapes {
    /// N_v, the displacement's shape functions.
    pub nv: [f64; 4],
    /// ∂N_v/∂x.
    pub dnv: [f64; 4],
    /// N_θ, the rotation's shape functions.
    pub nth: [f64; 4],
    /// ∂N_θ/∂x.
    pub dnth: [f64; 4],
}

impl BeamShapes {
    /// The shape functions at ξ on an element of length `l` (m) with shear parameter
    /// `phi` (Φ, [`shear_parameter`]).
    pub fn at(xi: f64, l: f64, phi: f64) -> Self {
        let r = 1.0 / (1.0 + phi);
        let (x2, x3) = (xi * xi, xi * xi * xi);
        let nv = [
            r * (2.0 * x3 - 3.0 * x2 - phi * xi + 1.0 + phi),
            r * l * (x3 - (2.0 + phi / 2.0) * x2 + (1.0 + phi / 2.0) * xi),
            r * (-2.0 * x3 + 3.0 * x2 + phi * xi),
            r * l * (x3 - (1.0 - phi / 2.0) * x2 - (phi / 2.0) * xi),
        ];
        let dnv = [
            r * (6.0 * x2 - 6.0 * xi - phi) / l,
            r * (3.0 * x2 - (4.0 + phi) * xi + 1.0 + phi / 2.0),
            r * (-6.0 * x2 + 6.0 * xi + phi) / l,
            r * (3.0 * x2 - (2.0 - phi) * xi - phi / 2.0),
        ];
        let nth = [
            r * 6.0 * (x2 - xi) / l,
            r * (3.0 * x2 - (4.0 + phi) * xi + 1.0 + phi),
            -r * 6.0 * (x2 - xi) / l,
            r * (3.0 * x2 - (2.0 - phi) * xi),
        ];
        let dnth = [
            r * (12.0 * xi - 6.0) / (l * l),
            r * (6.0 * xi - 4.0 - phi) / l,
            -r * (12.0 * xi - 6.0) / (l * l),
            r * (6.0 * xi - 2.0 + phi) / l,
        ];
        BeamShapes { nv, dnv, nth, dnth }
    }
}

/// Bending + shear stiffness K_b = ∫ EI N_θ′ᵀN_θ′ + k_sGA (N_v′ − N_θ)ᵀ(N_v′ − N_θ) (§2.2).
pub fn beam_stiffness(ei: f64, phi: f64, l: f64) -> Mat4 {
    let c = ei / ((1.0 + phi) * l * l * l);
    let (a, b) = ((4.0 + phi) * l * l, (2.0 - phi) * l * l);
    scale(
        c,
        [
            [12.0, 6.0 * l, -12.0, 6.0 * l],
            [6.0 * l, a, -6.0 * l, b],
            [-12.0, -6.0 * l, 12.0, -6.0 * l],
            [6.0 * l, b, -6.0 * l, a],
        ],
    )
}

/// Translational mass ∫ ρA N_vᵀN_v (§2.2); with density 1 it is ∫ N_vᵀN_v, the matrix
/// of any lateral load per unit length (fluid added mass, viscous drag).
pub fn beam_mass(rho_a: f64, phi: f64, l: f64) -> Mat4 {
    let (p2, l2) = (phi * phi, l * l);
    let a = 70.0 * p2 + 147.0 * phi + 78.0;
    let b = (35.0 * p2 + 77.0 * phi + 44.0) * l / 4.0;
    let c = 35.0 * p2 + 63.0 * phi + 27.0;
    let d = (35.0 * p2 + 63.0 * phi + 26.0) * l / 4.0;
    let p = (7.0 * p2 + 14.0 * phi + 8.0) * l2 / 4.0;
    let q = (7.0 * p2 + 14.0 * phi + 6.0) * l2 / 4.0;
    scale(
        rho_a * l / (210.0 * (1.0 + phi).powi(2)),
        [[a, b, c, -d], [b, p, d, -q], [c, d, a, -b], [-d, -q, -b, p]],
    )
}

/// Rotary inertia ∫ ρI N_θᵀN_θ (§2.2).
pub fn beam_rotary_inertia(rho_i: f64, phi: f64, l: f64) -> Mat4 {
    let l2 = l * l;
    let s = (3.0 - 15.0 * phi) * l;
    let p = (10.0 * phi * phi + 5.0 * phi + 4.0) * l2;
    let q = (5.0 * phi * phi - 5.0 * phi - 1.0) * l2;
    scale(
        rho_i / (30.0 * (1.0 + phi).powi(2) * l),
        [
            [36.0, s, -36.0, s],
            [s, p, -s, q],
            [-36.0, -s, 36.0, -s],
            [s, q, -s, p],
        ],
    )
}

/// Geometric stiffness ∫ N N_v′ᵀN_v′ of a constant axial force N, tension > 0 (§2.2).
pub fn beam_geometric_stiffness(n: f64, phi: f64, l: f64) -> Mat4 {
    let (p2, l2) = (phi * phi, l * l);
    let g = 30.0 * p2 + 60.0 * phi + 36.0;
    let h = (2.5 * p2 + 5.0 * phi + 4.0) * l2;
    let k = (2.5 * p2 + 5.0 * phi + 1.0) * l2;
    scale(
        n / (30.0 * l * (1.0 + phi).powi(2)),
        [
            [g, 3.0 * l, -g, 3.0 * l],
            [3.0 * l, h, -3.0 * l, -k],
            [-g, -3.0 * l, g, -3.0 * l],
            [3.0 * l, -k, -3.0 * l, h],
        ],
    )
}

/// The matrix of the (u_z, θ_y) plane from that of the (u_y, θ_z) plane: T A T with
/// T = diag(1, −1, 1, −1), since θ_y ≈ −∂u_z/∂x (§2.1).
pub fn z_plane(a: Mat4) -> Mat4 {
    const T: [f64; 4] = [1.0, -1.0, 1.0, -1.0];
    let mut out = a;
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v *= T[i] * T[j];
        }
    }
    out
}

/// Torsional geometric stiffness (N J/A)/l·[[1, −1], [−1, 1]] of a constant axial force
/// N (tension > 0): the linearization of the EJ e θ_x′² term of §3.3 at e = N/(EA).
pub fn torsional_geometric_stiffness(n: f64, polar: f64, area: f64, l: f64) -> Mat2 {
    bar_stiffness(n * polar / area, l)
}

/// Sum of element matrices.
pub fn add4(a: Mat4, b: Mat4) -> Mat4 {
    let mut out = a;
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v += b[i][j];
        }
    }
    out
}

fn scale(c: f64, a: Mat4) -> Mat4 {
    a.map(|row| row.map(|v| c * v))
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

#[cfg(test)]
mod beam_tests {
    use super::*;

    /// The pipe of §1: EI, k_sGA, ρA, ρI.
    const EI: f64 = 1.8420e6;
    const KSGA: f64 = 3.8927e8;
    const RHO_A: f64 = 43.80;
    const RHO_I: f64 = 7850.0 * 8.7716e-6;

    /// 5-point Gauss–Legendre on [0, 1] (exact to degree 9; the integrands are ≤ 6).
    fn gauss5() -> [(f64, f64); 5] {
        let a = (5.0 - 2.0 * (10.0f64 / 7.0).sqrt()).sqrt() / 3.0;
        let b = (5.0 + 2.0 * (10.0f64 / 7.0).sqrt()).sqrt() / 3.0;
        let wa = (322.0 + 13.0 * 70.0f64.sqrt()) / 900.0;
        let wb = (322.0 - 13.0 * 70.0f64.sqrt()) / 900.0;
        let pts = [(0.0, 128.0 / 225.0), (-a, wa), (a, wa), (-b, wb), (b, wb)];
        pts.map(|(x, w)| (0.5 * (x + 1.0), 0.5 * w))
    }

    /// ∫₀ˡ f(shapes)ᵢⱼ ds by Gauss quadrature.
    fn integrate(l: f64, phi: f64, f: impl Fn(&BeamShapes, usize, usize) -> f64) -> Mat4 {
        let mut m = [[0.0; 4]; 4];
        for (xi, w) in gauss5() {
            let s = BeamShapes::at(xi, l, phi);
            for (i, row) in m.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v += w * l * f(&s, i, j);
                }
            }
        }
        m
    }

    fn max_abs(a: &Mat4) -> f64 {
        a.iter().flatten().fold(0.0, |m, v| m.max(v.abs()))
    }

    fn assert_close(got: &Mat4, want: &Mat4, tol: f64, what: &str) {
        let scale = max_abs(want);
        for i in 0..4 {
            for j in 0..4 {
                let d = (got[i][j] - want[i][j]).abs();
                assert!(
                    d <= tol * scale,
                    "{what}[{i}][{j}]: {} vs {} (rel {:e})",
                    got[i][j],
                    want[i][j],
                    d / scale
                );
            }
        }
    }

    fn mul(a: &Mat4, r: [f64; 4]) -> [f64; 4] {
        a.map(|row| row.iter().zip(r).map(|(x, y)| x * y).sum())
    }

    /// Element lengths and shear parameters tried: the 10 m pipe and collar elements of
    /// D5 (Φ ≈ 5.7e-4, 1.1e-3), a 1 m element (Φ ≈ 0.057) and a deep beam (Φ = 0.8).
    fn cases() -> Vec<(f64, f64)> {
        let mut v: Vec<(f64, f64)> = [10.0, 1.0]
            .iter()
            .flat_map(|&l| {
                [
                    (l, shear_parameter(EI, KSGA, l)),
                    (l, shear_parameter(2.7803e7, 2.5453e9, l)),
                ]
            })
            .collect();
        v.push((0.5, 0.8));
        v
    }

    /// §10.3, independent check of §2.2: the closed-form IIE matrices equal the integrals
    /// of the §2.1 shape functions (5-point Gauss), and the shape functions interpolate
    /// the nodal values and solve the static Timoshenko equations (shear strain constant,
    /// EIθ″ + k_sGA(v′ − θ) = 0). Measured agreement < 3e-15 (relative to the largest entry); asserted 1e-12.
    #[test]
    fn closed_forms_equal_integrated_shape_functions() {
        for (l, phi) in cases() {
            let kb = integrate(l, phi, |s, i, j| {
                let ksga = 12.0 * EI / (phi * l * l);
                EI * s.dnth[i] * s.dnth[j] + ksga * (s.dnv[i] - s.nth[i]) * (s.dnv[j] - s.nth[j])
            });
            assert_close(&beam_stiffness(EI, phi, l), &kb, 1e-12, "K_b");
            let ma = integrate(l, phi, |s, i, j| RHO_A * s.nv[i] * s.nv[j]);
            assert_close(&beam_mass(RHO_A, phi, l), &ma, 1e-12, "M_rhoA");
            let mi = integrate(l, phi, |s, i, j| RHO_I * s.nth[i] * s.nth[j]);
            assert_close(&beam_rotary_inertia(RHO_I, phi, l), &mi, 1e-12, "M_rhoI");
            let n = -7.5e4;
            let kg = integrate(l, phi, |s, i, j| n * s.dnv[i] * s.dnv[j]);
            assert_close(&beam_geometric_stiffness(n, phi, l), &kg, 1e-12, "K_g");

            // Nodal interpolation.
            let (s0, s1) = (BeamShapes::at(0.0, l, phi), BeamShapes::at(1.0, l, phi));
            for k in 0..4 {
                let e = |i: usize| if i == k { 1.0 } else { 0.0 };
                assert!((s0.nv[k] - e(0)).abs() < 1e-14 && (s0.nth[k] - e(1)).abs() < 1e-14);
                assert!((s1.nv[k] - e(2)).abs() < 1e-14 && (s1.nth[k] - e(3)).abs() < 1e-14);
            }
            // Derivatives against central differences, and the static equations.
            let ksga = 12.0 * EI / (phi * l * l);
            let h = 1e-6;
            for xi in [0.1, 0.37, 0.5, 0.9] {
                let s = BeamShapes::at(xi, l, phi);
                let (sp, sm) = (
                    BeamShapes::at(xi + h, l, phi),
                    BeamShapes::at(xi - h, l, phi),
                );
                let s_other = BeamShapes::at(0.77, l, phi);
                for k in 0..4 {
                    let fd = |a: f64, b: f64| (a - b) / (2.0 * h * l);
                    let scale_v = s.dnv[k].abs().max(1.0 / l);
                    assert!((fd(sp.nv[k], sm.nv[k]) - s.dnv[k]).abs() < 1e-7 * scale_v);
                    let scale_t = s.dnth[k].abs().max(1.0 / (l * l));
                    assert!((fd(sp.nth[k], sm.nth[k]) - s.dnth[k]).abs() < 1e-7 * scale_t);
                    // Shear strain v′ − θ is the same everywhere in the element.
                    let g = s.dnv[k] - s.nth[k];
                    let g_other = s_other.dnv[k] - s_other.nth[k];
                    assert!((g - g_other).abs() < 1e-12 * (1.0 + g.abs()));
                    // EI θ″ + k_sGA (v′ − θ) = 0 (θ″ from a difference of θ′).
                    let d2th = fd(sp.dnth[k], sm.dnth[k]);
                    let resid = EI * d2th + ksga * g;
                    assert!(resid.abs() < 1e-5 * (ksga * g).abs().max(EI / l.powi(3)));
                }
            }
        }
    }

    /// §10.3: rigid translation r = [1, 0, 1, 0]: rᵀM_ρA r = ρAl, K_b r = K_g r = 0.
    #[test]
    fn rigid_translation() {
        for (l, phi) in cases() {
            let r = [1.0, 0.0, 1.0, 0.0];
            let m = beam_mass(RHO_A, phi, l);
            let mr = mul(&m, r);
            let total = mr[0] + mr[2];
            assert!((total - RHO_A * l).abs() < 1e-13 * RHO_A * l, "{total}");
            let kb = beam_stiffness(EI, phi, l);
            let kg = beam_geometric_stiffness(1e5, phi, l);
            for v in mul(&kb, r) {
                assert!(v.abs() < 1e-12 * max_abs(&kb));
            }
            for v in mul(&kg, r) {
                assert!(v.abs() < 1e-12 * max_abs(&kg));
            }
        }
    }

    /// §10.3: rigid rotation r = [−l/2, 1, l/2, 1]: K_b r = 0 (no bending, no shear),
    /// K_g r ≠ 0 (a rotated bar under axial force does work: rᵀK_g r = N l).
    /// In the (u_z, θ_y) plane the same rotation is [−l/2, −1, l/2, −1].
    #[test]
    fn rigid_rotation() {
        for (l, phi) in cases() {
            let r = [-l / 2.0, 1.0, l / 2.0, 1.0];
            let kb = beam_stiffness(EI, phi, l);
            for v in mul(&kb, r) {
                assert!(v.abs() < 1e-12 * max_abs(&kb) * l, "{v}");
            }
            let n = 1e5;
            let kg = beam_geometric_stiffness(n, phi, l);
            let kgr = mul(&kg, r);
            assert!(kgr.iter().any(|v| v.abs() > 1e-3 * n));
            let energy: f64 = kgr.iter().zip(r).map(|(a, b)| a * b).sum();
            assert!((energy - n * l).abs() < 1e-12 * n * l, "{energy}");
            let rz = [-l / 2.0, -1.0, l / 2.0, -1.0];
            let kz = z_plane(kb);
            for v in mul(&kz, rz) {
                assert!(v.abs() < 1e-12 * max_abs(&kb) * l, "{v}");
            }
            assert_eq!(z_plane(z_plane(kb)), kb);
        }
    }

    /// §10.3: one-element cantilever (v₁ = θ₁ = 0), tip load P: the tip deflection is
    /// exactly P l³/(3EI) + P l/(k_sGA) (the IIE element is exact for the static beam).
    #[test]
    fn cantilever_tip_deflection_is_exact() {
        for (l, phi) in cases() {
            let ksga = 12.0 * EI / (phi * l * l);
            let k = beam_stiffness(EI, phi, l);
            let (a, b, c, d) = (k[2][2], k[2][3], k[3][2], k[3][3]);
            let p = 1e4;
            // [a b; c d] [v; θ] = [P; 0].
            let v = p * d / (a * d - b * c);
            let exact = p * l.powi(3) / (3.0 * EI) + p * l / ksga;
            assert!((v - exact).abs() < 1e-12 * exact, "l {l}: {v} vs {exact}");
        }
    }

    /// §10.3: Φ → 0 gives the Euler–Bernoulli (Hermite) matrices.
    #[test]
    fn zero_shear_is_euler_bernoulli() {
        let l: f64 = 3.0;
        let l2 = l * l;
        let kb = beam_stiffness(EI, 0.0, l);
        let herm_k = [
            [12.0, 6.0 * l, -12.0, 6.0 * l],
            [6.0 * l, 4.0 * l2, -6.0 * l, 2.0 * l2],
            [-12.0, -6.0 * l, 12.0, -6.0 * l],
            [6.0 * l, 2.0 * l2, -6.0 * l, 4.0 * l2],
        ]
        .map(|r| r.map(|v| v * EI / l.powi(3)));
        assert_close(&kb, &herm_k, 1e-15, "K_b(0)");
        let n = 2e5;
        let herm_g = [
            [36.0, 3.0 * l, -36.0, 3.0 * l],
            [3.0 * l, 4.0 * l2, -3.0 * l, -l2],
            [-36.0, -3.0 * l, 36.0, -3.0 * l],
            [3.0 * l, -l2, -3.0 * l, 4.0 * l2],
        ]
        .map(|r| r.map(|v| v * n / (30.0 * l)));
        assert_close(
            &beam_geometric_stiffness(n, 0.0, l),
            &herm_g,
            1e-15,
            "K_g(0)",
        );
        let herm_m = [
            [156.0, 22.0 * l, 54.0, -13.0 * l],
            [22.0 * l, 4.0 * l2, 13.0 * l, -3.0 * l2],
            [54.0, 13.0 * l, 156.0, -22.0 * l],
            [-13.0 * l, -3.0 * l2, -22.0 * l, 4.0 * l2],
        ]
        .map(|r| r.map(|v| v * RHO_A * l / 420.0));
        assert_close(&beam_mass(RHO_A, 0.0, l), &herm_m, 1e-15, "M(0)");
        let herm_i = [
            [36.0, 3.0 * l, -36.0, 3.0 * l],
            [3.0 * l, 4.0 * l2, -3.0 * l, -l2],
            [-36.0, -3.0 * l, 36.0, -3.0 * l],
            [3.0 * l, -l2, -3.0 * l, 4.0 * l2],
        ]
        .map(|r| r.map(|v| v * RHO_I / (30.0 * l)));
        assert_close(
            &beam_rotary_inertia(RHO_I, 0.0, l),
            &herm_i,
            1e-15,
            "M_I(0)",
        );
        // Small Φ is continuous in Φ (no 0/0 in the closed forms).
        let near = beam_stiffness(EI, 1e-12, l);
        assert_close(&near, &herm_k, 1e-11, "K_b(1e-12)");
    }

    /// The torsional geometric stiffness is a shaft of rigidity N J/A; a free shaft
    /// element keeps its rigid rotation.
    #[test]
    fn torsional_geometric_stiffness_is_a_shaft() {
        let k = torsional_geometric_stiffness(1e6, 1.7543e-5, 5.5795e-3, 10.0);
        let want = 1e6 * 1.7543e-5 / 5.5795e-3 / 10.0;
        assert!((k[0][0] - want).abs() < 1e-12 * want);
        assert_eq!(k[0][0] + k[0][1], 0.0);
    }
}
