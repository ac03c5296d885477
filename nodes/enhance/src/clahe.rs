//! Contrast-limited adaptive histogram equalization (Zuiderveld 1994) on an 8-bit channel.
//!
//! Stateless, it computes exactly what OpenCV's `createCLAHE(clip, (tx, ty)).apply` computes:
//! the image is padded right and bottom by reflection (BORDER_REFLECT_101) to a multiple of
//! the tile grid when needed (OpenCV pads a full extra tile width/height on the side that
//! already divides), the clip limit is `max(1, ⌊clip · tile_area / 256⌋)`, clipped counts are
//! redistributed evenly with the remainder spread from bin 0 in steps of `256 / residual`, the
//! mapping is the rounded cumulative histogram, and pixels interpolate bilinearly between the
//! four nearest tile mappings in `f32`.
//!
//! With temporal smoothing, the tile mappings are blended across frames
//! (`lut ← (1 − α)·lut + α·lut_new`), so a tile's contrast cannot jump between frames.

use rayon::prelude::*;

use crate::color::round_to_u32;
use crate::simd::{LANES, dispatch_avx2};

/// Tile grid and clip limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClaheParams {
    /// Tiles across.
    pub tiles_x: usize,
    /// Tiles down.
    pub tiles_y: usize,
    /// Clip limit as in OpenCV (multiple of the mean bin count); ≤ 0 disables clipping.
    pub clip_limit: f64,
}

const BINS: usize = 256;

/// CLAHE with its buffers (no allocation per frame once the size is known) and its optional
/// temporal state.
#[derive(Debug, Clone, Default)]
pub struct Clahe {
    /// The current tile mappings (tiles_y × tiles_x × 256), in gray levels.
    luts: Vec<f32>,
    /// Mappings of the current frame before blending.
    fresh: Vec<f32>,
    hist: Vec<u32>,
    padded: Vec<u8>,
    x_index: Vec<(u32, u32, f32)>,
    has_state: bool,
}

fn reflect101(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let mut m = i.rem_euclid(period);
    if m >= n as isize {
        m = period - m;
    }
    m as usize
}

impl Clahe {
    /// A CLAHE without state.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the temporal state (next frame starts fresh).
    pub fn reset(&mut self) {
        self.has_state = false;
    }

