//! The dense products of a seed time step (docs/performance.md, "Where a seed step's
//! time goes"): the expansion Φq of a bending plane (322 × 79, column-major), the
//! projection Φᵀf (the same matrix stored row-major, so that both products stream
//! their matrix in memory order) and the fluid's modal operators (docs/model.md §4).
//!
//! Each is written as plain loops of "multiply, then add" that the compiler
//! vectorizes, compiled for the widest vector unit the CPU offers (chosen at run time
//! by `multiversion`, with the x86-64 baseline as the fallback). Every output element
//! is summed in one fixed order, the order of the loop, whatever the vector width, and
//! Rust never fuses a multiply and an add: the bytes are the same on every x86-64 CPU
//! and for any number of threads.
//!
//! Why not a matrix-multiply crate: a general GEMM (`matrixmultiply`, already in the
//! lock through nalgebra) packs the 322 × 79 matrix into panels on every call and pads
//! the single right-hand column to its 4-column micro-kernel; measured on this machine
//! it takes 11 µs for one expansion and 14 µs for one projection, against 2.5 and 2.8 µs
//! here (docs/performance.md).

use multiversion::multiversion;

/// Columns (expansion) or rows (projection) taken together: the accumulator is read
/// and written once per block instead of once per column, which halves the memory
/// traffic of the inner loop.
const BLOCK: usize = 4;

/// The block of the two-plane products: with two accumulators per matrix entry the
/// accumulators' traffic matters more, so twice as many columns (rows) share it.
const BLOCK2: usize = 8;

/// dst += A x, A column-major with `dst.len()` rows and `x.len()` columns. Each `dst[r]`
/// adds the products `A[r, j] x[j]` in ascending j.
#[multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn gemv_add(dst: &mut [f64], a: &[f64], x: &[f64]) {
    let rows = dst.len();
    assert_eq!(a.len(), rows * x.len(), "matrix size");
    let mut blocks = a.chunks_exact(BLOCK * rows).zip(x.chunks_exact(BLOCK));
    for (cols, c) in &mut blocks {
        let (c0, rest) = cols.split_at(rows);
        let (c1, rest) = rest.split_at(rows);
        let (c2, c3) = rest.split_at(rows);
        let (x0, x1, x2, x3) = (c[0], c[1], c[2], c[3]);
        for ((((o, a0), a1), a2), a3) in dst.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
            *o = (((*o + a0 * x0) + a1 * x1) + a2 * x2) + a3 * x3;
        }
    }
    let done = x.len() / BLOCK * BLOCK;
    for (col, xj) in a[done * rows..].chunks_exact(rows).zip(&x[done..]) {
        for (o, aj) in dst.iter_mut().zip(col) {
            *o += aj * xj;
        }
    }
}

/// dst = A x (see [`gemv_add`]).
pub fn expand(dst: &mut [f64], a: &[f64], x: &[f64]) {
    dst.fill(0.0);
    gemv_add(dst, a, x);
}

/// out += Aᵀ f with A stored row-major (`at` = A's rows one after the other, each of
/// `out.len()` entries): each `out[j]` adds the products `A[r, j] f[r]` in ascending r.
/// A stored row-major is Aᵀ stored column-major, so this is [`gemv_add`] on it: the same
/// walk, the same order, the same bytes.
#[inline]
pub fn project_add(out: &mut [f64], at: &[f64], f: &[f64]) {
    gemv_add(out, at, f);
}

/// The two bending planes in one pass over their common matrix (the z plane is the y
/// plane mirrored, docs/model.md §2.1): dst_y += A x_y and dst_z += A x_z, each exactly
/// as [`gemv_add`] computes it (the same ascending order; blocks of eight columns, as
/// two accumulators share each matrix load), the matrix read once for both.
#[multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn gemv2_add(dst: [&mut [f64]; 2], a: &[f64], x: [&[f64]; 2]) {
    let [dy, dz] = dst;
    let len = dy.len();
    let n = x[0].len();
    assert!(dz.len() == len && x[1].len() == n && a.len() == len * n);
    let blocks = a
        .chunks_exact(BLOCK2 * len)
        .zip(x[0].chunks_exact(BLOCK2).zip(x[1].chunks_exact(BLOCK2)));
    for (blk, (cy, cz)) in blocks {
        let (c0, rest) = blk.split_at(len);
        let (c1, rest) = rest.split_at(len);
        let (c2, rest) = rest.split_at(len);
        let (c3, rest) = rest.split_at(len);
        let (c4, rest) = rest.split_at(len);
        let (c5, rest) = rest.split_at(len);
        let (c6, rest) = rest.split_at(len);
        let c7 = rest;
        let it = dy
            .iter_mut()
            .zip(dz.iter_mut())
            .zip(c0)
            .zip(c1)
            .zip(c2)
            .zip(c3)
            .zip(c4)
            .zip(c5)
            .zip(c6)
            .zip(c7);
        for (((((((((py, pz), a0), a1), a2), a3), a4), a5), a6), a7) in it {
            *py = (((((((*py + a0 * cy[0]) + a1 * cy[1]) + a2 * cy[2]) + a3 * cy[3])
                + a4 * cy[4])
                + a5 * cy[5])
                + a6 * cy[6])
                + a7 * cy[7];
            *pz = (((((((*pz + a0 * cz[0]) + a1 * cz[1]) + a2 * cz[2]) + a3 * cz[3])
                + a4 * cz[4])
                + a5 * cz[5])
                + a6 * cz[6])
                + a7 * cz[7];
        }
    }
    let done = n / BLOCK2 * BLOCK2;
    for (j, line) in a[done * len..].chunks_exact(len).enumerate() {
        let (xy, xz) = (x[0][done + j], x[1][done + j]);
        for ((py, pz), a) in dy.iter_mut().zip(dz.iter_mut()).zip(line) {
            *py += a * xy;
            *pz += a * xz;
        }
    }
}

