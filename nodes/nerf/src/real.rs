//! The float type of the model code: `f32` for training and rendering, `f64` for the
//! finite-difference gradient checks. Matrix products go through `matrixmultiply` (runtime
//! detected AVX2/FMA kernels), f32 products of an MLP layer's shapes through
//! [`crate::small_gemm`].

use num_traits::Float;

/// A float the model stages are generic over.
pub trait Real: Float + Default + Send + Sync + std::fmt::Debug + std::iter::Sum + 'static {
    /// From an `f64` constant.
    fn c(v: f64) -> Self;
    /// `floor(self)` as an integer and the fraction `self − floor(self)` (inlined; the libm call
    /// of `floor` is slow on baseline x86-64). Values beyond ±2^31 saturate.
    fn floor_frac(self) -> (i32, Self);
    /// `C = alpha·A·B + beta·C` with A `m×k`, B `k×n`, C `m×n`, each given by row and column
    /// strides (so transposes are free).
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        m: usize,
        k: usize,
        n: usize,
        alpha: Self,
        a: Mat<'_, Self>,
        b: Mat<'_, Self>,
        beta: Self,
        c: MatMut<'_, Self>,
    );
}

/// A read-only strided matrix view.
#[derive(Clone, Copy)]
pub struct Mat<'a, T> {
    /// Elements.
    pub data: &'a [T],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

/// A mutable strided matrix view.
pub struct MatMut<'a, T> {
    /// Elements.
    pub data: &'a mut [T],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

impl<'a, T> Mat<'a, T> {
    /// Row-major `rows × cols`.
    pub fn rows(data: &'a [T], cols: usize) -> Self {
        Mat { data, rs: cols, cs: 1 }
    }
    /// The transpose of a row-major matrix with `cols` columns.
    pub fn rows_t(data: &'a [T], cols: usize) -> Self {
        Mat { data, rs: 1, cs: cols }
    }
}

impl<'a, T> MatMut<'a, T> {
    /// Row-major with `cols` columns.
    pub fn rows(data: &'a mut [T], cols: usize) -> Self {
        MatMut { data, rs: cols, cs: 1 }
    }
}

/// Largest index + 1 a strided view touches.
fn extent(m: usize, n: usize, rs: usize, cs: usize) -> usize {
    if m == 0 || n == 0 { 0 } else { (m - 1) * rs + (n - 1) * cs + 1 }
}

macro_rules! impl_real {
    ($t:ty, $f:ident, $small:expr) => {
        impl Real for $t {
            #[inline(always)]
            fn c(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn floor_frac(self) -> (i32, Self) {
                let i = self as i32;
                let i = if (i as $t) > self { i - 1 } else { i };
                (i, self - i as $t)
            }
            fn gemm(
                m: usize,
                k: usize,
                n: usize,
                alpha: Self,
                a: Mat<'_, Self>,
                b: Mat<'_, Self>,
                beta: Self,
                mut c: MatMut<'_, Self>,
            ) {
                // Sizes are the model's own (never from input); a mismatch is a bug in this crate.
                assert!(a.data.len() >= extent(m, k, a.rs, a.cs), "gemm: A too small");
                assert!(b.data.len() >= extent(k, n, b.rs, b.cs), "gemm: B too small");
                assert!(c.data.len() >= extent(m, n, c.rs, c.cs), "gemm: C too small");
                if m == 0 || n == 0 || $small(m, k, n, alpha, &a, &b, beta, &mut c) {
                    return;
                }
                // SAFETY: the asserts above keep every access inside the three slices, and C is a
                // unique borrow that cannot alias A or B.
                unsafe {
                    matrixmultiply::$f(
                        m,
                        k,
                        n,
                        alpha,
                        a.data.as_ptr(),
                        a.rs as isize,
                        a.cs as isize,
                        b.data.as_ptr(),
                        b.rs as isize,
                        b.cs as isize,
                        beta,
                        c.data.as_mut_ptr(),
                        c.rs as isize,
                        c.cs as isize,
                    )
                }
            }
        }
    };
}

impl_real!(f32, sgemm, crate::small_gemm::sgemm);
// no fast path for f64 (the gradient checks): every product goes to `matrixmultiply`
impl_real!(f64, dgemm, |_, _, _, _, _, _, _, _| false);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_matches_naive_with_transposes() {
        let (m, k, n) = (5, 3, 4);
        let a: Vec<f64> = (0..m * k).map(|i| i as f64 * 0.5 - 2.0).collect();
        let b: Vec<f64> = (0..n * k).map(|i| (i as f64).sin()).collect(); // stored as n×k, used as Bᵀ
        let mut c = vec![1.0; m * n];
        f64::gemm(m, k, n, 2.0, Mat::rows(&a, k), Mat::rows_t(&b, k), 0.5, MatMut::rows(&mut c, n));
        for i in 0..m {
            for j in 0..n {
                let want: f64 = 0.5 + 2.0 * (0..k).map(|p| a[i * k + p] * b[j * k + p]).sum::<f64>();
                assert!((c[i * n + j] - want).abs() < 1e-12);
            }
        }
    }

    /// f32 products of every layout the MLPs use (A row-major or feature-major, B row-major or
    /// transposed, C overwritten or accumulated), on the small-matrix path and beyond it,
    /// against a naive f64 sum; with beta 0, C's old values (NaN here) are never read.
    #[test]
    fn sgemm_matches_naive_on_every_mlp_layout() {
        let mut checked = 0;
        for &(m, k, n) in &[
            (1, 3, 64),
            (5, 32, 64),
            (17, 64, 16),
            (9, 64, 3),
            (4, 16, 8),
            (7, 64, 24),
            (6, 100, 8),
            (3, 64, 64),
            (64, 300, 16),
            (32, 257, 64),
            (64, 200, 3),
        ] {
            for a_feature_major in [false, true] {
                for b_transposed in [false, true] {
                    for (alpha, beta) in [(1.0f32, 0.0f32), (2.0, 0.5)] {
                        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.25).collect();
                        let b: Vec<f32> = (0..k * n).map(|i| ((i as f32) * 0.37).sin()).collect();
                        let a_at = |i: usize, p: usize| if a_feature_major { a[p * m + i] } else { a[i * k + p] };
                        let b_at = |p: usize, j: usize| if b_transposed { b[j * k + p] } else { b[p * n + j] };
                        let av = if a_feature_major { Mat { data: &a[..], rs: 1, cs: m } } else { Mat::rows(&a, k) };
                        let bv = if b_transposed { Mat::rows_t(&b, k) } else { Mat::rows(&b, n) };
                        let old = if beta == 0.0 { f32::NAN } else { 1.5 };
                        let mut c = vec![old; m * n];
                        f32::gemm(m, k, n, alpha, av, bv, beta, MatMut::rows(&mut c, n));
                        for i in 0..m {
                            for j in 0..n {
                                let dot: f64 = (0..k).map(|p| a_at(i, p) as f64 * b_at(p, j) as f64).sum();
                                let want = alpha as f64 * dot + if beta == 0.0 { 0.0 } else { beta as f64 * 1.5 };
                                let got = c[i * n + j] as f64;
                                assert!(
                                    (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                                    "{m}×{k}×{n} ({i},{j}): {got} vs {want}"
                                );
                                checked += 1;
                            }
                        }
                    }
                }
            }
        }
        assert!(checked > 20_000);
    }
}
