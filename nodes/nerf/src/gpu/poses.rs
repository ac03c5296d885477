//! Pose gradients on the GPU: each training ray's loss gradient with respect to its origin
//! and direction (`pose_gradients.wgsl`, from the per-sample terms `backward.wgsl` stores),
//! read back after the step that asked for them, and the frozen pass of test-time pose
//! fitting (forward, compositing and backward with the model left as it is).

use super::layout::*;
use super::{BackendError, GpuBackend};
use crate::backend::{AdamStep, LossWeights, RayBatch, StepStats};
use crate::march::MarchConfig;
use crate::occupancy::OccupancyGrid;

impl GpuBackend {
    /// Reads the pose gradients of the step just submitted (`n` rays) into `pose_grads`,
    /// waiting for it; none when its loss or a gradient is not finite (as on the CPU).
    /// Returns the rows of per-ray results (loss and squared error at 54 and 55) and the
    /// control words (as floats).
    pub(super) fn read_pose_gradients(&mut self, n: usize) -> Result<(Vec<f32>, Vec<f32>), BackendError> {
        let rows = self.read_buffer(&self.bufs.ray_grads, 0, n * RAY_GRAD_STRIDE)?;
        let control = self.read_buffer(&self.bufs.control, 0, CONTROL_WORDS)?;
        self.pose_grads.clear();
        let flagged = control[CTRL_NONFINITE].to_bits() != 0;
        let grads = rows.chunks_exact(RAY_GRAD_STRIDE).map(|r| std::array::from_fn(|k| r[RAY_POSE + k]));
        self.pose_grads.extend(grads);
        if flagged || self.pose_grads.iter().flatten().any(|g| !g.is_finite()) {
            self.pose_grads.clear();
        }
        Ok((rows, control))
    }

    /// [`crate::backend::NerfBackend::frozen_ray_gradients`] on the device.
    pub(super) fn frozen_pose_gradients(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
    ) -> Result<StepStats, BackendError> {
        self.ctx.check()?;
        let n = rays.len();
        self.pose_grads.clear();
        if n == 0 || !rays.pose_gradients {
            return Ok(StepStats { skipped: true, steps: 1, ..Default::default() });
        }
        if n > self.ray_capacity {
            self.resize(self.capacity, n.next_power_of_two());
        }
        let still = AdamStep { lr: 0.0, beta1: 0.0, beta2: 0.0, epsilon: 0.0, medium_lr_factor: 0.0 };
        self.prepare_step(rays, n, grid, march, loss, &still, true);
        let mut enc = self.ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("frozen") });
        self.copy_weights(&mut enc);
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("frozen"), timestamp_writes: None });
            self.encode_backward(&mut pass, n, true);
        }
        self.ctx.queue.submit([enc.finish()]);
        let (rows, control) = self.read_pose_gradients(n)?;
        let (total, dropped) = (control[CTRL_TOTAL].to_bits() as u64, control[CTRL_DROPPED].to_bits() as usize);
        self.grow_for(total, dropped);
        let norm = 1.0 / (3 * n) as f64;
        let sum = |k: usize| rows.chunks_exact(RAY_GRAD_STRIDE).map(|r| r[k] as f64).sum::<f64>() * norm;
        let (loss, mse) = (sum(54) as f32, sum(55) as f32);
        Ok(StepStats {
            loss,
            mse,
            rays: n,
            samples: control[CTRL_USED].to_bits() as usize,
            skipped: !loss.is_finite() || self.pose_grads.len() != n,
            steps: 1,
            dropped_rays: dropped,
        })
    }
}
