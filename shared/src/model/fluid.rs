//! Fluid–structure terms of docs/model.md §4 (after Païdoussis, Luu & Prabhakar
//! 2008): the drilling fluid flows down inside the string at U_i and back up the
//! annulus at U_o. Per bending plane, with N_w = N_v the lateral IIE shape functions:
//!
//! - added mass M_f = ∫(ρ_fA_i + χρ_fA_o) N_wᵀN_w (χ: confinement of the annulus);
//! - Coriolis C_f = ρ_f(A_iU_i − χA_oU_o) ∫(N_wᵀN_w′ − N_w′ᵀN_w) (skew), plus the viscous
//!   drag ∫c_v N_wᵀN_w with c_v = ½ρ_f D_o U_o C_f + k;
//! - centrifugal K_f = −(ρ_fA_iU_i² + χρ_fA_oU_o²) ∫N_w′ᵀN_w′ (symmetric: a geometric
//!   stiffness of a compressive force) plus the friction follower term
//!   ½ρ_f D_o U_o² C_f ∫N_wᵀN_w′ (non-symmetric);
//! - an axial distributed load q_f = −½ρ_f D_o U_o² C_f (1 + D_o/D_h) (upward) that enters
//!   the prestress.
//!
//! The volume flow is the same in every section (D7): U_i = Q/A_i, U_o = Q/(A_ch − A_o),
//! Q = u_i A_i(pipe). For the eigenproblem only the symmetric parts are used (D12); the
//! symmetric part of the follower term is a boundary term that vanishes once w = 0 at
//! both ends, so it does not enter the modes.

use std::f64::consts::PI;

use super::element::{BeamShapes, Mat4, beam_geometric_stiffness, beam_mass};
use super::geometry::Section;
use super::params::ModelParams;

/// The fluid data of one section.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FluidSection {
    /// ρ_f, kg/m³.
    pub rho_f: f64,
    /// Outside diameter D_o of the tube, m.
    pub d_o: f64,
    /// Hydraulic diameter of the annulus D_h = D_ch − D_o, m.
    pub d_h: f64,
    /// Inner flow area A_i = πD_i²/4 of the tube, m².
    pub a_i: f64,
    /// Outer area A_o = πD_o²/4 of the tube, m².
    pub a_o: f64,
    /// Confinement factor χ = (D_ch² + D_o²)/(D_ch² − D_o²).
    pub chi: f64,
    /// Flow speed inside the tube (down) U_i, m/s (D7).
    pub u_inner: f64,
    /// Flow speed in the annulus (up) U_o, m/s.
    pub u_outer: f64,
    /// Friction coefficient C_f of the annular flow.
    pub c_f: f64,
    /// Extra linear viscous damping k of c_v = ½ρ_fD_oU_oC_f + k, N s/m².
    pub k_fluid: f64,
}

impl FluidSection {
    /// The fluid data of section `s`, the volume flow Q = u_i·A_i(pipe) conserved (D7).
    pub fn new(p: &ModelParams, s: &Section) -> Self {
        let a_i = PI * s.d_i * s.d_i / 4.0;
        let a_o = PI * s.d_o * s.d_o / 4.0;
        let a_ch = PI * p.d_ch * p.d_ch / 4.0;
        let flow = p.u_i * PI * p.d_i_dp * p.d_i_dp / 4.0;
        let (dch2, do2) = (p.d_ch * p.d_ch, s.d_o * s.d_o);
        FluidSection {
            rho_f: p.rho_f,
            d_o: s.d_o,
            d_h: p.d_ch - s.d_o,
            a_i,
            a_o,
            chi: (dch2 + do2) / (dch2 - do2),
            u_inner: if a_i > 0.0 { flow / a_i } else { 0.0 },
            u_outer: flow / (a_ch - a_o),
            c_f: p.c_f,
            k_fluid: p.k_fluid,
        }
    }

    /// Lateral added mass per length ρ_fA_i + χρ_fA_o, kg/m.
    pub fn added_mass(&self) -> f64 {
        self.rho_f * (self.a_i + self.chi * self.a_o)
    }

    /// ρ_fA_iU_i² + χρ_fA_oU_o², N: the equivalent compression of the centrifugal term.
    pub fn centrifugal_force(&self) -> f64 {
        self.rho_f * (self.a_i * self.u_inner.powi(2) + self.chi * self.a_o * self.u_outer.powi(2))
    }

    /// ρ_f(A_iU_i − χA_oU_o), kg/s: the Coriolis coefficient.
    pub fn coriolis_coefficient(&self) -> f64 {
        self.rho_f * (self.a_i * self.u_inner - self.chi * self.a_o * self.u_outer)
    }

    /// c_v = ½ρ_f D_o U_o C_f + k, N s/m².
    pub fn viscous_coefficient(&self) -> f64 {
        0.5 * self.rho_f * self.d_o * self.u_outer * self.c_f + self.k_fluid
    }

    /// The axial flow load per length, + down (it is upward: negative), N/m.
    pub fn axial_load(&self) -> f64 {
        -0.5 * self.rho_f * self.d_o * self.u_outer.powi(2) * self.c_f * (1.0 + self.d_o / self.d_h)
    }

    /// Element added mass M_f.
    pub fn added_mass_matrix(&self, phi: f64, l: f64) -> Mat4 {
        beam_mass(self.added_mass(), phi, l)
    }

    /// The symmetric part of the element K_f: the centrifugal term, a geometric stiffness
    /// of the compressive force ρ_fA_iU_i² + χρ_fA_oU_o².
    pub fn stiffness_symmetric(&self, phi: f64, l: f64) -> Mat4 {
        beam_geometric_stiffness(-self.centrifugal_force(), phi, l)
    }

