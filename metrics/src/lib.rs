//! Image quality metrics on interleaved rgb8 buffers (`width × height × 3`).
//!
//! - [`psnr`]: 10·log10(255² / MSE) over all channels (∞ for identical images).
//! - [`ssim`]: Wang et al. 2004 with an 11×11 Gaussian window (σ = 1.5, radius 5),
//!   C1 = (0.01·255)², C2 = (0.03·255)², population (not sample) covariances, computed per
//!   channel and averaged, mean over the map without the 5-pixel border; filtering reflects at
//!   the borders (half-sample symmetric). These are scikit-image's choices for
//!   `structural_similarity(…, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
//!   data_range=255, channel_axis=2)`, and the tests check it against scikit-image.
//! - [`contrast_snr`]: 10·log10(Var(truth) / MSE), 0 dB for an image that only gets the mean
//!   right (DESIGN.md's evaluation protocol).
//! - [`flicker`]: RMS of the temporal second difference of the per-frame channel means, in gray
//!   levels: brightness or color jumps between consecutive frames, insensitive to the slow
//!   drift that camera motion causes.

/// Why two images cannot be compared.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SizeMismatch;

impl std::fmt::Display for SizeMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("images differ in size or are not width × height × 3 bytes")
    }
}

impl std::error::Error for SizeMismatch {}

fn check(a: &[u8], b: &[u8], width: usize, height: usize) -> Result<(), SizeMismatch> {
    if a.len() != b.len() || Some(a.len()) != width.checked_mul(height).and_then(|n| n.checked_mul(3)) || a.is_empty() {
        return Err(SizeMismatch);
    }
    Ok(())
}

/// Mean squared error over all channels.
pub fn mse(a: &[u8], b: &[u8]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>() / a.len() as f64
}

/// PSNR in dB (∞ for identical images).
pub fn psnr(a: &[u8], b: &[u8], width: usize, height: usize) -> Result<f64, SizeMismatch> {
    check(a, b, width, height)?;
    let m = mse(a, b);
    Ok(if m == 0.0 { f64::INFINITY } else { 10.0 * (255.0f64 * 255.0 / m).log10() })
}

/// Contrast SNR in dB of `estimate` against `truth`: 10·log10(Var(truth) / MSE).
pub fn contrast_snr(estimate: &[u8], truth: &[u8], width: usize, height: usize) -> Result<f64, SizeMismatch> {
    check(estimate, truth, width, height)?;
    let n = truth.len() as f64;
    let mean = truth.iter().map(|v| *v as f64).sum::<f64>() / n;
    let var = truth.iter().map(|v| (*v as f64 - mean).powi(2)).sum::<f64>() / n;
    let m = mse(estimate, truth);
    Ok(if m == 0.0 { f64::INFINITY } else { 10.0 * (var / m).log10() })
}

const RADIUS: usize = 5;

fn gaussian_kernel() -> [f64; 2 * RADIUS + 1] {
    let mut k = [0.0; 2 * RADIUS + 1];
    for (i, v) in k.iter_mut().enumerate() {
        let x = i as f64 - RADIUS as f64;
        *v = (-0.5 * x * x / (1.5 * 1.5)).exp();
    }
    let s: f64 = k.iter().sum();
    k.map(|v| v / s)
}

/// Half-sample symmetric reflection (scipy's `reflect`): d c b a | a b c d | d c b a.
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let period = 2 * n;
    let mut m = i.rem_euclid(period);
    if m >= n {
        m = period - 1 - m;
    }
    m as usize
}

fn blur(src: &[f64], w: usize, h: usize, k: &[f64], tmp: &mut [f64], out: &mut [f64]) {
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (j, kv) in k.iter().enumerate() {
                s += kv * src[y * w + reflect(x as isize + j as isize - RADIUS as isize, w)];
            }
            tmp[y * w + x] = s;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (j, kv) in k.iter().enumerate() {
                s += kv * tmp[reflect(y as isize + j as isize - RADIUS as isize, h) * w + x];
            }
            out[y * w + x] = s;
        }
    }
}

