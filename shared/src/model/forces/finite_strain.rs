//! The finite-strain force f_SE of docs/model.md §3.3–§3.4 (decision D2), in the
//! spin-invariant form (ṽ′ = u_y′, w̃′ = u_z′): the energy depends on θ_x only through
//! t = θ_x′, so a rigid spin adds no strain energy.
//!
//! With e = u_x′ + ½b², b² = u_y′² + u_z′², κ_y = θ_y′ − t u_y′, κ_z = θ_z′ − t u_z′,
//! 2W = EA e² + EI(κ_y² + κ_z²) + EJ e t² + ¼EJ6 t⁴ + k_sGA(γ_y² + γ_z²) + G_tJ t².
//! The reduced model already holds its linearization at the prestress, K + K_g (+ the
//! torsional N J/A when `strain_axial_torsion` is on), so the explicit force is the
//! rest, f_SE = −∫Bᵀ∂W_nl with u_d,x′ = u_x′ − N_S/EA (the dynamic axial strain):
//! 2W_nl = s₁[EA u_d,x′ b² + ¼EA b⁴]                        (axial–lateral)
//!       + s₂[EJ u_d,x′ t² + ½EJ b² t² + ¼EJ6 t⁴]           (axial–torsion)
//!       + s₃[−2EI t(θ_y′u_y′ + θ_z′u_z′) + EI t² b²]       (torsion–bending),
//! each group s_i behind its switch. The shear and the linear terms are exactly in K.
//! Evaluated at three Gauss points per element; the fields are u_x, θ_x linear,
//! u_y′ = N_v′·d_y, θ_z′ = N_θ′·d_y, u_z′ = (T N_v′)·d_z, θ_y′ = −(T N_θ′)·d_z (§2.1).
//!
//! The other form of D2 (`strain_form` = 1, [`StrainGroups::rotated`]) is "exactly what
//! the field gives": ṽ′ = u_y′cos θ_x + u_z′sin θ_x, w̃′ = −u_y′sin θ_x + u_z′cos θ_x
//! with θ_x the whole angle Ωt + θ̃_x. Only the torsion–bending group and the shear
//! change (b² = ṽ′² + w̃′² is invariant): 2W_nl gains, in that group,
//!   −2EI t(θ_y′ṽ′ + θ_z′w̃′) in place of −2EI t(θ_y′u_y′ + θ_z′u_z′), and
//!   2k_sGA[θ_y(w̃′ − u_z′) − θ_z(ṽ′ − u_y′)],
//! the difference between the rotated shear k_sGA[(ṽ′ − θ_z)² + (w̃′ + θ_y)²] and the
//! one in K. With θ_y, θ_z read in the fixed frame, a rigidly spinning bent string then
//! gains strain energy at the spin frequency (a test shows it): the reason D2 makes the
//! spin-invariant form the default. It is kept for comparison with S4, which keeps the
//! cos/sin.

use super::gyroscopic::GAUSS_3;
use crate::model::element::BeamShapes;

/// Which coupling groups of §3.3 are on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StrainGroups {
    /// The axial–lateral group s₁ (`strain_axial_lateral`).
    pub axial_lateral: bool,
    /// The axial–torsion group s₂ (`strain_axial_torsion`).
    pub axial_torsion: bool,
    /// The torsion–bending group s₃ (`strain_torsion_bending`).
    pub torsion_bending: bool,
    /// The cos/sin form of the torsion–bending group and the shear (D2 alternative);
    /// false: the spin-invariant form (default).
    pub rotated: bool,
}

impl StrainGroups {
    /// Whether some group is on (`rotated` chooses a form, it is not a group).
    pub fn any(&self) -> bool {
        self.axial_lateral || self.axial_torsion || self.torsion_bending
    }
}

/// Section rigidities of an element.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StrainSection {
    /// E A, N.
    pub ea: f64,
    /// E I, N m².
    pub ei: f64,
    /// E J (J polar).
    pub ej: f64,
    /// E J6, J6 = ∫r⁴ dA = (π/3)(R_o⁶ − R_i⁶).
    pub ej6: f64,
    /// k_s G A (the rotated form's shear remainder).
    pub ksga: f64,
}

