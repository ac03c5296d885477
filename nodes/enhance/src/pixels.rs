//! The chain's two per-pixel passes over the full-resolution frame, a row at a time: the
//! color-corrected lightness (before CLAHE) and the recombination (after it). Both are written
//! so that the compiler vectorizes them, and run as AVX2/FMA code where the CPU has it
//! (detected at run time; same results: no fused operations are introduced).

use crate::color::{ColorTables, LINEAR_STEPS, LUMA, luminance_of, srgb_index, y_index};
use crate::simd::{LANES, dispatch_avx2};

/// Linear value of each color-corrected 8-bit value, per channel, for this frame:
/// `linear(lut_c[v])`.
#[derive(Debug, Clone)]
pub(crate) struct FrameTables {
    linear: [[f32; 256]; 3],
}

impl Default for FrameTables {
    fn default() -> Self {
        FrameTables { linear: [[0.0; 256]; 3] }
    }
}

impl FrameTables {
    /// Fills the tables from the color correction's look-up tables.
    pub(crate) fn update(&mut self, tables: &ColorTables, luts: &[[u8; 256]; 3]) {
        let to_linear = tables.linear_table();
        for (lin, lut) in self.linear.iter_mut().zip(luts) {
            for (l, &v) in lin.iter_mut().zip(lut) {
                *l = to_linear[v as usize];
            }
        }
    }
}

/// Horizontal interpolation of the low-resolution gain: per full-resolution column, the left
/// and right low-resolution columns and the weight of the right one.
#[derive(Debug, Clone, Default)]
pub(crate) struct GainColumns {
    pub(crate) left: Vec<u32>,
    pub(crate) right: Vec<u32>,
    pub(crate) weight: Vec<f32>,
}

/// Longest low-resolution row [`recombine_row`] takes (the largest `retinex_max_side`).
pub(crate) const MAX_LOW_WIDTH: usize = 1024;

/// CIELAB lightness codes (round(L*·2.55)) of one row of rgb8 pixels after color correction.
pub(crate) fn lightness_row(tables: &ColorTables, frame: &FrameTables, src: &[u8], light: &mut [u8]) {
    dispatch_avx2!(lightness_row_generic, lightness_row_avx2, (tables: &ColorTables, frame: &FrameTables, src: &[u8], light: &mut [u8]));
}

#[inline(always)]
fn lightness_row_generic(tables: &ColorTables, frame: &FrameTables, src: &[u8], light: &mut [u8]) {
    let [lr, lg, lb] = &frame.linear;
    let n = light.len().min(src.len() / 3);
    let mut x = 0;
    while x < n {
        let len = (n - x).min(LANES);
        let mut lin = [[0f32; LANES]; 3];
        for (i, s) in src[3 * x..3 * (x + len)].chunks_exact(3).enumerate() {
            let i = i % LANES;
            (lin[0][i], lin[1][i], lin[2][i]) = (lr[s[0] as usize], lg[s[1] as usize], lb[s[2] as usize]);
        }
        let index: [u32; LANES] =
            std::array::from_fn(|i| y_index(LUMA[0] * lin[0][i] + LUMA[1] * lin[1][i] + LUMA[2] * lin[2][i]));
        for (l, &i) in light[x..x + len].iter_mut().zip(&index) {
            *l = tables.lightness_code_at(i);
        }
        x += len;
    }
}

