//! The bit–rock interaction law (docs/model.md §6 and §8).
//!
//! Tucker & Wang's law, regularized by Z(ω) = ω/√(ω² + e²), written as
//! f_bit = −A_b(ẋ) ẋ with ẋ = (u̇, ω) the bit's axial speed and rotational speed and
//! A_b diagonal and positive definite. The nonparametric random law replaces A_b by
//! L_bᵀ G_b L_b with G_b an SG+ random matrix drawn once per realization (see
//! [`crate::random::sg_plus`]). The implicit integrator needs the Jacobian of the
//! force with respect to ẋ, so it is derived here analytically (tested against finite
//! differences).
//!
//! Everything is written with r = ω² + e², ρ = √r, so that 1/Z = ρ/ω and the
//! torsional coefficient A₂₂ = a4 u̇/r + a5/ρ is smooth through ω = 0.

use super::params::ModelParams;
/// The law's random matrix; it belongs to [`crate::random`] (what the draw produces),
/// and is named here too because every caller of the law passes one.
use crate::random::GMatrix;

/// The constants a1…a5 and e of the law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TuckerWang {
    /// a1, m/s.
    pub a1: f64,
    /// a2, m/(N s).
    pub a2: f64,
    /// a3, m/rad.
    pub a3: f64,
    /// a4, N rad.
    pub a4: f64,
    /// a5, N m.
    pub a5: f64,
    /// The regularization speed e of Z(ω) = ω/√(ω² + e²), rad/s (`e_reg`).
    pub e: f64,
    /// Axial speed over which the contact engages (D8 regularized, see [`Self::load`]).
    pub u_contact: f64,
}

/// Force and torque of the rock on the bit, with their Jacobian d(f_x, t_x)/d(u̇, ω).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BitLoad {
    /// Axial force on the bit (f_x = −WOB when on bottom).
    pub f_x: f64,
    /// Torque on the bit (t_x = −TOB when on bottom).
    pub t_x: f64,
    /// [[∂f_x/∂u̇, ∂f_x/∂ω], [∂t_x/∂u̇, ∂t_x/∂ω]].
    pub jacobian: [[f64; 2]; 2],
    /// Whether the bit touches the rock (decision D8).
    pub on_bottom: bool,
}

impl BitLoad {
    const OFF_BOTTOM: BitLoad = BitLoad {
        f_x: 0.0,
        t_x: 0.0,
        jacobian: [[0.0; 2]; 2],
        on_bottom: false,
    };
}

impl TuckerWang {
    /// The law of the model's parameters `a1`…`a5`, `e_reg` and `u_contact`.
    pub fn from_params(p: &ModelParams) -> Self {
        TuckerWang {
            a1: p.a1,
            a2: p.a2,
            a3: p.a3,
            a4: p.a4,
            a5: p.a5,
            e: p.e_reg,
            u_contact: p.u_contact,
        }
    }

    /// The regularization Z(ω) = ω/√(ω² + e²).
    pub fn z(&self, omega: f64) -> f64 {
        omega / (omega * omega + self.e * self.e).sqrt()
    }

    /// Mean weight on bit for a given penetration speed u̇ and bit speed ω:
    /// WOB = (a1 + u̇/Z² − a3 ω/Z)/a2.
    pub fn wob(&self, u_dot: f64, omega: f64) -> f64 {
        let r = omega * omega + self.e * self.e;
        (self.a1 + u_dot * r / (omega * omega) - self.a3 * r.sqrt()) / self.a2
    }

    /// Mean torque on bit: TOB = a4 Z² u̇/ω + a5 Z.
    pub fn tob(&self, u_dot: f64, omega: f64) -> f64 {
        let z = self.z(omega);
        self.a4 * z * z * u_dot / omega + self.a5 * z
    }

    /// The ROP form of the same law (S7): u̇ = Z²(a2 WOB − a1) + a3 Z ω.
    pub fn rop(&self, wob: f64, omega: f64) -> f64 {
        let z = self.z(omega);
        z * z * (self.a2 * wob - self.a1) + self.a3 * z * omega
    }