/// One Gauss point: the shape functions the strains need and the weight w·l.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StrainPoint {
    /// N_v′ = ∂N_v/∂x (u_y′ = N_v′·d_y).
    pub dnv: [f64; 4],
    /// N_θ′ = ∂N_θ/∂x (θ_z′ = N_θ′·d_y).
    pub dnth: [f64; 4],
    /// N_θ (θ_z = N_θ·d_y; rotated form only).
    pub nth: [f64; 4],
    /// The linear shapes [1 − ξ, ξ] of θ_x (rotated form only).
    pub nlin: [f64; 2],
    /// The Gauss weight times the element length, w·l, m.
    pub weight: f64,
}

/// An element's Gauss points and section.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StrainElement {
    /// The three Gauss points.
    pub points: [StrainPoint; 3],
    /// The element's rigidities.
    pub section: StrainSection,
    /// 1/l, the derivative of the linear shape functions.
    pub inv_l: f64,
}

impl StrainElement {
    /// The element of length `l` (m) and shear parameter `phi` (Φ) with the rigidities
    /// `section`, at three Gauss points.
    pub fn new(section: StrainSection, l: f64, phi: f64) -> Self {
        StrainElement {
            points: GAUSS_3.map(|(xi, w)| {
                let s = BeamShapes::at(xi, l, phi);
                StrainPoint {
                    dnv: s.dnv,
                    dnth: s.dnth,
                    nth: s.nth,
                    nlin: [1.0 - xi, xi],
                    weight: w * l,
                }
            }),
            section,
            inv_l: 1.0 / l,
        }
    }
}

/// Element DOFs: dynamic axial u_x (2), (u_y, θ_z) plane (4), (u_z, θ_y) plane (4),
/// twist θ_x (2); also the layout of the element's force ([`element_force`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StrainDofs {
    /// The dynamic axial u_x of the two nodes.
    pub ux: [f64; 2],
    /// The (u_y, θ_z) plane: [u_y₁, θ_z₁, u_y₂, θ_z₂].
    pub y: [f64; 4],
    /// The (u_z, θ_y) plane: [u_z₁, θ_y₁, u_z₂, θ_y₂].
    pub z: [f64; 4],
    /// The twist θ̃_x of the two nodes (the spin Ωt is passed apart).
    pub tx: [f64; 2],
}

#[inline]
fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// The point values W_nl depends on: s = (u_d,x′, u_y′, u_z′, θ_y′, θ_z′, t) and, for
/// the rotated form only, r = (θ_y, θ_z, θ_x) (θ_x the whole angle).
#[derive(Clone, Copy, Debug)]
struct PointStrains {
    s: [f64; 6],
    r: [f64; 3],
}

/// The z-plane shape functions: T N_v′, −T N_θ′ and −T N_θ.
#[inline]
fn z_shapes(p: &StrainPoint) -> ([f64; 4], [f64; 4], [f64; 4]) {
    (
        [p.dnv[0], -p.dnv[1], p.dnv[2], -p.dnv[3]],
        [-p.dnth[0], p.dnth[1], -p.dnth[2], p.dnth[3]],
        [-p.nth[0], p.nth[1], -p.nth[2], p.nth[3]],
    )
}

/// Strains at a point; `spin` is the rigid angle Ωt added to the twist DOFs.
#[inline]
fn strains(
    p: &StrainPoint,
    inv_l: f64,
    g: StrainGroups,
    d: &StrainDofs,
    spin: f64,
) -> PointStrains {
    let (tdnv, ndnth, nnth) = z_shapes(p);
    let s = [
        (d.ux[1] - d.ux[0]) * inv_l,
        dot4(&p.dnv, &d.y),
        dot4(&tdnv, &d.z),
        dot4(&ndnth, &d.z),
        dot4(&p.dnth, &d.y),
        (d.tx[1] - d.tx[0]) * inv_l,
    ];
    let r = if g.rotated && g.torsion_bending {
        [
            dot4(&nnth, &d.z),
            dot4(&p.nth, &d.y),
            spin + p.nlin[0] * d.tx[0] + p.nlin[1] * d.tx[1],
        ]
    } else {
        [0.0; 3]
    };
    PointStrains { s, r }
}

