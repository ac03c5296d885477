//! Throughput of the CPU backend, beside the machine's floors.
//!
//! - `train_step`: one training step on the analytic scene (33 views of 160×120, warmed up);
//!   items are samples through encoding + both MLPs + backward (+ Adam and the occupancy update
//!   amortized), from the samples the warm-up steps took.
//! - `train_step_no_medium`: the same with `medium: false` (the water medium's cost per sample).
//! - `composite_forward_backward`: compositing alone, with and without the medium.
//! - `render_160x120`: one view; items are rays.
//! - `gpu_train_step`, `gpu_render_160x120`: the same on the GPU backend (the best adapter:
//!   lavapipe where there is no GPU), each step waited for; skipped without an adapter.
//!   `gpu_train_step` first prints where a step's time goes, kernel by kernel.
//! - `encode_hash_grid`, `mlp_forward_backward`: the two halves of a sample's work.
//! - `floor_sgemm_*`: FLOP/s of the matrix products at the MLP shapes (items = FLOPs);
//!   `floor_memory_copy`: memory bandwidth (bytes read + written) on 256 MiB.
use divan::counter::{BytesCount, ItemsCount};
use uw_nerf::model::{Activations, DENSITY_OUT};
use uw_nerf::real::{Mat, MatMut, Real};
use uw_nerf::synthetic::views;
use uw_nerf::{BackendChoice, KeyframeImage, NerfConfig, Trainer};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    divan::main();
}

fn warm_trainer() -> (Trainer, usize) {
    warm_trainer_with(NerfConfig::default())
}

fn warm_trainer_with(config: NerfConfig) -> (Trainer, usize) {
    warm_trainer_on(config, BackendChoice::Cpu, 40).expect("the CPU backend")
}

/// A trainer on `backend` after `steps` steps, and the samples of its last step.
fn warm_trainer_on(
    config: NerfConfig,
    backend: BackendChoice,
    steps: usize,
) -> Result<(Trainer, usize), uw_nerf::NerfError> {
    let all = views(33, 160, 120, 4.0);
    let mut t = Trainer::on(config, backend)?;
    for v in &all {
        t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).expect("valid view");
    }
    for _ in 0..steps {
        t.step()?;
    }
    let last = t.flush()?;
    Ok((t, last.samples / last.steps.max(1) as usize))
}

fn warm_gpu_trainer() -> Option<(Trainer, usize)> {
    // fewer warm-up steps than on the CPU: lavapipe takes seconds per step
    match warm_trainer_on(NerfConfig::default(), BackendChoice::Gpu, 10) {
        Ok(t) => {
            eprintln!("GPU backend: {}", t.0.backend_description());
            Some(t)
        }
        Err(e) => {
            eprintln!("no GPU backend ({e}): GPU benchmarks skipped");
            None
        }
    }
}

/// Prints a step of the warm trainer's rays on a GPU backend of its own, kernel by kernel.
fn print_kernel_times(t: &Trainer) {
    use uw_nerf::backend::{AdamStep, LossWeights, RayBatch};
    use uw_nerf::gpu::{AdapterFilter, GpuBackend, GpuContext};
    let Ok(ctx) = GpuContext::new(AdapterFilter::Any) else { return };
    let Ok(mut gpu) = GpuBackend::new(ctx, t.config().model().expect("model"), 0) else { return };
    let mut rng = uw_common::Rng::new(5, 0);
    let mut rays = RayBatch::default();
    let origin = t.origin().expect("keyframes");
    for _ in 0..2048 {
        let kf = &t.keyframes()[rng.below(t.keyframes().len() as u64) as usize];
        let cam = uw_nerf::camera::Camera::from_pose(&kf.pose, &origin);
        let (w, h) = (kf.intrinsics.width as f64, kf.intrinsics.height as f64);
        rays.origins.push(cam.origin);
        rays.dirs.push(cam.pixel_dir(&kf.intrinsics, rng.range(0.0, w) as f32, rng.range(0.0, h) as f32));
        rays.targets.push([0.3, 0.4, 0.5]);
        rays.jitter.push(rng.uniform_f32());
    }
    let loss = LossWeights { huber_delta: 0.1, transmittance: 0.0, distortion: 0.0 };
    let adam = AdamStep { lr: 1e-3, beta1: 0.9, beta2: 0.99, epsilon: 1e-15, medium_lr_factor: 10.0 };
    for round in 0..2 {
        match gpu.profile_step(&rays, t.occupancy(), &t.config().march, &loss, &adam) {
            Ok(times) if round == 1 => {
                let total: f64 = times.iter().map(|k| k.1).sum();
                eprintln!("GPU step of 2048 rays kernel by kernel ({:.1} ms in all):", 1e3 * total);
                for (name, s) in times {
                    eprintln!("  {name:>16}: {:8.2} ms", 1e3 * s);
                }
            }
            Ok(_) => {}
            Err(e) => eprintln!("profiling the GPU step: {e}"),
        }
    }
}

/// One GPU training step, waited for (items: samples of a step).
#[divan::bench(sample_count = 5, sample_size = 1)]
fn gpu_train_step(bencher: divan::Bencher) {
    let Some((mut t, samples)) = warm_gpu_trainer() else { return };
    print_kernel_times(&t);
    bencher.counter(ItemsCount::new(samples)).bench_local(|| {
        t.step().expect("keyframes present");
        t.flush().expect("the GPU works")
    });
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn gpu_render_160x120(bencher: divan::Bencher) {
    let Some((mut t, _)) = warm_gpu_trainer() else { return };
    let v = &views(33, 160, 120, 4.0)[12];
    bencher.counter(ItemsCount::new(160usize * 120)).bench_local(|| t.render(&v.pose, &v.intrinsics).expect("render"));
}

/// One occupancy update on the GPU, waited for until its estimates are in the host grid
/// (items: the grid's cells).
#[divan::bench(sample_count = 5, sample_size = 1)]
fn gpu_occupancy_update(bencher: divan::Bencher) {
    let Some((mut t, _)) = warm_gpu_trainer() else { return };
    let cells = t.occupancy().cell_count();
    bencher.counter(ItemsCount::new(cells)).bench_local(|| {
        t.update_occupancy().expect("the GPU works");
        t.flush().expect("the GPU works")
    });
}

/// The same on the CPU backend.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn occupancy_update(bencher: divan::Bencher) {
    let (mut t, _) = warm_trainer();
    let cells = t.occupancy().cell_count();
    bencher.counter(ItemsCount::new(cells)).bench_local(|| t.update_occupancy().expect("the CPU works"));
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

/// The same without the keyframe exposures (`train.exposure: false`): their cost per step.
#[divan::bench(sample_count = 20, sample_size = 1)]
fn train_step_no_exposure(bencher: divan::Bencher) {
    let mut config = NerfConfig::default();
    config.train.exposure = false;
    let (mut t, samples) = warm_trainer_with(config);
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
