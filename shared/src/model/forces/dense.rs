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

/// dst += A x, A column-major with `dst.len()` rows and `x.len()` columns. Each dst[r]
/// adds the products A[r, j] x[j] in ascending j.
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
/// `out.len()` entries): each out[j] adds the products A[r, j] f[r] in ascending r.
#[multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn project_add(out: &mut [f64], at: &[f64], f: &[f64]) {
    let k = out.len();
    assert_eq!(at.len(), k * f.len(), "matrix size");
    let mut blocks = at.chunks_exact(BLOCK * k).zip(f.chunks_exact(BLOCK));
    for (rows, fr) in &mut blocks {
        let (r0, rest) = rows.split_at(k);
        let (r1, rest) = rest.split_at(k);
        let (r2, r3) = rest.split_at(k);
        let (f0, f1, f2, f3) = (fr[0], fr[1], fr[2], fr[3]);
        for ((((o, a0), a1), a2), a3) in out.iter_mut().zip(r0).zip(r1).zip(r2).zip(r3) {
            *o = (((*o + a0 * f0) + a1 * f1) + a2 * f2) + a3 * f3;
        }
    }
    let done = f.len() / BLOCK * BLOCK;
    for (row, fr) in at[done * k..].chunks_exact(k).zip(&f[done..]) {
        for (o, a) in out.iter_mut().zip(row) {
            *o += a * fr;
        }
    }
}

/// A column-major matrix (`rows` × `cols`) stored row-major, for [`project_add`].
pub fn row_major(a: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    assert_eq!(a.len(), rows * cols, "matrix size");
    (0..rows * cols)
        .map(|i| a[(i % cols) * rows + i / cols])
        .collect()
}

#[cfg(test)]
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
