//! Sharpness of a 1280×720 frame on one core (target ≤ 2.5 ms).
use uw_keyframe::sharpness::{laplacian_variance, sharpness};

fn main() {
    divan::main();
}

const W: usize = 1280;
const H: usize = 720;

fn frame() -> Vec<u8> {
    (0..W * H * 3).map(|i| ((i * 2654435761usize) >> 13) as u8).collect()
}

#[divan::bench]
fn sharpness_rgb_1280x720(bencher: divan::Bencher) {
    let rgb = frame();
    let mut gray = Vec::with_capacity(W * H);
    bencher.bench_local(|| sharpness(divan::black_box(&rgb), W, H, &mut gray));
}

#[divan::bench]
fn laplacian_variance_gray_1280x720(bencher: divan::Bencher) {
    let gray: Vec<u8> = frame()[..W * H].to_vec();
    bencher.bench_local(|| laplacian_variance(divan::black_box(&gray), W, H));
}
