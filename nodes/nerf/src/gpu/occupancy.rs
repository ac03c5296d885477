//! The occupancy grid on the GPU: its copy of the host grid, and the update run on the device
//! (`occupancy_select.wgsl`, `occupancy_fold.wgsl`, `occupancy_sums.wgsl`,
//! `occupancy_limit.wgsl`), whose estimates are read back without waiting and folded into the
//! host grid a few steps later.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use super::buffers::{map_buffer, map_for_read, storage, take_mapped};
use super::kernels::Kernel;
use super::layout::{GpuConfig, OCC_SUM_CELLS, groups_2d};
use super::{GpuBackend, gpu_err};
use crate::backend::{BackendError, GpuError};
use crate::occupancy::OccupancyGrid;

/// What the kernels hold for a cell no keyframe saw (`OCC_MISSING` in
/// `occupancy_lookup.wgsl`; NaN on the host).
const OCC_MISSING: f32 = -3.0;

/// The estimates of a device update being read back.
pub(super) struct PendingEstimates {
    buffer: wgpu::Buffer,
    /// 0 mapping, 1 mapped, 2 failed.
    status: Arc<AtomicU8>,
    cells: usize,
}

impl GpuBackend {
    /// Uploads the grid when it changed since the last upload or receipt. The host's grid is
    /// then the newest: the trainer receives the device's estimates before it changes it.
    pub(super) fn sync_occupancy(&mut self, grid: &OccupancyGrid) {
        if self.occupancy_revision == Some(grid.revision()) {
            return;
        }
        self.pending_estimates = None;
        self.device_estimates_newer = false;
        let keys = grid.block_keys();
        let slots = (2 * keys.len()).next_power_of_two().max(16);
        let mut words = std::mem::take(&mut self.occupancy_scratch);
        words.clear();
        words.resize(4 * slots, 0);
        let mask = slots - 1;
        for (b, k) in keys.iter().enumerate() {
            let u = [k[0] as u32, k[1] as u32, k[2] as u32];
            let mut s = ((u[0].wrapping_mul(73_856_093))
                ^ (u[1].wrapping_mul(19_349_663))
                ^ (u[2].wrapping_mul(83_492_791))) as usize
                & mask;
            while words[4 * s + 3] != 0 {
                s = (s + 1) & mask;
            }
            words[4 * s..4 * s + 4].copy_from_slice(&[u[0], u[1], u[2], b as u32 + 1]);
        }
        words.extend_from_slice(&[grid.occupied_limit().to_bits(), 0, 0, 0]);
        let keys_offset = words.len();
        for k in keys {
            words.extend_from_slice(&[k[0] as u32, k[1] as u32, k[2] as u32, 0]);
        }
        let cell_offset = words.len();
        words.extend(grid.estimates().iter().map(|&d| if d.is_nan() { OCC_MISSING } else { d }.to_bits()));
        let need = words.len() as u64;
        if need > self.occupancy_words {
            self.occupancy_words = need.next_power_of_two();
            self.bufs.occupancy =
                storage(&self.ctx.device, "occupancy", 4 * self.occupancy_words, wgpu::BufferUsages::empty());
            self.rebuild_bind_groups();
        }
        self.ctx.queue.write_buffer(&self.bufs.occupancy, 0, bytemuck::cast_slice(&words));
        self.occupancy_scratch = words;
        self.base.cell = grid.cell_size();
        self.base.occ_slot_mask = mask as u32;
        self.base.occ_keys_offset = keys_offset as u32;
        self.base.occ_cell_offset = cell_offset as u32;
        self.base.occ_cells = grid.cell_count() as u32;
        self.base.occ_random = grid.random_fraction();
        self.base.occ_decay = grid.config().decay as f32;
        self.base.occ_threshold = grid.threshold_density();
        self.occupancy_revision = Some(grid.revision());
    }

