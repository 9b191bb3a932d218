//! f_KE (docs/model.md §3.2) and f_SE in its spin-invariant form (§3.3, D2) of every
//! element at once, in a structure-of-arrays layout: one array per shape-function
//! value, per nodal field and per element force component, so that each formula is a
//! plain loop over the 160 elements that the compiler vectorizes (compiled for the
//! CPU's widest vector unit, as the dense products of [`super::dense`]).
//!
//! The arithmetic is that of [`super::gyroscopic::element_force`] and
//! [`super::finite_strain::element_force`], operation for operation and in the same
//! order, so the forces are the same numbers (tested bit for bit); a switched-off
//! strain group is multiplied by 0 instead of skipped, which adds exact zeros. The
//! cos/sin form of D2 (`strain_form` = 1) keeps the element-by-element path.

// The formulas index several arrays by the same DOF and element, as the element
// functions they mirror do.
#![allow(clippy::needless_range_loop)]

use multiversion::multiversion;

use super::finite_strain::{StrainElement, StrainGroups};
use super::gyroscopic::GyroPoint;

/// Per Gauss point, one value per element.
#[derive(Clone, Debug, Default)]
pub struct PointArrays {
    /// N_θ (f_KE).
    pub nth: [Vec<f64>; 4],
    /// ρJ·w·l (f_KE).
    pub w_gyro: Vec<f64>,
    /// N_v′ (f_SE).
    pub dnv: [Vec<f64>; 4],
    /// N_θ′ (f_SE).
    pub dnth: [Vec<f64>; 4],
    /// w·l (f_SE).
    pub w_strain: Vec<f64>,
}

/// The element data of both forces, built once per model.
#[derive(Clone, Debug, Default)]
pub struct ElementBatch {
    /// The number of elements, the length of every array.
    pub n_elements: usize,
    /// The three Gauss points.
    pub points: [PointArrays; 3],
    /// The linear shape functions [1 − ξ, ξ] at each point (the same in every element).
    pub nlin: [[f64; 2]; 3],
    /// 1/l of each element, 1/m.
    pub inv_l: Vec<f64>,
    /// E A of each element, N.
    pub ea: Vec<f64>,
    /// E I of each element, N m².
    pub ei: Vec<f64>,
    /// E J of each element, N m².
    pub ej: Vec<f64>,
    /// E J6 of each element, N m⁴.
    pub ej6: Vec<f64>,
}

impl ElementBatch {
    /// The arrays of the element-by-element data `gyro` and `strain` (one entry per
    /// element each).
    pub fn new(gyro: &[[GyroPoint; 3]], strain: &[StrainElement]) -> Self {
        let ne = gyro.len();
        assert_eq!(strain.len(), ne, "one strain element per element");
        let points = std::array::from_fn(|p| PointArrays {
            nth: std::array::from_fn(|i| gyro.iter().map(|g| g[p].nth[i]).collect()),
            w_gyro: gyro.iter().map(|g| g[p].weight).collect(),
            dnv: std::array::from_fn(|i| strain.iter().map(|s| s.points[p].dnv[i]).collect()),
            dnth: std::array::from_fn(|i| strain.iter().map(|s| s.points[p].dnth[i]).collect()),
            w_strain: strain.iter().map(|s| s.points[p].weight).collect(),
        });
        let nlin = std::array::from_fn(|p| gyro.first().map_or([0.0; 2], |g| g[p].nlin));
        let sec = |f: fn(&StrainElement) -> f64| strain.iter().map(f).collect();
        ElementBatch {
            n_elements: ne,
            points,
            nlin,
            inv_l: sec(|s| s.inv_l),
            ea: sec(|s| s.section.ea),
            ei: sec(|s| s.section.ei),
            ej: sec(|s| s.section.ej),
            ej6: sec(|s| s.section.ej6),
        }
    }
}