/// One row of the recombination: the color-corrected linear RGB of `src` scaled so that its
/// luminance has the lightness `light · gain` (the gain interpolated bilinearly between the
/// low-resolution rows `gain_above` and `gain_below`, `below_weight` the weight of the second),
/// chromaticity kept, a pixel that would leave the gamut scaled down as a whole.
#[allow(clippy::too_many_arguments)]
pub(crate) fn recombine_row(
    tables: &ColorTables,
    frame: &FrameTables,
    columns: &GainColumns,
    gain_above: &[f32],
    gain_below: &[f32],
    below_weight: f32,
    src: &[u8],
    light: &[u8],
    out: &mut [u8],
) {
    dispatch_avx2!(recombine_row_generic, recombine_row_avx2, (tables: &ColorTables, frame: &FrameTables, columns: &GainColumns, gain_above: &[f32], gain_below: &[f32], below_weight: f32, src: &[u8], light: &[u8], out: &mut [u8]));
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn recombine_row_generic(
    tables: &ColorTables,
    frame: &FrameTables,
    columns: &GainColumns,
    gain_above: &[f32],
    gain_below: &[f32],
    below_weight: f32,
    src: &[u8],
    light: &[u8],
    out: &mut [u8],
) {
    // the gain row interpolated vertically once, then horizontally per pixel
    let mut gain = [0f32; MAX_LOW_WIDTH];
    let n_low = gain_above.len().min(gain_below.len()).min(MAX_LOW_WIDTH);
    for ((g, &a), &b) in gain[..n_low].iter_mut().zip(gain_above).zip(gain_below) {
        *g = a + below_weight * (b - a);
    }
    let gain = &gain;
    let [lr, lg, lb] = &frame.linear;
    let srgb = tables.srgb_table();
    // blocks of LANES pixels: table look-ups into lane arrays, then the arithmetic on whole
    // lanes (vectorized), then the output look-ups
    let n = light.len().min(src.len() / 3).min(out.len() / 3).min(columns.weight.len());
    let mut x = 0;
    while x < n {
        let len = (n - x).min(LANES);
        let (mut lin, mut y, mut l_new) = ([[0f32; LANES]; 3], [0f32; LANES], [0f32; LANES]);
        let block = src[3 * x..3 * (x + len)]
            .chunks_exact(3)
            .zip(&light[x..x + len])
            .zip(&columns.left[x..x + len])
            .zip(&columns.right[x..x + len])
            .zip(&columns.weight[x..x + len]);
        for (i, ((((s, &l), &x0), &x1), &tx)) in block.enumerate() {
            let i = i % LANES; // known in bounds: no check
            let (g0, g1) = (gain[x0 as usize % MAX_LOW_WIDTH], gain[x1 as usize % MAX_LOW_WIDTH]);
            let g = g0 + tx * (g1 - g0);
            (lin[0][i], lin[1][i], lin[2][i]) = (lr[s[0] as usize], lg[s[1] as usize], lb[s[2] as usize]);
            l_new[i] = l as f32 * g * (1.0 / 2.55);
        }
        let mut codes = [[0u32; LANES]; 3];
        for i in 0..LANES {
            y[i] = LUMA[0] * lin[0][i] + LUMA[1] * lin[1][i] + LUMA[2] * lin[2][i];
            let y_new = luminance_of(if l_new[i] < 100.0 { l_new[i] } else { 100.0 });
            // branch-free: a black pixel (y ≈ 0) takes the new luminance as gray
            let colored = y[i] > 1e-5;
            let k = y_new / if colored { y[i] } else { 1.0 };
            let s: [f32; 3] = std::array::from_fn(|c| if colored { lin[c][i] * k } else { y_new });
            // plain comparisons: f32::max's NaN handling costs more than the rest
            let m01 = if s[0] > s[1] { s[0] } else { s[1] };
            let m = if m01 > s[2] { m01 } else { s[2] };
            let inv = 1.0 / if m > 1.0 { m } else { 1.0 };
            for c in 0..3 {
                codes[c][i] = srgb_index(s[c] * inv);
            }
        }
        for (i, o) in out[3 * x..3 * (x + len)].chunks_exact_mut(3).enumerate() {
            let i = i % LANES;
            o[0] = srgb[codes[0][i] as usize % LINEAR_STEPS];
            o[1] = srgb[codes[1][i] as usize % LINEAR_STEPS];
            o[2] = srgb[codes[2][i] as usize % LINEAR_STEPS];
        }
        x += len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::luminance_of;

    /// Odd lengths (tails shorter than a block), black pixels and out-of-gamut gains, through
    /// the dispatched path (AVX2 where the CPU has it) and the portable one, against the
    /// per-pixel definition.
    #[test]
    fn rows_match_the_per_pixel_definition() {
        let tables = ColorTables::new();
        let mut frame = FrameTables::default();
        let luts: [[u8; 256]; 3] = std::array::from_fn(|c| std::array::from_fn(|v| (v * (c + 2) / 3).min(255) as u8));
        frame.update(&tables, &luts);
        let (lw, n) = (5usize, 37usize);
        let columns = GainColumns {
            left: (0..n).map(|x| (x * (lw - 1) / n) as u32).collect(),
            right: (0..n).map(|x| ((x * (lw - 1) / n) + 1).min(lw - 1) as u32).collect(),
            weight: (0..n).map(|x| (x % 7) as f32 / 7.0).collect(),
        };
        let (above, below): (Vec<f32>, Vec<f32>) = ((0..lw).map(|i| 0.5 + 0.4 * i as f32).collect(), vec![1.3; lw]);
        let mut src: Vec<u8> = (0..n * 3).map(|i| ((i * 7919) % 256) as u8).collect();
        src[..3].fill(0);
        let mut light: Vec<u8> = (0..n).map(|i| ((i * 53) % 256) as u8).collect();
        light[0] = 150;

        let want_light: Vec<u8> = src
            .chunks_exact(3)
            .map(|s| {
                let lin: [f32; 3] = std::array::from_fn(|c| tables.linear(luts[c][s[c] as usize]));
                tables.lightness_code(LUMA[0] * lin[0] + LUMA[1] * lin[1] + LUMA[2] * lin[2])
            })
            .collect();
        let want_out: Vec<u8> = (0..n)
            .flat_map(|x| {
                let s = &src[3 * x..3 * x + 3];
                let gain = |x: usize| above[x] + 0.25 * (below[x] - above[x]);
                let (g0, g1) = (gain(columns.left[x] as usize), gain(columns.right[x] as usize));
                let g = g0 + columns.weight[x] * (g1 - g0);
                let lin: [f32; 3] = std::array::from_fn(|c| tables.linear(luts[c][s[c] as usize]));
                let y = LUMA[0] * lin[0] + LUMA[1] * lin[1] + LUMA[2] * lin[2];
                let y_new = luminance_of((light[x] as f32 * g / 2.55).min(100.0));
                let scaled = if y > 1e-5 { lin.map(|v| v * y_new / y) } else { [y_new; 3] };
                let m = scaled.iter().fold(1.0f32, |a, &b| a.max(b));
                scaled.map(|v| tables.srgb(v / m))
            })
            .collect();
        // the black pixel takes its new lightness as gray
        assert!(want_out[0] > 0 && want_out[..3] == [want_out[0]; 3]);

        for portable in [false, true] {
            let (mut got_light, mut got_out) = (vec![0; n], vec![0; n * 3]);
            if portable {
                lightness_row_generic(&tables, &frame, &src, &mut got_light);
                recombine_row_generic(&tables, &frame, &columns, &above, &below, 0.25, &src, &light, &mut got_out);
            } else {
                lightness_row(&tables, &frame, &src, &mut got_light);
                recombine_row(&tables, &frame, &columns, &above, &below, 0.25, &src, &light, &mut got_out);
            }
            assert_eq!(got_light, want_light, "portable {portable}");
            let worst = got_out.iter().zip(&want_out).map(|(a, b)| a.abs_diff(*b)).max();
            assert!(worst <= Some(1), "portable {portable}: {got_out:?} vs {want_out:?}");
        }
    }
}
