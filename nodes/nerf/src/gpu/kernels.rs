//! The WGSL kernels (`shaders/` at the repository root, included at compile time): each is a
//! prelude chain plus one file with a `main` entry point, and the buffers it binds in binding
//! order (binding 0 is always the configuration).

/// A buffer of the backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Buf {
    /// The [`super::GpuConfig`] of the pass.
    Config,
    /// The occupancy grid (block hash table, limit, block keys, cell estimates).
    Occupancy,
    /// Rays: origin, direction, target, jitter.
    Rays,
    /// Per ray: first sample and sample count.
    RaySamples,
    /// Marched samples: position, t, dt, ray.
    Samples,
    /// Counters, dispatch arguments, Adam state, loss.
    Control,
    /// Parameters.
    Params,
    /// Per-sample activations.
    Acts,
    /// Per-sample gradients.
    Dacts,
    /// Per-ray gradients and results.
    RayGrads,
    /// Gradient of the hash table.
    GradHash,
    /// Gradient of the parameters after the hash table.
    GradDense,
    /// Weight-gradient partial sums per sample split.
    Partials,
    /// Adam first moments.
    AdamM,
    /// Adam second moments.
    AdamV,
    /// Rendered rays' marching and compositing state between rounds.
    RayState,
    ExposureInUse,
    /// A uniform copy of the MLP weights (read at the same address by every thread).
    Weights,
}

const COMMON: &str = include_str!("../../../../shaders/common.wgsl");
const OCCUPANCY: &str = include_str!("../../../../shaders/occupancy_lookup.wgsl");
const SUM_COUNT: &str = include_str!("../../../../shaders/sum_count.wgsl");
const MARCH: &str = include_str!("../../../../shaders/march_lib.wgsl");
const WEIGHTS: &str = include_str!("../../../../shaders/weights.wgsl");
const NETWORK: &str = include_str!("../../../../shaders/network.wgsl");
const COMPOSITE: &str = include_str!("../../../../shaders/composite_lib.wgsl");
const ATOMIC_CAS: &str = include_str!("../../../../shaders/atomic_cas.wgsl");
const ATOMIC_FLOAT: &str = include_str!("../../../../shaders/atomic_float.wgsl");

/// One kernel.
#[derive(Debug, Clone, Copy)]
pub struct KernelSpec {
    /// Its name (the file's stem).
    pub name: &'static str,
    /// Preludes after `common.wgsl`.
    preludes: &'static [&'static str],
    /// The file with `main`.
    body: &'static str,
    /// Buffers at bindings 1, 2, … (binding 0 is [`Buf::Config`]).
    pub bindings: &'static [Buf],
    /// Whether it reads the configuration (a bind group holds only what its kernel uses).
    pub reads_config: bool,
    /// Whether it scatters into the hash gradient (takes an atomics prelude).
    atomics: bool,
}

macro_rules! kernel {
    ($name:literal, [$($pre:expr),*], [$($b:ident),*]) => {
        kernel!($name, [$($pre),*], [$($b),*], false)
    };
    ($name:literal, [$($pre:expr),*], [$($b:ident),*], $atomics:expr) => {
        kernel!($name, [$($pre),*], [$($b),*], $atomics, true)
    };
    ($name:literal, [$($pre:expr),*], [$($b:ident),*], $atomics:expr, $config:expr) => {
        KernelSpec {
            name: $name,
            preludes: &[$($pre),*],
            body: include_str!(concat!("../../../../shaders/", $name, ".wgsl")),
            bindings: &[$(Buf::$b),*],
            atomics: $atomics,
            reads_config: $config,
        }
    };
}

