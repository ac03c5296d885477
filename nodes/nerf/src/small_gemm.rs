//! Matrix products of the MLPs' shapes without packing: `C = alpha·A·B + beta·C` where B is a
//! layer's weights (at most 64 × 64, so it sits in L1) and A a batch of any number of rows.
//!
//! `matrixmultiply` copies ("packs") A and B into panels on every call, which costs more than
//! the product itself when one side is this small: on the bundled dive it took 34 % of a
//! training run and 44 % of a render, against 17–18 % for the products. Here each row tile of A
//! is read where it lies, and a strided B (a transposed layer) copied once to the stack. The
//! weight gradient `Xᵀ·dY` (k the batch's samples, B the batch's output gradients) goes in
//! passes over B that stay in L1.
//! AVX2/FMA only (runtime detected); elsewhere, or for other shapes, the caller falls back to
//! `matrixmultiply`.

use crate::real::{Mat, MatMut};

/// Largest `k × n` of a strided B copied to the stack (a 64 × 64 layer's weights).
const MAX_B: usize = 64 * 64;
/// Largest `k` of the narrow (n < 8) kernel, which holds a row of A on the stack.
const MAX_NARROW_K: usize = 64;
/// Rows of B per pass of the wide kernel: a pass's B and A stay in L1 when B is a batch (the
/// weight gradient `Xᵀ·dY`, k the batch's samples).
const KC: usize = 64;

/// Computes the product when the shapes are an MLP's (C row-major; n a multiple of 8 with B
/// row-major or at most 64 × 64, or n < 8 with k ≤ 64) and the CPU has AVX2/FMA; returns
/// false (nothing written) otherwise. Bounds are checked by the caller.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    a: &Mat<'_, f32>,
    b: &Mat<'_, f32>,
    beta: f32,
    c: &mut MatMut<'_, f32>,
) -> bool {
    let b_rows = b.cs == 1 && b.rs == n;
    let wide = n.is_multiple_of(8) && (b_rows || k * n <= MAX_B);
    let narrow = n < 8 && k <= MAX_NARROW_K && k * n <= MAX_B;
    if k == 0 || n == 0 || c.cs != 1 || !(wide || narrow) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // B row-major (row stride n) in a local copy: reads of a strided B (a transposed
        // weight matrix in the backward pass) would not vectorize
        // (only then: a row-major B, every forward layer's, costs no 16 KiB clear per call)
        let mut local: [f32; MAX_B];
        let bt: &[f32] = if b_rows {
            &b.data[..k * n]
        } else {
            local = [0.0f32; MAX_B];
            for p in 0..k {
                for j in 0..n {
                    local[p * n + j] = b.data[p * b.rs + j * b.cs];
                }
            }
            &local[..k * n]
        };
        // SAFETY: the CPU has AVX2 and FMA (checked above); the caller checked that A and C
        // hold every element their strides reach, and `bt` holds k × n.
        unsafe {
            let shape = Shape { m, k, n, alpha, beta };
            if n < 8 {
                avx2::narrow(shape, a, bt, c);
            } else {
                avx2::wide(shape, a, bt, c);
            }
        }
        return true;
    }
    false
}