/// The nodal fields the element forces read, one array per field (length n_nodes):
/// per plane the DOF u (translation) and θ (rotation) of displacement, velocity and
/// (y plane) acceleration; θ̇_x, θ̈_x; the dynamic u_x and the twist θ̃_x.
#[derive(Clone, Debug, Default)]
pub struct NodalFields {
    /// [u, θ] of [d, v, a] of the y plane.
    pub y: [[Vec<f64>; 2]; 3],
    /// [u, θ] of [d, v] of the z plane.
    pub z: [[Vec<f64>; 2]; 2],
    /// θ̇_x = Ω + θ̃̇_x, rad/s.
    pub spin_v: Vec<f64>,
    /// θ̈_x, rad/s².
    pub spin_a: Vec<f64>,
    /// The dynamic axial displacement u_x, m.
    pub ux: Vec<f64>,
    /// The twist θ̃_x, rad.
    pub tx: Vec<f64>,
}

impl NodalFields {
    /// Zero fields on `n_nodes` nodes.
    pub fn new(n_nodes: usize) -> Self {
        let v = || vec![0.0; n_nodes];
        NodalFields {
            y: std::array::from_fn(|_| [v(), v()]),
            z: std::array::from_fn(|_| [v(), v()]),
            spin_v: v(),
            spin_a: v(),
            ux: v(),
            tx: v(),
        }
    }
}

/// Element forces, one array per component (length n_elements): y and z planes
/// [u₁, θ₁, u₂, θ₂], θ_x and u_x [node 1, node 2].
#[derive(Clone, Debug, Default)]
pub struct ElementForces {
    /// On the y plane's [u₁, θ₁, u₂, θ₂].
    pub y: [Vec<f64>; 4],
    /// On the z plane's [u₁, θ₁, u₂, θ₂].
    pub z: [Vec<f64>; 4],
    /// On θ_x of the two nodes.
    pub tx: [Vec<f64>; 2],
    /// On u_x of the two nodes.
    pub ux: [Vec<f64>; 2],
}

impl ElementForces {
    /// Zero forces on `n_elements` elements.
    pub fn new(n_elements: usize) -> Self {
        let v = || vec![0.0; n_elements];
        ElementForces {
            y: std::array::from_fn(|_| v()),
            z: std::array::from_fn(|_| v()),
            tx: [v(), v()],
            ux: [v(), v()],
        }
    }
}

/// Elements computed together: their inputs are copied into local arrays of this
/// length, the formulas run on those (no aliasing to rule out, so the compiler
/// vectorizes them), and the results are stored back.
const CHUNK: usize = 8;

/// `s[at..at + len]` in a local array (zeros past `len`).
#[inline(always)]
fn load(s: &[f64], at: usize, len: usize) -> [f64; CHUNK] {
    let mut a = [0.0; CHUNK];
    if len == CHUNK {
        // A copy of known length, which compiles to vector moves (not a memcpy call).
        a.copy_from_slice(&s[at..at + CHUNK]);
    } else {
        a[..len].copy_from_slice(&s[at..at + len]);
    }
    a
}

/// The element DOFs [u(e), θ(e), u(e + 1), θ(e + 1)] of a plane field, for a chunk.
#[inline(always)]
fn load_dofs(f: &[Vec<f64>; 2], at: usize, len: usize) -> [[f64; CHUNK]; 4] {
    [
        load(&f[0], at, len),
        load(&f[1], at, len),
        load(&f[0], at + 1, len),
        load(&f[1], at + 1, len),
    ]
}

#[inline(always)]
fn load4(f: &[Vec<f64>; 4], at: usize, len: usize) -> [[f64; CHUNK]; 4] {
    std::array::from_fn(|i| load(&f[i], at, len))
}

#[inline(always)]
fn store(dst: &mut [f64], at: usize, len: usize, a: &[f64; CHUNK]) {
    if len == CHUNK {
        dst[at..at + CHUNK].copy_from_slice(a);
    } else {
        dst[at..at + len].copy_from_slice(&a[..len]);
    }
}

/// a·x over the 4 DOFs, left to right (as `dot4` of the element functions).
#[inline(always)]
fn dot(a: &[[f64; CHUNK]; 4], x: &[[f64; CHUNK]; 4], k: usize) -> f64 {
    a[0][k] * x[0][k] + a[1][k] * x[1][k] + a[2][k] * x[2][k] + a[3][k] * x[3][k]
}