    /// The friction follower part of K_f, ½ρ_f D_o U_o² C_f ∫N_wᵀN_w′ (non-symmetric).
    pub fn follower_stiffness(&self, phi: f64, l: f64) -> Mat4 {
        let c = 0.5 * self.rho_f * self.d_o * self.u_outer.powi(2) * self.c_f;
        integrate(phi, l, |s, i, j| c * s.nv[i] * s.dnv[j])
    }

    /// The element C_f: Coriolis (skew) + viscous drag (symmetric).
    pub fn damping(&self, phi: f64, l: f64) -> Mat4 {
        let c = self.coriolis_coefficient();
        let skew = integrate(phi, l, |s, i, j| {
            c * (s.nv[i] * s.dnv[j] - s.dnv[i] * s.nv[j])
        });
        let visc = beam_mass(self.viscous_coefficient(), phi, l);
        let mut out = skew;
        for (i, row) in out.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += visc[i][j];
            }
        }
        out
    }
}

/// ∫₀ˡ f dx by 4-point Gauss–Legendre (exact to degree 7; N_v N_v′ is degree 5).
fn integrate(phi: f64, l: f64, f: impl Fn(&BeamShapes, usize, usize) -> f64) -> Mat4 {
    let a = (3.0 / 7.0 - 2.0 / 7.0 * (6.0f64 / 5.0).sqrt()).sqrt();
    let b = (3.0 / 7.0 + 2.0 / 7.0 * (6.0f64 / 5.0).sqrt()).sqrt();
    let wa = (18.0 + 30.0f64.sqrt()) / 36.0;
    let wb = (18.0 - 30.0f64.sqrt()) / 36.0;
    let mut m = [[0.0; 4]; 4];
    for (x, w) in [(-b, wb), (-a, wa), (a, wa), (b, wb)] {
        let s = BeamShapes::at(0.5 * (x + 1.0), l, phi);
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += 0.5 * w * l * f(&s, i, j);
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::Mesh;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    /// The fluid rows of the §1 table: χ, ρ_fA_i / χρ_fA_o, U_i / U_o per section.
    #[test]
    fn section_values_match_the_spec_table() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let pipe = FluidSection::new(&p, &mesh.sections[0]);
        let collar = FluidSection::new(&p, mesh.sections.last().unwrap());
        assert!(rel(pipe.chi, 1.4367) < 1e-4 && rel(collar.chi, 3.7692) < 1e-4);
        assert!(rel(pipe.rho_f * pipe.a_i, 8.51) < 1e-3);
        assert!(rel(pipe.rho_f * pipe.chi * pipe.a_o, 21.84) < 1e-3);
        assert!(rel(collar.rho_f * collar.a_i, 5.47) < 1e-3);
        assert!(rel(collar.rho_f * collar.chi * collar.a_o, 185.64) < 1e-3);
        assert!(rel(pipe.u_inner, 4.0) < 1e-12 && rel(pipe.u_outer, 0.489) < 1e-3);
        assert!(rel(collar.u_inner, 6.217) < 1e-3 && rel(collar.u_outer, 0.956) < 1e-3);
        // §4: ≈ 136 N of equivalent compression in the pipe from the inner flow, and the
        // axial drag ≈ −0.4 N/m on the pipe.
        assert!(rel(pipe.rho_f * pipe.a_i * pipe.u_inner.powi(2), 136.0) < 0.01);
        assert!(
            (pipe.axial_load() + 0.4).abs() < 0.01,
            "{}",
            pipe.axial_load()
        );
    }

    /// C_f is skew apart from the viscous part; the follower term's symmetric part is
    /// ½c(e₃e₃ᵀ − e₁e₁ᵀ) (a pure boundary term, cancelling between elements).
    #[test]
    #[allow(clippy::needless_range_loop)] // k[i][j] against k[j][i]
    fn matrix_structure() {
        let p = ModelParams::default();
        let mesh = Mesh::new(&p);
        let f = FluidSection::new(&p, &mesh.sections[0]);
        let (phi, l) = (5.7e-4, 10.0);
        let c = f.damping(phi, l);
        let v = beam_mass(f.viscous_coefficient(), phi, l);
        let skew_scale = f.coriolis_coefficient().abs();
        for i in 0..4 {
            for j in 0..4 {
                let s = c[i][j] - v[i][j];
                let t = c[j][i] - v[j][i];
                assert!((s + t).abs() < 1e-12 * skew_scale * l, "{i}{j}");
            }
        }
        let k = f.follower_stiffness(phi, l);
        let cc = 0.5 * f.rho_f * f.d_o * f.u_outer.powi(2) * f.c_f;
        for i in 0..4 {
            for j in 0..4 {
                let sym = 0.5 * (k[i][j] + k[j][i]);
                let want = match (i, j) {
                    (0, 0) => -0.5 * cc,
                    (2, 2) => 0.5 * cc,
                    _ => 0.0,
                };
                assert!((sym - want).abs() < 1e-12 * cc * l, "{i}{j}: {sym}");
            }
        }
        // The symmetric K_f is a compression: it lowers the energy of a bent element.
        let ks = f.stiffness_symmetric(phi, l);
        let r = [0.0, 1.0, 0.0, -1.0];
        let e: f64 = (0..4)
            .map(|i| (0..4).map(|j| r[i] * ks[i][j] * r[j]).sum::<f64>())
            .sum();
        assert!(e < 0.0);
    }
}
