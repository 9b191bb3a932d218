//! What the bending planes of the `seed` preset do, as a user sees it (docs/model.md §5;
//! docs/result.md, "lateral"): the lateral displacement at three stations, the wall's
//! normal force and rubbing torque summed over the string, the number of nodes in
//! contact — all sampled on the window's grid, like ω_bit — the envelope
//! max_t r(x, t)/r_g(x) at every node, and the wall's contacts counted at every time
//! step of the window; then their [`LateralSummary`]: where the string comes nearest
//! the wall, how often and how hard it touches it, and which way it whirls.
//!
//! The bit is pinned laterally (docs/model.md §7, boundary conditions), so its own
//! lateral displacement is zero by construction. The station "near the bit" is the
//! lowest node free to move, one element above it.
//!
//! Everything here is observation: it reads the modal state and changes none of it, so
//! a realization's history is the same with or without it.

use serde::{Deserialize, Serialize};

use super::Model;
use super::forces::SeedForceModel;
use super::newmark::WallContact;
use super::window::Window;

/// One point of the string whose lateral motion is recorded.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Station {
    /// `near_bit`, `stabilizer` or `observe`.
    pub name: String,
    /// Its node.
    pub node: usize,
    /// Its depth x, m.
    pub x: f64,
    /// The radial gap r_g there, m.
    pub gap: f64,
    /// u_y(t) in the fixed frame, m, at the window's samples.
    pub u_y: Vec<f64>,
    /// u_z(t) in the fixed frame, m.
    pub u_z: Vec<f64>,
    /// r(t) = √(u_y² + u_z²), m.
    pub r: Vec<f64>,
    /// The wall's normal force on this node, k_ip (r − r_g) where r > r_g, else 0, N.
    pub contact_force: Vec<f64>,
}

/// The wall's contacts over every time step of the window (not only at the samples:
/// an impact on the stiff wall lasts a few steps, less than a sample interval).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WallSteps {
    /// Time steps in the window.
    pub steps: u64,
    /// Time steps in the window with some node in contact.
    pub steps_in_contact: u64,
    /// Contact onsets: steps with some node in contact after a step with none.
    pub impacts: u64,
    /// The largest normal force summed over the string, N.
    pub max_contact_force: f64,
}

/// The lateral record of a window (docs/result.md, "lateral").
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LateralRecord {
    /// The three stations: `near_bit`, `stabilizer`, `observe`, in this order.
    pub stations: Vec<Station>,
    /// The normal force k_ip (r − r_g) summed over the nodes in contact, N.
    pub contact_force: Vec<f64>,
    /// The rubbing torque −μ_ip F_n (D_o/2) tanh(θ̇_x/ε) summed over them, N m.
    pub rubbing_torque: Vec<f64>,
    /// How many nodes touch the wall.
    pub nodes_in_contact: Vec<u32>,
    /// Every node's depth x, m.
    pub node_x: Vec<f64>,
    /// Every node's radial gap r_g, m (§5).
    pub gap: Vec<f64>,
    /// Every node's max over the window's samples of r(x, t)/r_g(x) (the envelope; > 1
    /// where the node pushed into the wall).
    pub envelope: Vec<f64>,
    /// The wall's contacts counted at every time step of the window.
    pub wall: WallSteps,
}

/// The direction of a whirl orbit relative to the spin Ω.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WhirlDirection {
    /// The orbit turns the way the string spins.
    Forward,
    /// Against the spin.
    Backward,
    /// No whirl: no lateral motion, or a swing (a circularity below
    /// [`WHIRL_MIN_CIRCULARITY`], where the sign of the net turning says little).
    None,
}

/// The least [`Whirl::circularity`] at which an orbit is said to whirl: an ellipse of
/// axes about 1 : 20. Below it the orbit swings back and forth more than it turns (the
/// seed's deterministic run: a swing in the plane of the D9 perturbation), and forward
/// or backward would be the sign of a remainder.
pub const WHIRL_MIN_CIRCULARITY: f64 = 0.1;

