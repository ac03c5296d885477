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
//!   color right (docs/evaluation.md). Var is taken per channel about the
//!   channel's own mean: underwater frames are strongly tinted, and a variance about the gray
//!   mean would credit a flat image of the right tint with several dB of "contrast".
//! - [`ChannelAffineFit`]: the best global per-channel affine color map of one set of frames to
//!   another (least squares), the oracle bound on any global color correction.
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

/// Per-channel gains `g` that minimise Σ (g_c·estimate − truth)² over the pixels of columns
/// `columns` (RGB8, `width × height`): the exposure of `truth` relative to `estimate`. A
/// channel the estimate leaves black there keeps gain 1.
pub fn fit_channel_gains(
    estimate: &[u8],
    truth: &[u8],
    width: usize,
    height: usize,
    columns: std::ops::Range<usize>,
) -> Result<[f64; 3], SizeMismatch> {
    check(estimate, truth, width, height)?;
    let (mut et, mut ee) = ([0f64; 3], [0f64; 3]);
    for (i, (e, t)) in estimate.chunks_exact(3).zip(truth.chunks_exact(3)).enumerate() {
        if columns.contains(&(i % width)) {
            for c in 0..3 {
                et[c] += e[c] as f64 * t[c] as f64;
                ee[c] += e[c] as f64 * e[c] as f64;
            }
        }
    }
    Ok(std::array::from_fn(|c| if ee[c] > 0.0 { et[c] / ee[c] } else { 1.0 }))
}

/// The best global per-channel affine color map `truth ≈ gain_c·estimate + offset_c`, by least
/// squares over every pixel of every pair added: the oracle that bounds any global color
/// correction of `estimate` (issue 10's protocol). Values are gray levels.
#[derive(Debug, Clone, Default)]
pub struct ChannelAffineFit {
    n: f64,
    sx: [f64; 3],
    sy: [f64; 3],
    sxx: [f64; 3],
    sxy: [f64; 3],
}

impl ChannelAffineFit {
    /// Adds the pixels of one pair of RGB8 images (`width × height`).
    pub fn add(&mut self, estimate: &[u8], truth: &[u8], width: usize, height: usize) -> Result<(), SizeMismatch> {
        check(estimate, truth, width, height)?;
        for (e, t) in estimate.chunks_exact(3).zip(truth.chunks_exact(3)) {
            for c in 0..3 {
                let (x, y) = (e[c] as f64, t[c] as f64);
                self.sx[c] += x;
                self.sy[c] += y;
                self.sxx[c] += x * x;
                self.sxy[c] += x * y;
            }
        }
        self.n += (width * height) as f64;
        Ok(())
    }

    /// Per channel `[gain, offset]` (offset in gray levels); a channel the estimate leaves
    /// constant gets gain 0 and the truth's mean, none added gives the identity.
    pub fn solve(&self) -> [[f64; 2]; 3] {
        std::array::from_fn(|c| {
            if self.n == 0.0 {
                return [1.0, 0.0];
            }
            let (mx, my) = (self.sx[c] / self.n, self.sy[c] / self.n);
            let var = self.sxx[c] / self.n - mx * mx;
            let cov = self.sxy[c] / self.n - mx * my;
            let gain = if var > 1e-9 { cov / var } else { 0.0 };
            [gain, my - gain * mx]
        })
    }
}

