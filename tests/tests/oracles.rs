//! Our image algorithms against published implementations: CLAHE against OpenCV
//! (opencv-python-headless), SSIM and PSNR against scikit-image.
use std::ffi::OsStr;

use uw_enhance::clahe::{Clahe, ClaheParams};
use uw_tests::run_python;

/// A deterministic gray test image with texture, gradients and flat areas.
fn gray(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..w * h)
        .map(|i| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let base = 90.0 + 40.0 * (x / w as f64) + 25.0 * (y * 0.21).sin() * (x * 0.13).cos();
            let noise = ((s >> 33) % 9) as f64 - 4.0;
            let flat = if x < w as f64 / 5.0 && y < h as f64 / 4.0 { 0.0 } else { 1.0 };
            (base * flat + 30.0 * (1.0 - flat) + noise * flat).clamp(0.0, 255.0) as u8
        })
        .collect()
}

#[test]
fn clahe_matches_opencv_within_one_level() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (64, 48, 8, 8, 2.0),
        (100, 75, 8, 8, 2.0), // not divisible: OpenCV pads by reflection
        (96, 64, 8, 8, 2.0),  // width divides, height does not... and vice versa below
        (97, 64, 4, 4, 3.0),
        (320, 240, 4, 4, 2.0),  // the paper's 4×4 grid
        (640, 360, 8, 8, 40.0), // almost no clipping
        (3, 7, 8, 8, 2.0),
        (2, 2, 8, 8, 2.0),
        (1, 1, 8, 8, 2.0),
        (33, 17, 3, 5, 1.0),
    ];
    for (i, &(w, h, tx, ty, clip)) in cases.iter().enumerate() {
        let src = gray(w, h, i as u64);
        let input = dir.path().join(format!("in{i}.png"));
        let output = dir.path().join(format!("out{i}.png"));
        image::GrayImage::from_raw(w as u32, h as u32, src.clone()).unwrap().save(&input).unwrap();
        let (clip_s, tx_s, ty_s) = (clip.to_string(), tx.to_string(), ty.to_string());
        run_python(
            "opencv_clahe.py",
            &[input.as_os_str(), output.as_os_str(), OsStr::new(&clip_s), OsStr::new(&tx_s), OsStr::new(&ty_s)],
        );
        let reference = image::open(&output).unwrap().to_luma8().into_raw();
        let mut ours = vec![0; w * h];
        Clahe::new().apply(&ClaheParams { tiles_x: tx, tiles_y: ty, clip_limit: clip }, &src, w, h, &mut ours, 1.0);
        let worst = ours.iter().zip(&reference).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        let off = ours.iter().zip(&reference).filter(|(a, b)| a != b).count();
        assert!(
            worst <= 1,
            "{w}x{h} tiles {tx}x{ty} clip {clip}: worst difference {worst} levels ({off} pixels differ)"
        );
    }
}

#[test]
fn ssim_and_psnr_match_scikit_image() {
    let dir = tempfile::tempdir().unwrap();
    for (i, &(w, h)) in [(64usize, 48usize), (37, 23), (11, 11)].iter().enumerate() {
        let a: Vec<u8> = (0..3).flat_map(|_| gray(w, h, 10 + i as u64)).collect::<Vec<u8>>();
        // interleave three different planes into RGB
        let planes = [gray(w, h, 1), gray(w, h, 2), gray(w, h, 3)];
        let rgb_a: Vec<u8> = (0..w * h).flat_map(|p| [planes[0][p], planes[1][p], planes[2][p]]).collect();
        let rgb_b: Vec<u8> = rgb_a
            .iter()
            .enumerate()
            .map(|(k, v)| v.saturating_add((k * 31 % 23) as u8).saturating_sub(a[k % a.len()] % 7))
            .collect();
        let (pa, pb) = (dir.path().join(format!("a{i}.png")), dir.path().join(format!("b{i}.png")));
        image::RgbImage::from_raw(w as u32, h as u32, rgb_a.clone()).unwrap().save(&pa).unwrap();
        image::RgbImage::from_raw(w as u32, h as u32, rgb_b.clone()).unwrap().save(&pb).unwrap();
        let out = run_python("skimage_ssim.py", &[pa.as_os_str(), pb.as_os_str()]);
        let text = String::from_utf8_lossy(&out.stdout);
        let v: Vec<f64> = text.split_whitespace().map(|s| s.parse().unwrap()).collect();
        let ssim = uw_metrics::ssim(&rgb_a, &rgb_b, w, h).unwrap();
        let psnr = uw_metrics::psnr(&rgb_a, &rgb_b, w, h).unwrap();
        assert!((ssim - v[0]).abs() < 1e-6, "{w}x{h}: ssim {ssim} vs scikit-image {}", v[0]);
        assert!((psnr - v[1]).abs() < 1e-6, "{w}x{h}: psnr {psnr} vs scikit-image {}", v[1]);
    }
}

