//! Real spherical harmonics up to degree 4 (16 coefficients) of a unit direction, with the
//! constants and sign conventions of tiny-cuda-nn's `SphericalHarmonics` encoding.

use crate::real::Real;

/// Coefficients of the degree-4 encoding.
pub const SH_DIM: usize = 16;

const C: [f64; 16] = [
    0.282_094_791_773_878_14,
    0.488_602_511_902_919_9,
    1.092_548_430_592_079_2,
    0.946_174_695_757_56,
    0.315_391_565_252_52,
    0.546_274_215_296_039_6,
    0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    0.457_045_799_464_465_7,
    0.373_176_332_590_115_4,
    1.445_305_721_320_277,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
];

/// The constant (degree 0) basis function's value.
pub fn constant_term() -> f32 {
    C[0] as f32
}

/// Writes the 16 coefficients of the unit direction `d` to `out`.
#[inline]
pub fn encode<T: Real>(d: &[T; 3], out: &mut [T]) {
    let [x, y, z] = *d;
    let c = |i: usize| T::c(C[i]);
    let (xy, yz, xz) = (x * y, y * z, x * z);
    let (x2, y2, z2) = (x * x, y * y, z * z);
    let one = T::one();
    let (three, five) = (T::c(3.0), T::c(5.0));
    out[0] = c(0);
    out[1] = -c(1) * y;
    out[2] = c(1) * z;
    out[3] = -c(1) * x;
    out[4] = c(2) * xy;
    out[5] = -c(2) * yz;
    out[6] = c(3) * z2 - c(4);
    out[7] = -c(2) * xz;
    out[8] = c(5) * (x2 - y2);
    out[9] = c(6) * y * (y2 - three * x2);
    out[10] = c(7) * xy * z;
    out[11] = c(8) * y * (one - five * z2);
    out[12] = c(9) * z * (five * z2 - three);
    out[13] = c(8) * x * (one - five * z2);
    out[14] = c(10) * z * (x2 - y2);
    out[15] = c(6) * x * (three * y2 - x2);
}

/// The gradient with respect to the direction of `Σ_k d_out[k]·SH_k(d)`.
pub fn backward<T: Real>(d: &[T; 3], d_out: &[T]) -> [T; 3] {
    let [x, y, z] = *d;
    let c = |i: usize| T::c(C[i]);
    let (one, two, three, five, six, ten) = (T::one(), T::c(2.0), T::c(3.0), T::c(5.0), T::c(6.0), T::c(10.0));
    // rows: ∂SH_k/∂(x, y, z)
    let j: [[T; 3]; 16] = [
        [T::zero(); 3],
        [T::zero(), -c(1), T::zero()],
        [T::zero(), T::zero(), c(1)],
        [-c(1), T::zero(), T::zero()],
        [c(2) * y, c(2) * x, T::zero()],
        [T::zero(), -c(2) * z, -c(2) * y],
        [T::zero(), T::zero(), two * c(3) * z],
        [-c(2) * z, T::zero(), -c(2) * x],
        [two * c(5) * x, -two * c(5) * y, T::zero()],
        [-six * c(6) * x * y, three * c(6) * (y * y - x * x), T::zero()],
        [c(7) * y * z, c(7) * x * z, c(7) * x * y],
        [T::zero(), c(8) * (one - five * z * z), -ten * c(8) * y * z],
        [T::zero(), T::zero(), c(9) * (T::c(15.0) * z * z - three)],
        [c(8) * (one - five * z * z), T::zero(), -ten * c(8) * x * z],
        [two * c(10) * x * z, -two * c(10) * y * z, c(10) * (x * x - y * y)],
        [three * c(6) * (y * y - x * x), six * c(6) * x * y, T::zero()],
    ];
    let mut g = [T::zero(); 3];
    for (row, &w) in j.iter().zip(d_out) {
        for a in 0..3 {
            g[a] = g[a] + w * row[a];
        }
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthonormal_on_the_sphere() {
        // Monte-Carlo-free check: a Fibonacci sphere integrates the products accurately
        let n = 20_000;
        let mut gram = [[0.0f64; 16]; 16];
        let mut v = [0.0f64; 16];
        for i in 0..n {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = i as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
            encode(&[r * phi.cos(), r * phi.sin(), z], &mut v);
            for a in 0..16 {
                for b in 0..16 {
                    gram[a][b] += v[a] * v[b] * 4.0 * std::f64::consts::PI / n as f64;
                }
            }
        }
        for a in 0..16 {
            for b in 0..16 {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((gram[a][b] - want).abs() < 2e-3, "({a},{b}) = {}", gram[a][b]);
            }
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let d = [0.3f64, -0.5, 0.81];
        let w: Vec<f64> = (0..16).map(|i| (i as f64 * 0.7).sin()).collect();
        let f = |d: [f64; 3]| {
            let mut o = [0.0; 16];
            encode(&d, &mut o);
            o.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
        };
        let g = backward(&d, &w);
        for a in 0..3 {
            let (mut up, mut dn) = (d, d);
            up[a] += 1e-6;
            dn[a] -= 1e-6;
            let fd = (f(up) - f(dn)) / 2e-6;
            assert!((fd - g[a]).abs() < 1e-7, "axis {a}: fd {fd} vs {}", g[a]);
        }
    }
}
