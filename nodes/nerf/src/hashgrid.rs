//! Multiresolution hash encoding (Müller et al. 2022) over metric coordinates.
//!
//! Positions are metres in the world frame (relative to the model's origin), divided by
//! `scene_scale_m`; level `l` has the grid scale `N_min·b^l − 1` with `b` from `N_max`, and the
//! staggered `+0.5` offset and spatial hash of tiny-cuda-nn (primes 1, 2654435761, 805459861).
//! Every level is hashed, coarse ones too: the world is unbounded, so there is no box to index
//! densely, and hashing wraps negative and far coordinates alike. Parameters are level-major
//! (`[level][entry][feature]`), so the backward pass can run one level per thread with no atomics.

use std::any::TypeId;

use serde::{Deserialize, Serialize};

use crate::real::Real;

/// Hash-grid parameters. Defaults are Instant-NGP's, with a metric scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HashGridConfig {
    /// Levels L. Default 16.
    pub levels: usize,
    /// Features per level F (1, 2, 4 or 8). Default 2.
    pub features_per_level: usize,
    /// log2 of the entries per level T. Default 19.
    pub log2_table_size: u32,
    /// Coarsest resolution N_min (cells per `scene_scale_m`). Default 16.
    pub base_resolution: f64,
    /// Finest resolution N_max (cells per `scene_scale_m`). Default 2048: 7.8 mm cells at the
    /// default scale.
    pub max_resolution: f64,
    /// Length in metres that one unit of the grid spans. Default 16 m: the coarsest cell is 1 m.
    pub scene_scale_m: f64,
}

impl Default for HashGridConfig {
    fn default() -> Self {
        HashGridConfig {
            levels: 16,
            features_per_level: 2,
            log2_table_size: 19,
            base_resolution: 16.0,
            max_resolution: 2048.0,
            scene_scale_m: 16.0,
        }
    }
}

/// Problems with a hash-grid configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HashGridError {
    /// A value outside its range.
    #[error("hash grid: {0}")]
    Invalid(&'static str),
}

/// The encoding (its parameters live outside, in the model's parameter vector).
#[derive(Debug, Clone)]
pub struct HashGrid {
    levels: usize,
    features: usize,
    table_size: usize,
    /// Grid scale of each level (`N_min·b^l − 1`).
    scales: Vec<f64>,
    inv_scene_scale: f64,
}

const PRIMES: [u32; 3] = [1, 2_654_435_761, 805_459_861];

impl HashGrid {
    /// The encoding of `config`.
    pub fn new(config: &HashGridConfig) -> Result<Self, HashGridError> {
        let c = config;
        if !(1..=32).contains(&c.levels) {
            return Err(HashGridError::Invalid("levels must be 1..=32"));
        }
        if ![1, 2, 4, 8].contains(&c.features_per_level) {
            return Err(HashGridError::Invalid("features_per_level must be 1, 2, 4 or 8"));
        }
        if !(4..=24).contains(&c.log2_table_size) {
            return Err(HashGridError::Invalid("log2_table_size must be 4..=24"));
        }
        if !(c.base_resolution >= 2.0 && c.base_resolution.is_finite()) {
            return Err(HashGridError::Invalid("base_resolution must be ≥ 2"));
        }
        if !(c.max_resolution >= c.base_resolution && c.max_resolution <= 1e7) {
            return Err(HashGridError::Invalid("max_resolution must be ≥ base_resolution and ≤ 1e7"));
        }
        if !(c.scene_scale_m > 0.0 && c.scene_scale_m.is_finite()) {
            return Err(HashGridError::Invalid("scene_scale_m must be > 0"));
        }
        let log2_b =
            if c.levels > 1 { (c.max_resolution / c.base_resolution).log2() / (c.levels - 1) as f64 } else { 0.0 };
        let scales = (0..c.levels).map(|l| (l as f64 * log2_b).exp2() * c.base_resolution - 1.0).collect();
        Ok(HashGrid {
            levels: c.levels,
            features: c.features_per_level,
            table_size: 1 << c.log2_table_size,
            scales,
            inv_scene_scale: 1.0 / c.scene_scale_m,
        })
    }