/// W_nl per unit length.
#[inline]
fn density(c: &StrainSection, g: StrainGroups, ps: &PointStrains) -> f64 {
    let [ax, uy, uz, thy, thz, t] = ps.s;
    let b2 = uy * uy + uz * uz;
    let mut w2 = 0.0;
    if g.axial_lateral {
        w2 += c.ea * ax * b2 + 0.25 * c.ea * b2 * b2;
    }
    if g.axial_torsion {
        w2 += c.ej * ax * t * t + 0.5 * c.ej * b2 * t * t + 0.25 * c.ej6 * t.powi(4);
    }
    if g.torsion_bending && g.rotated {
        let [ry, rz, angle] = ps.r;
        let (sn, cs) = crate::math::sin_cos(angle);
        let (v, w) = (cs * uy + sn * uz, -sn * uy + cs * uz);
        w2 += -2.0 * c.ei * t * (thy * v + thz * w)
            + c.ei * t * t * b2
            + 2.0 * c.ksga * (ry * (w - uz) - rz * (v - uy));
    } else if g.torsion_bending {
        w2 += -2.0 * c.ei * t * (thy * uy + thz * uz) + c.ei * t * t * b2;
    }
    0.5 * w2
}

/// ∂W_nl/∂s, and ∂W_nl/∂r for the rotated form.
#[inline]
fn gradient(c: &StrainSection, g: StrainGroups, ps: &PointStrains) -> ([f64; 6], [f64; 3]) {
    let [ax, uy, uz, thy, thz, t] = ps.s;
    let b2 = uy * uy + uz * uz;
    let mut d = [0.0; 6];
    let mut dr = [0.0; 3];
    if g.axial_lateral {
        d[0] += 0.5 * c.ea * b2;
        let k = c.ea * (ax + 0.5 * b2);
        d[1] += k * uy;
        d[2] += k * uz;
    }
    if g.axial_torsion {
        d[0] += 0.5 * c.ej * t * t;
        d[1] += 0.5 * c.ej * t * t * uy;
        d[2] += 0.5 * c.ej * t * t * uz;
        d[5] += c.ej * ax * t + 0.5 * c.ej * b2 * t + 0.5 * c.ej6 * t.powi(3);
    }
    if g.torsion_bending && g.rotated {
        // ṽ′ = c u_y′ + s u_z′, w̃′ = −s u_y′ + c u_z′; ∂ṽ′/∂θ_x = w̃′, ∂w̃′/∂θ_x = −ṽ′.
        let [ry, rz, angle] = ps.r;
        let (sn, cs) = crate::math::sin_cos(angle);
        let (v, w) = (cs * uy + sn * uz, -sn * uy + cs * uz);
        let k = c.ksga;
        d[1] += -c.ei * t * (thy * cs - thz * sn)
            + c.ei * t * t * uy
            + k * (-ry * sn - rz * (cs - 1.0));
        d[2] +=
            -c.ei * t * (thy * sn + thz * cs) + c.ei * t * t * uz + k * (ry * (cs - 1.0) - rz * sn);
        d[3] -= c.ei * t * v;
        d[4] -= c.ei * t * w;
        d[5] += c.ei * (t * b2 - thy * v - thz * w);
        dr[0] += k * (w - uz);
        dr[1] -= k * (v - uy);
        dr[2] += -c.ei * t * (thy * w - thz * v) - k * (ry * v + rz * w);
    } else if g.torsion_bending {
        d[1] += c.ei * t * (t * uy - thy);
        d[2] += c.ei * t * (t * uz - thz);
        d[3] -= c.ei * t * uy;
        d[4] -= c.ei * t * uz;
        d[5] += c.ei * (t * b2 - thy * uy - thz * uz);
    }
    (d, dr)
}

