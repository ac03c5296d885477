//! Sharpness of a frame: the variance of the Laplacian of its luminance divided by the square of
//! its mean luminance.
//!
//! The variance of the Laplacian ([`laplacian_variance`]) is the number
//! `cv2.Laplacian(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()` gives:
//! gray = OpenCV 4's fixed-point Rec. 601 luma `(9798·R + 19235·G + 3735·B + 2¹⁴) >> 15`, the
//! 3×3 kernel [[0, 1, 0], [1, −4, 1], [0, 1, 0]] (OpenCV's `ksize = 1`) with reflected borders
//! (BORDER_REFLECT_101), and the population variance over all pixels. It grows with the square
//! of the exposure, so selection by it alone prefers the brighter frames of a flickering camera,
//! and the model's renders take on their exposure (docs/nerf.md, "Why the defaults"). Divided by
//! the squared mean gray level it is the same at any exposure gain, and still falls with blur.

/// Gray level of an rgb8 pixel exactly as OpenCV's `COLOR_RGB2GRAY` computes it.
#[inline]
pub fn gray_of(r: u8, g: u8, b: u8) -> u8 {
    ((r as u32 * 9798 + g as u32 * 19235 + b as u32 * 3735 + (1 << 14)) >> 15) as u8
}

/// Converts an interleaved rgb8 buffer to gray into `gray` (resized to `width·height`).
pub fn to_gray(rgb: &[u8], gray: &mut Vec<u8>) {
    let (pixels, _) = rgb.as_chunks::<3>();
    gray.resize(pixels.len(), 0);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("ssse3") {
        // SAFETY: the CPU has SSSE3 (checked just above)
        unsafe { ssse3::to_gray(pixels, gray) };
        return;
    }
    to_gray_portable(pixels, gray);
}

/// The portable conversion (NEON's de-interleaving loads make this fast on aarch64).
fn to_gray_portable(pixels: &[[u8; 3]], gray: &mut [u8]) {
    // blocks of 16 fixed-size pixels let the compiler vectorize the stride-3 loads
    let (blocks, rest) = pixels.as_chunks::<16>();
    let (gray_blocks, gray_rest) = gray.as_chunks_mut::<16>();
    for (g, b) in gray_blocks.iter_mut().zip(blocks) {
        for i in 0..16 {
            g[i] = gray_of(b[i][0], b[i][1], b[i][2]);
        }
    }
    for (g, p) in gray_rest.iter_mut().zip(rest) {
        *g = gray_of(p[0], p[1], p[2]);
    }
}

/// x86-64 has no stride-3 loads: SSSE3 byte shuffles split 16 pixels into R, G and B, and
/// `pmaddwd` computes OpenCV's fixed-point sum exactly (weights < 2¹⁵, products in i32).
#[cfg(target_arch = "x86_64")]
mod ssse3 {
    use std::arch::x86_64::*;

    /// Byte indices that gather one channel of 16 pixels out of three 16-byte loads (−1 = zero).
    const fn gather(channel: usize, part: usize) -> [i8; 16] {
        let mut idx = [-1i8; 16];
        let mut i = 0;
        while i < 16 {
            let byte = 3 * i + channel;
            if byte / 16 == part {
                idx[i] = (byte % 16) as i8;
            }
            i += 1;
        }
        idx
    }
    const GATHER: [[[i8; 16]; 3]; 3] = {
        let mut g = [[[0i8; 16]; 3]; 3];
        let mut c = 0;
        while c < 3 {
            let mut p = 0;
            while p < 3 {
                g[c][p] = gather(c, p);
                p += 1;
            }
            c += 1;
        }
        g
    };

    #[target_feature(enable = "ssse3")]
    fn channel(parts: [__m128i; 3], c: usize) -> __m128i {
        // SAFETY (for the loads): each GATHER row is 16 readable bytes
        let mask = |p: usize| unsafe { _mm_loadu_si128(GATHER[c][p].as_ptr().cast()) };
        _mm_or_si128(
            _mm_or_si128(_mm_shuffle_epi8(parts[0], mask(0)), _mm_shuffle_epi8(parts[1], mask(1))),
            _mm_shuffle_epi8(parts[2], mask(2)),
        )
    }