#[test]
fn sharpness_matches_opencv_laplacian_over_squared_mean() {
    let dir = tempfile::tempdir().unwrap();
    let data = uw_tests::workspace_root().join("tests/data");
    let mut paths = vec![data.join("underwater_160x120.png"), data.join("clean_160x120.png")];
    for (i, &(w, h)) in [(37usize, 23usize), (1, 9), (9, 1), (2, 2), (1, 1)].iter().enumerate() {
        let planes = [gray(w, h, 40 + i as u64), gray(w, h, 50 + i as u64), gray(w, h, 60 + i as u64)];
        let rgb: Vec<u8> = (0..w * h).flat_map(|p| [planes[0][p], planes[1][p], planes[2][p]]).collect();
        let p = dir.path().join(format!("s{i}.png"));
        image::RgbImage::from_raw(w as u32, h as u32, rgb).unwrap().save(&p).unwrap();
        paths.push(p);
    }
    let args: Vec<&OsStr> = paths.iter().map(|p| p.as_os_str()).collect();
    let out = run_python("opencv_sharpness.py", &args);
    let reference: Vec<f64> = String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim().parse().unwrap()).collect();
    assert_eq!(reference.len(), paths.len());
    let mut gray_buf = Vec::new();
    for (p, r) in paths.iter().zip(reference) {
        let img = image::open(p).unwrap().to_rgb8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let ours = uw_keyframe::sharpness::sharpness(img.as_raw(), w, h, &mut gray_buf);
        let rel = (ours - r).abs() / r.abs().max(1e-12);
        assert!(rel < 1e-6 || (ours - r).abs() < 1e-9, "{}: {ours} vs OpenCV {r}", p.display());
    }
}