    /// Levels L.
    pub fn levels(&self) -> usize {
        self.levels
    }
    /// Features per level F.
    pub fn features(&self) -> usize {
        self.features
    }
    /// Entries per level T.
    pub fn table_size(&self) -> usize {
        self.table_size
    }
    /// Width of an encoded position (L·F).
    pub fn output_dim(&self) -> usize {
        self.levels * self.features
    }
    /// Parameters of the whole table (L·T·F).
    pub fn param_count(&self) -> usize {
        self.levels * self.table_size * self.features
    }
    /// Grid cells per metre of a level (`(N_min·b^l − 1) / scene_scale_m`), as the encoding
    /// scales positions.
    pub fn level_scale(&self, level: usize) -> f64 {
        self.scales[level] * self.inv_scene_scale
    }
    /// Parameters of one level (T·F).
    pub fn level_params(&self) -> usize {
        self.table_size * self.features
    }

    /// The 8 corner entries of `pos` (metres) on `level` with their trilinear weights.
    #[cfg(test)]
    fn corners<T: Real>(&self, level: usize, pos: &[T; 3]) -> ([usize; 8], [T; 8]) {
        self.corners_scaled(T::c(self.scales[level] * self.inv_scene_scale), pos)
    }

    #[inline(always)]
    fn corners_scaled<T: Real>(&self, scale: T, pos: &[T; 3]) -> ([usize; 8], [T; 8]) {
        let (idx, frac) = self.cell(scale, pos);
        let wx = [T::one() - frac[0], frac[0]];
        let wy = [T::one() - frac[1], frac[1]];
        let wz = [T::one() - frac[2], frac[2]];
        let w = std::array::from_fn(|c| wx[c & 1] * wy[(c >> 1) & 1] * wz[c >> 2]);
        (idx, w)
    }

    /// The 8 corner entries of `pos` on the grid of scale `scale`, and where `pos` lies in its
    /// cell (the fraction along each axis).
    #[inline(always)]
    fn cell<T: Real>(&self, scale: T, pos: &[T; 3]) -> ([usize; 8], [T; 3]) {
        let half = T::c(0.5);
        let mut base = [0u32; 3];
        let mut frac = [T::zero(); 3];
        for d in 0..3 {
            let (i, f) = (pos[d] * scale + half).floor_frac();
            base[d] = i as u32;
            frac[d] = f;
        }
        let mask = (self.table_size - 1) as u32;
        // hashes of the two coordinates per axis, combined per corner
        let hx = [base[0].wrapping_mul(PRIMES[0]), base[0].wrapping_add(1).wrapping_mul(PRIMES[0])];
        let hy = [base[1].wrapping_mul(PRIMES[1]), base[1].wrapping_add(1).wrapping_mul(PRIMES[1])];
        let hz = [base[2].wrapping_mul(PRIMES[2]), base[2].wrapping_add(1).wrapping_mul(PRIMES[2])];
        let idx = std::array::from_fn(|c| ((hx[c & 1] ^ hy[(c >> 1) & 1] ^ hz[c >> 2]) & mask) as usize);
        (idx, frac)
    }

    /// Encodes `positions` (metres) into `out`, feature-major: feature `j` of sample `i` at
    /// `out[j·n + i]` (`n = positions.len()`, `L·F × n` values), so that each level's work reads
    /// and writes contiguous memory. Loops level by level so that one level's table stays in
    /// cache across the batch.
    pub fn encode<T: Real>(&self, params: &[T], positions: &[[T; 3]], out: &mut [T]) {
        let (f, n) = (self.features, positions.len());
        for level in 0..self.levels {
            let table = &params[level * self.level_params()..(level + 1) * self.level_params()];
            let scale = T::c(self.scales[level] * self.inv_scene_scale);
            let dst = &mut out[level * f * n..(level + 1) * f * n];
            let done = simd::encode_level(self, level, table, positions, dst);
            for (i, p) in positions.iter().enumerate().skip(done) {
                let (idx, w) = self.corners_scaled(scale, p);
                for k in 0..f {
                    let mut a = T::zero();
                    for c in 0..8 {
                        a = a + w[c] * table[idx[c] * f + k];
                    }
                    dst[k * n + i] = a;
                }
            }
        }
    }

