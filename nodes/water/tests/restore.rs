//! Restoration on a trained model of the analytic scene.

use uw_enhance::denoise::noise_sigma;
use uw_nerf::synthetic::{trained_on, views};
use uw_water::{Restore, RestoreOptions};

/// `Restore::restore` on a trained model: a frame shot 15 % brighter restores like the frame
/// itself once its exposure is fitted (and brighter without the fit), and the denoising lowers
/// the noise that the inversion amplified.
#[test]
fn restore_takes_out_the_exposure_and_the_amplified_noise() {
    let all = views(8, 48, 36, 1.6);
    let mut t = trained_on(&all, 150);
    let v = &all[3];
    let brighter: Vec<u8> = v.rgb.iter().map(|&x| (x as f32 * 1.15).round().min(255.0) as u8).collect();
    let mean_abs =
        |a: &[u8], b: &[u8]| a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len() as f64;
    let mut restore = |rgb: &[u8], options: RestoreOptions| t.restore(rgb, &v.pose, &v.intrinsics, &options).unwrap();
    let fitted = RestoreOptions { denoise: 0.0, ..Default::default() };
    let plain = RestoreOptions { exposure: false, denoise: 0.0, ..Default::default() };
    let (a, b) = (restore(&v.rgb, fitted), restore(&brighter, fitted));
    let ratio = b.exposure_gain / a.exposure_gain;
    assert!((ratio - 1.15).abs() < 0.03, "gains {} and {}", a.exposure_gain, b.exposure_gain);
    let (pa, pb) = (restore(&v.rgb, plain), restore(&brighter, plain));
    assert_eq!((pa.exposure_gain, pb.exposure_gain), (1.0, 1.0));
    let (with_fit, without) = (mean_abs(&a.rgb, &b.rgb), mean_abs(&pa.rgb, &pb.rgb));
    assert!(
        with_fit < 0.3 * without,
        "brighter frame restored {with_fit:.2} levels off with the fit, {without:.2} without"
    );

    // sensor noise (±8 levels, deterministic): the denoised restoration is smoother
    let mut state = 12345u64;
    let noisy: Vec<u8> = v
        .rgb
        .iter()
        .map(|&x| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (x as i32 + ((state >> 33) % 17) as i32 - 8).clamp(0, 255) as u8
        })
        .collect();
    let raw = restore(&noisy, fitted);
    let smooth = restore(&noisy, RestoreOptions::default());
    let (w, h) = (v.intrinsics.width as usize, v.intrinsics.height as usize);
    for c in 0..3 {
        let plane: Vec<f32> = smooth.rgb.iter().skip(c).step_by(3).map(|&x| x as f32 / 255.0).collect();
        let after = noise_sigma(&plane, w, h);
        assert!(raw.noise_sigma[c] > 0.0, "{:?}", raw.noise_sigma);
        assert!(after < 0.7 * raw.noise_sigma[c], "channel {c}: noise {} before, {after} after", raw.noise_sigma[c]);
    }
}