/// The sizes and scalars of a product `C = alpha·A·B + beta·C` (A `m × k`, B `k × n`).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Shape {
    m: usize,
    k: usize,
    n: usize,
    alpha: f32,
    beta: f32,
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{KC, Mat, MatMut, Shape};
    use std::arch::x86_64::*;

    /// Rows of A per tile.
    const MR: usize = 4;

    /// Stores `alpha·acc + beta·C` at `dst` (8 values).
    #[inline(always)]
    unsafe fn store(dst: *mut f32, acc: __m256, alpha: __m256, beta: f32) {
        // SAFETY (callers): dst points at 8 elements of C.
        unsafe {
            let v = _mm256_mul_ps(acc, alpha);
            let v = if beta == 0.0 { v } else { _mm256_fmadd_ps(_mm256_set1_ps(beta), _mm256_loadu_ps(dst), v) };
            _mm256_storeu_ps(dst, v);
        }
    }

    /// n a multiple of 8, B row-major `k × n`: B in passes of [`KC`] rows, each pass over
    /// tiles of 4 rows × 16 (or 8) columns of C with the accumulators in registers and A
    /// broadcast element by element; later passes add to what the first wrote.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn wide(shape: Shape, a: &Mat<'_, f32>, b: &[f32], c: &mut MatMut<'_, f32>) {
        let Shape { m, k, n, alpha, beta } = shape;
        let valpha = _mm256_set1_ps(alpha);
        let cp = c.data.as_mut_ptr();
        let mut p0 = 0;
        while p0 < k {
            let kc = (k - p0).min(KC);
            let beta = if p0 == 0 { beta } else { 1.0 };
            // SAFETY: rows p0..p0+kc of B; A's columns from p0 on (the caller's bounds hold
            // every p < k).
            let (ap, bp) = unsafe { (a.data.as_ptr().add(p0 * a.cs), b.as_ptr().add(p0 * n)) };
            let mut i = 0;
            while i < m {
                let rows = (m - i).min(MR);
                let mut j = 0;
                while j < n {
                    let two = j + 16 <= n;
                    // SAFETY: rows i..i+rows < m, columns j..j+16 (or 8) ≤ n, p < kc: inside
                    // A, B and C by the caller's bounds.
                    unsafe {
                        if rows == MR && two {
                            full_tile(ap, a.rs, a.cs, bp, i, j, kc, n, cp, c.rs, valpha, beta);
                            j += 16;
                            continue;
                        }
                        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
                        for p in 0..kc {
                            let b0 = _mm256_loadu_ps(bp.add(p * n + j));
                            let b1 = if two { _mm256_loadu_ps(bp.add(p * n + j + 8)) } else { b0 };
                            for (r, acc) in acc.iter_mut().enumerate().take(rows) {
                                let x = _mm256_set1_ps(*ap.add((i + r) * a.rs + p * a.cs));
                                acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                                if two {
                                    acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
                                }
                            }
                        }
                        for (r, acc) in acc.iter().enumerate().take(rows) {
                            let dst = cp.add((i + r) * c.rs + j);
                            store(dst, acc[0], valpha, beta);
                            if two {
                                store(dst.add(8), acc[1], valpha, beta);
                            }
                        }
                    }
                    j += if two { 16 } else { 8 };
                }
                i += rows;
            }
            p0 += kc;
        }
    }

    /// One row of A's element `x` times a row of 16 of B, added to the row's accumulators.
    #[inline(always)]
    unsafe fn row(x: f32, b0: __m256, b1: __m256, lo: &mut __m256, hi: &mut __m256) {
        // SAFETY (callers): only register arithmetic, on a CPU with AVX2 and FMA.
        unsafe {
            let x = _mm256_set1_ps(x);
            *lo = _mm256_fmadd_ps(x, b0, *lo);
            *hi = _mm256_fmadd_ps(x, b1, *hi);
        }
    }

    /// The common tile: 4 rows × 16 columns, eight accumulators in registers.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    #[inline]
    unsafe fn full_tile(
        ap: *const f32,
        rs: usize,
        cs: usize,
        bp: *const f32,
        i: usize,
        j: usize,
        k: usize,
        n: usize,
        cp: *mut f32,
        ldc: usize,
        valpha: __m256,
        beta: f32,
    ) {
        // SAFETY (caller): rows i..i+4, columns j..j+16 and p < k are inside A, B and C.
        unsafe {
            let (a0, a1, a2, a3) = (ap.add(i * rs), ap.add((i + 1) * rs), ap.add((i + 2) * rs), ap.add((i + 3) * rs));
            let z = _mm256_setzero_ps();
            let (mut c00, mut c01, mut c10, mut c11, mut c20, mut c21, mut c30, mut c31) = (z, z, z, z, z, z, z, z);
            for p in 0..k {
                let b0 = _mm256_loadu_ps(bp.add(p * n + j));
                let b1 = _mm256_loadu_ps(bp.add(p * n + j + 8));
                row(*a0.add(p * cs), b0, b1, &mut c00, &mut c01);
                row(*a1.add(p * cs), b0, b1, &mut c10, &mut c11);
                row(*a2.add(p * cs), b0, b1, &mut c20, &mut c21);
                row(*a3.add(p * cs), b0, b1, &mut c30, &mut c31);
            }
            for (r, (lo, hi)) in [(c00, c01), (c10, c11), (c20, c21), (c30, c31)].into_iter().enumerate() {
                let dst = cp.add((i + r) * ldc + j);
                store(dst, lo, valpha, beta);
                store(dst.add(8), hi, valpha, beta);
            }
        }
    }

    /// n < 8 (the color output): one row at a time, its k values against each of B's columns.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn narrow(shape: Shape, a: &Mat<'_, f32>, b: &[f32], c: &mut MatMut<'_, f32>) {
        let Shape { m, k, n, alpha, beta } = shape;
        // B's columns, contiguous and padded to a multiple of 8 with zeros
        let kp = k.div_ceil(8) * 8;
        let mut cols = [0.0f32; 8 * 64];
        for j in 0..n {
            for p in 0..k {
                cols[j * kp + p] = b[p * n + j];
            }
        }
        let mut row = [0.0f32; 64];
        let (ap, cp) = (a.data.as_ptr(), c.data.as_mut_ptr());
        for i in 0..m {
            // SAFETY: row i < m and p < k are inside A, (i, j < n) inside C, by the caller's
            // bounds; `row` and `cols` hold kp ≤ 64 values per column.
            unsafe {
                for (p, v) in row.iter_mut().enumerate().take(k) {
                    *v = *ap.add(i * a.rs + p * a.cs);
                }
                for j in 0..n {
                    let mut acc = _mm256_setzero_ps();
                    for q in (0..kp).step_by(8) {
                        acc = _mm256_fmadd_ps(
                            _mm256_loadu_ps(row.as_ptr().add(q)),
                            _mm256_loadu_ps(cols.as_ptr().add(j * kp + q)),
                            acc,
                        );
                    }
                    let s = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps(acc, 1));
                    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
                    let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
                    let v = alpha * _mm_cvtss_f32(s);
                    let dst = cp.add(i * c.rs + j);
                    *dst = if beta == 0.0 { v } else { v + beta * *dst };
                }
            }
        }
    }
}
