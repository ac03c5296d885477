//! A training step timed kernel by kernel.

use super::*;

impl GpuBackend {
    /// Diagnostics: one training step submitted kernel by kernel, each waited for; returns
    /// (kernel, seconds) in order (for the benchmarks: where a step's time goes).
    pub fn profile_step(
        &mut self,
        rays: &RayBatch,
        grid: &OccupancyGrid,
        march: &MarchConfig,
        loss: &LossWeights,
        adam: &AdamStep,
    ) -> Result<Vec<(&'static str, f64)>, BackendError> {
        self.ctx.check()?;
        let n = rays.len().min(self.ray_capacity);
        self.prepare_step(rays, n, grid, march, loss, adam, false);
        self.wait()?;
        let steps: Vec<(Kernel, Option<(u32, u32)>)> = vec![
            (Kernel::March, Some(groups_2d(n))),
            (Kernel::DispatchArgs, Some((1, 1))),
            (Kernel::Forward, None),
            (Kernel::CompositeTrain, Some(groups_2d(n))),
            (Kernel::Backward, None),
            (Kernel::WeightGrad, Some((weight_grad_groups(self.base.enc_dim), K_SPLITS))),
            (Kernel::Reduce, Some((reduce_groups(&self.base), 1))),
            (Kernel::AdamPrepare, Some((1, 1))),
            (Kernel::Adam, Some(groups_2d(adam_threads(&self.model)))),
            (Kernel::ExposureCenter, Some((1, 1))),
        ];
        steps
            .into_iter()
            .map(|(k, g)| {
                let t0 = std::time::Instant::now();
                let mut enc = self.ctx.device.create_command_encoder(&Default::default());
                self.copy_weights(&mut enc);
                {
                    let mut pass = enc.begin_compute_pass(&Default::default());
                    match g {
                        Some(g) => self.dispatch(&mut pass, k, g),
                        None => self.dispatch_per_sample(&mut pass, k),
                    }
                }
                self.ctx.queue.submit([enc.finish()]);
                self.wait()?;
                Ok((KERNELS[k as usize].name, t0.elapsed().as_secs_f64()))
            })
            .collect()
    }
}