/// out_y += Aᵀ f_y and out_z += Aᵀ f_z (`at` row-major, as [`project_add`]), each
/// exactly as [`project_add`] computes it, the matrix read once for both planes: as for
/// one plane, [`gemv2_add`] on the row-major A (which is Aᵀ column-major).
#[inline]
pub fn project2_add(dst: [&mut [f64]; 2], at: &[f64], x: [&[f64]; 2]) {
    gemv2_add(dst, at, x);
}

/// A column-major matrix (`rows` × `cols`) stored row-major, for [`project_add`].
pub fn row_major(a: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    assert_eq!(a.len(), rows * cols, "matrix size");
    (0..rows * cols)
        .map(|i| a[(i % cols) * rows + i / cols])
        .collect()
}

#[cfg(test)]
// Test data and closed forms may use the platform's functions: independent values, never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    /// A deterministic matrix and vectors of the seed plane's size (322 × 79), with
    /// entries of both signs and several magnitudes.
    fn data(rows: usize, cols: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let a = (0..rows * cols)
            .map(|i| ((i * 7919) % 1013) as f64 / 1013.0 - 0.5)
            .map(|v| v * 10f64.powi((v * 20.0) as i32 % 4))
            .collect();
        let x = (0..cols).map(|j| (j as f64 * 0.7).sin()).collect();
        let f = (0..rows).map(|r| (r as f64 * 0.3).cos()).collect();
        (a, x, f)
    }

    /// The products equal the textbook sums, term by term in the same order (so
    /// bit for bit), for sizes that are and are not multiples of the block.
    #[test]
    fn products_are_the_ordered_sums() {
        for (rows, cols) in [(322, 79), (12, 8), (7, 3), (161, 4)] {
            let (a, x, f) = data(rows, cols);
            let mut dst = vec![0.5; rows];
            gemv_add(&mut dst, &a, &x);
            for (r, d) in dst.iter().enumerate() {
                let mut want = 0.5;
                for (j, xj) in x.iter().enumerate() {
                    want += a[j * rows + r] * xj;
                }
                assert_eq!(*d, want, "row {r} of {rows} x {cols}");
            }
            let at = row_major(&a, rows, cols);
            let mut out = vec![-0.25; cols];
            project_add(&mut out, &at, &f);
            for (j, o) in out.iter().enumerate() {
                let mut want = -0.25;
                for (r, fr) in f.iter().enumerate() {
                    want += a[j * rows + r] * fr;
                }
                assert_eq!(*o, want, "column {j} of {rows} x {cols}");
            }
        }
    }

    /// The two-plane products are the one-plane products of each plane, bit for bit.
    #[test]
    fn both_planes_in_one_pass_are_each_plane_alone() {
        for (rows, cols) in [(322, 79), (7, 3)] {
            let (a, x, f) = data(rows, cols);
            let x2: Vec<f64> = x.iter().map(|v| v * -1.7 + 0.1).collect();
            let f2: Vec<f64> = f.iter().map(|v| v * 3.1 - 0.2).collect();
            let (mut u, mut w) = (vec![0.1; rows], vec![-0.3; rows]);
            gemv2_add([&mut u, &mut w], &a, [&x, &x2]);
            let (mut u1, mut w1) = (vec![0.1; rows], vec![-0.3; rows]);
            gemv_add(&mut u1, &a, &x);
            gemv_add(&mut w1, &a, &x2);
            assert_eq!((u, w), (u1, w1));
            let at = row_major(&a, rows, cols);
            let (mut p, mut q) = (vec![0.2; cols], vec![0.0; cols]);
            project2_add([&mut p, &mut q], &at, [&f, &f2]);
            let (mut p1, mut q1) = (vec![0.2; cols], vec![0.0; cols]);
            project_add(&mut p1, &at, &f);
            project_add(&mut q1, &at, &f2);
            assert_eq!((p, q), (p1, q1));
        }
    }

    /// Φᵀ(Φx) against an independent evaluation in nalgebra (its own summation
    /// order): equal to rounding.
    #[test]
    fn products_agree_with_nalgebra() {
        let (rows, cols) = (322, 79);
        let (a, x, _) = data(rows, cols);
        let m = nalgebra::DMatrix::from_column_slice(rows, cols, &a);
        let xv = nalgebra::DVector::from_column_slice(&x);
        let mut u = vec![0.0; rows];
        expand(&mut u, &a, &x);
        let want = &m * &xv;
        let scale = want.amax();
        for (p, q) in u.iter().zip(want.iter()) {
            assert!((p - q).abs() <= 1e-13 * scale, "{p} vs {q}");
        }
        let mut back = vec![0.0; cols];
        project_add(&mut back, &row_major(&a, rows, cols), &u);
        let want = m.transpose() * nalgebra::DVector::from_column_slice(&u);
        let scale = want.amax();
        for (p, q) in back.iter().zip(want.iter()) {
            assert!((p - q).abs() <= 1e-13 * scale, "{p} vs {q}");
        }
    }
}