/// The restoration report's oracle (the best global per-channel affine map of the raw frames to
/// the truth) and its scores, against `restoration_scores.py` (numpy's least squares,
/// scikit-image's SSIM) on a real underwater test image and its water-free truth.
#[test]
fn affine_oracle_matches_numpy_and_scikit_image() {
    let data = uw_tests::workspace_root().join("tests/data");
    let dir = tempfile::tempdir().unwrap();
    let (truth_dir, raw_dir) = (dir.path().join("truth"), dir.path().join("raw"));
    let load = |name: &str| image::open(data.join(name)).unwrap().into_rgb8();
    let (truth, raw) = (load("clean_160x120.png"), load("underwater_160x120.png"));
    // two frames: the image and its mirror, so the fit pools pixels over frames
    let frames = [
        (raw.clone(), truth.clone()),
        (image::imageops::flip_horizontal(&raw), image::imageops::flip_horizontal(&truth)),
    ];
    for (d, pick) in [(&truth_dir, 1), (&raw_dir, 0)] {
        std::fs::create_dir_all(d).unwrap();
        for (i, f) in frames.iter().enumerate() {
            [&f.0, &f.1][pick].save(d.join(format!("frame_{i:04}.png"))).unwrap();
        }
    }
    let out = run_python("restoration_scores.py", &[truth_dir.as_os_str(), raw_dir.as_os_str()]);
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let row = |name: &str| -> Vec<f64> {
        let line = text.lines().find(|l| l.starts_with(name)).unwrap_or_else(|| panic!("{name}: {text}"));
        line[name.len()..].split_whitespace().map(|v| v.parse().unwrap()).collect()
    };
    let theirs_coef: Vec<f64> = text
        .lines()
        .next()
        .and_then(|l| l.split_once("):"))
        .map(|(_, c)| {
            c.split(|ch: char| !(ch.is_ascii_digit() || ch == '.' || ch == '-'))
                .filter_map(|v| v.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    assert_eq!(theirs_coef.len(), 6, "{text}");

    let (w, h) = (truth.width() as usize, truth.height() as usize);
    let mut fit = uw_metrics::ChannelAffineFit::default();
    for (r, t) in &frames {
        fit.add(r.as_raw(), t.as_raw(), w, h).unwrap();
    }
    let ours = fit.solve();
    for c in 0..3 {
        assert!((ours[c][0] - theirs_coef[2 * c]).abs() < 1e-3, "gain {c}: {ours:?} vs {theirs_coef:?}");
        assert!((ours[c][1] / 255.0 - theirs_coef[2 * c + 1]).abs() < 1e-3, "offset {c}: {ours:?} vs {theirs_coef:?}");
    }
    let mean = |f: &dyn Fn(&[u8], &[u8]) -> f64| -> [f64; 2] {
        let mut corrected = Vec::new();
        let (mut raw_sum, mut fit_sum) = (0.0, 0.0);
        for (r, t) in &frames {
            uw_metrics::apply_channel_affine(r.as_raw(), &ours, &mut corrected);
            raw_sum += f(r.as_raw(), t.as_raw());
            fit_sum += f(&corrected, t.as_raw());
        }
        [raw_sum / 2.0, fit_sum / 2.0]
    };
    let ssim = mean(&|a, b| uw_metrics::ssim(a, b, w, h).unwrap());
    let psnr = mean(&|a, b| uw_metrics::psnr(a, b, w, h).unwrap());
    let csnr = mean(&|a, b| uw_metrics::contrast_snr(a, b, w, h).unwrap());
    let (raw_row, oracle_row) = (row("raw"), row("oracle affine"));
    // raw: the same 8-bit images on both sides (the script prints 4 and 2 decimals); the
    // oracle: ours is rounded to 8 bits
    assert!((ssim[0] - raw_row[0]).abs() < 6e-5 && (psnr[0] - raw_row[1]).abs() < 6e-3, "{ssim:?} {psnr:?}: {text}");
    assert!((csnr[0] - raw_row[2]).abs() < 6e-3, "cSNR {csnr:?}: {text}");
    assert!((ssim[1] - oracle_row[0]).abs() < 2e-3, "SSIM {ssim:?}: {text}");
    assert!(
        (psnr[1] - oracle_row[1]).abs() < 0.05 && (csnr[1] - oracle_row[2]).abs() < 0.05,
        "{psnr:?} {csnr:?}: {text}"
    );
    assert!(psnr[1] > psnr[0] + 1.0, "the oracle corrects the tint: {psnr:?}");
}

/// Total-variation denoising (restored frames) against scikit-image's `denoise_tv_chambolle`
/// on textured planes with noise, at the weights restoration uses and beyond.
#[test]
fn tv_denoising_matches_scikit_image() {
    use uw_enhance::denoise::TvDenoiser;
    let dir = tempfile::tempdir().unwrap();
    let mut tv = TvDenoiser::new();
    for (i, &(w, h, weight)) in
        [(64usize, 48usize, 0.02f32), (97, 61, 0.05), (160, 120, 0.2), (5, 3, 0.1)].iter().enumerate()
    {
        let plane: Vec<f32> = gray(w, h, 10 + i as u64).iter().map(|&v| v as f32 / 255.0).collect();
        let input = dir.path().join(format!("tv{i}.f32"));
        let output = dir.path().join(format!("tv{i}_out.f32"));
        std::fs::write(&input, plane.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
        let (ws, hs, weight_s) = (w.to_string(), h.to_string(), weight.to_string());
        run_python(
            "skimage_tv.py",
            &[input.as_os_str(), output.as_os_str(), OsStr::new(&ws), OsStr::new(&hs), OsStr::new(&weight_s)],
        );
        let reference: Vec<f32> = std::fs::read(&output)
            .unwrap()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        assert_eq!(reference.len(), w * h);
        let mut ours = vec![0.0; w * h];
        let iterations = tv.denoise(&plane, w, h, weight, &mut ours);
        assert!(iterations > 0);
        let worst = ours.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let changed = plane.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(changed > 0.01, "{w}x{h}: the reference hardly changed the plane ({changed})");
        assert!(
            worst < 1e-3,
            "{w}x{h} weight {weight}: worst difference {worst} (denoising moved values by up to {changed})"
        );
    }
}