    /// Equalizes `src` (`width × height`, row-major, no padding) into `dst`. `blend` is the
    /// weight of this frame's mappings against the carried state: 1 (or no state yet) gives
    /// OpenCV's stateless result.
    pub fn apply(&mut self, params: &ClaheParams, src: &[u8], width: usize, height: usize, dst: &mut [u8], blend: f32) {
        debug_assert_eq!(src.len(), width * height);
        debug_assert_eq!(dst.len(), width * height);
        if width == 0 || height == 0 {
            return;
        }
        let (tx, ty) = (params.tiles_x.max(1), params.tiles_y.max(1));
        let divisible = width.is_multiple_of(tx) && height.is_multiple_of(ty);
        let (pw, ph) = if divisible { (width, height) } else { (width + tx - width % tx, height + ty - height % ty) };
        let (tw, th) = (pw / tx, ph / ty);
        let lut_src: &[u8] = if divisible {
            src
        } else {
            self.padded.resize(pw * ph, 0);
            for y in 0..ph {
                let sy = reflect101(y as isize, height);
                for x in 0..pw {
                    self.padded[y * pw + x] = src[sy * width + reflect101(x as isize, width)];
                }
            }
            &self.padded
        };
        let tile_area = tw * th;
        let lut_scale = (BINS - 1) as f32 / tile_area as f32;
        let clip = if params.clip_limit > 0.0 {
            ((params.clip_limit * tile_area as f64 / BINS as f64) as i64).max(1) as u32
        } else {
            0
        };
        let n = tx * ty * BINS;
        self.fresh.resize(n, 0.0);
        self.hist.resize(n, 0);
        // one tile row per task: its tiles' histograms, clipped, into mappings
        let rows = self.hist.par_chunks_mut(tx * BINS).zip(self.fresh.par_chunks_mut(tx * BINS));
        rows.enumerate().for_each(|(cy, (hists, luts))| {
            for (cx, (hist, lut)) in hists.chunks_exact_mut(BINS).zip(luts.chunks_exact_mut(BINS)).enumerate() {
                hist.fill(0);
                for y in cy * th..(cy + 1) * th {
                    for &v in &lut_src[y * pw + cx * tw..y * pw + (cx + 1) * tw] {
                        hist[v as usize] += 1;
                    }
                }
                clip_and_map(hist, clip, lut_scale, lut);
            }
        });
        if !self.has_state || self.luts.len() != n || blend >= 1.0 {
            self.luts.clear();
            self.luts.extend_from_slice(&self.fresh);
            self.has_state = true;
        } else {
            let b = blend.clamp(0.0, 1.0);
            for (l, f) in self.luts.iter_mut().zip(&self.fresh) {
                *l += b * (*f - *l);
            }
        }
        // Bilinear interpolation between tile centres, as OpenCV computes it.
        let inv_tw = 1.0f32 / tw as f32;
        self.x_index.clear();
        for x in 0..width {
            let txf = x as f32 * inv_tw - 0.5;
            let t1 = txf.floor() as i64;
            let xa = txf - t1 as f32;
            let i1 = t1.max(0) as u32;
            let i2 = (t1 + 1).min(tx as i64 - 1) as u32;
            self.x_index.push((i1 * BINS as u32, i2 * BINS as u32, xa));
        }
        let inv_th = 1.0f32 / th as f32;
        let (luts, x_index) = (&self.luts, &self.x_index);
        dst.par_chunks_mut(width).zip(src.par_chunks(width)).enumerate().for_each(|(y, (drow, srow))| {
            let tyf = y as f32 * inv_th - 0.5;
            let t1 = tyf.floor() as i64;
            let ya = tyf - t1 as f32;
            let r1 = t1.max(0) as usize * tx * BINS;
            let r2 = (t1 + 1).min(ty as i64 - 1) as usize * tx * BINS;
            interpolate_row(&luts[r1..r1 + tx * BINS], &luts[r2..r2 + tx * BINS], ya, x_index, srow, drow);
        });
    }
}

/// Clips a tile's histogram at `clip` (0 = no clipping), redistributes the excess as OpenCV
/// does, and writes the rounded cumulative mapping into `lut`.
fn clip_and_map(hist: &mut [u32], clip: u32, lut_scale: f32, lut: &mut [f32]) {
    if clip > 0 {
        let mut clipped = 0u32;
        for h in hist.iter_mut() {
            if *h > clip {
                clipped += *h - clip;
                *h = clip;
            }
        }
        let batch = clipped / BINS as u32;
        let mut residual = clipped - batch * BINS as u32;
        for h in hist.iter_mut() {
            *h += batch;
        }
        if residual != 0 {
            let step = (BINS / residual as usize).max(1);
            let mut i = 0;
            while i < BINS && residual > 0 {
                hist[i] += 1;
                i += step;
                residual -= 1;
            }
        }
    }
    let mut sum = 0u32;
    for (l, h) in lut.iter_mut().zip(hist.iter()) {
        sum += h;
        *l = (sum as f32 * lut_scale).round_ties_even().clamp(0.0, 255.0);
    }
}

/// One row of the bilinear interpolation between the tile mappings of the tile rows above
/// (`plane1`) and below (`plane2`), `ya` the weight of the one below; `x_index` holds per
/// column the offsets of the left and right tile mappings and the weight of the right one.
fn interpolate_row(plane1: &[f32], plane2: &[f32], ya: f32, x_index: &[(u32, u32, f32)], src: &[u8], dst: &mut [u8]) {
    dispatch_avx2!(interpolate_row_generic, interpolate_row_avx2, (plane1: &[f32], plane2: &[f32], ya: f32, x_index: &[(u32, u32, f32)], src: &[u8], dst: &mut [u8]));
}