/// The whirl of one station's orbit (u_y, u_z) over the window.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Whirl {
    /// The station's name ([`Station::name`]).
    pub station: String,
    /// Forward, backward or none.
    pub direction: WhirlDirection,
    /// The mean angular velocity of the orbit, rad/s, positive in the sense of Ω (from
    /// y toward z): atan2(Σ p_k × p_k+1, Σ p_k · p_k+1)/Δs over the samples p_k, exact
    /// for a circle, weighted by r² so that passes near the axis weigh little.
    pub rate: f64,
    /// rate / Ω: 1 for an orbit that turns with the spin, −1 against it.
    pub rate_over_omega: f64,
    /// How round the orbit is, 0 … 1: the net area it sweeps, |Σ p_k × p_k+1|, over
    /// the most a path of its length at its radii could sweep, Σ |p_k| |p_k+1 − p_k|.
    /// 1 for a circle (cos of half the angle between samples), for an ellipse of
    /// semi-axes a, b at least 2ab/(a² + b²) (0.1 at about 1 : 20), near 0 for a swing
    /// through the axis, even one whose plane slowly turns.
    pub circularity: f64,
}

/// What a user asks first of the lateral record (`worker simulate`, the result).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LateralSummary {
    /// The largest r/r_g over nodes and samples.
    pub max_r_over_gap: f64,
    /// Where it is: its node's depth x, m.
    pub max_r_over_gap_x: f64,
    /// The fraction of the window's samples with some node in contact.
    pub contact_fraction: f64,
    /// Contact onsets over the window's steps ([`WallSteps::impacts`]).
    pub impacts: u64,
    /// The largest normal force summed over the string over the window's steps, N.
    pub max_contact_force: f64,
    /// The whirl of each station, `near_bit` first.
    pub whirl: Vec<Whirl>,
}

/// The whirl of the orbit (`u_y[k]`, `u_z[k]`) sampled every `dt` seconds, against the spin
/// `omega` (rad/s, its sign the sense of rotation about x).
pub fn whirl(station: &str, u_y: &[f64], u_z: &[f64], dt: f64, omega: f64) -> Whirl {
    let (mut cross, mut dot, mut reach) = (0.0, 0.0, 0.0);
    for k in 1..u_y.len().min(u_z.len()) {
        let (y0, z0, y1, z1) = (u_y[k - 1], u_z[k - 1], u_y[k], u_z[k]);
        cross += y0 * z1 - z0 * y1;
        dot += y0 * y1 + z0 * z1;
        reach +=
            (y0 * y0 + z0 * z0).sqrt() * ((y1 - y0) * (y1 - y0) + (z1 - z0) * (z1 - z0)).sqrt();
    }
    let rate = if cross == 0.0 && dot == 0.0 {
        0.0
    } else {
        crate::math::atan2(cross, dot) / dt
    };
    let circularity = if reach > 0.0 {
        (cross.abs() / reach).min(1.0)
    } else {
        0.0
    };
    let direction = match (cross * omega).partial_cmp(&0.0) {
        _ if circularity < WHIRL_MIN_CIRCULARITY => WhirlDirection::None,
        Some(std::cmp::Ordering::Greater) => WhirlDirection::Forward,
        Some(std::cmp::Ordering::Less) => WhirlDirection::Backward,
        _ => WhirlDirection::None,
    };
    Whirl {
        station: station.to_string(),
        direction,
        rate,
        rate_over_omega: if omega != 0.0 { rate / omega } else { 0.0 },
        circularity,
    }
}

impl LateralRecord {
    /// The summary of this record, sampled every `dt` seconds, for the spin `omega`.
    pub fn summary(&self, dt: f64, omega: f64) -> LateralSummary {
        let (node, max) = self.envelope.iter().copied().enumerate().fold(
            (0, f64::NEG_INFINITY),
            |best, (i, v)| {
                if v > best.1 { (i, v) } else { best }
            },
        );
        let n = self.nodes_in_contact.len();
        let touching = self.nodes_in_contact.iter().filter(|&&c| c > 0).count();
        LateralSummary {
            max_r_over_gap: max,
            max_r_over_gap_x: self.node_x.get(node).copied().unwrap_or(f64::NAN),
            contact_fraction: if n > 0 {
                touching as f64 / n as f64
            } else {
                0.0
            },
            impacts: self.wall.impacts,
            max_contact_force: self.wall.max_contact_force,
            whirl: self
                .stations
                .iter()
                .map(|s| whirl(&s.name, &s.u_y, &s.u_z, dt, omega))
                .collect(),
        }
    }

