//! The GPU backend against the CPU backend, call for call on the same inputs (Mesa's lavapipe
//! in CI). With `UW_REQUIRE_GPU=1` a missing adapter fails these tests instead of skipping them.

use super::*;
use crate::composite::Medium;
use crate::config::{HashGridConfig, NerfConfig, TrainConfig};
use crate::cpu::CpuBackend;
use crate::synthetic::views;
use crate::{KeyframeImage, NerfError, Trainer};
use uw_common::Rng;

fn context(float_atomics: bool) -> Option<GpuContext> {
    match GpuContext::with_options(AdapterFilter::Any, float_atomics) {
        Ok(c) => Some(c),
        Err(e) => {
            if std::env::var("UW_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("UW_REQUIRE_GPU=1 but no GPU context: {e}");
            }
            eprintln!("no GPU adapter ({e}): this GPU test did not run");
            None
        }
    }
}

fn config() -> NerfConfig {
    let mut c = NerfConfig {
        grid: HashGridConfig { levels: 8, log2_table_size: 12, max_resolution: 256.0, ..Default::default() },
        train: TrainConfig { samples_per_step: 8192, min_rays_per_step: 256, max_keyframes: 7, ..Default::default() },
        ..Default::default()
    };
    c.march.far_m = 6.0;
    c.march.max_samples_per_ray = 160;
    c
}

/// [`config`] with `levels` levels of `features` features each.
fn config_with_encoding(levels: usize, features: usize) -> NerfConfig {
    let mut c = config();
    c.grid.levels = levels;
    c.grid.features_per_level = features;
    c
}

/// Exposure slots the fixture's rays use (slot 6 is left unused, ray 7k has none).
const FIXTURE_SLOTS: [bool; 8] = [true, true, true, true, true, false, true, false];

/// A model with varied densities and colors, a murky medium, keyframe exposures, an occupancy
/// grid that skips some space, and rays with targets from a view of the analytic scene.
struct Fixture {
    cfg: NerfConfig,
    model: Model,
    state: BackendState,
    grid: OccupancyGrid,
    rays: RayBatch,
}

fn fixture(n_rays: usize) -> Fixture {
    fixture_with(config(), n_rays)
}

fn fixture_with(cfg: NerfConfig, n_rays: usize) -> Fixture {
    let model = cfg.model().unwrap();
    let mut params = model.init::<f32>(3);
    let mut rng = Rng::new(8, 0);
    for p in &mut params[..model.grid.param_count()] {
        *p = rng.range(-0.5, 0.5) as f32;
    }
    for (i, p) in params[model.medium_offset()..model.exposure_offset()].iter_mut().enumerate() {
        *p = (0.2 + 0.05 * i as f32).ln();
    }
    for p in &mut params[model.exposure_offset()..] {
        *p = rng.range(-0.2, 0.2) as f32;
    }
    let n = params.len();
    let state = BackendState { params, adam_m: vec![0.0; n], adam_v: vec![0.0; n], adam_step: 0 };
    let v = &views(1, 32, 24, 0.0)[0];
    let cam = crate::camera::Camera::from_pose(&v.pose, &v.pose.translation.vector);
    let mut grid = OccupancyGrid::new(cfg.occupancy.clone(), cfg.march.min_step_m);
    grid.cover_frustum(&cam, &v.intrinsics, cfg.march.near_m as f32, cfg.march.far_m as f32);
    let mut cpu = CpuBackend::new(model.clone(), 0);
    cpu.load_state(state.clone()).unwrap();
    grid.update(8, &mut crate::occupancy::UpdateBuffers::default(), |points, sigma| cpu.densities(points, sigma))
        .unwrap();
    assert!(grid.occupied_count() < grid.cell_count(), "the fixture's grid skips nothing");
    let mut rays = RayBatch::default();
    for _ in 0..n_rays {
        let (u, w) = (rng.range(0.0, 32.0) as f32, rng.range(0.0, 24.0) as f32);
        rays.origins.push(cam.origin);
        rays.dirs.push(cam.pixel_dir(&v.intrinsics, u, w));
        let px = (w as usize).min(23) * 32 + (u as usize).min(31);
        rays.targets.push(std::array::from_fn(|k| v.rgb[3 * px + k] as f32 / 255.0));
        rays.jitter.push(rng.uniform_f32());
        let r = rays.slots.len();
        rays.slots.push(if r % 7 == 0 { NO_EXPOSURE } else { [0, 1, 2, 3, 4, 6][r % 6] });
    }
    Fixture { cfg, model, state, grid, rays }
}

fn backends(f: &Fixture, ctx: GpuContext) -> (CpuBackend, GpuBackend) {
    let mut cpu = CpuBackend::new(f.model.clone(), 0);
    cpu.load_state(f.state.clone()).unwrap();
    cpu.set_exposure_slots(&FIXTURE_SLOTS, &[]).unwrap();
    let mut gpu = GpuBackend::new(ctx, f.model.clone(), 0).unwrap();
    gpu.load_state(f.state.clone()).unwrap();
    gpu.set_exposure_slots(&FIXTURE_SLOTS, &[]).unwrap();
    (cpu, gpu)
}