#[inline(always)]
fn interpolate_row_generic(
    plane1: &[f32],
    plane2: &[f32],
    ya: f32,
    x_index: &[(u32, u32, f32)],
    src: &[u8],
    dst: &mut [u8],
) {
    let ya1 = 1.0 - ya;
    let n = dst.len().min(src.len()).min(x_index.len());
    let mut x = 0;
    // blocks of LANES pixels: the four look-ups into lane arrays, then the arithmetic on whole
    // lanes (vectorized; the same operations in the same order as OpenCV's)
    while x < n {
        let len = (n - x).min(LANES);
        let (mut a1, mut b1, mut a2, mut b2, mut xa) =
            ([0f32; LANES], [0f32; LANES], [0f32; LANES], [0f32; LANES], [0f32; LANES]);
        for (i, (&(i1, i2, w), &v)) in x_index[x..x + len].iter().zip(&src[x..x + len]).enumerate() {
            let (i, v) = (i % LANES, v as usize);
            let (a, b) = (i1 as usize + v, i2 as usize + v);
            (a1[i], b1[i], a2[i], b2[i], xa[i]) = (plane1[a], plane1[b], plane2[a], plane2[b], w);
        }
        let out: [u32; LANES] = std::array::from_fn(|i| {
            let xa1 = 1.0 - xa[i];
            // in [0, 255]: a convex combination of mappings in [0, 255]
            round_to_u32((a1[i] * xa1 + b1[i] * xa[i]) * ya1 + (a2[i] * xa1 + b2[i] * xa[i]) * ya)
        });
        for (d, &o) in dst[x..x + len].iter_mut().zip(&out) {
            *d = o.min(255) as u8;
        }
        x += len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: ClaheParams = ClaheParams { tiles_x: 8, tiles_y: 8, clip_limit: 2.0 };

    #[test]
    fn constant_and_tiny_images_are_defined() {
        let mut c = Clahe::new();
        for (w, h) in [(1, 1), (2, 2), (3, 7), (16, 16)] {
            for v in [0u8, 128, 255] {
                let src = vec![v; w * h];
                let mut dst = vec![0; w * h];
                c.apply(&P, &src, w, h, &mut dst, 1.0);
                // one value maps to one value everywhere
                assert!(dst.iter().all(|d| *d == dst[0]), "{w}x{h} {v}");
            }
        }
    }

    #[test]
    fn increases_contrast_of_a_low_contrast_ramp() {
        let (w, h) = (256, 256);
        let src: Vec<u8> = (0..w * h).map(|i| 100 + ((i % w) * 20 / w) as u8).collect();
        let mut dst = vec![0; w * h];
        Clahe::new().apply(&ClaheParams { clip_limit: 40.0, ..P }, &src, w, h, &mut dst, 1.0);
        let range = |v: &[u8]| *v.iter().max().unwrap() as i32 - *v.iter().min().unwrap() as i32;
        assert!(range(&dst) > 2 * range(&src), "{} vs {}", range(&dst), range(&src));
    }

    #[test]
    fn temporal_blend_moves_gradually() {
        let (w, h) = (32, 32);
        let a: Vec<u8> = (0..w * h).map(|i| (i % 256) as u8 / 4 + 50).collect();
        let b: Vec<u8> = (0..w * h).map(|i| (i % 256) as u8 / 2 + 20).collect();
        let mut c = Clahe::new();
        let (mut out_a, mut out_b, mut mixed) = (vec![0; w * h], vec![0; w * h], vec![0; w * h]);
        c.apply(&P, &a, w, h, &mut out_a, 1.0);
        Clahe::new().apply(&P, &b, w, h, &mut out_b, 1.0);
        c.apply(&P, &b, w, h, &mut mixed, 0.3);
        let d = |x: &[u8], y: &[u8]| x.iter().zip(y).map(|(p, q)| (*p as f64 - *q as f64).abs()).sum::<f64>();
        assert!(d(&mixed, &out_b) > 0.0 && d(&mixed, &out_b) < d(&out_a, &out_b) + d(&mixed, &out_a));
    }

    #[test]
    fn reflect101_matches_opencv() {
        let n = 5;
        let got: Vec<usize> = (5..12).map(|i| reflect101(i, n)).collect();
        assert_eq!(got, [3, 2, 1, 0, 1, 2, 3]);
        assert_eq!(reflect101(3, 1), 0);
        assert_eq!(reflect101(2, 2), 0);
    }
}