/// Every kernel, in the order of [`Kernel`].
pub const KERNELS: [KernelSpec; 19] = [
    kernel!("march", [OCCUPANCY, MARCH], [Occupancy, Rays, RaySamples, Samples, Control]),
    kernel!("dispatch_args", [], [Control]),
    kernel!("forward", [WEIGHTS, NETWORK], [Params, Rays, Samples, Control, Acts, Weights]),
    kernel!("densities", [WEIGHTS, NETWORK], [Params, Samples, Acts, Weights]),
    kernel!("composite_render", [COMPOSITE], [Params, Rays, RaySamples, Samples, Acts, RayState, RayGrads]),
    kernel!("composite_train", [COMPOSITE], [Params, Rays, RaySamples, Samples, Acts, Dacts, RayGrads]),
    kernel!("backward", [WEIGHTS], [Weights, Samples, Control, Acts, Dacts, GradHash, Params], true),
    kernel!("weight_grad", [], [Control, Acts, Dacts, Partials]),
    kernel!("reduce", [], [Control, Partials, RayGrads, GradDense, Rays]),
    kernel!("adam_prepare", [], [Control]),
    kernel!("adam", [], [Control, Params, GradHash, GradDense, AdamM, AdamV]),
    kernel!("march_round", [OCCUPANCY, MARCH], [Occupancy, Rays, RaySamples, Samples, Control, RayState]),
    kernel!("exposure_center", [], [Control, Params, ExposureInUse]),
    kernel!("round_end", [], [Control], false, false),
    kernel!("occupancy_select", [OCCUPANCY], [Occupancy, Samples, Control]),
    kernel!("occupancy_fold", [OCCUPANCY, WEIGHTS, NETWORK], [Params, Samples, Acts, Weights, Occupancy, Control]),
    kernel!("occupancy_sums", [OCCUPANCY, SUM_COUNT], [Occupancy, Partials]),
    kernel!("occupancy_limit", [OCCUPANCY, SUM_COUNT], [Occupancy, Partials]),
    kernel!("pose_gradients", [], [Params, Rays, RaySamples, Samples, Dacts, RayGrads]),
];

/// Index into [`KERNELS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Kernel {
    /// Ray marching with compaction.
    March,
    /// Indirect dispatch size.
    DispatchArgs,
    /// Network forward per sample.
    Forward,
    /// σ at points.
    Densities,
    /// One round of compositing rendered rays.
    CompositeRender,
    /// Compositing, loss and its backward per training ray.
    CompositeTrain,
    /// Network backward per sample, hash gradient scatter.
    Backward,
    /// MLP weight gradients.
    WeightGrad,
    /// Dense gradient and loss sums.
    Reduce,
    /// Adam step count and bias corrections.
    AdamPrepare,
    /// Adam.
    Adam,
    /// One round of marching rendered rays.
    MarchRound,
    /// Re-centres the exposures in use.
    ExposureCenter,
    /// Ends a render round: counts its samples, starts the next.
    RoundEnd,
    /// Occupancy update: the cells evaluated and a point in each.
    OccupancySelect,
    /// Occupancy update: σ at the points, folded into the cells' estimates.
    OccupancyFold,
    /// Occupancy update: partial sums of the estimates.
    OccupancySums,
    /// Occupancy update: the density above which a cell is occupied.
    OccupancyLimit,
    /// Each training ray's loss gradient with respect to its origin and direction.
    PoseGradients,
}

impl KernelSpec {
    /// The full WGSL source; `float_atomics` picks the hash gradient's atomics.
    pub fn source(&self, float_atomics: bool) -> String {
        let mut s = String::from(COMMON);
        for p in self.preludes {
            s.push_str(p);
        }
        if self.atomics {
            s.push_str(if float_atomics { ATOMIC_FLOAT } else { ATOMIC_CAS });
        }
        s.push_str(self.body);
        s
    }
}

/// The compiled pipelines.
pub struct Pipelines {
    /// One per [`KERNELS`] entry.
    pub pipelines: Vec<wgpu::ComputePipeline>,
}

impl Pipelines {
    /// Compiles every kernel on `device`.
    pub fn new(device: &wgpu::Device, float_atomics: bool) -> Self {
        let pipelines = KERNELS
            .iter()
            .map(|k| {
                let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(k.name),
                    source: wgpu::ShaderSource::Wgsl(k.source(float_atomics).into()),
                });
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(k.name),
                    layout: None,
                    module: &module,
                    entry_point: Some("main"),
                    compilation_options: Default::default(),
                    cache: None,
                })
            })
            .collect();
        Pipelines { pipelines }
    }
    /// The pipeline of a kernel.
    pub fn get(&self, k: Kernel) -> &wgpu::ComputePipeline {
        &self.pipelines[k as usize]
    }
}