/// The fixture's rays rendered on both backends: per backend the colors, depths and samples
/// evaluated.
#[allow(clippy::type_complexity)]
fn render_both(
    f: &Fixture,
    cpu: &mut CpuBackend,
    gpu: &mut GpuBackend,
    view: MediumView,
    surface: SurfaceDepth,
) -> [(Vec<[f32; 3]>, Vec<f32>, usize); 2] {
    let n = f.rays.len();
    let on = |b: &mut dyn NerfBackend| {
        let (mut rgb, mut depth) = (vec![[0.0; 3]; n], vec![0.0; n]);
        let samples = b.render_rays(&f.rays, &f.grid, &f.cfg.march, view, surface, &mut rgb, &mut depth).unwrap();
        (rgb, depth, samples)
    };
    [on(cpu), on(gpu)]
}

/// ‖a − b‖ / ‖b‖ over a range.
fn relative_difference(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

const ADAM: AdamStep = AdamStep { lr: 1e-3, beta1: 0.9, beta2: 0.99, epsilon: 1e-15, medium_lr_factor: 10.0 };

#[test]
fn every_kernel_is_valid_wgsl() {
    use wgpu::naga;
    for spec in &KERNELS {
        for float_atomics in [false, true] {
            let src = spec.source(float_atomics);
            let module = naga::front::wgsl::parse_str(&src)
                .unwrap_or_else(|e| panic!("{}: {}", spec.name, e.emit_to_string(&src)));
            let caps = naga::valid::Capabilities::default() | naga::valid::Capabilities::SHADER_FLOAT32_ATOMIC;
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {}", spec.name, e.emit_to_string(&src)));
            let entry = module.entry_points.iter().find(|e| e.name == "main");
            assert!(entry.is_some(), "{} has no main", spec.name);
            // binding 0 and one binding per listed buffer, no more
            let bindings = module.global_variables.iter().filter(|(_, v)| v.binding.is_some()).count();
            assert_eq!(bindings, spec.bindings.len() + 1, "{}: bindings", spec.name);
        }
    }
}

#[test]
fn the_config_struct_matches_the_shaders() {
    use wgpu::naga;
    let src = KERNELS[Kernel::DispatchArgs as usize].source(false);
    let module = naga::front::wgsl::parse_str(&src).unwrap();
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (handle, _) = module.types.iter().find(|(_, t)| t.name.as_deref() == Some("Config")).unwrap();
    assert_eq!(layouter[handle].size as usize, std::mem::size_of::<GpuConfig>());
}

/// Constants the shaders repeat by hand have the Rust values.
#[test]
fn the_shader_constants_match_the_rust_ones() {
    use wgpu::naga;
    let parse = |kernel: Kernel| naga::front::wgsl::parse_str(&KERNELS[kernel as usize].source(false)).unwrap();
    let literal = |module: &naga::Module, name: &str| {
        let (_, c) = module.constants.iter().find(|(_, c)| c.name.as_deref() == Some(name)).unwrap();
        module.global_expressions[c.init].clone()
    };
    let value = |module: &naga::Module, name: &str| match literal(module, name) {
        naga::Expression::Literal(naga::Literal::F32(v)) => v,
        e => panic!("{name}: {e:?}"),
    };
    let word = |module: &naga::Module, name: &str| match literal(module, name) {
        naga::Expression::Literal(naga::Literal::U32(v)) => v,
        e => panic!("{name}: {e:?}"),
    };
    let render = parse(Kernel::CompositeRender);
    assert_eq!(value(&render, "MIN_SURFACE_OPACITY"), crate::composite::MIN_SURFACE_OPACITY as f32);
    assert_eq!(value(&render, "SURFACE_LEVEL_STEP"), crate::composite::SURFACE_LEVEL_STEP as f32);
    assert_eq!(word(&render, "SURFACE_LEVELS") as usize, crate::composite::SURFACE_LEVELS);
    assert_eq!(word(&render, "FRONT_LEVEL") as usize, crate::composite::FRONT_LEVEL);
    assert_eq!(word(&render, "RENDER_WATER"), RENDER_WATER);
    assert_eq!(word(&render, "RENDER_FRONT_DEPTH"), RENDER_FRONT_DEPTH);
    assert_eq!(value(&render, "MAX_LOG_DENSITY"), crate::model::MAX_LOG_DENSITY as f32);
    assert_eq!(word(&render, "RAY_DROPPED"), RAY_DROPPED);
    assert_eq!(word(&render, "CTRL_DROPPED") as usize, CTRL_DROPPED);
    assert_eq!(word(&render, "CTRL_EVALUATED") as usize, CTRL_EVALUATED);
    assert_eq!(word(&render, "TILE") as usize, TILE);
    assert_eq!(word(&render, "RAY_STATE_STRIDE") as usize, RAY_STATE_STRIDE);
    assert_eq!(word(&render, "MAX_ENC") as usize, MAX_ENC);
    assert_eq!(word(&render, "MLP_VEC4") as u64, MLP_VEC4);
    // the training kernel's own
    let train = parse(Kernel::CompositeTrain);
    assert_eq!(value(&train, "TRANSMITTANCE_LOSS_SCALE"), crate::composite::TRANSMITTANCE_LOSS_SCALE as f32);
    assert_eq!(value(&train, "DISTORTION_OPACITY_FLOOR"), crate::composite::DISTORTION_OPACITY_FLOOR as f32);
}

#[test]
fn densities_match_the_cpu() {
    let Some(ctx) = context(true) else { return };
    let f = fixture(0);
    let (mut cpu, mut gpu) = backends(&f, ctx);
    let mut rng = Rng::new(4, 0);
    let points: Vec<[f32; 3]> = (0..3000).map(|_| std::array::from_fn(|_| rng.range(-2.0, 2.0) as f32)).collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    cpu.densities(&points, &mut a).unwrap();
    gpu.densities(&points, &mut b).unwrap();
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!((x - y).abs() <= 1e-4 * x.abs() + 1e-6, "point {i}: cpu {x} gpu {y}");
    }
}