    /// [`crate::backend::NerfBackend::update_occupancy`] on the device: the cells in windows
    /// of the sample buffer's capacity, each one submission (select, dispatch size, σ and
    /// fold), then the occupancy limit and a copy of the estimates mapped for reading.
    pub(super) fn update_occupancy_on_device(
        &mut self,
        grid: &mut OccupancyGrid,
        seed: u32,
    ) -> Result<(), BackendError> {
        self.ctx.check()?;
        self.receive_estimates(grid, true)?;
        self.sync_occupancy(grid);
        let n = grid.cell_count();
        if n == 0 {
            return Ok(());
        }
        let window = self.capacity as usize;
        // the partial sums (two floats per workgroup) borrow the weight-gradient partials
        let sums = 8 * n.div_ceil(OCC_SUM_CELLS) as u64;
        if sums > self.bufs.partials.size() {
            self.bufs.partials =
                storage(&self.ctx.device, "partials", sums.next_power_of_two(), wgpu::BufferUsages::empty());
            self.rebuild_bind_groups();
        }
        let bytes = 4 * n as u64;
        let staging = match self.spare_estimates.take() {
            Some(b) if b.size() >= bytes => b,
            _ => map_buffer(&self.ctx.device, "occupancy estimates", bytes.next_power_of_two()),
        };
        for lo in (0..n).step_by(window) {
            let len = window.min(n - lo);
            let last = lo + len == n;
            let cfg = GpuConfig { n_points: len as u32, occ_window: lo as u32, occ_seed: seed, ..self.base };
            self.write_config(&cfg);
            let mut enc =
                self.ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("occupancy") });
            if lo == 0 {
                self.copy_weights(&mut enc);
            }
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("occupancy"),
                    timestamp_writes: None,
                });
                self.dispatch(&mut pass, Kernel::OccupancySelect, groups_2d(len));
                self.dispatch(&mut pass, Kernel::DispatchArgs, (1, 1));
                self.dispatch_per_sample(&mut pass, Kernel::OccupancyFold);
                if last {
                    self.dispatch(&mut pass, Kernel::OccupancySums, groups_2d(64 * n.div_ceil(OCC_SUM_CELLS)));
                    self.dispatch(&mut pass, Kernel::OccupancyLimit, (1, 1));
                }
            }
            if last {
                let from = 4 * self.base.occ_cell_offset as u64;
                enc.copy_buffer_to_buffer(&self.bufs.occupancy, from, &staging, 0, bytes);
            }
            self.ctx.queue.submit([enc.finish()]);
        }
        let status = map_for_read(&staging, bytes);
        self.pending_estimates = Some(PendingEstimates { buffer: staging, status, cells: n });
        self.device_estimates_newer = true;
        Ok(())
    }

    /// [`crate::backend::NerfBackend::receive_occupancy`]: the last device update's estimates
    /// into `grid` once mapped (waiting with `wait`).
    pub(super) fn receive_estimates(&mut self, grid: &mut OccupancyGrid, wait: bool) -> Result<(), BackendError> {
        let Some(pending) = &self.pending_estimates else { return Ok(()) };
        if wait {
            self.wait()?;
        } else {
            self.ctx.device.poll(wgpu::PollType::Poll).map_err(|e| BackendError(GpuError::Lost(e.to_string())))?;
        }
        match pending.status.load(Ordering::Acquire) {
            0 if !wait => return Ok(()),
            1 => {}
            _ => return Err(BackendError(GpuError::Lost("reading the occupancy estimates back failed".into()))),
        }
        let Some(pending) = self.pending_estimates.take() else { return Ok(()) };
        let words = take_mapped(&pending.buffer, 4 * pending.cells as u64)?;
        self.spare_estimates = Some(pending.buffer);
        if self.occupancy_revision != Some(grid.revision()) {
            // the grid was replaced since the update: its estimates are not this grid's
            return Ok(());
        }
        grid.set_estimates(&estimates_of(&words)).map_err(gpu_err)?;
        // the device holds these estimates already: no upload
        self.occupancy_revision = Some(grid.revision());
        self.device_estimates_newer = false;
        Ok(())
    }

    /// [`crate::backend::NerfBackend::occupancy_estimates`]: read from the device, blocking.
    pub(super) fn device_estimates(&self, grid: &OccupancyGrid) -> Result<Option<Vec<f32>>, BackendError> {
        if !self.device_estimates_newer || self.occupancy_revision != Some(grid.revision()) {
            return Ok(None);
        }
        let n = grid.cell_count();
        let words: Vec<u32> = self
            .read_buffer(&self.bufs.occupancy, self.base.occ_cell_offset as u64, n)?
            .into_iter()
            .map(f32::to_bits)
            .collect();
        Ok(Some(estimates_of(&words)))
    }
}

/// Host estimates (NaN for a missing cell) from the device's words.
fn estimates_of(words: &[u32]) -> Vec<f32> {
    words
        .iter()
        .map(|&w| {
            let v = f32::from_bits(w);
            if v == OCC_MISSING { f32::NAN } else { v }
        })
        .collect()
}