    /// Gray of 4 pixels from their channels as u16 lanes (the low 4 lanes of `r`, `g`, `b` when
    /// `high` is false, else the high 4).
    #[target_feature(enable = "ssse3")]
    fn luma4(r: __m128i, g: __m128i, b: __m128i, high: bool) -> __m128i {
        let ones = _mm_set1_epi16(1);
        let (rg, b1) = if high {
            (_mm_unpackhi_epi16(r, g), _mm_unpackhi_epi16(b, ones))
        } else {
            (_mm_unpacklo_epi16(r, g), _mm_unpacklo_epi16(b, ones))
        };
        // (R·9798 + G·19235) + (B·3735 + 1·2¹⁴), each pair summed by pmaddwd
        let w_rg = _mm_set1_epi32(9798 | (19235 << 16));
        let w_b1 = _mm_set1_epi32(3735 | (1 << 30));
        _mm_srli_epi32(_mm_add_epi32(_mm_madd_epi16(rg, w_rg), _mm_madd_epi16(b1, w_b1)), 15)
    }

    /// Gray of 8 pixels from their channels as u16 lanes, as i16 lanes.
    #[target_feature(enable = "ssse3")]
    fn luma8(r: __m128i, g: __m128i, b: __m128i) -> __m128i {
        _mm_packs_epi32(luma4(r, g, b, false), luma4(r, g, b, true))
    }

    /// # Safety
    /// The CPU must have SSSE3.
    #[target_feature(enable = "ssse3")]
    pub(super) unsafe fn to_gray(pixels: &[[u8; 3]], gray: &mut [u8]) {
        let (blocks, rest) = pixels.as_chunks::<16>();
        let (gray_blocks, gray_rest) = gray.as_chunks_mut::<16>();
        let zero = _mm_setzero_si128();
        for (out, block) in gray_blocks.iter_mut().zip(blocks) {
            let bytes = block.as_flattened();
            // SAFETY: `bytes` is 48 bytes long and `out` 16: three unaligned 16-byte loads and
            // one 16-byte store, all in bounds
            unsafe {
                let parts = [0, 16, 32].map(|o| _mm_loadu_si128(bytes[o..].as_ptr().cast()));
                let (r, g, b) = (channel(parts, 0), channel(parts, 1), channel(parts, 2));
                let lo = luma8(_mm_unpacklo_epi8(r, zero), _mm_unpacklo_epi8(g, zero), _mm_unpacklo_epi8(b, zero));
                let hi = luma8(_mm_unpackhi_epi8(r, zero), _mm_unpackhi_epi8(g, zero), _mm_unpackhi_epi8(b, zero));
                _mm_storeu_si128(out.as_mut_ptr().cast(), _mm_packus_epi16(lo, hi));
            }
        }
        super::to_gray_portable(rest, gray_rest);
    }
}

/// Variance of the Laplacian of a gray image (`width × height`). 0 for an empty image.
pub fn laplacian_variance(gray: &[u8], width: usize, height: usize) -> f64 {
    laplacian_stats(gray, width, height).0
}

