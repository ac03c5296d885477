//! The float type of the model code: `f32` for training and rendering, `f64` for the
//! finite-difference gradient checks. Matrix products go through `matrixmultiply` (runtime
//! detected AVX2/FMA kernels).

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
    ($t:ty, $f:ident) => {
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
                c: MatMut<'_, Self>,
            ) {
                // Sizes are the model's own (never from input); a mismatch is a bug in this crate.
                assert!(a.data.len() >= extent(m, k, a.rs, a.cs), "gemm: A too small");
                assert!(b.data.len() >= extent(k, n, b.rs, b.cs), "gemm: B too small");
                assert!(c.data.len() >= extent(m, n, c.rs, c.cs), "gemm: C too small");
                if m == 0 || n == 0 {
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

impl_real!(f32, sgemm);
impl_real!(f64, dgemm);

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
}
