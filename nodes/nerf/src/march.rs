//! Ray marching through the occupancy grid.
//!
//! Steps grow with distance (`dt = clamp(t·cone_angle, min_step, cell/2)`, Instant-NGP's cone
//! stepping), missing and unoccupied cells are skipped to their far border, and a ray stops at
//! `far`, after `max_samples_per_ray`, or once the transmittance estimated from the grid's own
//! density estimates falls below `stop_transmittance` (early termination before any network
//! evaluation, so samples hidden behind a surface are never computed).
//!
//! A cell's estimate is the largest density seen anywhere in it, so the estimate of the cell a
//! ray is in counts only once the ray has left it: the whole cell is always sampled. Counting it
//! sample by sample stopped rays a few centimetres into any cell holding a dense point, wherever
//! in the cell the surface was.

use serde::{Deserialize, Serialize};

use crate::occupancy::{Cell, OccupancyGrid};

/// Marching parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MarchConfig {
    /// Nearest distance along a ray, metres. Default 0.2.
    pub near_m: f64,
    /// Farthest distance: the underwater visibility, metres. Default 20.
    pub far_m: f64,
    /// Step growth with distance (Instant-NGP's cone angle). Default 1/64: about four pixel
    /// footprints of a 320 px wide, 64° camera (1/128 took twice the samples per ray and scored
    /// lower on the bundled dive in the same training time).
    pub cone_angle: f64,
    /// Smallest step, metres. Default 0.04.
    pub min_step_m: f64,
    /// Most samples per ray. Default 256.
    pub max_samples_per_ray: usize,
    /// Marching stops once the grid's transmittance estimate falls below this. Default 1e-5.
    pub stop_transmittance: f64,
    /// Compositing stops once the network's transmittance falls below this. Default 1e-4.
    pub min_transmittance: f64,
}

impl Default for MarchConfig {
    fn default() -> Self {
        MarchConfig {
            near_m: 0.2,
            far_m: 20.0,
            cone_angle: 1.0 / 64.0,
            min_step_m: 0.04,
            max_samples_per_ray: 256,
            stop_transmittance: 1e-5,
            min_transmittance: 1e-4,
        }
    }
}

impl MarchConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), crate::error::NerfError> {
        self.check().map_err(crate::error::NerfError::Config)
    }

    pub(crate) fn check(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(self.near_m) && ok(self.far_m) && self.near_m < self.far_m) {
            return Err(format!("near_m {} and far_m {} must be > 0 with near < far", self.near_m, self.far_m));
        }
        if !(ok(self.cone_angle) && ok(self.min_step_m)) {
            return Err("cone_angle and min_step_m must be > 0".into());
        }
        if !(1..=4096).contains(&self.max_samples_per_ray) {
            return Err("max_samples_per_ray must be 1..=4096".into());
        }
        let unit = |v: f64| (0.0..1.0).contains(&v);
        if !(unit(self.stop_transmittance) && unit(self.min_transmittance)) {
            return Err("stop_transmittance and min_transmittance must be in [0, 1)".into());
        }
        Ok(())
    }
}

/// Samples of a set of rays, ray after ray (structure of arrays).
#[derive(Debug, Default, Clone)]
pub struct Samples {
    /// Positions, metres (model frame).
    pub pos: Vec<[f32; 3]>,
    /// Unit directions (the ray's).
    pub dir: Vec<[f32; 3]>,
    /// Distance along the ray.
    pub t: Vec<f32>,
    /// Step length.
    pub dt: Vec<f32>,
    /// Ray `r`'s samples are `offsets[r]..offsets[r + 1]`.
    pub offsets: Vec<usize>,
}

impl Samples {
    /// Empties the buffers, keeping their memory.
    pub fn clear(&mut self) {
        self.pos.clear();
        self.dir.clear();
        self.t.clear();
        self.dt.clear();
        self.offsets.clear();
        self.offsets.push(0);
    }
    /// Samples held.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// Whether no sample is held.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// Rays held.
    pub fn rays(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
}

/// Where the marching of one ray stands (rays can be marched in rounds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayMarch {
    /// Next distance to look at.
    pub t: f32,
    /// Samples taken so far.
    pub taken: usize,
    /// Optical depth by the grid's estimates of the cells already left.
    pub optical_depth: f32,
    /// Optical depth by the estimate of the cell the ray is in, counted once it leaves.
    pub pending_depth: f32,
    /// Distance at which the ray leaves the cell of its last sample.
    pub cell_end: f32,
    /// Nothing more to march (far reached, sample cap, or the estimate says opaque).
    pub done: bool,
}

impl RayMarch {
    /// A ray whose first step is offset by `jitter` in [0, 1) of a step (random in training,
    /// 0.5 in rendering).
    pub fn start(cfg: &MarchConfig, grid: &OccupancyGrid, jitter: f32) -> Self {
        let near = cfg.near_m as f32;
        RayMarch {
            t: near + jitter * step_at(cfg, grid, near),
            taken: 0,
            optical_depth: 0.0,
            pending_depth: 0.0,
            cell_end: f32::NEG_INFINITY,
            done: false,
        }
    }