/// The variance of the Laplacian of a gray image and its mean gray level, in one pass over the
/// rows; zeros for an empty image.
fn laplacian_stats(gray: &[u8], width: usize, height: usize) -> (f64, f64) {
    if width == 0 || height == 0 || gray.len() < width * height {
        return (0.0, 0.0);
    }
    let reflect = |i: isize, n: usize| -> usize {
        if n == 1 {
            return 0;
        }
        let n = n as isize;
        let p = 2 * (n - 1);
        let m = i.rem_euclid(p);
        (if m >= n { p - m } else { m }) as usize
    };
    // exact integer sums: each Laplacian value is an integer in [−1020, 1020], so the sum of
    // squares of even a 16384² image fits in i64
    let (mut sum, mut sq, mut level) = (0i64, 0i64, 0u64);
    for y in 0..height {
        let (ym, yp) = (reflect(y as isize - 1, height), reflect(y as isize + 1, height));
        let (up, row, down) = (&gray[ym * width..][..width], &gray[y * width..][..width], &gray[yp * width..][..width]);
        // the row is in cache now: its gray levels too (exact: 255 · 2⁵⁶ pixels would overflow)
        level += row.iter().map(|&g| g as u64).sum::<u64>();
        let mut acc = |l: i32| {
            sum += l as i64;
            sq += (l * l) as i64;
        };
        if width == 1 {
            acc(up[0] as i32 + down[0] as i32 - 2 * row[0] as i32);
            continue;
        }
        let lap = |x: usize, xm: usize, xp: usize| -> i32 {
            up[x] as i32 + down[x] as i32 + row[xm] as i32 + row[xp] as i32 - 4 * row[x] as i32
        };
        // borders reflect (x = −1 → 1, x = w → w − 2); the interior in slices the compiler
        // vectorizes
        acc(lap(0, 1, 1));
        acc(lap(width - 1, width - 2, width - 2));
        if width > 2 {
            // 32-bit lanes (twice as many per SIMD register as i64): per block of 4096 pixels
            // the sum stays within i32 and the sum of squares (≤ 1020² each) within u32
            let mut x = 1;
            while x < width - 1 {
                let n = (width - 1 - x).min(4096);
                let (mut rs, mut rq) = (0i32, 0u32);
                for ((((&u, &d), &l), &r), &c) in up[x..x + n]
                    .iter()
                    .zip(&down[x..x + n])
                    .zip(&row[x - 1..x - 1 + n])
                    .zip(&row[x + 1..x + 1 + n])
                    .zip(&row[x..x + n])
                {
                    let v = u as i32 + d as i32 + l as i32 + r as i32 - 4 * c as i32;
                    rs += v;
                    rq += (v * v) as u32;
                }
                sum += rs as i64;
                sq += rq as i64;
                x += n;
            }
        }
    }
    let n = (width * height) as f64;
    let mean = sum as f64 / n;
    ((sq as f64 / n - mean * mean).max(0.0), level as f64 / n)
}