/// f_KE of every element into `out` (overwritten), as `gyroscopic::element_force`.
#[multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn gyroscopic(b: &ElementBatch, n: &NodalFields, out: &mut ElementForces) {
    let ne = b.n_elements;
    for at in (0..ne).step_by(CHUNK) {
        let len = CHUNK.min(ne - at);
        let (yv, ya) = (load_dofs(&n.y[1], at, len), load_dofs(&n.y[2], at, len));
        let (zd, zv) = (load_dofs(&n.z[0], at, len), load_dofs(&n.z[1], at, len));
        let (sv0, sv1) = (load(&n.spin_v, at, len), load(&n.spin_v, at + 1, len));
        let (sa0, sa1) = (load(&n.spin_a, at, len), load(&n.spin_a, at + 1, len));
        let mut fy = [[0.0; CHUNK]; 4];
        let mut fz = [[0.0; CHUNK]; 4];
        let mut fx = [[0.0; CHUNK]; 2];
        for (p, pt) in b.points.iter().enumerate() {
            let [l0, l1] = b.nlin[p];
            let nn = load4(&pt.nth, at, len);
            let w = load(&pt.w_gyro, at, len);
            for k in 0..CHUNK {
                let nty = [-nn[0][k], nn[1][k], -nn[2][k], nn[3][k]];
                let tzd = dot(&nn, &yv, k);
                let tzdd = dot(&nn, &ya, k);
                let ty =
                    nty[0] * zd[0][k] + nty[1] * zd[1][k] + nty[2] * zd[2][k] + nty[3] * zd[3][k];
                let tyd =
                    nty[0] * zv[0][k] + nty[1] * zv[1][k] + nty[2] * zv[2][k] + nty[3] * zv[3][k];
                let txd = l0 * sv0[k] + l1 * sv1[k];
                let txdd = l0 * sa0[k] + l1 * sa1[k];
                let m_x = w[k] * (tzdd * ty + tzd * tyd);
                let m_z = w[k] * (txdd * ty + txd * tyd);
                let m_y = -w[k] * txd * tzd;
                for i in 0..4 {
                    fy[i][k] += nn[i][k] * m_z;
                    fz[i][k] += nty[i] * m_y;
                }
                fx[0][k] += l0 * m_x;
                fx[1][k] += l1 * m_x;
            }
        }
        for i in 0..4 {
            store(&mut out.y[i], at, len, &fy[i]);
            store(&mut out.z[i], at, len, &fz[i]);
        }
        for i in 0..2 {
            store(&mut out.tx[i], at, len, &fx[i]);
        }
    }
}