    /// Every `k`-th sample of the displacements (as the figures take ω_bit), and of the
    /// wall's series the extreme of each run of `k` samples (the largest force and
    /// count, the torque of largest magnitude), so that no impact between two kept
    /// samples is lost from a figure. The envelope and the step counts stay whole.
    pub fn decimated(&self, k: usize) -> LateralRecord {
        let k = k.max(1);
        let every = |v: &[f64]| v.iter().step_by(k).copied().collect::<Vec<f64>>();
        let largest = |v: &[f64]| {
            v.chunks(k)
                .map(|c| c.iter().copied().fold(f64::NEG_INFINITY, f64::max))
                .collect::<Vec<f64>>()
        };
        LateralRecord {
            stations: self
                .stations
                .iter()
                .map(|s| Station {
                    name: s.name.clone(),
                    node: s.node,
                    x: s.x,
                    gap: s.gap,
                    u_y: every(&s.u_y),
                    u_z: every(&s.u_z),
                    r: every(&s.r),
                    contact_force: largest(&s.contact_force),
                })
                .collect(),
            contact_force: largest(&self.contact_force),
            rubbing_torque: self
                .rubbing_torque
                .chunks(k)
                .map(|c| {
                    c.iter()
                        .copied()
                        .fold(0.0, |m: f64, v| if v.abs() > m.abs() { v } else { m })
                })
                .collect(),
            nodes_in_contact: self
                .nodes_in_contact
                .chunks(k)
                .map(|c| c.iter().copied().max().unwrap_or(0))
                .collect(),
            node_x: self.node_x.clone(),
            gap: self.gap.clone(),
            envelope: self.envelope.clone(),
            wall: self.wall,
        }
    }
}

/// Builds a [`LateralRecord`] while a realization is integrated: [`Self::step`] after
/// every step, [`Self::sample`] at every sample. Its buffers are made once, before the
/// time loop.
pub struct LateralObserver<'a> {
    forces: &'a SeedForceModel,
    record: LateralRecord,
    /// u of every physical DOF of each plane (rows node·2 + component).
    y: Vec<f64>,
    z: Vec<f64>,
    touching: bool,
}

impl<'a> LateralObserver<'a> {
    /// The observer of `model`'s bending planes, None when it has none (the
    /// axial–torsional preset, or `n_lateral_modes` = 0).
    pub fn new(model: &'a Model, window: &Window) -> Option<Self> {
        let f = model.forces.as_ref()?;
        if f.y.modes.is_empty() && f.z.modes.is_empty() {
            return None;
        }
        let nn = f.n_nodes;
        let mesh = &model.mesh;
        let n_t = window.n_t;
        let station = |name: &str, node: usize| Station {
            name: name.into(),
            node,
            x: mesh.x[node],
            gap: f.gap[node],
            u_y: Vec::with_capacity(n_t),
            u_z: Vec::with_capacity(n_t),
            r: Vec::with_capacity(n_t),
            contact_force: Vec::with_capacity(n_t),
        };
        let stations = vec![
            station("near_bit", nn - 2),
            station("stabilizer", mesh.nearest_node(model.params.x_stab)),
            station("observe", mesh.nearest_node(model.params.x_observe)),
        ];
        Some(LateralObserver {
            forces: f,
            record: LateralRecord {
                stations,
                contact_force: Vec::with_capacity(n_t),
                rubbing_torque: Vec::with_capacity(n_t),
                nodes_in_contact: Vec::with_capacity(n_t),
                node_x: mesh.x.clone(),
                gap: f.gap.clone(),
                envelope: vec![0.0; nn],
                wall: WallSteps::default(),
            },
            y: vec![0.0; 2 * nn],
            z: vec![0.0; 2 * nn],
            touching: false,
        })
    }

    /// After a step: its accepted state's contact, counted when the step is in the window.
    pub fn step(&mut self, in_window: bool, contact: Option<WallContact>) {
        let c = contact.unwrap_or_default();
        let touching = c.nodes > 0;
        if in_window {
            let w = &mut self.record.wall;
            w.steps += 1;
            if touching {
                w.steps_in_contact += 1;
                if !self.touching {
                    w.impacts += 1;
                }
            }
            w.max_contact_force = w.max_contact_force.max(c.force);
        }
        self.touching = touching;
    }