/// Sharpness of an rgb8 frame (see the module docs): the Laplacian variance of its gray image
/// over its squared mean gray level, 0 for a black or empty frame; `gray` is a reusable buffer.
pub fn sharpness(rgb: &[u8], width: usize, height: usize, gray: &mut Vec<u8>) -> f64 {
    to_gray(rgb, gray);
    let (variance, mean) = laplacian_stats(gray, width, height);
    if mean <= 0.0 {
        return 0.0;
    }
    variance / (mean * mean)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_is_zero_and_edges_are_sharp() {
        assert_eq!(laplacian_variance(&[7; 12], 4, 3), 0.0);
        assert_eq!(laplacian_variance(&[], 0, 0), 0.0);
        assert_eq!(laplacian_variance(&[5], 1, 1), 0.0);
        let checker: Vec<u8> = (0..64).map(|i| if (i % 8 + i / 8) % 2 == 0 { 0 } else { 255 }).collect();
        let soft: Vec<u8> = (0..64).map(|i| (i % 8 * 10 + i / 8 * 10) as u8).collect();
        assert!(laplacian_variance(&checker, 8, 8) > 100.0 * laplacian_variance(&soft, 8, 8).max(1.0));
    }

    /// A frame and the same frame at 0.8× the exposure have the same sharpness (to the 8-bit
    /// rounding), where the Laplacian variance alone falls by 0.64×; a blurred copy is less sharp.
    #[test]
    fn sharpness_ignores_the_exposure_but_not_blur() {
        let (w, h) = (64usize, 48usize);
        let texture = |x: usize, y: usize| 60.0 + 50.0 * ((x as f64 * 0.9).sin() * (y as f64 * 0.7).cos());
        let frame = |gain: f64, blur: bool| -> Vec<u8> {
            let v = |x: usize, y: usize| {
                if blur {
                    let n = |d: isize, m: usize| (x as isize + d).clamp(0, m as isize - 1) as usize;
                    (texture(n(-1, w), y) + texture(x, y) + texture(n(1, w), y)) / 3.0
                } else {
                    texture(x, y)
                }
            };
            (0..w * h).flat_map(|i| [(v(i % w, i / w) * gain).round() as u8; 3]).collect()
        };
        let mut gray = Vec::new();
        let (bright, dim) =
            (sharpness(&frame(1.0, false), w, h, &mut gray), sharpness(&frame(0.8, false), w, h, &mut gray));
        assert!((dim / bright - 1.0).abs() < 0.03, "{dim} vs {bright}");
        to_gray(&frame(0.8, false), &mut gray);
        let dim_variance = laplacian_variance(&gray, w, h);
        to_gray(&frame(1.0, false), &mut gray);
        assert!((dim_variance / laplacian_variance(&gray, w, h) - 0.64).abs() < 0.03);
        assert!(sharpness(&frame(1.0, true), w, h, &mut gray) < 0.8 * bright);
        assert_eq!(sharpness(&[0; 12], 2, 2, &mut gray), 0.0);
        assert_eq!(sharpness(&[], 0, 0, &mut gray), 0.0);
    }

    /// The per-pixel definition, with no blocking: the fast paths must give the same numbers,
    /// across block edges (16-pixel gray blocks, 4096-pixel Laplacian blocks) and odd sizes.
    #[test]
    fn fast_paths_match_the_definition() {
        let reflect = |i: isize, n: isize| {
            if i < 0 {
                -i
            } else if i >= n {
                2 * n - 2 - i
            } else {
                i
            }
        };
        for (w, h) in [(2usize, 3usize), (3, 2), (17, 5), (33, 4), (4100, 3)] {
            let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919) % 251) as u8).collect();
            let mut gray = Vec::new();
            to_gray(&rgb, &mut gray);
            let want: Vec<u8> = rgb.chunks_exact(3).map(|p| gray_of(p[0], p[1], p[2])).collect();
            assert_eq!(gray, want, "{w}x{h}");
            let at =
                |x: isize, y: isize| gray[reflect(y, h as isize) as usize * w + reflect(x, w as isize) as usize] as f64;
            let laps: Vec<f64> = (0..h as isize)
                .flat_map(|y| (0..w as isize).map(move |x| (x, y)))
                .map(|(x, y)| at(x - 1, y) + at(x + 1, y) + at(x, y - 1) + at(x, y + 1) - 4.0 * at(x, y))
                .collect();
            let mean = laps.iter().sum::<f64>() / laps.len() as f64;
            let var = laps.iter().map(|l| (l - mean) * (l - mean)).sum::<f64>() / laps.len() as f64;
            let got = laplacian_variance(&gray, w, h);
            assert!((got - var).abs() <= 1e-9 * var.max(1.0), "{w}x{h}: {got} vs {var}");
        }
    }

    /// Every one of the 2²⁴ colours, through the fast path (SSSE3 on x86-64) and the portable
    /// one, in 16-pixel blocks.
    #[test]
    fn gray_is_exact_for_every_colour() {
        let (mut fast, mut portable) = (Vec::new(), vec![0; 1 << 16]);
        for r in 0..=255u8 {
            let rgb: Vec<u8> = (0..=255u8).flat_map(|g| (0..=255u8).flat_map(move |b| [r, g, b])).collect();
            to_gray(&rgb, &mut fast);
            to_gray_portable(rgb.as_chunks::<3>().0, &mut portable);
            for ((p, &got), &also) in rgb.chunks_exact(3).zip(&fast).zip(&portable) {
                assert_eq!((got, also), (gray_of(p[0], p[1], p[2]), got), "{p:?}");
            }
        }
    }

    #[test]
    fn gray_matches_opencv_rounding() {
        assert_eq!(gray_of(255, 255, 255), 255);
        assert_eq!(gray_of(0, 0, 0), 0);
        assert_eq!(gray_of(255, 0, 0), 76);
        assert_eq!(gray_of(0, 255, 0), 150);
        assert_eq!(gray_of(0, 0, 255), 29);
    }
}