/// Renders with and without the water, with the median and the front of the surface as depth,
/// in one chunk and in several (a frame's chunks are submitted back to back and read back once).
#[test]
fn renders_match_the_cpu() {
    let Some(ctx) = context(true) else { return };
    let Some(small) = context(true) else { return };
    let f = fixture(700);
    let (mut cpu, one_chunk) = backends(&f, ctx);
    // 3072 samples: passes of 128 rays, 6 for the 700 rays
    let mut chunked = GpuBackend::with_initial_capacity(small, f.model.clone(), 0, 3072).unwrap();
    chunked.load_state(f.state.clone()).unwrap();
    chunked.set_exposure_slots(&FIXTURE_SLOTS, &[]).unwrap();
    let kinds = [
        (MediumView::WithWater, SurfaceDepth::Median),
        (MediumView::WaterFree, SurfaceDepth::Median),
        (MediumView::WithWater, SurfaceDepth::Front),
    ];
    for mut gpu in [one_chunk, chunked] {
        let mut depths = Vec::new();
        for (view, surface) in kinds {
            let n = f.rays.len();
            let [(rgb_c, d_c, on_cpu), (rgb_g, d_g, samples)] = render_both(&f, &mut cpu, &mut gpu, view, surface);
            let capacity = gpu.sample_capacity();
            assert!(samples > n, "{samples} samples for {n} rays");
            // both march in rounds and stop each ray once it is opaque
            assert!(samples.abs_diff(on_cpu) <= on_cpu / 200, "samples evaluated: cpu {on_cpu}, gpu {samples}");
            for r in 0..n {
                for k in 0..3 {
                    let (c, g) = (rgb_c[r], rgb_g[r]);
                    assert!((c[k] - g[k]).abs() < 2e-4, "{view:?}, {capacity} samples, ray {r}: {c:?} vs {g:?}");
                }
                assert!((d_c[r] - d_g[r]).abs() < 2e-3, "{view:?} {surface:?} ray {r}: depth {} vs {}", d_c[r], d_g[r]);
            }
            depths.push(d_g);
        }
        // the front and the median differ on the fixture's rays: the flag reached the kernel
        let (median, front) = (&depths[0], &depths[2]);
        let apart = median.iter().zip(front).filter(|(m, f)| (*f - **m).abs() > 0.01).count();
        assert!(apart > 10, "{apart} of {} rays with the front apart from the median", median.len());
    }
}