    /// One sample of the modal state (q, q̇): the planes expanded at every node.
    pub fn sample(&mut self, q: &[f64], qd: &[f64]) {
        let f = self.forces;
        f.plane_displacements(q, &mut self.y, &mut self.z);
        let rec = &mut self.record;
        let (mut force, mut torque, mut count) = (0.0, 0.0, 0u32);
        let qt = &qd[f.torsion_modes.clone()];
        for n in 0..f.n_nodes {
            let (uy, uz) = (self.y[2 * n], self.z[2 * n]);
            let r = (uy * uy + uz * uz).sqrt();
            let ratio = r / f.gap[n];
            if ratio > rec.envelope[n] {
                rec.envelope[n] = ratio;
            }
            if !f.switches.impacts {
                continue;
            }
            // The spin of the node only matters where it touches.
            if f.wall.normal_force(f.gap[n], uy, uz).is_some() {
                let twist_rate: f64 = f
                    .torsion_shapes
                    .row(n)
                    .iter()
                    .zip(qt)
                    .map(|(a, b)| a * b)
                    .sum();
                if let Some(c) = f
                    .wall
                    .node(f.gap[n], f.d_o[n], uy, uz, f.omega + twist_rate)
                {
                    force += c.f_n;
                    torque += c.t_x;
                    count += 1;
                }
            }
        }
        rec.contact_force.push(force);
        rec.rubbing_torque.push(torque);
        rec.nodes_in_contact.push(count);
        for s in rec.stations.iter_mut() {
            let (uy, uz) = (self.y[2 * s.node], self.z[2 * s.node]);
            let r = (uy * uy + uz * uz).sqrt();
            s.u_y.push(uy);
            s.u_z.push(uz);
            s.r.push(r);
            let wall = f
                .switches
                .impacts
                .then(|| f.wall.normal_force(s.gap, uy, uz));
            s.contact_force
                .push(wall.flatten().map_or(0.0, |(f_n, _)| f_n));
        }
    }

    /// The record, once the time loop is over.
    pub fn finish(self) -> LateralRecord {
        self.record
    }
}