    /// Adds the gradient of one level's table (`grad_level`, T·F values) for the positions and
    /// output gradients `d_out` (feature-major like [`HashGrid::encode`]'s output). Positions
    /// whose output gradient is zero touch nothing.
    pub fn backward_level<T: Real>(&self, level: usize, positions: &[[T; 3]], d_out: &[T], grad_level: &mut [T]) {
        let (f, n) = (self.features, positions.len());
        let scale = T::c(self.scales[level] * self.inv_scene_scale);
        let src = &d_out[level * f * n..(level + 1) * f * n];
        for (i, p) in positions.iter().enumerate() {
            if untouched(src, f, n, i) {
                continue;
            }
            let (idx, w) = self.corners_scaled(scale, p);
            for c in 0..8 {
                let dst = &mut grad_level[idx[c] * f..idx[c] * f + f];
                for k in 0..f {
                    dst[k] = dst[k] + w[c] * src[k * n + i];
                }
            }
        }
    }

    /// Adds to `out[i]` the gradient with respect to position `i` (metres) of the scalar whose
    /// gradient with respect to the encoding is `d_out` (feature-major like
    /// [`HashGrid::encode`]'s output): the chain rule through each level's trilinear weights.
    /// Positions whose output gradient is zero on a level skip that level.
    pub fn position_gradient<T: Real>(&self, params: &[T], positions: &[[T; 3]], d_out: &[T], out: &mut [[T; 3]]) {
        let (f, n) = (self.features, positions.len());
        for level in 0..self.levels {
            let table = &params[level * self.level_params()..(level + 1) * self.level_params()];
            let scale = T::c(self.scales[level] * self.inv_scene_scale);
            let src = &d_out[level * f * n..(level + 1) * f * n];
            for (i, p) in positions.iter().enumerate() {
                if untouched(src, f, n, i) {
                    continue;
                }
                let (idx, frac) = self.cell(scale, p);
                // d(weight of corner c)/d(frac along axis a), per corner
                let w1 = |a: usize, bit: usize| if bit == 1 { frac[a] } else { T::one() - frac[a] };
                let sgn = |bit: usize| if bit == 1 { T::one() } else { -T::one() };
                let mut g = [T::zero(); 3];
                for (c, &entry) in idx.iter().enumerate() {
                    let (bx, by, bz) = (c & 1, (c >> 1) & 1, c >> 2);
                    let mut v = T::zero();
                    for k in 0..f {
                        v = v + src[k * n + i] * table[entry * f + k];
                    }
                    g[0] = g[0] + v * sgn(bx) * w1(1, by) * w1(2, bz);
                    g[1] = g[1] + v * w1(0, bx) * sgn(by) * w1(2, bz);
                    g[2] = g[2] + v * w1(0, bx) * w1(1, by) * sgn(bz);
                }
                for d in 0..3 {
                    out[i][d] = out[i][d] + g[d] * scale;
                }
            }
        }
    }
}

/// Whether sample `i`'s `f` output gradients in the feature-major `src` (`n` samples) are all
/// zero: it then adds nothing to any gradient.
#[inline(always)]
fn untouched<T: Real>(src: &[T], f: usize, n: usize, i: usize) -> bool {
    (0..f).all(|k| src[k * n + i] == T::zero())
}

/// `s` as a slice of `U` when `T` is `U` (the f32 fast paths of generic code).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn same_type<T: 'static, U: 'static>(s: &[T]) -> Option<&[U]> {
    // SAFETY: T and U are the same type, so the pointer, length and lifetime carry over.
    (TypeId::of::<T>() == TypeId::of::<U>())
        .then(|| unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<U>(), s.len()) })
}

/// [`same_type`] for a mutable slice.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn same_type_mut<T: 'static, U: 'static>(s: &mut [T]) -> Option<&mut [U]> {
    // SAFETY: as in `same_type`; the borrow stays unique.
    (TypeId::of::<T>() == TypeId::of::<U>())
        .then(|| unsafe { std::slice::from_raw_parts_mut(s.as_mut_ptr().cast::<U>(), s.len()) })
}

/// Eight positions at a time in AVX2 (detected at run time), for f32 only; the scalar loops
/// take the rest.
mod simd {
    #[cfg_attr(not(target_arch = "x86_64"), allow(unused_imports))]
    use super::{HashGrid, PRIMES, same_type, same_type_mut};
    use crate::real::Real;