    /// Appends up to `max_new` samples of the ray `o + t·d` (unit `d`) to `out` (without
    /// closing the ray in `out.offsets`). Returns the number appended.
    pub fn advance(
        &mut self,
        grid: &OccupancyGrid,
        cfg: &MarchConfig,
        o: &[f32; 3],
        d: &[f32; 3],
        max_new: usize,
        out: &mut Samples,
    ) -> usize {
        let far = cfg.far_m as f32;
        let log_stop = if cfg.stop_transmittance > 0.0 { -(cfg.stop_transmittance.ln()) as f32 } else { f32::INFINITY };
        let mut added = 0;
        // guards against a degenerate ray that makes no progress
        let mut iterations = 0usize;
        let iteration_cap = 64 * cfg.max_samples_per_ray + 100_000;
        while added < max_new {
            if self.t >= far || self.taken >= cfg.max_samples_per_ray || iterations >= iteration_cap {
                self.done = true;
                break;
            }
            iterations += 1;
            let t = self.t;
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let occupied = match grid.cell_at(&p) {
                Cell::At(i) if grid.is_occupied(i) => Some(i),
                _ => None,
            };
            let entered = t >= self.cell_end;
            if occupied.is_none() || entered {
                // the ray left the cell of its last sample: that cell's estimate counts now
                self.optical_depth += self.pending_depth;
                self.pending_depth = 0.0;
                if self.optical_depth > log_stop {
                    self.done = true;
                    break;
                }
            }
            match occupied {
                Some(i) => {
                    if entered {
                        self.cell_end = t + grid.exit_distance(&p, d);
                    }
                    let dt = step_at(cfg, grid, t);
                    out.pos.push(p);
                    out.dir.push(*d);
                    out.t.push(t);
                    out.dt.push(dt);
                    self.taken += 1;
                    added += 1;
                    self.t = t + dt;
                    self.pending_depth += grid.density(i) * dt;
                }
                None => {
                    self.t = t + grid.exit_distance(&p, d) + 1e-4;
                }
            }
        }
        added
    }
}

#[inline]
fn step_at(cfg: &MarchConfig, grid: &OccupancyGrid, t: f32) -> f32 {
    let min_step = cfg.min_step_m as f32;
    let max_step = (grid.cell_size() * 0.5).max(min_step);
    (t * cfg.cone_angle as f32).clamp(min_step, max_step)
}

/// Marches the whole ray `o + t·d` (unit `d`) and appends its samples as one ray of `out`.
pub fn march_ray(grid: &OccupancyGrid, cfg: &MarchConfig, o: &[f32; 3], d: &[f32; 3], jitter: f32, out: &mut Samples) {
    let mut m = RayMarch::start(cfg, grid, jitter);
    m.advance(grid, cfg, o, d, usize::MAX, out);
    out.offsets.push(out.t.len());
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Camera, Intrinsics};
    use crate::occupancy::OccupancyConfig;
    use nalgebra::{Isometry3, UnitQuaternion, Vector3};

    /// A grid of 0.5 m cells seen by a camera at the origin looking along +x, dense (σ = 500)
    /// only in the cells with 3.0 ≤ x < 3.5.
    fn grid_with_a_dense_slab() -> OccupancyGrid {
        let pose = Isometry3::from_parts(
            nalgebra::Translation3::identity(),
            UnitQuaternion::face_towards(&Vector3::x(), &Vector3::z()),
        );
        let intr = Intrinsics { width: 32, height: 24, fx: 25.6, fy: 25.6, cx: 16.0, cy: 12.0 };
        let mut g = OccupancyGrid::new(OccupancyConfig { cell_m: 0.5, ..Default::default() }, 0.02);
        g.cover_frustum(&Camera::from_pose(&pose, &Vector3::zeros()), &intr, 0.1, 6.0);
        let slab = |pts: &[[f32; 3]], sigma: &mut Vec<f32>| {
            sigma.clear();
            sigma.extend(pts.iter().map(|p| if (3.0..3.5).contains(&p[0]) { 500.0 } else { 0.0 }));
            Ok::<_, ()>(())
        };
        g.update(3, &mut crate::occupancy::UpdateBuffers::default(), slab).unwrap();
        g
    }

    /// A cell's estimate is its densest point: the ray must still sample the whole cell, since
    /// the surface may lie anywhere in it, and stop once past it.
    #[test]
    fn a_dense_cell_is_sampled_through_before_the_ray_stops() {
        let g = grid_with_a_dense_slab();
        // steps of about 2.3 cm here: the last one in the slab lies within 5 cm of its back
        let cfg = MarchConfig { min_step_m: 0.02, cone_angle: 1.0 / 128.0, ..Default::default() };
        let mut out = Samples::default();
        march_ray(&g, &cfg, &[0.0, 0.1, 0.1], &[1.0, 0.0, 0.0], 0.5, &mut out);
        let (first, last) = (out.t[0], *out.t.last().unwrap_or(&0.0));
        assert!((3.0..3.05).contains(&first), "first sample at {first}");
        assert!(last > 3.45 && last < 3.5, "last sample at {last}: the dense cell was not sampled through");
        // marched in rounds, the ray takes the same samples
        let mut rounds = Samples::default();
        let mut m = RayMarch::start(&cfg, &g, 0.5);
        while !m.done {
            m.advance(&g, &cfg, &[0.0, 0.1, 0.1], &[1.0, 0.0, 0.0], 3, &mut rounds);
        }
        assert_eq!(rounds.t, out.t);
        // stopped by the estimate behind the slab, not at `far`
        assert!(m.t < 4.0 && m.optical_depth > 11.0, "stopped at {} with optical depth {}", m.t, m.optical_depth);
    }
}