/// SSIM (see the crate docs for every choice). Images smaller than 11×11 are an error.
pub fn ssim(a: &[u8], b: &[u8], width: usize, height: usize) -> Result<f64, SizeMismatch> {
    check(a, b, width, height)?;
    if width < 2 * RADIUS + 1 || height < 2 * RADIUS + 1 {
        return Err(SizeMismatch);
    }
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let k = gaussian_kernel();
    let n = width * height;
    let mut x = vec![0.0; n];
    let mut y = vec![0.0; n];
    let mut prod = vec![0.0; n];
    let mut tmp = vec![0.0; n];
    let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut total = 0.0;
    for c in 0..3 {
        for i in 0..n {
            x[i] = a[i * 3 + c] as f64;
            y[i] = b[i * 3 + c] as f64;
        }
        blur(&x, width, height, &k, &mut tmp, &mut mx);
        blur(&y, width, height, &k, &mut tmp, &mut my);
        for i in 0..n {
            prod[i] = x[i] * x[i];
        }
        blur(&prod, width, height, &k, &mut tmp, &mut sxx);
        for i in 0..n {
            prod[i] = y[i] * y[i];
        }
        blur(&prod, width, height, &k, &mut tmp, &mut syy);
        for i in 0..n {
            prod[i] = x[i] * y[i];
        }
        blur(&prod, width, height, &k, &mut tmp, &mut sxy);
        let mut sum = 0.0;
        let mut count = 0.0;
        for yy in RADIUS..height - RADIUS {
            for xx in RADIUS..width - RADIUS {
                let i = yy * width + xx;
                let (ux, uy) = (mx[i], my[i]);
                let vx = sxx[i] - ux * ux;
                let vy = syy[i] - uy * uy;
                let cxy = sxy[i] - ux * uy;
                sum += ((2.0 * ux * uy + c1) * (2.0 * cxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2));
                count += 1.0;
            }
        }
        total += sum / count;
    }
    Ok(total / 3.0)
}

/// Flicker of a sequence: RMS over frames of the second temporal difference of the per-frame
/// channel means (gray levels), averaged over channels. Needs at least 3 frames (0 otherwise).
pub fn flicker<'a>(frames: impl IntoIterator<Item = &'a [u8]>) -> f64 {
    let means: Vec<[f64; 3]> = frames
        .into_iter()
        .map(|f| {
            let n = (f.len() / 3).max(1) as f64;
            let mut s = [0.0; 3];
            for px in f.chunks_exact(3) {
                for c in 0..3 {
                    s[c] += px[c] as f64;
                }
            }
            s.map(|v| v / n)
        })
        .collect();
    if means.len() < 3 {
        return 0.0;
    }
    let mut acc = 0.0;
    for t in 1..means.len() - 1 {
        for c in 0..3 {
            let d = means[t][c] - 0.5 * (means[t - 1][c] + means[t + 1][c]);
            acc += d * d;
        }
    }
    (acc / (3.0 * (means.len() - 2) as f64)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_and_constant() {
        let a: Vec<u8> = (0..16 * 16 * 3).map(|i| (i * 7 % 256) as u8).collect();
        assert_eq!(psnr(&a, &a, 16, 16).unwrap(), f64::INFINITY);
        assert!((ssim(&a, &a, 16, 16).unwrap() - 1.0).abs() < 1e-12);
        let mut b = a.clone();
        b[0] = b[0].wrapping_add(16);
        let p = psnr(&a, &b, 16, 16).unwrap();
        assert!((p - 10.0 * (255.0f64.powi(2) / (256.0 / 768.0)).log10()).abs() < 1e-9);
        assert!(ssim(&a, &a[..10], 16, 16).is_err());
        // cSNR: the truth's own mean scores 0 dB
        let mean = (a.iter().map(|v| *v as f64).sum::<f64>() / a.len() as f64).round() as u8;
        let flat = vec![mean; a.len()];
        assert!(contrast_snr(&flat, &a, 16, 16).unwrap().abs() < 0.01);
    }

    #[test]
    fn flicker_ignores_drift_and_sees_jumps() {
        let frame = |v: u8| vec![v; 30];
        let drift: Vec<Vec<u8>> = (0..10).map(|t| frame(50 + 3 * t as u8)).collect();
        assert!(flicker(drift.iter().map(|f| f.as_slice())) < 1e-9);
        let jumpy: Vec<Vec<u8>> = (0..10).map(|t| frame(if t % 2 == 0 { 50 } else { 60 })).collect();
        assert!((flicker(jumpy.iter().map(|f| f.as_slice())) - 10.0).abs() < 1e-9);
    }
}