    /// The random law f = −L_bᵀ G L_b ẋ at ẋ = (u̇, ω), for the 2×2 matrix
    /// G = [[g11, g12], [g12, g22]] (G = I is the deterministic law).
    ///
    /// Contact (D8): no force for u̇ ≤ 0 or when the law would pull (WOB ≤ 0). The
    /// law does not vanish as u̇ → 0⁺ (WOB → (a1 − a3√(ω²+e²))/a2 ≈ 47 kN), so with a
    /// hard switch a bit landing on the rock has no solution in an implicit step: the
    /// force would have to be both 47 kN and 0. The switch is therefore made
    /// continuous over 0 < u̇ < u_contact (1e-5 m/s, 0.4 % of the ROP) by the smooth
    /// step s(x) = x²(3 − 2x), x = u̇/u_contact: a bit resting on the rock settles at
    /// a tiny u̇ where the rock carries exactly the load, as a unilateral contact must.
    pub fn load(&self, g: &GMatrix, u_dot: f64, omega: f64) -> BitLoad {
        let full = self.law(g, u_dot, omega);
        if !full.on_bottom || u_dot >= self.u_contact {
            return full;
        }
        let x = u_dot / self.u_contact;
        let s = x * x * (3.0 - 2.0 * x);
        let ds = 6.0 * x * (1.0 - x) / self.u_contact;
        let j = full.jacobian;
        BitLoad {
            f_x: s * full.f_x,
            t_x: s * full.t_x,
            jacobian: [
                [s * j[0][0] + ds * full.f_x, s * j[0][1]],
                [s * j[1][0] + ds * full.t_x, s * j[1][1]],
            ],
            on_bottom: true,
        }
    }