/// Pose gradients per ray (pose refinement's input) of a frozen pass (test-time pose fitting)
/// and of a training step equal the CPU backend's; the frozen pass leaves the model as it is.
#[test]
fn pose_gradients_match_the_cpu() {
    let Some(ctx) = context(true) else { return };
    let mut f = fixture(256);
    // a water color that changes with the direction (it starts uniform)
    let mut rng = Rng::new(4, 0);
    let water = f.model.water_offset()..f.model.medium_offset();
    f.state.params[water].iter_mut().for_each(|p| *p = rng.range(-0.5, 0.5) as f32);
    let (mut cpu, mut gpu) = backends(&f, ctx);
    let mut rays = f.rays.clone();
    rays.pose_gradients = true;
    let loss = LossWeights { huber_delta: 0.1, transmittance: 0.0, distortion: 0.0 };
    let flat = |g: &[[f32; 6]]| g.iter().flatten().copied().collect::<Vec<f32>>();
    let compare_parts = |c: &[[f32; 6]], g: &[[f32; 6]], what: &str, parts: &[(usize, usize)]| {
        assert_eq!((c.len(), g.len()), (256, 256), "{what}");
        for &(from, to) in parts {
            let pick = |v: &[[f32; 6]]| v.iter().flat_map(|r| r[from..to].to_vec()).collect::<Vec<f32>>();
            let (pc, pg) = (pick(c), pick(g));
            assert!(pc.iter().any(|v| v.abs() > 1e-6), "{what}: the CPU's gradients are zero");
            let d = relative_difference(&pg, &pc);
            assert!(d < 2e-3, "{what}, components {from}..{to}: relative difference {d}");
        }
    };
    let compare = |c: &[[f32; 6]], g: &[[f32; 6]], what: &str| compare_parts(c, g, what, &[(0, 3), (3, 6)]);
    // rays that see only the water (a grid without cells): their direction reaches the loss
    // through the water color alone, and their origin not at all
    let empty = OccupancyGrid::new(f.cfg.occupancy.clone(), f.cfg.march.min_step_m);
    cpu.frozen_ray_gradients(&rays, &empty, &f.cfg.march, &loss).unwrap();
    gpu.frozen_ray_gradients(&rays, &empty, &f.cfg.march, &loss).unwrap();
    compare_parts(cpu.ray_gradients().unwrap(), gpu.ray_gradients().unwrap(), "water only", &[(3, 6)]);
    assert!(gpu.ray_gradients().unwrap().iter().all(|g| g[..3] == [0.0; 3]));
    let sc = cpu.frozen_ray_gradients(&rays, &f.grid, &f.cfg.march, &loss).unwrap().expect("the CPU takes them");
    let sg = gpu.frozen_ray_gradients(&rays, &f.grid, &f.cfg.march, &loss).unwrap().expect("the GPU takes them");
    compare(cpu.ray_gradients().unwrap(), gpu.ray_gradients().unwrap(), "frozen");
    assert!((sc.mse - sg.mse).abs() <= 1e-4 * sc.mse.abs(), "mse {} vs {}", sc.mse, sg.mse);
    assert!(!sg.skipped && sg.samples > 0, "{sg:?}");
    let after = gpu.state().unwrap();
    assert_eq!(after.adam_step, 0);
    assert!(after.params.iter().zip(&f.state.params).all(|(a, b)| a.to_bits() == b.to_bits()), "the model moved");
    cpu.train_step(&rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    gpu.train_step(&rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    gpu.flush().unwrap();
    let (c, g) = (cpu.ray_gradients().unwrap().to_vec(), gpu.ray_gradients().unwrap().to_vec());
    compare(&c, &g, "training step");
    assert!(relative_difference(&flat(&g), &flat(&c)) < 2e-3);
    // a step that does not ask for them has none
    rays.pose_gradients = false;
    gpu.train_step(&rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    assert!(gpu.ray_gradients().unwrap().is_empty());
}

/// Coarse-to-fine annealing (BARF) weighs the same levels and view terms on both backends: a
/// training step's gradients, a render, and the pose gradients of a frozen pass agree.
#[test]
fn annealed_steps_renders_and_pose_gradients_match_the_cpu() {
    let Some(ctx) = context(true) else { return };
    let Some(second) = context(true) else { return };
    let mut f = fixture(1024);
    let levels = f.model.grid.levels();
    f.rays.annealing = crate::poses::Annealing {
        levels: (0..levels).map(|l| [1.0, 1.0, 0.5].get(l).copied().unwrap_or(0.0)).collect(),
        view: Some(0.3),
    };
    one_step_matches_on(ctx, &f);
    let (mut cpu, mut gpu) = backends(&f, second);
    let [(rgb_c, ..), (rgb_g, ..)] = render_both(&f, &mut cpu, &mut gpu, MediumView::WithWater, SurfaceDepth::Median);
    let worst = rgb_c.iter().flatten().zip(rgb_g.iter().flatten()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 2e-4, "annealed renders differ by {worst}");
    let mut rays = f.rays.clone();
    rays.pose_gradients = true;
    let loss = LossWeights { huber_delta: 0.1, transmittance: 0.0, distortion: 0.0 };
    cpu.frozen_ray_gradients(&rays, &f.grid, &f.cfg.march, &loss).unwrap();
    gpu.frozen_ray_gradients(&rays, &f.grid, &f.cfg.march, &loss).unwrap();
    let flat = |g: &[[f32; 6]]| g.iter().flatten().copied().collect::<Vec<f32>>();
    let d = relative_difference(&flat(gpu.ray_gradients().unwrap()), &flat(cpu.ray_gradients().unwrap()));
    assert!(d < 2e-3, "annealed pose gradients differ by {d} (relative)");
}

/// A hardware adapter trains on the GPU batch, bounded by half what its buffers hold; a
/// software one, or `gpu_samples_per_step` 0, on the CPU's.
#[test]
fn the_batch_scales_with_the_adapter() {
    let t = TrainConfig::default();
    assert_eq!(step_batch_on(true, 1 << 22, &t), (1 << 18, 1 << 16));
    assert_eq!(step_batch_on(true, 1 << 18, &t), (1 << 17, 1 << 16), "an adapter with small buffers");
    assert_eq!(step_batch_on(false, 1 << 22, &t), (t.samples_per_step, t.max_rays_per_step));
    let off = TrainConfig { gpu_samples_per_step: 0, ..t.clone() };
    assert_eq!(step_batch_on(true, 1 << 22, &off), (t.samples_per_step, t.max_rays_per_step));
}

/// Occupancy updates on the device pick the cells and points the host's do (the same draws)
/// and fold the same densities in, over several windows of the sample buffer; the estimates
/// come back to the host grid, and a checkpoint can read them before they do.
#[test]
fn occupancy_updates_on_the_gpu_match_the_cpu() {
    let Some(ctx) = context(true) else { return };
    let f = fixture(0);
    let mut cpu = CpuBackend::new(f.model.clone(), 0);
    cpu.load_state(f.state.clone()).unwrap();
    // windows of 1024 cells
    let mut gpu = GpuBackend::with_initial_capacity(ctx, f.model.clone(), 0, 1024).unwrap();
    gpu.load_state(f.state.clone()).unwrap();
    let n = f.grid.cell_count();
    assert!(n > 3 * gpu.sample_capacity() as usize, "{n} cells, windows of {}", gpu.sample_capacity());
    let (mut on_cpu, mut on_gpu) = (f.grid.clone(), f.grid.clone());
    let mut buffers = crate::occupancy::UpdateBuffers::default();
    for seed in [11, 12] {
        cpu.update_occupancy(&mut on_cpu, seed, &mut buffers).unwrap();
        gpu.update_occupancy(&mut on_gpu, seed, &mut buffers).unwrap();
    }
    let close = |a: f32, b: f32| (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-3 * a.abs().max(1.0);
    // the host grid has the first update's estimates (the second received them before it
    // ran), the device the second's
    let early = gpu.occupancy_estimates(&on_gpu).unwrap().expect("the device is ahead of the host grid");
    let behind = (0..n).filter(|&i| !close(on_gpu.estimates()[i], early[i])).count();
    assert!(behind > 0, "the host grid is not behind the device");
    gpu.receive_occupancy(&mut on_gpu, true).unwrap();
    assert!(gpu.occupancy_estimates(&on_gpu).unwrap().is_none(), "the host grid has the device's estimates");
    let (c, g) = (on_cpu.estimates(), on_gpu.estimates());
    let differ = (0..n).filter(|&i| !close(c[i], g[i])).count();
    assert_eq!(differ, 0, "estimates differ in {differ} of {n} cells");
    assert!((0..n).all(|i| close(early[i], g[i])), "the estimates read early are the ones received");
    // the random cells: some that were unoccupied got evaluated again
    let before = f.grid.estimates();
    let redrawn = (0..n).filter(|&i| !f.grid.is_occupied(i) && !before[i].is_nan() && before[i] != c[i]).count();
    assert!(redrawn > 0, "no unoccupied cell was evaluated");
    // the density above which the device's copy counts a cell occupied
    let on_device = gpu.read_buffer(&gpu.bufs.occupancy, gpu.base.occ_keys_offset as u64 - 4, 1).unwrap()[0];
    let (lc, lg) = (on_cpu.occupied_limit(), on_device);
    assert!((lc - lg).abs() <= 1e-4 * lc.abs().max(1e-6), "occupied above {lc} on the CPU, {lg} on the GPU");
    let (oc, og) = (on_cpu.occupied_count(), on_gpu.occupied_count());
    assert!(oc.abs_diff(og) <= n / 1000 + 1, "occupied cells: cpu {oc}, gpu {og}");
    assert!(oc > 0 && oc < n, "{oc} of {n} cells occupied");
}

/// One step from zero moments: Adam's first moment is then 0.1 × the gradient, so the states
/// compare the gradients of every part, and the parameters after the update.
fn one_step_matches(ctx: GpuContext) {
    one_step_matches_on(ctx, &fixture(1024));
}

/// One training step of `f`'s rays on both backends: the loss, every part of the gradient and
/// the updates agree (the medium's and the exposures' gradients are zero where they are off).
fn one_step_matches_on(ctx: GpuContext, f: &Fixture) {
    let (mut cpu, mut gpu) = backends(f, ctx);
    let loss = LossWeights { huber_delta: 0.1, transmittance: 1e-3, distortion: 1e-2 };
    let a = cpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    gpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    let b = gpu.flush().unwrap();
    assert_eq!(b.steps, 1);
    assert!(!a.skipped && !b.skipped);
    assert!((a.loss - b.loss).abs() < 1e-4 * a.loss.abs(), "loss cpu {} gpu {}", a.loss, b.loss);
    assert!((a.mse - b.mse).abs() < 1e-4 * a.mse.abs(), "mse cpu {} gpu {}", a.mse, b.mse);
    assert!(a.samples.abs_diff(b.samples) <= a.samples / 500, "samples cpu {} gpu {}", a.samples, b.samples);
    let (sc, sg) = (cpu.state().unwrap(), gpu.state().unwrap());
    assert_eq!((sc.adam_step, sg.adam_step), (1, 1));
    let m = &f.model;
    let parts = [
        ("hash table", 0..m.density_offset()),
        ("density MLP", m.density_offset()..m.color_offset()),
        ("color MLP", m.color_offset()..m.water_offset()),
        ("water color", m.water_offset()..m.medium_offset()),
        ("medium", m.medium_offset()..m.exposure_offset()),
        ("exposure", m.exposure_offset()..m.param_count()),
    ];
    for (name, range) in parts {
        let off = (name == "medium" && !m.medium) || (name == "exposure" && m.exposure_slots == 0);
        if off {
            assert!(sg.adam_m[range.clone()].iter().all(|g| *g == 0.0), "{name} is off but has a gradient");
            assert!(sc.adam_m[range].iter().all(|g| *g == 0.0), "{name} is off but has a gradient on the CPU");
            continue;
        }
        let d = relative_difference(&sg.adam_m[range.clone()], &sc.adam_m[range.clone()]);
        assert!(d < 1e-3, "{name}: gradients differ by {d:.2e} (relative)");
        assert!(sc.adam_m[range].iter().any(|g| *g != 0.0), "{name}: no gradient");
    }
    // the updates: Adam's first step moves each parameter by ≈ lr·sign(g); gradients that
    // round to different signs may flip a few
    let moved = |s: &BackendState| s.params.iter().zip(&f.state.params).filter(|(a, b)| a != b).count();
    assert!(moved(&sc) > 1000);
    let off = sc.params.iter().zip(&sg.params).filter(|(a, b)| (*a - *b).abs() > 1e-5).count();
    assert!(off * 1000 < moved(&sc), "{off} of {} updated parameters differ", moved(&sc));
}

/// The flag on a training ray's sample count in `ray_samples` when it was left out of its step
/// (`RAY_DROPPED` in `common.wgsl`).
const RAY_DROPPED: u32 = 0x8000_0000;

/// A step whose rays ask for more samples than the buffers hold trains on the rays whose
/// samples all fit and leaves the cut ones out, counted: a cut ray would composite to a wrong
/// colour. Its gradient is the CPU's over the rays kept (scaled by the step's mean over all of
/// them), the buffers grow, and the next step leaves nothing out.
#[test]
fn a_step_beyond_the_sample_buffer_leaves_the_cut_rays_out_and_the_buffers_grow() {
    let Some(ctx) = context(true) else { return };
    let f = fixture(1024);
    let n = f.rays.len();
    let mut gpu = GpuBackend::with_initial_capacity(ctx, f.model.clone(), 0, 4096).unwrap();
    gpu.load_state(f.state.clone()).unwrap();
    gpu.set_exposure_slots(&FIXTURE_SLOTS, &[]).unwrap();
    let loss = LossWeights { huber_delta: 0.1, transmittance: 0.0, distortion: 0.0 };
    gpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    let s = gpu.flush().unwrap();
    let words: Vec<u32> =
        gpu.read_buffer(&gpu.bufs.ray_samples, 0, 2 * n).unwrap().into_iter().map(f32::to_bits).collect();
    let kept: Vec<usize> = (0..n).filter(|&r| words[2 * r + 1] & RAY_DROPPED == 0).collect();
    assert_eq!(s.dropped_rays, n - kept.len(), "{s:?}");
    assert!(s.dropped_rays > 0 && kept.len() > 20, "{} of {n} rays kept", kept.len());
    assert!(!s.skipped);
    assert!(gpu.sample_capacity() > 4096, "the buffers did not grow");

    // the CPU's step over the rays kept
    let mut subset = RayBatch::default();
    for &r in &kept {
        subset.origins.push(f.rays.origins[r]);
        subset.dirs.push(f.rays.dirs[r]);
        subset.targets.push(f.rays.targets[r]);
        subset.jitter.push(f.rays.jitter[r]);
        subset.slots.push(f.rays.slots[r]);
    }
    let mut cpu = CpuBackend::new(f.model.clone(), 0);
    cpu.load_state(f.state.clone()).unwrap();
    cpu.set_exposure_slots(&FIXTURE_SLOTS, &[]).unwrap();
    let a = cpu.train_step(&subset, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    let scale = n as f32 / kept.len() as f32;
    assert!((s.loss * scale - a.loss).abs() < 1e-4 * a.loss, "loss gpu {} × {scale} against cpu {}", s.loss, a.loss);
    let (sc, sg) = (cpu.state().unwrap(), gpu.state().unwrap());
    let m = &f.model;
    for (name, range) in [
        ("hash table", 0..m.density_offset()),
        ("density MLP", m.density_offset()..m.color_offset()),
        ("color MLP", m.color_offset()..m.water_offset()),
        ("medium", m.medium_offset()..m.exposure_offset()),
    ] {
        let scaled: Vec<f32> = sg.adam_m[range.clone()].iter().map(|g| g * scale).collect();
        let d = relative_difference(&scaled, &sc.adam_m[range]);
        assert!(d < 1e-3, "{name}: gradients differ from the CPU's over the kept rays by {d:.2e} (relative)");
    }
    // the next step fits
    gpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    let next = gpu.flush().unwrap();
    assert_eq!((next.dropped_rays, next.skipped), (0, false), "{next:?}");
}

#[test]
fn a_training_step_matches_the_cpu() {
    let Some(ctx) = context(true) else { return };
    one_step_matches(ctx);
}

/// An encoding whose width is no multiple of 4 (5 levels of 1 feature): the weight gradients'
/// blocks of the first layer run past its rows, which must add nothing.
#[test]
fn a_training_step_matches_the_cpu_at_an_odd_encoding_width() {
    let Some(ctx) = context(true) else { return };
    let f = fixture_with(config_with_encoding(5, 1), 256);
    assert_eq!(f.model.grid.output_dim(), 5);
    one_step_matches_on(ctx, &f);
}

/// The default model (16 levels of 2^19 entries) with the water medium and the keyframe
/// exposures each off and on: a training step's gradients and a render through the water agree
/// with the CPU's.
#[test]
fn the_default_model_matches_the_cpu_with_the_medium_and_exposures_off_and_on() {
    for (medium, exposure) in [(true, true), (false, true), (true, false), (false, false)] {
        let Some(ctx) = context(true) else { return };
        let mut cfg = NerfConfig { medium, ..Default::default() };
        cfg.train.exposure = exposure;
        cfg.train.max_keyframes = 7;
        cfg.march.far_m = 6.0;
        cfg.march.max_samples_per_ray = 160;
        let f = fixture_with(cfg, 512);
        assert_eq!((f.model.grid.levels(), f.model.grid.table_size()), (16, 1 << 19));
        let (mut cpu, mut gpu) = backends(&f, ctx);
        let [(rgb_c, ..), (rgb_g, ..)] =
            render_both(&f, &mut cpu, &mut gpu, MediumView::WithWater, SurfaceDepth::Median);
        for r in 0..f.rays.len() {
            for k in 0..3 {
                let (a, b) = (rgb_c[r][k], rgb_g[r][k]);
                assert!((a - b).abs() < 2e-4, "medium {medium}, exposure {exposure}, ray {r}: {a} vs {b}");
            }
        }
        one_step_matches_on(context(true).expect("a second GPU context"), &f);
    }
}

#[test]
fn the_compare_and_swap_gradient_matches_the_cpu() {
    let Some(ctx) = context(false) else { return };
    assert!(!ctx.float_atomics);
    one_step_matches(ctx);
}

#[test]
fn steps_follow_the_cpu_and_a_nan_loss_is_skipped() {
    let Some(ctx) = context(true) else { return };
    let mut f = fixture(512);
    let (mut cpu, mut gpu) = backends(&f, ctx);
    let loss = LossWeights { huber_delta: 0.1, transmittance: 0.0, distortion: 0.0 };
    let mut losses = Vec::new();
    for _ in 0..6 {
        let a = cpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
        losses.push(a.loss);
        gpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    }
    let b = gpu.flush().unwrap();
    assert!(b.steps >= 1 && !b.skipped);
    let last = losses[5];
    assert!((b.loss - last).abs() < 2e-3 * last, "loss after 6 steps cpu {last} gpu {}", b.loss);
    assert!(last < losses[0], "the loss did not fall: {losses:?}");
    let (sc, sg) = (cpu.state().unwrap(), gpu.state().unwrap());
    let moved: Vec<f32> = sc.params.iter().zip(&f.state.params).map(|(a, b)| a - b).collect();
    let moved_g: Vec<f32> = sg.params.iter().zip(&f.state.params).map(|(a, b)| a - b).collect();
    let d = f.model.density_offset();
    let dense = relative_difference(&moved_g[d..], &moved[d..]);
    assert!(dense < 1e-2, "dense parameters moved differently: {dense:.2e}");
    // a NaN target: the step is flagged, nothing changes, and the next step trains again
    f.rays.targets[17][1] = f32::NAN;
    gpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    let s = gpu.flush().unwrap();
    assert!(s.skipped && s.steps == 1);
    assert_eq!(gpu.state().unwrap(), sg, "a skipped step changed the state");
    f.rays.targets[17][1] = 0.5;
    gpu.train_step(&f.rays, &f.grid, &f.cfg.march, &loss, &ADAM).unwrap();
    assert!(!gpu.flush().unwrap().skipped);
    let after = gpu.state().unwrap();
    assert_eq!(after.adam_step, 7);
    assert!(after.params.iter().chain(&after.adam_m).chain(&after.adam_v).all(|p| p.is_finite()));
}

#[test]
fn a_gpu_trainer_learns_and_its_checkpoint_loads_on_the_cpu() {
    let Some(_) = context(true) else { return };
    let all = views(6, 32, 24, 1.2);
    let mut t = Trainer::on(config(), BackendChoice::Gpu).unwrap();
    assert!(t.backend_description().starts_with("gpu: "), "{}", t.backend_description());
    for v in &all[1..] {
        t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    }
    t.step().unwrap();
    let first = t.flush().unwrap();
    for _ in 0..60 {
        t.step().unwrap();
    }
    let last = t.flush().unwrap();
    assert!(last.loss < 0.7 * first.loss, "loss {} → {}", first.loss, last.loss);
    assert_eq!(t.counters().skipped_steps, 0);
    let r = t.render(&all[0].pose, &all[0].intrinsics).unwrap();
    assert!(r.rgb.iter().flatten().all(|c| c.is_finite()));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.ckpt");
    t.save(&path).unwrap();
    let mut on_cpu = Trainer::load(&path).unwrap();
    let rc = on_cpu.render(&all[0].pose, &all[0].intrinsics).unwrap();
    let worst = r.rgb.iter().flatten().zip(rc.rgb.iter().flatten()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-3, "GPU and CPU renders of the same checkpoint differ by {worst}");
    // test-time pose fitting through the GPU's pose gradients lands where the CPU's does
    let start = nalgebra::Isometry3::translation(0.02, -0.015, 0.01) * all[0].pose;
    let fit = crate::poses::PoseFitConfig { iterations: 10, ..Default::default() };
    let on_gpu = t.fit_pose(&all[0].rgb, &all[0].intrinsics, &start, &fit, 7).unwrap();
    let cpu_fit = on_cpu.fit_pose(&all[0].rgb, &all[0].intrinsics, &start, &fit, 7).unwrap();
    assert!(on_gpu.steps > 0 && on_gpu.steps == cpu_fit.steps, "{on_gpu:?} vs {cpu_fit:?}");
    let apart = (on_gpu.pose.translation.vector - cpu_fit.pose.translation.vector).norm();
    let moved = (cpu_fit.pose.translation.vector - start.translation.vector).norm();
    assert!(moved > 1e-4 && apart < 0.05 * moved, "moved {moved} m, {apart} m apart: {on_gpu:?} vs {cpu_fit:?}");
}

#[test]
fn auto_never_picks_a_software_adapter() {
    let model = config().model().unwrap();
    let b = make_backend(model, 0, BackendChoice::Auto).unwrap();
    let hardware = GpuContext::new(AdapterFilter::Hardware).is_ok();
    assert_eq!(b.describe().starts_with("gpu: "), hardware, "{}", b.describe());
    assert_eq!("gpu".parse::<BackendChoice>(), Ok(BackendChoice::Gpu));
    assert!("cuda".parse::<BackendChoice>().is_err());
}

#[test]
fn a_lost_device_is_reported_and_the_last_checkpoint_stays() {
    let Some(ctx) = context(true) else { return };
    let device = ctx.device.clone();
    let all = views(3, 16, 12, 0.5);
    let cfg = config();
    let gpu = GpuBackend::new(ctx, cfg.model().unwrap(), 0).unwrap();
    let mut t = Trainer::with_backend(cfg, Box::new(gpu)).unwrap();
    for v in &all {
        t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
    }
    t.step().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.ckpt");
    t.save(&path).unwrap();
    let saved = std::fs::read(&path).unwrap();
    device.destroy();
    let e = (0..3).find_map(|_| t.step().err()).expect("steps on a destroyed device fail");
    assert!(matches!(e, NerfError::Backend(_)), "{e}");
    assert!(matches!(t.render(&all[0].pose, &all[0].intrinsics), Err(NerfError::Backend(_))));
    assert!(t.save(&path).is_err(), "a checkpoint was written from a lost device");
    assert_eq!(std::fs::read(&path).unwrap(), saved, "the last checkpoint changed");
    assert_eq!(Trainer::load(&path).unwrap().step_count(), 1);
}

#[test]
fn a_model_the_kernels_cannot_hold_is_refused_with_a_reason() {
    let Some(ctx) = context(true) else { return };
    let cfg = config_with_encoding(32, 4);
    let e = GpuBackend::new(ctx, cfg.model().unwrap(), 0).unwrap_err();
    assert!(matches!(e, GpuError::Unsupported { .. }) && e.to_string().contains("at most 64 features"), "{e}");
    let e = make_backend(cfg.model().unwrap(), 0, BackendChoice::Gpu).map(|_| ()).unwrap_err();
    assert!(e.to_string().contains("at most 64 features"), "{e}");
    assert!(make_backend(cfg.model().unwrap(), 0, BackendChoice::Cpu).is_ok());
}

#[test]
fn a_held_water_stays_put_on_the_gpu_as_on_the_cpu() {
    let Some(_) = context(true) else { return };
    let all = views(6, 32, 24, 1.2);
    let medium = Medium { attenuation: [0.5, 0.2, 0.1], backscatter: [0.4, 0.15, 0.12] };
    let mut media = Vec::new();
    for choice in [BackendChoice::Cpu, BackendChoice::Gpu] {
        let mut t = Trainer::on(config(), choice).unwrap();
        for v in &all {
            t.add_keyframe(KeyframeImage::Rgb8(&v.rgb), v.intrinsics, v.pose).unwrap();
        }
        t.step().unwrap();
        t.set_water(&medium, [0.2, 0.4, 0.5], true).unwrap();
        for _ in 0..4 {
            t.step().unwrap();
        }
        t.flush().unwrap();
        let w = t.water();
        media.push((w.attenuation, w.backscatter));
    }
    for (attenuation, backscatter) in media {
        let off = attenuation.iter().zip(medium.attenuation).chain(backscatter.iter().zip(medium.backscatter));
        assert!(off.map(|(a, b)| (a - b as f64).abs()).fold(0.0, f64::max) < 1e-5, "{attenuation:?} {backscatter:?}");
    }
}