/// `estimate` mapped by per-channel `[gain, offset]` ([`ChannelAffineFit::solve`]) into `out`,
/// rounded and clamped to gray levels; `out` is resized to match.
pub fn apply_channel_affine(estimate: &[u8], coefficients: &[[f64; 2]; 3], out: &mut Vec<u8>) {
    out.clear();
    out.extend(estimate.chunks_exact(3).flat_map(|px| {
        std::array::from_fn::<u8, 3, _>(|c| {
            (coefficients[c][0] * px[c] as f64 + coefficients[c][1]).round().clamp(0.0, 255.0) as u8
        })
    }));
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

/// Contrast SNR in dB of `estimate` against `truth` (RGB): 10·log10(Var(truth) / MSE), with
/// Var the mean over channels of each channel's variance about its own mean, so that a flat
/// image of the truth's mean color scores 0 dB.
pub fn contrast_snr(estimate: &[u8], truth: &[u8], width: usize, height: usize) -> Result<f64, SizeMismatch> {
    check(estimate, truth, width, height)?;
    let n = truth.len() as f64;
    let mut mean = [0f64; 3];
    for px in truth.chunks_exact(3) {
        for c in 0..3 {
            mean[c] += px[c] as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n / 3.0);
    let var =
        truth.chunks_exact(3).map(|px| (0..3).map(|c| (px[c] as f64 - mean[c]).powi(2)).sum::<f64>()).sum::<f64>() / n;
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
    let (mut mx, mut my, mut sxx, mut syy, mut sxy) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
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
    let mut f = Flicker::default();
    frames.into_iter().for_each(|frame| f.push(frame));
    f.value()
}

/// [`flicker`] of a stream, one frame at a time (no frames kept).
#[derive(Debug, Clone, Default)]
pub struct Flicker {
    last: [Option<[f64; 3]>; 2],
    sum_squares: f64,
    terms: usize,
}

impl Flicker {
    /// Adds the next RGB frame.
    pub fn push(&mut self, rgb: &[u8]) {
        let n = (rgb.len() / 3).max(1) as f64;
        let mut s = [0.0; 3];
        for px in rgb.chunks_exact(3) {
            for c in 0..3 {
                s[c] += px[c] as f64;
            }
        }
        let next = s.map(|v| v / n);
        if let [Some(prev), Some(cur)] = self.last {
            for ((p, c), n) in prev.iter().zip(&cur).zip(&next) {
                let d = c - 0.5 * (p + n);
                self.sum_squares += d * d;
            }
            self.terms += 1;
        }
        self.last = [self.last[1], Some(next)];
    }

    /// The flicker so far (0 before 3 frames).
    pub fn value(&self) -> f64 {
        if self.terms == 0 { 0.0 } else { (self.sum_squares / (3.0 * self.terms as f64)).sqrt() }
    }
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
        // cSNR: a flat image of the truth's mean color scores 0 dB, also for a tinted truth
        let tinted: Vec<u8> = a.iter().enumerate().map(|(i, v)| if i % 3 == 2 { 200 + v / 8 } else { v / 4 }).collect();
        let mean: [f64; 3] =
            std::array::from_fn(|c| tinted.iter().skip(c).step_by(3).map(|v| *v as f64).sum::<f64>() / 256.0);
        let flat: Vec<u8> = (0..256).flat_map(|_| mean.map(|m| m.round() as u8)).collect();
        assert!(contrast_snr(&flat, &tinted, 16, 16).unwrap().abs() < 0.05);
        let half: Vec<u8> = tinted.iter().zip(&flat).map(|(t, f)| ((*t as u16 + *f as u16) / 2) as u8).collect();
        assert!((contrast_snr(&half, &tinted, 16, 16).unwrap() - 6.0).abs() < 0.3);
    }

    #[test]
    fn channel_affine_fit_recovers_gain_and_offset_over_several_images() {
        let (w, h) = (8, 4);
        let a: Vec<u8> = (0..w * h * 3).map(|i| (20 + i * 5 % 150) as u8).collect();
        let b: Vec<u8> = a.iter().map(|v| 200 - v).collect();
        let map = |x: &[u8]| -> Vec<u8> {
            x.iter()
                .enumerate()
                .map(|(i, v)| ([1.2, 0.5, 1.0][i % 3] * *v as f64 + [-10.0, 30.0, 0.0][i % 3]).round() as u8)
                .collect()
        };
        let mut fit = ChannelAffineFit::default();
        fit.add(&a, &map(&a), w, h).unwrap();
        fit.add(&b, &map(&b), w, h).unwrap();
        let k = fit.solve();
        for (c, (g, o)) in [(1.2, -10.0), (0.5, 30.0), (1.0, 0.0)].into_iter().enumerate() {
            assert!((k[c][0] - g).abs() < 0.01 && (k[c][1] - o).abs() < 1.0, "channel {c}: {:?}", k[c]);
        }
        let mut out = Vec::new();
        apply_channel_affine(&a, &k, &mut out);
        assert!(out.iter().zip(map(&a)).all(|(x, y)| x.abs_diff(y) <= 1));
        // a constant channel: its best map is the truth's mean; nothing added: the identity
        let flat = vec![100u8; w * h * 3];
        let mut fit = ChannelAffineFit::default();
        fit.add(&flat, &a, w, h).unwrap();
        let mean_r = a.iter().step_by(3).map(|v| *v as f64).sum::<f64>() / (w * h) as f64;
        assert!((fit.solve()[0][1] - mean_r).abs() < 1e-9 && fit.solve()[0][0] == 0.0);
        assert_eq!(ChannelAffineFit::default().solve(), [[1.0, 0.0]; 3]);
        assert!(fit.add(&flat, &a[..3], w, h).is_err());
    }

    #[test]
    fn channel_gains_recover_an_exposure_from_the_given_columns() {
        let (w, h) = (8, 4);
        let est: Vec<u8> = (0..w * h * 3).map(|i| (40 + i % 97) as u8).collect();
        let mut truth: Vec<u8> =
            est.iter().enumerate().map(|(i, v)| (*v as f64 * [1.2, 0.9, 1.0][i % 3]) as u8).collect();
        // columns 4.. are not looked at
        for (i, v) in truth.iter_mut().enumerate() {
            if (i / 3) % w >= 4 {
                *v = 0;
            }
        }
        let g = fit_channel_gains(&est, &truth, w, h, 0..4).unwrap();
        for (got, want) in g.iter().zip([1.2, 0.9, 1.0]) {
            assert!((got - want).abs() < 0.02, "{g:?}");
        }
        assert_eq!(fit_channel_gains(&vec![0; w * h * 3], &truth, w, h, 0..4).unwrap(), [1.0; 3]);
        assert!(fit_channel_gains(&est, &truth[..9], w, h, 0..4).is_err());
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

/// The three parts of UIQM and their weighted sum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Uiqm {
    /// Colorfulness UICM.
    pub uicm: f64,
    /// Sharpness UISM.
    pub uism: f64,
    /// Contrast UIConM.
    pub uiconm: f64,
    /// 0.0282·UICM + 0.2953·UISM + 3.5753·UIConM.
    pub uiqm: f64,
}

/// UIQM (Panetta et al. 2015) as the widely used published implementation computes it
/// (FUnIE-GAN's `uqim_utils.py`, the one most underwater-enhancement papers report):
/// - UICM: RG = R − G, YB = (R + G)/2 − B; asymmetric α-trimmed means (α = 0.1 each side,
///   with that implementation's start index ⌈αK⌉ + 1), variances about them over all pixels;
///   −0.0268·√(μ²_RG + μ²_YB) + 0.1586·√(σ²_RG + σ²_YB).
/// - UISM: per channel, Sobel magnitude (reflecting borders) scaled to max 255, times the
///   channel; EME over 10×10 blocks, 2/(k1·k2)·Σ log(max/min) (blocks with a zero skipped);
///   weights 0.299, 0.587, 0.144 (sic, as published).
/// - UIConM: over 10×10×3 blocks, −1/(k1·k2)·Σ (max−min)/(max+min)·log((max−min)/(max+min))
///   (that implementation's plain form: its PLIP operators are defined but not used).
///
/// Images smaller than 10×10 give 0 for UISM and UIConM.
pub fn uiqm(rgb: &[u8], width: usize, height: usize) -> Result<Uiqm, SizeMismatch> {
    check(rgb, rgb, width, height)?;
    let n = width * height;
    let ch = |c: usize| -> Vec<f64> { (0..n).map(|i| rgb[i * 3 + c] as f64).collect() };
    let (r, g, b) = (ch(0), ch(1), ch(2));
    // UICM
    let rg: Vec<f64> = r.iter().zip(&g).map(|(r, g)| r - g).collect();
    let yb: Vec<f64> = r.iter().zip(&g).zip(&b).map(|((r, g), b)| (r + g) / 2.0 - b).collect();
    let trimmed_mean = |v: &[f64]| -> f64 {
        let mut s = v.to_vec();
        s.sort_by(|a, b| a.total_cmp(b));
        let k = s.len();
        let tl = (0.1 * k as f64).ceil() as usize;
        let tr = (0.1 * k as f64).floor() as usize;
        let denom = k.saturating_sub(tl + tr);
        let (start, end) = (tl + 1, k - tr);
        if denom == 0 || start >= end {
            return 0.0;
        }
        s[start..end].iter().sum::<f64>() / denom as f64
    };
    let spread = |v: &[f64], mu: f64| v.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / v.len() as f64;
    let (mrg, myb) = (trimmed_mean(&rg), trimmed_mean(&yb));
    let uicm = -0.0268 * (mrg * mrg + myb * myb).sqrt() + 0.1586 * (spread(&rg, mrg) + spread(&yb, myb)).sqrt();
    // UISM
    let (k1, k2) = (width / 10, height / 10);
    let mut uism = 0.0;
    if k1 > 0 && k2 > 0 {
        for (c, lambda) in [(&r, 0.299), (&g, 0.587), (&b, 0.144)] {
            let edges = sobel_magnitude(c, width, height);
            let max = edges.iter().cloned().fold(0.0, f64::max);
            let scale = if max > 0.0 { 255.0 / max } else { 0.0 };
            let map: Vec<f64> = edges.iter().zip(c.iter()).map(|(e, v)| e * scale * v).collect();
            let mut val = 0.0;
            for bx in 0..k1 {
                for by in 0..k2 {
                    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                    for y in by * 10..by * 10 + 10 {
                        for x in bx * 10..bx * 10 + 10 {
                            let v = map[y * width + x];
                            lo = lo.min(v);
                            hi = hi.max(v);
                        }
                    }
                    if lo != 0.0 && hi != 0.0 {
                        val += (hi / lo).ln();
                    }
                }
            }
            uism += lambda * 2.0 / (k1 * k2) as f64 * val;
        }
    }
    // UIConM
    let mut uiconm = 0.0;
    if k1 > 0 && k2 > 0 {
        let mut val = 0.0;
        for bx in 0..k1 {
            for by in 0..k2 {
                let (mut lo, mut hi) = (255u8, 0u8);
                for y in by * 10..by * 10 + 10 {
                    for x in bx * 10..bx * 10 + 10 {
                        for c in 0..3 {
                            let v = rgb[(y * width + x) * 3 + c];
                            lo = lo.min(v);
                            hi = hi.max(v);
                        }
                    }
                }
                let (top, bot) = (hi as f64 - lo as f64, hi as f64 + lo as f64);
                if top != 0.0 && bot != 0.0 {
                    val += (top / bot) * (top / bot).ln();
                }
            }
        }
        uiconm = -1.0 / (k1 * k2) as f64 * val;
    }
    Ok(Uiqm { uicm, uism, uiconm, uiqm: 0.0282 * uicm + 0.2953 * uism + 3.5753 * uiconm })
}

/// Sobel gradient magnitude with half-sample symmetric borders (scipy.ndimage's `reflect`).
fn sobel_magnitude(v: &[f64], w: usize, h: usize) -> Vec<f64> {
    let at = |x: isize, y: isize| v[reflect(y, h) * w + reflect(x, w)];
    let mut out = vec![0.0; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            // derivative along rows (axis 0) smoothed along columns, and the transpose
            let d0 = (at(x - 1, y + 1) + 2.0 * at(x, y + 1) + at(x + 1, y + 1))
                - (at(x - 1, y - 1) + 2.0 * at(x, y - 1) + at(x + 1, y - 1));
            let d1 = (at(x + 1, y - 1) + 2.0 * at(x + 1, y) + at(x + 1, y + 1))
                - (at(x - 1, y - 1) + 2.0 * at(x - 1, y) + at(x - 1, y + 1));
            out[y as usize * w + x as usize] = d0.hypot(d1);
        }
    }
    out
}

/// UCIQE (Yang & Sowmya 2015): 0.4680·σ_c + 0.2745·con_l + 0.2576·μ_s, as the evaluation
/// scripts of most underwater-enhancement papers compute it (the widely copied `getUCIQE` on
/// OpenCV's 8-bit CIELAB): L, a, b are OpenCV's 8-bit Lab values (L·255/100, a + 128, b + 128)
/// divided by 255, chroma = √(a² + b²) of those (offsets included), σ_c its population standard
/// deviation, con_l = L at the 99th minus L at the 1st percentile of the sorted values (indices
/// ⌊0.99·n⌋ and ⌊0.01·n⌋), μ_s the mean of chroma / L (0 where L = 0). Our Lab conversion is
/// floating point rounded to 8 bits, within one level of OpenCV's fixed-point one.
pub fn uciqe(rgb: &[u8], width: usize, height: usize) -> Result<f64, SizeMismatch> {
    check(rgb, rgb, width, height)?;
    let lin = |v: u8| {
        let v = v as f64 / 255.0;
        if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) }
    };
    let f = |t: f64| if t > 0.008856 { t.cbrt() } else { 7.787 * t + 16.0 / 116.0 };
    let n = width * height;
    let mut l8 = Vec::with_capacity(n);
    let mut chroma = Vec::with_capacity(n);
    let mut sat_sum = 0.0;
    for px in rgb.chunks_exact(3) {
        let (r, g, b) = (lin(px[0]), lin(px[1]), lin(px[2]));
        // OpenCV's sRGB→XYZ (D65) matrix and white point
        let x = (0.412453 * r + 0.357580 * g + 0.180423 * b) / 0.950456;
        let y = 0.212671 * r + 0.715160 * g + 0.072169 * b;
        let z = (0.019334 * r + 0.119193 * g + 0.950227 * b) / 1.088754;
        let (fx, fy, fz) = (f(x), f(y), f(z));
        let ll = if y > 0.008856 { 116.0 * fy - 16.0 } else { 903.3 * y };
        let q = |v: f64| v.round().clamp(0.0, 255.0) / 255.0;
        let (lv, av, bv) = (q(ll * 255.0 / 100.0), q(500.0 * (fx - fy) + 128.0), q(200.0 * (fy - fz) + 128.0));
        let c = (av * av + bv * bv).sqrt();
        sat_sum += if lv != 0.0 { c / lv } else { 0.0 };
        l8.push(lv);
        chroma.push(c);
    }
    let mean_c = chroma.iter().sum::<f64>() / n as f64;
    let sigma_c = (chroma.iter().map(|c| (c - mean_c).powi(2)).sum::<f64>() / n as f64).sqrt();
    l8.sort_by(|a, b| a.total_cmp(b));
    let at = |p: f64| l8[((n as f64 * p) as usize).min(n - 1)];
    let con_l = at(0.99) - at(0.01);
    Ok(0.4680 * sigma_c + 0.2745 * con_l + 0.2576 * sat_sum / n as f64)
}
