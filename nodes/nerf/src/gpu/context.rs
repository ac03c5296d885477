//! The wgpu device a GPU backend runs on, set up apart from the kernels (as wgpu's
//! `hello_compute`), so tests and tools can make one and hand it to a backend.

use std::sync::{Arc, Mutex};

use crate::backend::GpuError;

/// Which adapters a context may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterFilter {
    /// Hardware GPUs only (discrete, integrated or virtual): what `--backend auto` takes.
    Hardware,
    /// Any adapter, software rasterizers such as Mesa's lavapipe included (preferred last).
    Any,
}

/// A device, its queue and what the adapter offers.
pub struct GpuContext {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter.
    pub info: wgpu::AdapterInfo,
    /// Limits the device was created with (the adapter's own).
    pub limits: wgpu::Limits,
    /// Whether shaders may use `atomic<f32>` (else the hash gradient uses a compare-and-swap
    /// loop).
    pub float_atomics: bool,
    /// The first device loss or uncaptured error, reported by the next call.
    pub(crate) failure: Arc<Mutex<Option<GpuError>>>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext").field("adapter", &self.describe()).finish()
    }
}

fn is_hardware(t: wgpu::DeviceType) -> bool {
    matches!(t, wgpu::DeviceType::DiscreteGpu | wgpu::DeviceType::IntegratedGpu | wgpu::DeviceType::VirtualGpu)
}

fn preference(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl GpuContext {
    /// A context on the best adapter `filter` allows (discrete before integrated before
    /// software), with float atomics where it offers them.
    pub fn new(filter: AdapterFilter) -> Result<Self, GpuError> {
        Self::with_options(filter, true)
    }

    /// [`GpuContext::new`], with float atomics only when `float_atomics` is asked for and
    /// offered (tests run the compare-and-swap path on adapters that have both).
    pub fn with_options(filter: AdapterFilter, float_atomics: bool) -> Result<Self, GpuError> {
        // Vulkan, Metal and DX12 unless WGPU_BACKEND names others (GL needs a display)
        let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle_from_env()
        });
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        adapters.retain(|a| filter == AdapterFilter::Any || is_hardware(a.get_info().device_type));
        adapters.sort_by_key(|a| {
            let info = a.get_info();
            // Vulkan, Metal and DX12 before GL
            (preference(info.device_type), info.backend == wgpu::Backend::Gl)
        });
        let adapter = adapters.into_iter().next().ok_or_else(|| {
            GpuError::NoAdapter(match filter {
                AdapterFilter::Hardware => " (hardware only; software adapters are for testing)".into(),
                AdapterFilter::Any => String::new(),
            })
        })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let unsupported = |reason: String| GpuError::Unsupported { adapter: info.name.clone(), reason };
        if limits.max_storage_buffers_per_shader_stage < 8 {
            return Err(unsupported(format!(
                "{} storage buffers per shader stage, 8 needed",
                limits.max_storage_buffers_per_shader_stage
            )));
        }
        if limits.max_compute_invocations_per_workgroup < 64 || limits.max_compute_workgroup_size_x < 64 {
            return Err(unsupported("compute workgroups of 64 threads are not supported".into()));
        }
        if !adapter.get_downlevel_capabilities().flags.contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
            || !adapter.get_downlevel_capabilities().flags.contains(wgpu::DownlevelFlags::INDIRECT_EXECUTION)
        {
            return Err(unsupported("no compute shaders or indirect dispatch".into()));
        }
        let float_atomics = float_atomics && adapter.features().contains(wgpu::Features::SHADER_FLOAT32_ATOMIC);
        let required_features =
            if float_atomics { wgpu::Features::SHADER_FLOAT32_ATOMIC } else { wgpu::Features::empty() };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("uw_nerf"),
            required_features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let failure: Arc<Mutex<Option<GpuError>>> = Arc::default();
        let lost = failure.clone();
        device.set_device_lost_callback(move |reason, message| {
            if let Ok(mut f) = lost.lock() {
                f.get_or_insert(GpuError::Lost(format!("{reason:?}: {message}")));
            }
        });
        let errors = failure.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            log::error!("wgpu: {e}");
            if let Ok(mut f) = errors.lock() {
                f.get_or_insert(GpuError::Runtime(e.to_string()));
            }
        }));
        Ok(GpuContext { device, queue, info, limits, float_atomics, failure })
    }

    /// The adapter in words: name, kind and graphics API.
    pub fn describe(&self) -> String {
        format!("{} ({:?}, {:?})", self.info.name, self.info.device_type, self.info.backend)
    }

    /// Whether the adapter is a hardware GPU (not a software rasterizer).
    pub fn is_hardware(&self) -> bool {
        is_hardware(self.info.device_type)
    }

    /// The first failure seen since the context was made.
    pub fn check(&self) -> Result<(), GpuError> {
        match self.failure.lock() {
            Ok(f) => f.clone().map_or(Ok(()), Err),
            Err(_) => Err(GpuError::Runtime("error state poisoned".into())),
        }
    }
}