/// f_SE of every element in the spin-invariant form into `out` (overwritten), as
/// `finite_strain::element_force` with `g.rotated` false.
#[multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn finite_strain(b: &ElementBatch, g: StrainGroups, n: &NodalFields, out: &mut ElementForces) {
    let ne = b.n_elements;
    let on = |s: bool| if s { 1.0 } else { 0.0 };
    let (s1, s2, s3) = (
        on(g.axial_lateral),
        on(g.axial_torsion),
        on(g.torsion_bending),
    );
    for at in (0..ne).step_by(CHUNK) {
        let len = CHUNK.min(ne - at);
        let (yd, zd) = (load_dofs(&n.y[0], at, len), load_dofs(&n.z[0], at, len));
        let (ux0, ux1) = (load(&n.ux, at, len), load(&n.ux, at + 1, len));
        let (tx0, tx1) = (load(&n.tx, at, len), load(&n.tx, at + 1, len));
        let inv_l = load(&b.inv_l, at, len);
        let (ea, ei) = (load(&b.ea, at, len), load(&b.ei, at, len));
        let (ej, ej6) = (load(&b.ej, at, len), load(&b.ej6, at, len));
        let mut fy = [[0.0; CHUNK]; 4];
        let mut fz = [[0.0; CHUNK]; 4];
        let mut fu = [[0.0; CHUNK]; 2];
        let mut ft = [[0.0; CHUNK]; 2];
        for pt in &b.points {
            let dv = load4(&pt.dnv, at, len);
            let dt = load4(&pt.dnth, at, len);
            let w = load(&pt.w_strain, at, len);
            for k in 0..CHUNK {
                let tdnv = [dv[0][k], -dv[1][k], dv[2][k], -dv[3][k]];
                let ndnth = [-dt[0][k], dt[1][k], -dt[2][k], dt[3][k]];
                // The strains of `finite_strain::strains`.
                let ax = (ux1[k] - ux0[k]) * inv_l[k];
                let uy = dot(&dv, &yd, k);
                let uz = tdnv[0] * zd[0][k]
                    + tdnv[1] * zd[1][k]
                    + tdnv[2] * zd[2][k]
                    + tdnv[3] * zd[3][k];
                let thy = ndnth[0] * zd[0][k]
                    + ndnth[1] * zd[1][k]
                    + ndnth[2] * zd[2][k]
                    + ndnth[3] * zd[3][k];
                let thz = dot(&dt, &yd, k);
                let t = (tx1[k] - tx0[k]) * inv_l[k];
                // The gradient of `finite_strain::gradient`, group by group.
                let b2 = uy * uy + uz * uz;
                let (c_ea, c_ei, c_ej, c_ej6) = (ea[k], ei[k], ej[k], ej6[k]);
                let kk = c_ea * (ax + 0.5 * b2);
                let d0 = s1 * (0.5 * c_ea * b2) + s2 * (0.5 * c_ej * t * t);
                let d1 = s1 * (kk * uy)
                    + s2 * (0.5 * c_ej * t * t * uy)
                    + s3 * (c_ei * t * (t * uy - thy));
                let d2 = s1 * (kk * uz)
                    + s2 * (0.5 * c_ej * t * t * uz)
                    + s3 * (c_ei * t * (t * uz - thz));
                let d3 = -(s3 * (c_ei * t * uy));
                let d4 = -(s3 * (c_ei * t * uz));
                let d5 = s2 * (c_ej * ax * t + 0.5 * c_ej * b2 * t + 0.5 * c_ej6 * (t * t * t))
                    + s3 * (c_ei * (t * b2 - thy * uy - thz * uz));
                // The element force of `finite_strain::element_force`.
                let we = w[k];
                let fa = we * d0 * inv_l[k];
                fu[0][k] += fa;
                fu[1][k] -= fa;
                let fr = we * d5 * inv_l[k];
                ft[0][k] += fr;
                ft[1][k] -= fr;
                for i in 0..4 {
                    fy[i][k] -= we * (d1 * dv[i][k] + d4 * dt[i][k]);
                    fz[i][k] -= we * (d2 * tdnv[i] + d3 * ndnth[i]);
                }
            }
        }
        for i in 0..4 {
            store(&mut out.y[i], at, len, &fy[i]);
            store(&mut out.z[i], at, len, &fz[i]);
        }
        for i in 0..2 {
            store(&mut out.ux[i], at, len, &fu[i]);
            store(&mut out.tx[i], at, len, &ft[i]);
        }
    }
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::model::forces::finite_strain::{self, StrainDofs, StrainSection};
    use crate::model::forces::gyroscopic::{self, PlaneState, SpinState};

    /// 11 elements (a chunk and a partial one), pipe then collar sections, and nodal
    /// fields of every sign and several magnitudes.
    fn setup() -> (Vec<[GyroPoint; 3]>, Vec<StrainElement>, NodalFields) {
        let ne = 11;
        let sec = |collar: bool| {
            let (ea, ei) = if collar {
                (7.66e9, 2.78e7)
            } else {
                (1.17e9, 1.84e6)
            };
            StrainSection {
                ea,
                ei,
                ej: 2.0 * ei,
                ej6: ei * 0.01,
                ksga: 0.3 * ea,
            }
        };
        let gyro = (0..ne)
            .map(|e| GyroPoint::element(if e < 7 { 0.1377 } else { 2.0786 }, 10.0, 5.7e-4))
            .collect();
        let strain = (0..ne)
            .map(|e| StrainElement::new(sec(e >= 7), 10.0, if e < 7 { 5.7e-4 } else { 1.1e-3 }))
            .collect();
        let mut nd = NodalFields::new(ne + 1);
        let mut k = 0.0f64;
        let mut next = |scale: f64| {
            k += 1.0;
            scale * (k * 0.754).sin()
        };
        for f in nd.y.iter_mut().chain(nd.z.iter_mut()) {
            for n in 0..=ne {
                f[0][n] = next(1e-2);
                f[1][n] = next(1e-3);
            }
        }
        for n in 0..=ne {
            nd.spin_v[n] = 5.24 + next(0.5);
            nd.spin_a[n] = next(2.0);
            nd.ux[n] = next(1e-4);
            nd.tx[n] = next(0.3);
        }
        (gyro, strain, nd)
    }

    fn plane(f: &[Vec<f64>; 2], e: usize) -> [f64; 4] {
        [f[0][e], f[1][e], f[0][e + 1], f[1][e + 1]]
    }

    /// The batched f_KE is the element-by-element one, bit for bit.
    #[test]
    fn batched_gyroscopic_force_is_the_element_force() {
        let (gyro, strain, nd) = setup();
        let b = ElementBatch::new(&gyro, &strain);
        let mut out = ElementForces::new(gyro.len());
        gyroscopic(&b, &nd, &mut out);
        for (e, pts) in gyro.iter().enumerate() {
            let y = PlaneState {
                d: plane(&nd.y[0], e),
                v: plane(&nd.y[1], e),
                a: plane(&nd.y[2], e),
            };
            let z = PlaneState {
                d: plane(&nd.z[0], e),
                v: plane(&nd.z[1], e),
                a: [0.0; 4],
            };
            let spin = SpinState {
                v: [nd.spin_v[e], nd.spin_v[e + 1]],
                a: [nd.spin_a[e], nd.spin_a[e + 1]],
            };
            let f = gyroscopic::element_force(pts, &y, &z, &spin);
            assert!(f.y.iter().any(|v| *v != 0.0));
            for i in 0..4 {
                assert_eq!(out.y[i][e], f.y[i], "element {e}, y {i}");
                assert_eq!(out.z[i][e], f.z[i], "element {e}, z {i}");
            }
            assert_eq!([out.tx[0][e], out.tx[1][e]], f.x, "element {e}");
        }
    }

    /// The batched f_SE is the element-by-element one of the spin-invariant form, bit
    /// for bit, with all groups on and with each group alone (a switched-off group adds
    /// exact zeros instead of being skipped).
    #[test]
    fn batched_strain_force_is_the_element_force() {
        let (gyro, strain, nd) = setup();
        let b = ElementBatch::new(&gyro, &strain);
        let g = |al, at, tb| StrainGroups {
            axial_lateral: al,
            axial_torsion: at,
            torsion_bending: tb,
            rotated: false,
        };
        for groups in [
            g(true, true, true),
            g(true, false, false),
            g(false, true, false),
            g(false, false, true),
        ] {
            let mut out = ElementForces::new(gyro.len());
            finite_strain(&b, groups, &nd, &mut out);
            for (e, el) in strain.iter().enumerate() {
                let d = StrainDofs {
                    ux: [nd.ux[e], nd.ux[e + 1]],
                    y: plane(&nd.y[0], e),
                    z: plane(&nd.z[0], e),
                    tx: [nd.tx[e], nd.tx[e + 1]],
                };
                let f = finite_strain::element_force(el, groups, &d, 1.3);
                assert!(f.y.iter().chain(&f.tx).any(|v| *v != 0.0), "{groups:?}");
                for i in 0..4 {
                    assert_eq!(out.y[i][e], f.y[i], "{groups:?} element {e}, y {i}");
                    assert_eq!(out.z[i][e], f.z[i], "{groups:?} element {e}, z {i}");
                }
                assert_eq!([out.ux[0][e], out.ux[1][e]], f.ux, "{groups:?} {e}");
                assert_eq!([out.tx[0][e], out.tx[1][e]], f.tx, "{groups:?} {e}");
            }
        }
    }
}
