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
fn sharpness_matches_opencv_laplacian_variance() {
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
