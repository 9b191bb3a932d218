//! Borehole impacts and rubbing (docs/model.md §5, decision D11).
//!
//! At a node with lateral displacement (u_y, u_z) in the fixed frame, r = √(u_y² + u_z²)
//! and gap r_g = (D_ch − D_o)/2 of its section (the collar's at the x = l_dp junction):
//! when r > r_g the wall pushes back with F_n = k_ip (r − r_g) toward the axis,
//! (f_y, f_z) = −F_n (u_y, u_z)/r, a linear spring without impact damping; the rubbing
//! is a torque only, t_x = −μ_ip F_n (D_o/2) tanh(θ̇_x/ε), ε = `rub_eps` (1e-3 rad/s).

/// The wall law (k_ip, μ_ip, ε).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    /// Wall stiffness in impacts k_ip, N/m.
    pub k_ip: f64,
    /// Rubbing friction coefficient μ_ip.
    pub mu_ip: f64,
    /// Regularization speed of the sign of θ̇_x, rad/s.
    pub eps: f64,
}

/// The wall's action on one node in contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeContact {
    /// Normal force magnitude k_ip (r − r_g) ≥ 0.
    pub f_n: f64,
    /// Its y component, −F_n u_y/r, N.
    pub f_y: f64,
    /// Its z component, −F_n u_z/r, N.
    pub f_z: f64,
    /// Rubbing torque on θ_x.
    pub t_x: f64,
}

impl Wall {
    /// The normal force magnitude k_ip (r − r_g) on a node of gap `gap` at lateral
    /// position (u_y, u_z), and r; None when it does not touch the wall (r ≤ r_g).
    #[inline]
    pub fn normal_force(&self, gap: f64, u_y: f64, u_z: f64) -> Option<(f64, f64)> {
        let r2 = u_y * u_y + u_z * u_z;
        if r2 <= gap * gap {
            return None;
        }
        let r = r2.sqrt();
        Some((self.k_ip * (r - gap), r))
    }

    /// The force on a node of outer diameter `d_o` and gap `gap` at lateral position
    /// (u_y, u_z) spinning at θ̇_x = `omega_x`; None when it does not touch the wall.
    #[inline]
    pub fn node(
        &self,
        gap: f64,
        d_o: f64,
        u_y: f64,
        u_z: f64,
        omega_x: f64,
    ) -> Option<NodeContact> {
        let (f_n, r) = self.normal_force(gap, u_y, u_z)?;
        Some(NodeContact {
            f_n,
            f_y: -f_n * u_y / r,
            f_z: -f_n * u_z / r,
            t_x: -self.mu_ip * f_n * 0.5 * d_o * crate::math::tanh(omega_x / self.eps),
        })
    }
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    const WALL: Wall = Wall {
        k_ip: 1e8,
        mu_ip: 5e-4,
        eps: 1e-3,
    };

    /// Inside the gap nothing acts; on the wall itself (r = r_g) neither.
    #[test]
    fn no_force_inside_the_gap() {
        assert_eq!(WALL.node(0.0357, 0.2286, 0.02, 0.02, 5.24), None);
        assert_eq!(WALL.node(0.0357, 0.2286, 0.0357, 0.0, 5.24), None);
    }

    /// A node pushed past the gap feels k_ip (r − r_g) toward the axis, and the rubbing
    /// torque μ_ip F_n D_o/2 against its spin (regularized: full value for |θ̇_x| ≫ ε,
    /// linear through 0).
    #[test]
    fn pushed_node_is_pushed_back_and_rubs() {
        let (gap, d_o) = (0.0357, 0.2286);
        let (uy, uz): (f64, f64) = (0.03, -0.025);
        let r = (uy * uy + uz * uz).sqrt();
        let c = WALL.node(gap, d_o, uy, uz, 5.24).unwrap();
        let f_n = 1e8 * (r - gap);
        assert!((c.f_n - f_n).abs() <= 1e-9 * f_n);
        // Magnitude F_n, direction −(u_y, u_z)/r.
        assert!(((c.f_y.hypot(c.f_z)) - f_n).abs() <= 1e-9 * f_n);
        assert!((c.f_y * uz - c.f_z * uy).abs() <= 1e-9 * f_n * r);
        assert!(c.f_y * uy + c.f_z * uz < 0.0);
        let torque = 5e-4 * f_n * d_o / 2.0;
        assert!(
            (c.t_x + torque).abs() <= 1e-12 * torque,
            "{} vs {torque}",
            c.t_x
        );
        // Spinning the other way reverses the torque; at rest there is none.
        let back = WALL.node(gap, d_o, uy, uz, -5.24).unwrap();
        assert!((back.t_x - torque).abs() <= 1e-12 * torque);
        assert_eq!(WALL.node(gap, d_o, uy, uz, 0.0).unwrap().t_x, 0.0);
        let slow = WALL.node(gap, d_o, uy, uz, 1e-5).unwrap();
        assert!((slow.t_x / -torque - (1e-2f64).tanh()).abs() < 1e-12);
    }
}