/// ∫W_nl over the element; `spin` is the rigid angle Ωt (used by the rotated form).
pub fn element_energy(el: &StrainElement, g: StrainGroups, d: &StrainDofs, spin: f64) -> f64 {
    el.points
        .iter()
        .map(|p| p.weight * density(&el.section, g, &strains(p, el.inv_l, g, d, spin)))
        .sum()
}

/// f_SE of the element, −∂(∫W_nl)/∂DOFs, in the layout of [`StrainDofs`].
#[inline]
pub fn element_force(el: &StrainElement, g: StrainGroups, d: &StrainDofs, spin: f64) -> StrainDofs {
    let mut f = StrainDofs::default();
    for p in &el.points {
        let ps = strains(p, el.inv_l, g, d, spin);
        let (gr, gr_r) = gradient(&el.section, g, &ps);
        let (tdnv, ndnth, nnth) = z_shapes(p);
        let w = p.weight;
        let fa = w * gr[0] * el.inv_l;
        f.ux[0] += fa;
        f.ux[1] -= fa;
        let ft = w * gr[5] * el.inv_l;
        f.tx[0] += ft - w * gr_r[2] * p.nlin[0];
        f.tx[1] -= ft + w * gr_r[2] * p.nlin[1];
        for i in 0..4 {
            f.y[i] -= w * (gr[1] * p.dnv[i] + gr[4] * p.dnth[i] + gr_r[1] * p.nth[i]);
            f.z[i] -= w * (gr[2] * tdnv[i] + gr[3] * ndnth[i] + gr_r[0] * nnth[i]);
        }
    }
    f
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    const ALL: StrainGroups = StrainGroups {
        axial_lateral: true,
        axial_torsion: true,
        torsion_bending: true,
        rotated: false,
    };
    const ROTATED: StrainGroups = StrainGroups {
        rotated: true,
        ..ALL
    };

    /// The collar section (§1) and a 10 m element.
    fn collar() -> StrainElement {
        let (ro, ri) = (0.1143f64, 0.0381f64);
        let pi = std::f64::consts::PI;
        let (a, i) = (
            pi * (ro * ro - ri * ri),
            pi * (ro.powi(4) - ri.powi(4)) / 4.0,
        );
        let e = 210e9;
        let sec = StrainSection {
            ea: e * a,
            ei: e * i,
            ej: 2.0 * e * i,
            ej6: e * pi / 3.0 * (ro.powi(6) - ri.powi(6)),
            ksga: 0.9 * 80e9 * a,
        };
        StrainElement::new(sec, 10.0, 5.7e-4)
    }

    fn bent() -> StrainDofs {
        StrainDofs {
            ux: [1e-4, -2e-4],
            y: [0.01, 2e-3, -0.012, 1e-3],
            z: [-0.008, 1.5e-3, 0.005, -2e-3],
            tx: [0.3, 0.45],
        }
    }

    fn flat(d: &StrainDofs) -> [f64; 12] {
        let mut v = [0.0; 12];
        v[..2].copy_from_slice(&d.ux);
        v[2..6].copy_from_slice(&d.y);
        v[6..10].copy_from_slice(&d.z);
        v[10..].copy_from_slice(&d.tx);
        v
    }

    fn unflat(v: &[f64; 12]) -> StrainDofs {
        StrainDofs {
            ux: [v[0], v[1]],
            y: [v[2], v[3], v[4], v[5]],
            z: [v[6], v[7], v[8], v[9]],
            tx: [v[10], v[11]],
        }
    }

    /// f_SE = −∂U_nl/∂q: central finite differences of the element energy agree with
    /// the analytic force on every DOF, each group alone and all together, in both forms
    /// of D2 (the rotated one at a spin angle of 2.1 rad; measured relative error
    /// ≤ 1e-7; asserted 1e-6 of the largest component).
    #[test]
    fn force_is_minus_the_energy_gradient() {
        let el = collar();
        let groups = [
            ALL,
            StrainGroups {
                axial_lateral: true,
                axial_torsion: false,
                torsion_bending: false,
                rotated: false,
            },
            StrainGroups {
                axial_lateral: false,
                axial_torsion: true,
                torsion_bending: false,
                rotated: false,
            },
            StrainGroups {
                axial_lateral: false,
                axial_torsion: false,
                torsion_bending: true,
                rotated: false,
            },
            ROTATED,
            StrainGroups {
                axial_lateral: false,
                axial_torsion: false,
                ..ROTATED
            },
        ];
        for g in groups {
            let d = bent();
            let spin = 2.1;
            let f = flat(&element_force(&el, g, &d, spin));
            let fmax = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(fmax > 0.0);
            let x = flat(&d);
            for k in 0..12 {
                let h = 1e-6 * x[k].abs().max(1e-4);
                let (mut xp, mut xm) = (x, x);
                xp[k] += h;
                xm[k] -= h;
                let fd = -(element_energy(&el, g, &unflat(&xp), spin)
                    - element_energy(&el, g, &unflat(&xm), spin))
                    / (2.0 * h);
                assert!(
                    (fd - f[k]).abs() <= 1e-6 * fmax,
                    "{g:?} dof {k}: fd {fd} vs {}",
                    f[k]
                );
            }
        }
    }

    /// A rigidly spinning bent string: adding a uniform rotation to θ_x (any angle,
    /// e.g. Ωt after 100 s) changes neither the energy nor the force — the spin-invariant
    /// form has no spin-dependent strain energy.
    #[test]
    fn rigid_spin_adds_no_strain_energy() {
        let el = collar();
        let d = StrainDofs {
            tx: [0.0, 0.0],
            ..bent()
        };
        let e0 = element_energy(&el, ALL, &d, 0.0);
        let f0 = element_force(&el, ALL, &d, 0.0);
        for angle in [0.7, 5.24 * 100.0] {
            let spun = StrainDofs {
                tx: [angle, angle],
                ..d
            };
            assert_eq!(element_energy(&el, ALL, &spun, 0.0), e0);
            assert_eq!(element_force(&el, ALL, &spun, 0.0), f0);
            // The rigid angle Ωt is not even read by the default form.
            assert_eq!(element_energy(&el, ALL, &d, angle), e0);
        }
        // With no dynamic strain at all there is no force.
        let zero = element_force(&el, ALL, &StrainDofs::default(), 0.0);
        assert_eq!(zero, StrainDofs::default());
    }

    /// The reason for D2's default: in the cos/sin form, the same bent string (no
    /// twist) gains strain energy as it spins rigidly — it oscillates with the angle
    /// (period 2π) around the spin-invariant value, which it equals at angle 0.
    #[test]
    fn rotated_form_gains_energy_under_rigid_spin() {
        let el = collar();
        let d = StrainDofs {
            tx: [0.0, 0.0],
            ..bent()
        };
        let invariant = element_energy(&el, ALL, &d, 0.0);
        assert!(
            (element_energy(&el, ROTATED, &d, 0.0) - invariant).abs()
                <= 1e-9 * invariant.abs().max(1.0)
        );
        let spun: Vec<f64> = (0..8)
            .map(|k| element_energy(&el, ROTATED, &d, 0.25 * std::f64::consts::PI * k as f64))
            .collect();
        let swing = spun
            .iter()
            .fold(0.0f64, |m, e| m.max((e - invariant).abs()));
        eprintln!("rotated form: energy {spun:?} J vs invariant {invariant} J");
        assert!(swing > 1.0, "spurious spin energy {swing} J");
        let full_turn = element_energy(&el, ROTATED, &d, 2.0 * std::f64::consts::PI);
        assert!((full_turn - spun[0]).abs() <= 1e-9 * swing);
    }
}