#[cfg(test)]
// Constructed orbits may use the platform's functions: test data, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    fn orbit(n: usize, dt: f64, f: impl Fn(f64) -> (f64, f64)) -> (Vec<f64>, Vec<f64>) {
        (0..n).map(|k| f(k as f64 * dt)).unzip()
    }

    /// A circle turning at w: the rate is w exactly (atan2 of the summed cross and dot
    /// products of consecutive samples), forward when w has the sign of Ω, backward
    /// against it, and fully consistent.
    #[test]
    fn a_circle_is_classified_by_its_sense_and_rate() {
        let (dt, omega) = (0.01, 5.24);
        for w in [5.24, 2.0, -3.0, -16.8] {
            let (y, z) = orbit(10_000, dt, |t| (0.01 * (w * t).cos(), 0.01 * (w * t).sin()));
            let wh = whirl("near_bit", &y, &z, dt, omega);
            let expected = if w > 0.0 {
                WhirlDirection::Forward
            } else {
                WhirlDirection::Backward
            };
            assert_eq!(wh.direction, expected, "w = {w}");
            assert!((wh.rate - w).abs() < 1e-9 * w.abs(), "{} vs {w}", wh.rate);
            assert!((wh.rate_over_omega - w / omega).abs() < 1e-9);
            // cos of half the angle between samples.
            let half = 0.5 * w.abs() * dt;
            assert!(
                (wh.circularity - half.cos()).abs() < 1e-9,
                "{}",
                wh.circularity
            );
            // The sense is relative to the spin: against a negative Ω it flips.
            let flipped = whirl("near_bit", &y, &z, dt, -omega);
            assert_ne!(flipped.direction, expected);
        }
    }

    /// An ellipse of semi-axes a, b has the sense of its traversal and the circularity
    /// ab / mean_φ √((a² cos²φ + b² sin²φ)(a² sin²φ + b² cos²φ)) of the continuous orbit
    /// (a quadrature here); an epicycle (a swing with a circle on top) turns the circle's way; a
    /// swing in one plane, or one whose plane slowly turns, is no whirl; no motion is none.
    #[test]
    fn ellipses_swings_and_epicycles() {
        let (dt, omega) = (0.01, 5.24);
        let (a, b, w) = (0.02, 0.008, 3.0);
        let (y, z) = orbit(20_000, dt, |t| (a * (w * t).cos(), -b * (w * t).sin()));
        let wh = whirl("s", &y, &z, dt, omega);
        assert_eq!(wh.direction, WhirlDirection::Backward);
        let n = 100_000;
        let mean = (0..n)
            .map(|k| {
                let (s, c) = (std::f64::consts::TAU * (k as f64 + 0.5) / n as f64).sin_cos();
                ((a * a * c * c + b * b * s * s) * (a * a * s * s + b * b * c * c)).sqrt()
            })
            .sum::<f64>()
            / n as f64;
        let expected = a * b / mean;
        assert!(expected >= 2.0 * a * b / (a * a + b * b));
        assert!(
            (wh.circularity - expected).abs() < 1e-3 * expected,
            "{wh:?} vs {expected}"
        );
        let (y, z) = orbit(20_000, dt, |t| {
            (
                0.01 * (1.3 * t).sin() + 0.006 * (4.0 * t).cos(),
                0.006 * (4.0 * t).sin(),
            )
        });
        let wh = whirl("s", &y, &z, dt, omega);
        assert_eq!(wh.direction, WhirlDirection::Forward, "{wh:?}");
        assert!(wh.rate > 0.0 && wh.rate < 4.0, "{}", wh.rate);
        assert!(wh.circularity > WHIRL_MIN_CIRCULARITY && wh.circularity < 1.0);
        // The backward epicycle on the same swing.
        let zb: Vec<f64> = z.iter().map(|v| -v).collect();
        assert_eq!(
            whirl("s", &y, &zb, dt, omega).direction,
            WhirlDirection::Backward
        );
        // A swing in a tilted plane: no net turning.
        let (y, z) = orbit(20_000, dt, |t| {
            (0.02 * (1.3 * t).sin(), -0.01 * (1.3 * t).sin())
        });
        let wh = whirl("s", &y, &z, dt, omega);
        assert!(wh.circularity < 1e-6 && wh.rate.abs() < 1e-6, "{wh:?}");
        assert_eq!(wh.direction, WhirlDirection::None);
        // A swing whose plane turns by 0.2 rad over the record: every sample turns the
        // same way, yet it is a swing.
        let (y, z) = orbit(20_000, dt, |t| {
            let (plane, s) = (1e-3 * t, 0.02 * (1.3 * t).sin());
            (s * plane.cos(), s * plane.sin())
        });
        let wh = whirl("s", &y, &z, dt, omega);
        assert!(wh.circularity < 0.01, "{wh:?}");
        assert_eq!(wh.direction, WhirlDirection::None);
        let zero = vec![0.0; 100];
        let wh = whirl("s", &zero, &zero, dt, omega);
        assert_eq!(wh.direction, WhirlDirection::None);
        assert_eq!((wh.rate, wh.circularity), (0.0, 0.0));
    }

    /// The figures' decimation keeps every k-th displacement and the largest force of
    /// each run of k samples.
    #[test]
    fn decimation_keeps_the_impacts() {
        let rec = LateralRecord {
            stations: vec![Station {
                name: "near_bit".into(),
                u_y: (0..10).map(f64::from).collect(),
                u_z: vec![0.0; 10],
                r: (0..10).map(f64::from).collect(),
                contact_force: vec![0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                ..Station::default()
            }],
            contact_force: vec![0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            rubbing_torque: vec![0.0, -0.1, -9.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, -1.0],
            nodes_in_contact: vec![0, 0, 2, 0, 0, 0, 0, 0, 0, 1],
            envelope: vec![0.5, 1.2],
            ..LateralRecord::default()
        };
        let d = rec.decimated(4);
        assert_eq!(d.stations[0].u_y, vec![0.0, 4.0, 8.0]);
        assert_eq!(d.contact_force, vec![5.0, 0.0, 1.0]);
        assert_eq!(d.rubbing_torque, vec![-9.0, 3.0, -1.0]);
        assert_eq!(d.nodes_in_contact, vec![2, 0, 1]);
        assert_eq!(d.envelope, rec.envelope);
    }
}