    /// Encodes the leading multiple of 8 of `positions` on `level` into `dst` (laid out as in
    /// [`HashGrid::encode`] for all `positions.len()`); returns how many it did (0 when `T`
    /// is not f32 or the CPU lacks AVX2/FMA).
    pub(super) fn encode_level<T: Real>(
        grid: &HashGrid,
        level: usize,
        table: &[T],
        positions: &[[T; 3]],
        dst: &mut [T],
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            let (Some(table), Some(positions), Some(dst)) =
                (same_type::<T, f32>(table), same_type::<[T; 3], [f32; 3]>(positions), same_type_mut::<T, f32>(dst))
            else {
                return 0;
            };
            let f = grid.features;
            assert!(table.len() >= grid.table_size * f && dst.len() >= positions.len() * f, "encode: buffer sizes");
            // SAFETY: AVX2 and FMA were just detected; the assert above bounds every access
            // (the gathers read table entries `(hash & mask)·F + k < T·F`).
            return unsafe { encode_level_avx2(&Lanes::new(grid, level), table, positions, dst) };
        }
        let _ = (grid, level, table, positions, dst);
        0
    }

    /// What the corner lanes of one level need.
    #[cfg(target_arch = "x86_64")]
    struct Lanes {
        scale: f32,
        mask: u32,
        features: usize,
    }

    #[cfg(target_arch = "x86_64")]
    impl Lanes {
        fn new(grid: &HashGrid, level: usize) -> Self {
            Lanes {
                scale: (grid.scales[level] * grid.inv_scene_scale) as f32,
                mask: (grid.table_size - 1) as u32,
                features: grid.features,
            }
        }

        /// For 8 positions: per corner, each lane's first table offset (entry · F) and its
        /// trilinear weight, computed as `HashGrid::corners_scaled` does.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        fn corners(
            &self,
            positions: &[[f32; 3]; 8],
        ) -> ([std::arch::x86_64::__m256i; 8], [std::arch::x86_64::__m256; 8]) {
            use std::arch::x86_64::*;
            let (vs, half, one) = (_mm256_set1_ps(self.scale), _mm256_set1_ps(0.5), _mm256_set1_ps(1.0));
            let (vmask, ione, vf) =
                (_mm256_set1_epi32(self.mask as i32), _mm256_set1_epi32(1), _mm256_set1_epi32(self.features as i32));
            // per axis: the two hashed coordinates and the two weights
            let mut h = [[_mm256_setzero_si256(); 2]; 3];
            let mut w = [[_mm256_setzero_ps(); 2]; 3];
            for d in 0..3 {
                let coord: [f32; 8] = std::array::from_fn(|j| positions[j][d]);
                let prime = _mm256_set1_epi32(PRIMES[d] as i32);
                // SAFETY: reads the 8 values of a local array.
                let x = unsafe { _mm256_loadu_ps(coord.as_ptr()) };
                let x = _mm256_add_ps(_mm256_mul_ps(x, vs), half);
                let fl = _mm256_floor_ps(x);
                let frac = _mm256_sub_ps(x, fl);
                let b = _mm256_cvttps_epi32(fl);
                h[d] = [_mm256_mullo_epi32(b, prime), _mm256_mullo_epi32(_mm256_add_epi32(b, ione), prime)];
                w[d] = [_mm256_sub_ps(one, frac), frac];
            }
            let mut offsets = [_mm256_setzero_si256(); 8];
            let mut weights = [_mm256_setzero_ps(); 8];
            for c in 0..8 {
                let (bx, by, bz) = (c & 1, (c >> 1) & 1, c >> 2);
                let idx = _mm256_and_si256(_mm256_xor_si256(_mm256_xor_si256(h[0][bx], h[1][by]), h[2][bz]), vmask);
                offsets[c] = _mm256_mullo_epi32(idx, vf);
                weights[c] = _mm256_mul_ps(_mm256_mul_ps(w[0][bx], w[1][by]), w[2][bz]);
            }
            (offsets, weights)
        }
    }

    /// Eight positions of `positions` as an array (the caller passes whole chunks).
    #[cfg(target_arch = "x86_64")]
    fn eight(positions: &[[f32; 3]], i: usize) -> &[[f32; 3]; 8] {
        positions[i..i + 8].try_into().unwrap_or(&[[0.0; 3]; 8])
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn encode_level_avx2(lanes: &Lanes, table: &[f32], positions: &[[f32; 3]], dst: &mut [f32]) -> usize {
        use std::arch::x86_64::*;
        let (n, f) = (positions.len(), lanes.features);
        let full = n / 8 * 8;
        for i in (0..full).step_by(8) {
            let (offsets, weights) = lanes.corners(eight(positions, i));
            let mut acc = [_mm256_setzero_ps(); 8];
            for c in 0..8 {
                for (k, a) in acc.iter_mut().enumerate().take(f) {
                    let off = _mm256_add_epi32(offsets[c], _mm256_set1_epi32(k as i32));
                    // SAFETY: every lane's offset is at most mask·F + F − 1 < T·F ≤ table.len()
                    // (checked by the caller).
                    let v = unsafe { _mm256_i32gather_ps::<4>(table.as_ptr(), off) };
                    *a = _mm256_fmadd_ps(weights[c], v, *a);
                }
            }
            for (k, a) in acc.iter().enumerate().take(f) {
                // SAFETY: writes the 8 values of a bounds-checked subslice.
                unsafe { _mm256_storeu_ps(dst[k * n + i..k * n + i + 8].as_mut_ptr(), *a) };
            }
        }
        full
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uw_common::Rng;

    fn small_config() -> HashGridConfig {
        HashGridConfig {
            levels: 4,
            features_per_level: 2,
            log2_table_size: 8,
            base_resolution: 4.0,
            max_resolution: 32.0,
            scene_scale_m: 2.0,
        }
    }

    fn small() -> HashGrid {
        HashGrid::new(&small_config()).unwrap()
    }

    /// Random parameters of `g` and `n` random positions within ±`extent` m.
    fn random_inputs(g: &HashGrid, rng: &mut Rng, n: usize, extent: f64) -> (Vec<f64>, Vec<[f64; 3]>) {
        let params = (0..g.param_count()).map(|_| rng.range(-1.0, 1.0)).collect();
        let pos = (0..n).map(|_| [(); 3].map(|_| rng.range(-extent, extent))).collect();
        (params, pos)
    }

    #[test]
    fn scales_follow_tiny_cuda_nn() {
        let g = HashGrid::new(&HashGridConfig::default()).unwrap();
        assert!((g.scales[0] - 15.0).abs() < 1e-9);
        assert!((g.scales[15] - 2047.0).abs() < 1e-6);
        assert_eq!(g.param_count(), 16 * (1 << 19) * 2);
    }

    #[test]
    fn trilinear_weights_sum_to_one_and_corners_differ() {
        let g = small();
        let (idx, w) = g.corners::<f64>(2, &[-0.31, 5.2, 0.07]);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(idx.iter().all(|&i| i < g.table_size()));
    }

    #[test]
    fn encoding_is_continuous_across_cell_borders() {
        let g = small();
        let mut rng = Rng::new(1, 0);
        let params: Vec<f64> = (0..g.param_count()).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut a = vec![0.0; g.output_dim()];
        let mut b = vec![0.0; g.output_dim()];
        // one sample: feature-major and row-major are the same
        // x·scale + 0.5 crosses an integer at level 3 (scale 31/2 per metre) here
        let x = (3.0 - 0.5) / (31.0 / 2.0);
        g.encode(&params, &[[x - 1e-9, 0.3, 0.2]], &mut a);
        g.encode(&params, &[[x + 1e-9, 0.3, 0.2]], &mut b);
        for (u, v) in a.iter().zip(&b) {
            assert!((u - v).abs() < 1e-6, "{u} vs {v}");
        }
    }

    #[test]
    fn f32_encoding_and_gradient_match_f64_for_every_feature_count() {
        // f32 takes the SIMD path where the CPU has AVX2 (8 positions at a time, then the scalar
        // loop for the rest); f64 always the scalar loop
        for features in [1, 2, 4, 8] {
            let g = HashGrid::new(&HashGridConfig { features_per_level: features, ..small_config() }).unwrap();
            let mut rng = Rng::new(3, features as u64);
            let (params, pos) = random_inputs(&g, &mut rng, 45, 9.0);
            let mut want = vec![0.0; pos.len() * g.output_dim()];
            g.encode(&params, &pos, &mut want);
            let p32: Vec<f32> = params.iter().map(|&p| p as f32).collect();
            let pos32: Vec<[f32; 3]> = pos.iter().map(|p| p.map(|x| x as f32)).collect();
            let mut got = vec![0.0f32; want.len()];
            g.encode(&p32, &pos32, &mut got);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!((*a as f64 - b).abs() < 1e-4, "F={features} value {i}: {a} vs {b}");
            }
            // and the table's gradient, some positions without one
            let d_out: Vec<f64> =
                (0..want.len()).map(|i| if (i % pos.len()) % 5 == 1 { 0.0 } else { rng.range(-1.0, 1.0) }).collect();
            let d32: Vec<f32> = d_out.iter().map(|&d| d as f32).collect();
            for level in 0..g.levels() {
                let mut want = vec![0.0; g.level_params()];
                g.backward_level(level, &pos, &d_out, &mut want);
                let mut got = vec![0.0f32; g.level_params()];
                g.backward_level(level, &pos32, &d32, &mut got);
                for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                    assert!((*a as f64 - b).abs() < 1e-4, "F={features} level {level} entry {i}: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn a_batch_encodes_like_its_positions_one_by_one() {
        // not a multiple of the SIMD width
        let g = small();
        let mut rng = Rng::new(4, 0);
        let (params, pos) = random_inputs(&g, &mut rng, 37, 5.0);
        let n = pos.len();
        let mut batch = vec![0.0; n * g.output_dim()];
        g.encode(&params, &pos, &mut batch);
        let mut one = vec![0.0; g.output_dim()];
        for (i, p) in pos.iter().enumerate() {
            g.encode(&params, std::slice::from_ref(p), &mut one);
            for (j, v) in one.iter().enumerate() {
                assert_eq!(batch[j * n + i], *v, "position {i}, output {j}");
            }
        }
        // the backward pass of the batch is the sum of the single positions' ones
        let d_out: Vec<f64> = (0..n * g.output_dim()).map(|_| rng.range(-1.0, 1.0)).collect();
        let (mut batch_grad, mut sum_grad) = (vec![0.0; g.level_params()], vec![0.0; g.level_params()]);
        g.backward_level(3, &pos, &d_out, &mut batch_grad);
        for (i, p) in pos.iter().enumerate() {
            let d: Vec<f64> = (0..g.output_dim()).map(|j| d_out[j * n + i]).collect();
            g.backward_level(3, std::slice::from_ref(p), &d, &mut sum_grad);
        }
        for (a, b) in batch_grad.iter().zip(&sum_grad) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let g = small();
        let mut rng = Rng::new(2, 0);
        let (params, pos) = random_inputs(&g, &mut rng, 5, 3.0);
        let d_out: Vec<f64> = (0..5 * g.output_dim()).map(|_| rng.range(-1.0, 1.0)).collect();
        let loss = |p: &[f64]| {
            let mut out = vec![0.0; 5 * g.output_dim()];
            g.encode(p, &pos, &mut out);
            out.iter().zip(&d_out).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut grad = vec![0.0; g.param_count()];
        for (l, chunk) in grad.chunks_mut(g.level_params()).enumerate() {
            g.backward_level(l, &pos, &d_out, chunk);
        }
        let touched: Vec<usize> = (0..grad.len()).filter(|&i| grad[i] != 0.0).collect();
        assert!(touched.len() > 20);
        for &i in touched.iter().step_by(7).chain([0usize, 1, 2].iter()) {
            let mut p = params.clone();
            p[i] += 1e-6;
            let up = loss(&p);
            p[i] -= 2e-6;
            let fd = (up - loss(&p)) / 2e-6;
            assert!((fd - grad[i]).abs() < 1e-7, "entry {i}: fd {fd} vs {}", grad[i]);
        }
    }
    #[test]
    fn position_gradient_matches_finite_differences() {
        let g = small();
        let mut rng = Rng::new(3, 0);
        let (params, pos) = random_inputs(&g, &mut rng, 6, 3.0);
        let d_out: Vec<f64> = (0..6 * g.output_dim()).map(|_| rng.range(-1.0, 1.0)).collect();
        let loss = |pos: &[[f64; 3]]| {
            let mut out = vec![0.0; 6 * g.output_dim()];
            g.encode(&params, pos, &mut out);
            out.iter().zip(&d_out).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut grad = vec![[0.0; 3]; 6];
        g.position_gradient(&params, &pos, &d_out, &mut grad);
        for i in 0..6 {
            for d in 0..3 {
                let mut p = pos.clone();
                p[i][d] += 1e-7;
                let up = loss(&p);
                p[i][d] -= 2e-7;
                let fd = (up - loss(&p)) / 2e-7;
                let tol = 1e-4 * fd.abs().max(1.0);
                assert!((fd - grad[i][d]).abs() < tol, "sample {i} axis {d}: fd {fd} vs {}", grad[i][d]);
            }
        }
        assert!(grad.iter().flatten().any(|v| v.abs() > 1e-3), "a gradient that is not zero everywhere");
    }
}
