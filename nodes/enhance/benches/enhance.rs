//! Speed of the enhancement chain on 1280×720 rgb8 frames (target: ≤ 33 ms per frame with
//! temporal state on 2 cores), and of CLAHE with its color conversions alone.
use divan::Bencher;
use uw_enhance::clahe::{Clahe, ClaheParams};
use uw_enhance::{EnhanceConfig, Enhancer};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    divan::main();
}

const W: usize = 1280;
const H: usize = 720;

/// A hazy blue-green frame with texture, like the synthetic dives.
fn frame(t: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(W * H * 3);
    for y in 0..H {
        for x in 0..W {
            let tex = (((x + 3 * t) as f32 * 0.05).sin() * ((y as f32) * 0.07).cos() * 0.5 + 0.5) * 0.6
                + ((x * 7 + y * 13 + t) % 17) as f32 / 17.0 * 0.4;
            let depth = 0.4 + 0.6 * y as f32 / H as f32;
            v.push((20.0 + 40.0 * tex * depth) as u8);
            v.push((70.0 + 70.0 * tex * depth) as u8);
            v.push((90.0 + 60.0 * tex * depth) as u8);
        }
    }
    v
}

/// The chain over a rotating set of frames (so temporal state sees changing input).
fn run_chain(bencher: Bencher, config: EnhanceConfig) {
    let frames: Vec<Vec<u8>> = (0..4).map(frame).collect();
    let mut e = Enhancer::new(config).unwrap();
    let mut out = vec![0u8; W * H * 3];
    let mut t = 0;
    bencher.bench_local(|| {
        t = (t + 1) % frames.len();
        e.enhance(&frames[t], W, H, &mut out).unwrap();
    });
}

#[divan::bench]
fn chain_temporal_1280x720(bencher: Bencher) {
    run_chain(bencher, EnhanceConfig::default());
}

#[divan::bench]
fn chain_per_frame_1280x720(bencher: Bencher) {
    run_chain(bencher, EnhanceConfig { temporal: false, ..Default::default() });
}

/// CLAHE on lightness with the color conversions around it (what OpenCV's
/// RGB→LAB→CLAHE(L)→RGB does): the chain with color correction and Retinex off.
#[divan::bench]
fn clahe_with_color_conversion_1280x720(bencher: Bencher) {
    let src = frame(0);
    let cfg = EnhanceConfig { temporal: false, color_correction: false, retinex: false, ..Default::default() };
    let mut e = Enhancer::new(cfg).unwrap();
    let mut out = vec![0u8; W * H * 3];
    bencher.bench_local(|| e.enhance(&src, W, H, &mut out).unwrap());
}

#[divan::bench]
fn clahe_only_gray_1280x720(bencher: Bencher) {
    let src: Vec<u8> = frame(0).chunks(3).map(|p| p[1]).collect();
    let mut dst = vec![0u8; W * H];
    let mut c = Clahe::new();
    let p = ClaheParams { tiles_x: 8, tiles_y: 8, clip_limit: 2.0 };
    bencher.bench_local(|| c.apply(&p, &src, W, H, &mut dst, 1.0));
}

/// One channel of a restored frame: noise estimate and TV denoising at twice it (what
/// `uwrecon restore` does per channel), at the bundled dive's 320×240 and at 1280×720.
fn tv_denoise(bencher: Bencher, w: usize, h: usize) {
    use uw_enhance::denoise::{TvDenoiser, noise_sigma};
    let src: Vec<f32> = frame(0).chunks_exact(3).take(w * h).map(|p| p[0] as f32 / 255.0).collect();
    let mut out = vec![0.0f32; w * h];
    let mut tv = TvDenoiser::new();
    bencher.bench_local(|| {
        let sigma = noise_sigma(&src, w, h);
        tv.denoise(&src, w, h, 2.0 * sigma, &mut out)
    });
}

#[divan::bench]
fn tv_denoise_channel_320x240(bencher: Bencher) {
    tv_denoise(bencher, 320, 240);
}

#[divan::bench]
fn tv_denoise_channel_1280x720(bencher: Bencher) {
    tv_denoise(bencher, W, H);
}
