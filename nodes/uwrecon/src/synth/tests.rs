//! Tests of [`super`].
use super::*;

#[test]
fn mount_looks_forward_and_down() {
    let m = camera_mount(SynthConfig::default().camera_pitch_deg);
    let z_axis = m.rotation * Vector3::z();
    assert!(z_axis.x > 0.5 && z_axis.z < -0.7, "{z_axis}");
    let y_axis = m.rotation * Vector3::y();
    assert!(y_axis.z < 0.0, "image down points down: {y_axis}");
    let x_axis = m.rotation * Vector3::x();
    assert!((x_axis - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "image right is base right (−y)");
}

#[test]
fn water_tints_and_dims() {
    let config = SynthConfig { width: 32, height: 24, ..Default::default() };
    let scene = Scene::new(&config);
    let f = render_frame(&scene, &config, &(base_pose(1.0) * camera_mount(SynthConfig::default().camera_pitch_deg)), 0);
    let mean = |img: &image::RgbImage, c: usize| img.pixels().map(|p| p[c] as f64).sum::<f64>() / (32.0 * 24.0);
    // Water removes red and adds blue-green.
    assert!(mean(&f.observed, 0) < 0.6 * mean(&f.clean, 0));
    assert!(mean(&f.observed, 2) > mean(&f.observed, 0));
    assert!(f.depth.iter().all(|d| *d > 0.5 && *d < 10.0), "every ray hits the seabed");
}

#[test]
fn a_camera_pitched_90_degrees_looks_straight_down_with_forward_at_the_top() {
    let m = camera_mount(90.0);
    assert!((m.rotation * Vector3::z() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    assert!((m.rotation * Vector3::y() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12, "image down is backwards");
    assert!(SynthConfig { camera_pitch_deg: 91.0, ..Default::default() }.validate().is_err());
    assert!(SynthConfig { camera_pitch_deg: f64::NAN, ..Default::default() }.validate().is_err());
}

#[test]
fn expected_observation_averages_over_the_odometry_noise() {
    let still =
        SynthConfig { width: 48, height: 32, flicker: 0.0, blur_fraction: 0.0, noise: 0.0, ..Default::default() };
    let scene = Scene::new(&still);
    let cam = base_pose(2.0) * camera_mount(SynthConfig::default().camera_pitch_deg);
    // at the pose itself it is the frame without flicker, blur and noise
    let exact = expected_observation(&scene, &still, &cam, 0, 0);
    assert_eq!(exact, render_frame(&scene, &still, &cam, 0).observed);
    // without odometry noise every draw is the pose itself
    let exact_odom = SynthConfig { odom_noise: (0.0, 0.0), ..still.clone() };
    assert_eq!(expected_observation(&scene, &exact_odom, &cam, 4, 0), exact);
    // with it, the mean over draws is a blurred version: less detail, the same brightness
    let noisy = SynthConfig { odom_noise: (0.03, 0.01), ..still.clone() };
    let mean = expected_observation(&scene, &noisy, &cam, 16, 0);
    let detail = |img: &image::RgbImage| {
        let g = |x: u32, y: u32| img.get_pixel(x, y).0.iter().map(|&v| v as f64).sum::<f64>();
        let (w, h) = img.dimensions();
        let mut s = 0.0;
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                s += (4.0 * g(x, y) - g(x - 1, y) - g(x + 1, y) - g(x, y - 1) - g(x, y + 1)).powi(2);
            }
        }
        s
    };
    assert!(detail(&mean) < 0.7 * detail(&exact), "{} vs {}", detail(&mean), detail(&exact));
    let brightness = |img: &image::RgbImage| img.pixels().map(|p| p[1] as f64).sum::<f64>() / (48.0 * 32.0);
    assert!((brightness(&mean) - brightness(&exact)).abs() < 3.0);
}

#[test]
fn deterministic() {
    let config = SynthConfig { width: 24, height: 16, ..Default::default() };
    let scene = Scene::new(&config);
    let cam = base_pose(2.0) * camera_mount(SynthConfig::default().camera_pitch_deg);
    assert_eq!(render_frame(&scene, &config, &cam, 3).observed, render_frame(&scene, &config, &cam, 3).observed);
    let other = SynthConfig { seed: 2, ..config.clone() };
    assert_ne!(
        render_frame(&Scene::new(&other), &other, &cam, 3).observed,
        render_frame(&scene, &config, &cam, 3).observed
    );
}
