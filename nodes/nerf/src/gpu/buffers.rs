//! The backend's GPU buffers and their mapping for readback.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use super::{Buf, gpu_err};
use crate::backend::BackendError;

pub(super) struct Buffers {
    pub(super) config: wgpu::Buffer,
    pub(super) occupancy: wgpu::Buffer,
    pub(super) rays: wgpu::Buffer,
    pub(super) ray_samples: wgpu::Buffer,
    pub(super) samples: wgpu::Buffer,
    pub(super) control: wgpu::Buffer,
    pub(super) params: wgpu::Buffer,
    pub(super) acts: wgpu::Buffer,
    pub(super) dacts: wgpu::Buffer,
    pub(super) ray_grads: wgpu::Buffer,
    pub(super) grad_hash: wgpu::Buffer,
    pub(super) grad_dense: wgpu::Buffer,
    pub(super) partials: wgpu::Buffer,
    pub(super) adam_m: wgpu::Buffer,
    pub(super) adam_v: wgpu::Buffer,
    pub(super) ray_state: wgpu::Buffer,
    /// One word per exposure slot: whether a keyframe holds it.
    pub(super) exposure_in_use: wgpu::Buffer,
    /// The MLP weights, copied from `params` before the network runs.
    pub(super) weights: wgpu::Buffer,
    /// Render colors and densities come back through this.
    pub(super) readback: wgpu::Buffer,
}

impl Buffers {
    pub(super) fn get(&self, b: Buf) -> &wgpu::Buffer {
        match b {
            Buf::Config => &self.config,
            Buf::Occupancy => &self.occupancy,
            Buf::Rays => &self.rays,
            Buf::RaySamples => &self.ray_samples,
            Buf::Samples => &self.samples,
            Buf::Control => &self.control,
            Buf::Params => &self.params,
            Buf::Acts => &self.acts,
            Buf::Dacts => &self.dacts,
            Buf::RayGrads => &self.ray_grads,
            Buf::GradHash => &self.grad_hash,
            Buf::GradDense => &self.grad_dense,
            Buf::Partials => &self.partials,
            Buf::AdamM => &self.adam_m,
            Buf::AdamV => &self.adam_v,
            Buf::RayState => &self.ray_state,
            Buf::ExposureInUse => &self.exposure_in_use,
            Buf::Weights => &self.weights,
        }
    }
}

pub(super) fn storage(device: &wgpu::Device, label: &str, bytes: u64, extra: wgpu::BufferUsages) -> wgpu::Buffer {
    buffer(
        device,
        label,
        bytes,
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC | extra,
    )
}

/// A uniform buffer of `bytes` (the configuration, the MLP weights: read at the same address by
/// every thread, which adapters broadcast, where a storage read may be fetched thread by thread).
pub(super) fn uniform(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    buffer(device, label, bytes, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST)
}

pub(super) fn map_buffer(device: &wgpu::Device, label: &str, bytes: u64) -> wgpu::Buffer {
    buffer(device, label, bytes, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST)
}

/// A buffer of at least `bytes`, rounded up to 16 (at least 16).
fn buffer(device: &wgpu::Device, label: &str, bytes: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(16),
        usage,
        mapped_at_creation: false,
    })
}

/// Starts mapping the first `bytes` of `buffer` for reading: the status becomes 1 once mapped,
/// 2 when mapping failed.
pub(super) fn map_for_read(buffer: &wgpu::Buffer, bytes: u64) -> Arc<AtomicU8> {
    let status = Arc::new(AtomicU8::new(0));
    let s = status.clone();
    buffer
        .slice(..bytes)
        .map_async(wgpu::MapMode::Read, move |r| s.store(if r.is_ok() { 1 } else { 2 }, Ordering::Release));
    status
}

/// The words of the first `bytes` of a mapped buffer; unmaps it.
pub(super) fn take_mapped(buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u32>, BackendError> {
    let words = {
        let view = buffer.slice(..bytes).get_mapped_range().map_err(gpu_err)?;
        bytemuck::cast_slice::<u8, u32>(&view).to_vec()
    };
    buffer.unmap();
    Ok(words)
}