    /// The law itself, with the hard D8 switch.
    fn law(&self, g: &GMatrix, u_dot: f64, omega: f64) -> BitLoad {
        if u_dot <= 0.0 || omega == 0.0 || !u_dot.is_finite() || !omega.is_finite() {
            return BitLoad::OFF_BOTTOM;
        }
        let e2 = self.e * self.e;
        let w2 = omega * omega;
        let r = w2 + e2;
        let rho = r.sqrt();
        // Mean law: WOB and the diagonal of A_b, with derivatives.
        let wob = (self.a1 + u_dot * r / w2 - self.a3 * rho) / self.a2;
        if wob <= 0.0 {
            return BitLoad::OFF_BOTTOM; // D8: the law would pull the bit down.
        }
        let wob_u = r / (w2 * self.a2);
        let wob_w = (-2.0 * e2 * u_dot / (w2 * omega) - self.a3 * omega / rho) / self.a2;
        let a22 = self.a4 * u_dot / r + self.a5 / rho;
        let a22_u = self.a4 / r;
        let a22_w = -2.0 * self.a4 * u_dot * omega / (r * r) - self.a5 * omega / (rho * r);
        let GMatrix { g11, g12, g22 } = *g;
        // A₁₁ u̇ = WOB and A₂₂ ω = TOB; the off-diagonal of L_bᵀ G L_b is g12·s with
        // s = √(A₁₁ A₂₂) = √(WOB A₂₂ / u̇).
        let (s, s_u, s_w) = if g12 == 0.0 {
            (0.0, 0.0, 0.0)
        } else {
            let p = wob * a22 / u_dot;
            let s = p.sqrt();
            let p_u = (wob_u * a22 + wob * a22_u) / u_dot - p / u_dot;
            let p_w = (wob_w * a22 + wob * a22_w) / u_dot;
            (s, p_u / (2.0 * s), p_w / (2.0 * s))
        };
        let f_x = -(g11 * wob + g12 * s * omega);
        let t_x = -(g12 * s * u_dot + g22 * a22 * omega);
        let jacobian = [
            [
                -(g11 * wob_u + g12 * s_u * omega),
                -(g11 * wob_w + g12 * (s_w * omega + s)),
            ],
            [
                -(g12 * (s_u * u_dot + s) + g22 * a22_u * omega),
                -(g12 * s_w * u_dot + g22 * (a22_w * omega + a22)),
            ],
        ];
        BitLoad {
            f_x,
            t_x,
            jacobian,
            on_bottom: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law() -> TuckerWang {
        TuckerWang::from_params(&ModelParams::default())
    }

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    /// docs/model.md §6, nominal values at ω = Ω = 5.24 rad/s.
    #[test]
    fn nominal_values_of_the_spec() {
        let l = law();
        let w = 5.24;
        assert!(rel(l.z(w), 0.93426) < 1e-4);
        let rop = l.rop(100e3, w);
        assert!(rel(rop, 2.630e-3) < 5e-4, "ROP {rop}");
        assert!(rel(l.tob(rop, w), 5.557e3) < 5e-4, "TOB {}", l.tob(rop, w));
        assert!(
            rel(l.wob(4.2e-3, w), 131.7e3) < 5e-4,
            "WOB {}",
            l.wob(4.2e-3, w)
        );
        assert!(
            rel(l.tob(4.2e-3, w), 8.050e3) < 5e-4,
            "TOB {}",
            l.tob(4.2e-3, w)
        );
        // Unregularized Tucker–Wang (Z = 1): WOB = (a1 + u̇ − a3 ω)/a2 = 121.8 kN.
        let unreg = (l.a1 + 4.2e-3 - l.a3 * w) / l.a2;
        assert!(rel(unreg, 121.8e3) < 5e-4);
    }

    /// The ROP form (S7) inverts the force form: WOB(ROP(W)) = W over a range.
    #[test]
    fn rop_form_agrees_with_force_form() {
        let l = law();
        for &w in &[0.5, 2.0, 5.24, 9.0] {
            for &wob in &[50e3, 100e3, 150e3] {
                let u = l.rop(wob, w);
                if u > 0.0 {
                    assert!(rel(l.wob(u, w), wob) < 1e-12, "w={w} wob={wob}");
                }
            }
        }
    }

    /// With G = I the random law is the mean law, f = (−WOB, −TOB).
    #[test]
    fn identity_gives_the_mean_law() {
        let l = law();
        let b = l.load(&GMatrix::IDENTITY, 2.63e-3, 5.24);
        assert!(b.on_bottom);
        assert!(rel(-b.f_x, l.wob(2.63e-3, 5.24)) < 1e-14);
        assert!(rel(-b.t_x, l.tob(2.63e-3, 5.24)) < 1e-12);
    }

    /// The random law equals −L_bᵀ G L_b ẋ computed with explicit matrices.
    #[test]
    fn random_law_is_lt_g_l() {
        let l = law();
        let g = GMatrix {
            g11: 1.1,
            g12: -0.07,
            g22: 0.93,
        };
        let (u, w) = (2.9e-3, 4.7);
        let a11 = l.wob(u, w) / u;
        let a22 = l.tob(u, w) / w;
        let (l1, l2) = (a11.sqrt(), a22.sqrt());
        let fx = -(l1 * g.g11 * l1 * u + l1 * g.g12 * l2 * w);
        let tx = -(l2 * g.g12 * l1 * u + l2 * g.g22 * l2 * w);
        let b = l.load(&g, u, w);
        assert!(rel(b.f_x, fx) < 1e-12);
        assert!(rel(b.t_x, tx) < 1e-12);
    }

    /// The analytic Jacobian agrees with central differences.
    #[test]
    fn jacobian_matches_finite_differences() {
        let l = law();
        let g = GMatrix {
            g11: 0.95,
            g12: 0.04,
            g22: 1.08,
        };
        for &(u, w) in &[(2.6e-3, 5.24), (1e-3, 1.0), (6e-3, -3.0), (4e-3, 0.3)] {
            let b = l.load(&g, u, w);
            if !b.on_bottom {
                continue;
            }
            let (hu, hw) = (u * 1e-6, w.abs() * 1e-6);
            let du = |s: f64| l.load(&g, u + s * hu, w);
            let dw = |s: f64| l.load(&g, u, w + s * hw);
            let num = [
                [
                    (du(1.0).f_x - du(-1.0).f_x) / (2.0 * hu),
                    (dw(1.0).f_x - dw(-1.0).f_x) / (2.0 * hw),
                ],
                [
                    (du(1.0).t_x - du(-1.0).t_x) / (2.0 * hu),
                    (dw(1.0).t_x - dw(-1.0).t_x) / (2.0 * hw),
                ],
            ];
            for (i, num_row) in num.iter().enumerate() {
                for (j, &numeric) in num_row.iter().enumerate() {
                    let a = b.jacobian[i][j];
                    let scale = numeric
                        .abs()
                        .max(1e-3 * b.jacobian[i][0].abs().max(b.jacobian[i][1].abs()));
                    assert!(
                        (a - numeric).abs() <= 1e-5 * scale,
                        "({u},{w}) J[{i}][{j}] {a} vs {numeric}"
                    );
                }
            }
        }
    }

    /// The contact ramp is continuous at u̇ = 0 and at u̇ = u_contact, and its
    /// Jacobian matches finite differences inside the ramp.
    #[test]
    fn contact_ramp_is_continuous() {
        let l = law();
        let g = GMatrix::IDENTITY;
        let below = l.load(&g, l.u_contact * (1.0 - 1e-9), 5.24);
        let above = l.load(&g, l.u_contact * (1.0 + 1e-9), 5.24);
        assert!((below.f_x - above.f_x).abs() < 1e-3 * above.f_x.abs());
        assert!(l.load(&g, 1e-15, 5.24).f_x.abs() < 1e-3);
        let u = 0.4 * l.u_contact;
        let h = 1e-6 * l.u_contact;
        let num = (l.load(&g, u + h, 5.24).f_x - l.load(&g, u - h, 5.24).f_x) / (2.0 * h);
        let ana = l.load(&g, u, 5.24).jacobian[0][0];
        assert!((num - ana).abs() < 1e-5 * ana.abs(), "{num} vs {ana}");
    }

    /// D8: no pull, no force when lifting off.
    #[test]
    fn off_bottom_rule() {
        let l = law();
        assert!(!l.load(&GMatrix::IDENTITY, -1e-3, 5.24).on_bottom);
        assert!(!l.load(&GMatrix::IDENTITY, 0.0, 5.24).on_bottom);
        // With a huge a3 the law would pull the bit: WOB < 0.
        let mut pull = l;
        pull.a3 = 1e-2;
        let b = pull.load(&GMatrix::IDENTITY, 1e-4, 5.24);
        assert!(!b.on_bottom && b.f_x == 0.0 && b.t_x == 0.0);
    }
}
