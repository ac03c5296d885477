//! Throughput of the CPU backend, beside the machine's floors.
//!
//! - `train_step`: one training step on the analytic scene (33 views of 160×120, warmed up);
//!   items are samples through encoding + both MLPs + backward (+ Adam and the occupancy update
//!   amortized), from the samples the warm-up steps took.
//! - `train_step_no_medium`: the same with `medium: false` (the water medium's cost per sample).
//! - `composite_forward_backward`: compositing alone, with and without the medium.
//! - `render_160x120`: one view; items are rays.
//! - `encode_hash_grid`, `mlp_forward_backward`: the two halves of a sample's work.
//! - `floor_sgemm_*`: FLOP/s of the matrix products at the MLP shapes (items = FLOPs);
//!   `floor_memory_copy`: memory bandwidth (bytes read + written) on 256 MiB.
use divan::counter::{BytesCount, ItemsCount};
use uw_nerf::model::{Activations, DENSITY_OUT};
use uw_nerf::real::{Mat, MatMut, Real};
use uw_nerf::synthetic::views;
use uw_nerf::{KeyframeImage, NerfConfig, Trainer};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    divan::main();
}

fn warm_trainer() -> (Trainer, usize) {
    warm_trainer_with(NerfConfig::default())
}

fn warm_trainer_with(config: NerfConfig) -> (Trainer, usize) {
    let all = views(33, 160, 120, 4.0);
    let mut t = Trainer::new(config).expect("valid config");
    for v in &all {
        t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("valid view");
    }
    let mut samples = 0;
    for _ in 0..40 {
        samples = t.step().expect("keyframes present").samples;
    }
    (t, samples)
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn train_step(bencher: divan::Bencher) {
    let (mut t, samples) = warm_trainer();
    bencher.counter(ItemsCount::new(samples)).bench_local(|| t.step().expect("keyframes present"));
}

/// The same without the water medium (`medium: false`): the medium term's cost per sample.
#[divan::bench(sample_count = 20, sample_size = 1)]
fn train_step_no_medium(bencher: divan::Bencher) {
    let (mut t, samples) = warm_trainer_with(NerfConfig { medium: false, ..Default::default() });
    bencher.counter(ItemsCount::new(samples)).bench_local(|| t.step().expect("keyframes present"));
}

/// Compositing forward + backward of 4096 rays of 64 samples, with a murky medium and clear
/// (items: samples).
#[divan::bench(args = [true, false])]
fn composite_forward_backward(bencher: divan::Bencher, medium: bool) {
    use uw_nerf::composite::{self, Medium};
    let m =
        if medium { Medium { attenuation: [0.4, 0.1, 0.1], backscatter: [0.3, 0.2, 0.1] } } else { Medium::clear() };
    let n = 64;
    let sigma: Vec<f32> = (0..n).map(|i| 0.05 * i as f32).collect();
    let rgb = vec![[0.3f32, 0.5, 0.6]; n];
    let t: Vec<f32> = (0..n).map(|i| 0.5 + 0.05 * i as f32).collect();
    let dt = vec![0.05f32; n];
    let (mut ds, mut drgb) = (vec![0.0f32; n], vec![[0.0f32; 3]; n]);
    let water = [0.1f32, 0.3, 0.4];
    bencher.counter(ItemsCount::new(4096 * n)).bench_local(|| {
        for _ in 0..4096 {
            let out = composite::forward(&sigma, &rgb, &t, &dt, &m, &water, 20.0, 1e-4);
            let g = composite::backward(&sigma, &rgb, &t, &dt, &m, &water, &out, &[0.1; 3], 0.0, &mut ds, &mut drgb);
            divan::black_box(g);
        }
    });
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn render_160x120(bencher: divan::Bencher) {
    let (mut t, _) = warm_trainer();
    let v = &views(33, 160, 120, 4.0)[12];
    bencher.counter(ItemsCount::new(160usize * 120)).bench_local(|| t.render(&v.pose, &v.intrinsics).expect("render"));
}

const N: usize = 16384;

fn positions() -> Vec<[f32; 3]> {
    let mut rng = uw_common::Rng::new(1, 0);
    (0..N).map(|_| [rng.range(0.0, 4.0) as f32, rng.range(-1.5, 1.5) as f32, rng.range(0.0, 0.3) as f32]).collect()
}

#[divan::bench]
fn encode_hash_grid(bencher: divan::Bencher) {
    let cfg = NerfConfig::default();
    let model = cfg.model().expect("model");
    let params = model.init::<f32>(0);
    let pos = positions();
    let mut out = vec![0.0f32; N * model.grid.output_dim()];
    bencher.counter(ItemsCount::new(N)).bench_local(|| model.grid.encode(&params, &pos, &mut out));
}

#[divan::bench]
fn mlp_forward_backward(bencher: divan::Bencher) {
    let cfg = NerfConfig::default();
    let model = cfg.model().expect("model");
    let params = model.init::<f32>(0);
    let pos = positions();
    let dirs = vec![[0.6f32, 0.0, -0.8]; N];
    let mut a = Activations::default();
    model.forward(&params, &pos, &dirs, &mut a);
    let d_sigma = vec![0.01f32; N];
    let d_rgb = vec![[0.01f32; 3]; N];
    let mut grad = vec![0.0f32; model.param_count() - model.density_offset()];
    let mut d_enc = vec![0.0f32; N * model.grid.output_dim()];
    bencher.counter(ItemsCount::new(N)).bench_local(|| {
        model.density.forward(
            &params[model.density_offset()..model.color_offset()],
            &a.enc,
            true,
            N,
            &mut a.dens_hidden,
            &mut a.dens_out,
        );
        model.backward(&params, N, &d_sigma, &d_rgb, &mut a, &mut grad, &mut d_enc);
    });
    let _ = DENSITY_OUT;
}

fn sgemm_flops(bencher: divan::Bencher, k: usize, n: usize) {
    let m = N;
    let a = vec![0.5f32; m * k];
    let b = vec![0.25f32; k * n];
    let mut c = vec![0.0f32; m * n];
    bencher.counter(ItemsCount::new(2 * m * k * n)).bench_local(|| {
        f32::gemm(m, k, n, 1.0, Mat::rows(&a, k), Mat::rows(&b, n), 0.0, MatMut::rows(&mut c, n));
    });
}

#[divan::bench]
fn floor_sgemm_n16384_k64_n64(bencher: divan::Bencher) {
    sgemm_flops(bencher, 64, 64);
}

#[divan::bench]
fn floor_sgemm_n16384_k32_n64(bencher: divan::Bencher) {
    sgemm_flops(bencher, 32, 64);
}

#[divan::bench]
fn floor_memory_copy(bencher: divan::Bencher) {
    let src = vec![1u8; 256 << 20];
    let mut dst = vec![0u8; 256 << 20];
    bencher.counter(BytesCount::new(2usize * (256 << 20))).bench_local(|| dst.copy_from_slice(&src));
}
