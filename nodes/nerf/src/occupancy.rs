//! A sparse occupancy grid in metric coordinates that grows with the keyframes.
//!
//! Cells (`cell_m` wide) exist only where some keyframe's view frustum reached (up to `far`);
//! they live in blocks of 8³ found through a hash map, so the world has no bounds. Each cell
//! keeps a running density estimate (Instant-NGP: `max(decay·old, σ(random point in the
//! cell))`; the cells and points come from a hash of the cell's index and a seed per update,
//! the same on every backend) and is occupied while its optical thickness over one smallest
//! marching step (Instant-NGP's measure) is above `min(threshold, mean over cells)`. Cells
//! never evaluated yet are occupied. Ray marching skips cells that are missing or unoccupied.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Intrinsics};

/// Occupancy parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OccupancyConfig {
    /// Cell size in metres. Default 0.25.
    pub cell_m: f64,
    /// Decay of a cell's density estimate per update, (0, 1]. Default 0.97, slower than
    /// Instant-NGP's 0.95, which let the grid of a half-transparent seabed shrink as training
    /// went on (docs/nerf.md, "Why the defaults").
    pub decay: f64,
    /// A cell is occupied while σ·min_step_m (its optical thickness over the smallest marching
    /// step, as Instant-NGP measures it) exceeds min(threshold, the mean over cells).
    /// Default 0.01: with the default 4 cm step, σ above 0.25 per metre.
    pub threshold: f64,
    /// Training steps between updates. Default 16.
    pub update_interval: u64,
    /// Cells evaluated per update besides the occupied ones and those never evaluated, on
    /// average: each other cell is drawn with probability `random_cells_per_update / cells`
    /// (at most 1). Default 65536.
    pub random_cells_per_update: usize,
    /// Most cells (memory bound: 5 bytes each). Default 8 000 000.
    pub max_cells: usize,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        OccupancyConfig {
            cell_m: 0.25,
            decay: 0.97,
            threshold: 0.01,
            update_interval: 16,
            random_cells_per_update: 65536,
            max_cells: 8_000_000,
        }
    }
}

const BLOCK: i32 = 8;
const BLOCK_CELLS: usize = (BLOCK * BLOCK * BLOCK) as usize;

/// Fast hashing of block coordinates (no DoS concern: keys come from our own geometry).
#[derive(Default)]
struct BlockHasher(u64);
impl Hasher for BlockHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        // an `[i32; 3]` key arrives as its 12 bytes in one call: a word at a time
        let mut words = bytes.chunks_exact(4);
        for w in &mut words {
            self.write_u32(u32::from_le_bytes([w[0], w[1], w[2], w[3]]));
        }
        for &b in words.remainder() {
            self.write_u32(b as u32);
        }
    }
    fn write_u32(&mut self, v: u32) {
        self.0 = (self.0.rotate_left(5) ^ v as u64).wrapping_mul(0x51_7C_C1_B7_27_22_0A_95);
    }
    fn write_i32(&mut self, v: i32) {
        self.write_u32(v as u32);
    }
    fn write_usize(&mut self, _len: usize) {
        // the length prefix of an array key: always 3
    }
}

/// Marker of a cell never evaluated.
const UNKNOWN: f32 = -1.0;

/// Most points an occupancy update evaluates at once ([`OccupancyGrid::update`]): its
/// buffers hold 24 bytes per point (6 MiB), and a GPU backend makes one dispatch per batch.
pub const UPDATE_BATCH: usize = 1 << 18;

/// The buffers of an occupancy update, kept between updates: one batch of cells, their
/// points and their densities.
#[derive(Debug, Default)]
pub struct UpdateBuffers {
    cells: Vec<usize>,
    points: Vec<[f32; 3]>,
    sigma: Vec<f32>,
}

/// PCG's output permutation of a 32-bit state (`pcg` in `occupancy_select.wgsl`).
fn pcg(v: u32) -> u32 {
    let s = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let w = ((s >> ((s >> 28) + 4)) ^ s).wrapping_mul(277_803_737);
    (w >> 22) ^ w
}

/// The `k`-th random word of `cell` in the update drawn with `seed`: the same on every backend,
/// so a GPU update picks the cells and points a CPU one does.
fn cell_draw(seed: u32, cell: u32, k: u32) -> u32 {
    pcg(pcg(cell.wrapping_mul(4).wrapping_add(k)) ^ seed)
}

/// A random word as a uniform number in [0, 1) (24 bits, exact in f32).
fn unit(w: u32) -> f32 {
    (w >> 8) as f32 / (1u32 << 24) as f32
}

/// The grid.
#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    cell: f32,
    blocks: HashMap<[i32; 3], u32, BuildHasherDefault<BlockHasher>>,
    keys: Vec<[i32; 3]>,
    /// σ estimate per cell, `UNKNOWN` before the first evaluation.
    density: Vec<f32>,
    occupied: Vec<bool>,
    config: OccupancyConfig,
    /// Length over which `threshold` is an optical thickness (the smallest marching step).
    reference_step: f64,
    /// Density above which an evaluated cell is occupied, as of the last refresh.
    limit: f32,
    /// Changes with every change of the cells or their occupancy, unique across grids (a
    /// GPU copy is refreshed when it differs).
    revision: u64,
}

/// A revision no grid has had.
fn next_revision() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

impl std::fmt::Debug for BlockHasher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BlockHasher")
    }
}

/// Where a point falls.
#[derive(Debug, Clone, Copy)]
pub enum Cell {
    /// No keyframe saw this place.
    Missing,
    /// A cell, with its index.
    At(usize),
}

impl OccupancyGrid {
    /// An empty grid whose threshold is an optical thickness over `reference_step_m` (the
    /// smallest marching step).
    pub fn new(config: OccupancyConfig, reference_step_m: f64) -> Self {
        OccupancyGrid {
            reference_step: reference_step_m.max(1e-6),
            cell: config.cell_m as f32,
            blocks: HashMap::default(),
            keys: Vec::new(),
            density: Vec::new(),
            occupied: Vec::new(),
            limit: 0.0,
            config,
            revision: next_revision(),
        }
    }
    /// Changes whenever the cells or their occupancy change; never the same for two grids
    /// with different contents.
    pub fn revision(&self) -> u64 {
        self.revision
    }
    /// Coordinates of each block of 8³ cells, in cell-index order: block `b` holds cells
    /// `512·b ..`, cell `(x, y, z)` of the block (0..8 each) at `512·b + (z·8 + y)·8 + x`.
    pub fn block_keys(&self) -> &[[i32; 3]] {
        &self.keys
    }
    /// Cell size, metres.
    pub fn cell_size(&self) -> f32 {
        self.cell
    }
    /// Cells that exist.
    pub fn cell_count(&self) -> usize {
        self.density.len()
    }
    /// Occupied cells.
    pub fn occupied_count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o).count()
    }
    /// The configuration.
    pub fn config(&self) -> &OccupancyConfig {
        &self.config
    }

    #[inline]
    fn split(&self, c: [i32; 3]) -> ([i32; 3], usize) {
        let b = [c[0].div_euclid(BLOCK), c[1].div_euclid(BLOCK), c[2].div_euclid(BLOCK)];
        let l = [c[0].rem_euclid(BLOCK), c[1].rem_euclid(BLOCK), c[2].rem_euclid(BLOCK)];
        (b, ((l[2] * BLOCK + l[1]) * BLOCK + l[0]) as usize)
    }

    /// Integer cell coordinates of a point (metres).
    #[inline]
    pub fn cell_coords(&self, p: &[f32; 3]) -> [i32; 3] {
        let f = |v: f32| (v / self.cell).floor().clamp(-1e9, 1e9) as i32;
        [f(p[0]), f(p[1]), f(p[2])]
    }

    /// The cell holding `p`.
    #[inline]
    pub fn cell_at(&self, p: &[f32; 3]) -> Cell {
        let (b, local) = self.split(self.cell_coords(p));
        match self.blocks.get(&b) {
            Some(&bi) => Cell::At(bi as usize * BLOCK_CELLS + local),
            None => Cell::Missing,
        }
    }
    /// Whether cell `i` is occupied.
    #[inline]
    pub fn is_occupied(&self, i: usize) -> bool {
        self.occupied[i]
    }
    /// Density estimate of cell `i` (0 before its first evaluation).
    #[inline]
    pub fn density(&self, i: usize) -> f32 {
        self.density[i].max(0.0)
    }

    /// Distance along the ray `p + s·d` to where it leaves the cell holding `p`.
    #[inline]
    pub fn exit_distance(&self, p: &[f32; 3], d: &[f32; 3]) -> f32 {
        let mut s = f32::INFINITY;
        for a in 0..3 {
            if d[a].abs() > 1e-9 {
                let c = (p[a] / self.cell).floor();
                let bound = if d[a] > 0.0 { (c + 1.0) * self.cell } else { c * self.cell };
                s = s.min((bound - p[a]) / d[a]);
            }
        }
        s.max(0.0)
    }

    /// Adds cell `c`; `None` when the grid is full, else whether the cell is new.
    fn add_cell(&mut self, c: [i32; 3]) -> Option<bool> {
        let (b, local) = self.split(c);
        let bi = match self.blocks.get(&b) {
            Some(&bi) => bi as usize,
            None => {
                if self.density.len() + BLOCK_CELLS > self.config.max_cells {
                    return None;
                }
                let bi = self.keys.len();
                self.blocks.insert(b, bi as u32);
                self.keys.push(b);
                self.reserve_block();
                self.density.extend(std::iter::repeat_n(f32::NAN, BLOCK_CELLS));
                self.occupied.extend(std::iter::repeat_n(false, BLOCK_CELLS));
                bi
            }
        };
        let i = bi * BLOCK_CELLS + local;
        // a block holds cells no frustum reached yet: they stay missing (NaN) until one does
        let new = self.density[i].is_nan();
        if new {
            self.density[i] = UNKNOWN;
            self.occupied[i] = true;
            self.revision = next_revision();
        }
        Some(new)
    }

    /// Room for one more block of cells: the cells' buffers double as they grow, but never
    /// past `max_cells`, so that a full grid holds `max_cells` cells' worth of memory, not
    /// twice that.
    fn reserve_block(&mut self) {
        let len = self.density.len();
        if len + BLOCK_CELLS > self.density.capacity() {
            let room = (2 * len).max(len + BLOCK_CELLS).min(self.config.max_cells.max(len + BLOCK_CELLS));
            self.density.reserve_exact(room - len);
            self.occupied.reserve_exact(room - self.occupied.len());
        }
    }

    /// Adds every cell inside the view frustum of a camera at `pose` (world position and
    /// camera-to-world rotation relative to the model origin) between `near` and `far`.
    /// Returns the cells added; stops adding (with a warning) at `max_cells`.
    pub fn cover_frustum(&mut self, camera: &Camera, intr: &Intrinsics, near: f32, far: f32) -> usize {
        let r = self.cell * 0.87; // half the cell diagonal
        // points at `far` on a 9×9 grid of image directions bound the box of candidate cells
        // (padded for the spherical far cap between them); `sees` decides for each cell
        let (w, h) = (intr.width as f32, intr.height as f32);
        let mut lo = camera.origin;
        let mut hi = camera.origin;
        for i in 0..=8 {
            for j in 0..=8 {
                let d = camera.pixel_dir(intr, w * i as f32 / 8.0, h * j as f32 / 8.0);
                for a in 0..3 {
                    let p = camera.origin[a] + d[a] * far;
                    lo[a] = lo[a].min(p);
                    hi[a] = hi[a].max(p);
                }
            }
        }
        let pad = 0.1 * far + self.cell;
        lo.iter_mut().for_each(|v| *v -= pad);
        hi.iter_mut().for_each(|v| *v += pad);
        let c0 = self.cell_coords(&lo);
        let c1 = self.cell_coords(&hi);
        let (mut full, mut added) = (false, 0);
        for z in c0[2]..=c1[2] {
            for y in c0[1]..=c1[1] {
                for x in c0[0]..=c1[0] {
                    let centre =
                        [(x as f32 + 0.5) * self.cell, (y as f32 + 0.5) * self.cell, (z as f32 + 0.5) * self.cell];
                    if camera.sees(intr, &centre, r, near, far) {
                        match self.add_cell([x, y, z]) {
                            Some(new) => added += new as usize,
                            None => full = true,
                        }
                    }
                }
            }
        }
        if full {
            log::warn!("occupancy grid full ({} cells): parts of a new view are not covered", self.config.max_cells);
        }
        added
    }

    /// Re-evaluates the grid: every occupied or never evaluated cell and each other cell with
    /// probability [`Self::random_fraction`], each at a random point inside (both drawn from
    /// `seed` and the cell's index, see [`cell_draw`]), in batches of at most
    /// [`UPDATE_BATCH`] points handed to `densities` (which fills σ per point); then refreshes
    /// which cells are occupied. The batches bound the update's working set whatever the grid's
    /// size. Returns the cells evaluated; on an error of `densities` the cells already
    /// evaluated keep their estimates and the occupied cells stay as they were.
    pub fn update<E>(
        &mut self,
        seed: u32,
        buffers: &mut UpdateBuffers,
        densities: impl FnMut(&[[f32; 3]], &mut Vec<f32>) -> Result<(), E>,
    ) -> Result<usize, E> {
        self.update_in_batches(seed, buffers, UPDATE_BATCH, densities)
    }

    fn update_in_batches<E>(
        &mut self,
        seed: u32,
        buffers: &mut UpdateBuffers,
        batch: usize,
        mut densities: impl FnMut(&[[f32; 3]], &mut Vec<f32>) -> Result<(), E>,
    ) -> Result<usize, E> {
        let (mut cursor, mut evaluated) = (0, 0);
        loop {
            self.next_targets(&mut cursor, seed, buffers, batch.max(1));
            if buffers.cells.is_empty() {
                break;
            }
            densities(&buffers.points, &mut buffers.sigma)?;
            self.fold_densities(&buffers.cells, &buffers.sigma);
            evaluated += buffers.cells.len();
        }
        self.refresh_occupied();
        Ok(evaluated)
    }

    /// The next at most `batch` cells of an update from cell `cursor` on, with a random point
    /// inside each. The earlier batches' estimates do not change which cells come next
    /// (occupancy is refreshed only at the end), so the batches give what one batch would.
    fn next_targets(&self, cursor: &mut usize, seed: u32, buffers: &mut UpdateBuffers, batch: usize) {
        buffers.cells.clear();
        buffers.points.clear();
        let random = self.random_fraction();
        while *cursor < self.density.len() && buffers.cells.len() < batch {
            let i = *cursor;
            let drawn = || unit(cell_draw(seed, i as u32, 0)) < random;
            if !self.density[i].is_nan() && (self.occupied[i] || drawn()) {
                self.push_target(i, seed, buffers);
            }
            *cursor += 1;
        }
    }

    /// Adds cell `i` and a random point inside it to an update's batch.
    fn push_target(&self, i: usize, seed: u32, buffers: &mut UpdateBuffers) {
        let (b, local) = (self.keys[i / BLOCK_CELLS], (i % BLOCK_CELLS) as i32);
        let l = [local % BLOCK, (local / BLOCK) % BLOCK, local / (BLOCK * BLOCK)];
        buffers.cells.push(i);
        buffers.points.push(std::array::from_fn(|a| {
            ((b[a] * BLOCK + l[a]) as f32 + unit(cell_draw(seed, i as u32, 1 + a as u32))) * self.cell
        }));
    }

    /// Folds in the densities of an update's batch: `sigma[k]` at the point of `cells[k]`.
    fn fold_densities(&mut self, cells: &[usize], sigma: &[f32]) {
        let decay = self.config.decay as f32;
        for (&i, &s) in cells.iter().zip(sigma) {
            let s = if s.is_finite() { s.max(0.0) } else { 0.0 };
            let old = self.density[i];
            self.density[i] = if old == UNKNOWN || old.is_nan() { s } else { (old * decay).max(s) };
        }
    }

    /// Which cells are occupied, from their estimates.
    fn refresh_occupied(&mut self) {
        let (mut sum, mut count) = (0.0f64, 0usize);
        for &d in &self.density {
            if d >= 0.0 {
                sum += d as f64;
                count += 1;
            }
        }
        let mean = if count > 0 { sum / count as f64 } else { 0.0 };
        let limit = (self.threshold_density() as f64).min(mean) as f32;
        for (o, &d) in self.occupied.iter_mut().zip(&self.density) {
            *o = d == UNKNOWN || (d >= 0.0 && d > limit);
        }
        self.limit = limit;
        self.revision = next_revision();
    }

    /// Density above which an evaluated cell is occupied: `min(threshold_density, the mean
    /// estimate)` as of the last update.
    pub fn occupied_limit(&self) -> f32 {
        self.limit
    }

    /// The configured threshold as a density: `threshold` over the smallest marching step.
    pub fn threshold_density(&self) -> f32 {
        (self.config.threshold / self.reference_step) as f32
    }

    /// Probability with which an update evaluates a cell that is not occupied:
    /// `random_cells_per_update` over the cells, at most 1.
    pub fn random_fraction(&self) -> f32 {
        (self.config.random_cells_per_update as f64 / self.density.len().max(1) as f64).min(1.0) as f32
    }

    /// The estimate of every cell: NaN where no keyframe saw the cell, −1 where it was never
    /// evaluated, else its density.
    pub fn estimates(&self) -> &[f32] {
        &self.density
    }

    /// Takes the estimates of an update run elsewhere (a GPU backend's), one per cell in the
    /// order of [`Self::estimates`], and refreshes which cells are occupied. A cell no keyframe
    /// saw stays so. Refused when the count differs from the grid's.
    pub fn set_estimates(&mut self, estimates: &[f32]) -> Result<(), String> {
        if estimates.len() != self.density.len() {
            return Err(format!("{} estimates for {} cells", estimates.len(), self.density.len()));
        }
        for (d, &e) in self.density.iter_mut().zip(estimates) {
            if !d.is_nan() {
                *d = if e == UNKNOWN || (e.is_finite() && e >= 0.0) { e } else { 0.0 };
            }
        }
        self.refresh_occupied();
        Ok(())
    }

    /// Centres of the occupied, evaluated cells (metres, model frame), e.g. to show the region.
    pub fn occupied_centres(&self) -> Vec<[f32; 3]> {
        (0..self.density.len())
            .filter(|&i| self.occupied[i] && self.density[i] >= 0.0)
            .map(|i| {
                let (b, local) = (self.keys[i / BLOCK_CELLS], (i % BLOCK_CELLS) as i32);
                let l = [local % BLOCK, (local / BLOCK) % BLOCK, local / (BLOCK * BLOCK)];
                std::array::from_fn(|a| ((b[a] * BLOCK + l[a]) as f32 + 0.5) * self.cell)
            })
            .collect()
    }

    /// The state for a checkpoint: block keys and per-cell densities (NaN = missing,
    /// −1 = never evaluated).
    pub fn to_parts(&self) -> (Vec<[i32; 3]>, Vec<f32>) {
        (self.keys.clone(), self.density.clone())
    }

    /// A grid from checkpoint parts; `None` when they do not fit together.
    pub fn from_parts(
        config: OccupancyConfig,
        reference_step_m: f64,
        keys: Vec<[i32; 3]>,
        density: Vec<f32>,
    ) -> Option<Self> {
        if density.len() != keys.len() * BLOCK_CELLS {
            return None;
        }
        let mut g = OccupancyGrid::new(config, reference_step_m);
        for (i, k) in keys.iter().enumerate() {
            if g.blocks.insert(*k, i as u32).is_some() {
                return None;
            }
        }
        g.keys = keys;
        g.occupied = vec![false; density.len()];
        g.density = density;
        g.refresh_occupied();
        Some(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Vector3};

    fn camera_at_origin_looking_down_x() -> (Camera, Intrinsics) {
        let rot = nalgebra::UnitQuaternion::face_towards(&Vector3::x(), &Vector3::z());
        // face_towards maps z to the target direction; optical y must point down (−z world)
        let pose = Isometry3::from_parts(nalgebra::Translation3::identity(), rot);
        let intr = Intrinsics { width: 32, height: 24, fx: 25.6, fy: 25.6, cx: 16.0, cy: 12.0 };
        (Camera::from_pose(&pose, &Vector3::zeros()), intr)
    }

    #[test]
    fn frustum_cover_adds_cells_only_in_view() {
        let (cam, intr) = camera_at_origin_looking_down_x();
        let mut g = OccupancyGrid::new(OccupancyConfig { cell_m: 0.5, ..Default::default() }, 0.02);
        let added = g.cover_frustum(&cam, &intr, 0.1, 5.0);
        assert!(added > 50, "{added}");
        assert!(matches!(g.cell_at(&[3.0, 0.1, 0.1]), Cell::At(_)));
        assert!(!matches!(g.cell_at(&[-3.0, 0.1, 0.1]), Cell::At(i) if !g.density[i].is_nan()));
        // covering again adds nothing
        assert_eq!(g.cover_frustum(&cam, &intr, 0.1, 5.0), 0);
    }

    #[test]
    fn a_full_grid_holds_no_more_memory_than_its_cells() {
        let (cam, intr) = camera_at_origin_looking_down_x();
        let max_cells = 37 * BLOCK_CELLS;
        let mut g = OccupancyGrid::new(OccupancyConfig { cell_m: 0.05, max_cells, ..Default::default() }, 0.02);
        g.cover_frustum(&cam, &intr, 0.1, 5.0);
        assert!(g.cell_count() + BLOCK_CELLS > max_cells, "the grid filled up: {} cells", g.cell_count());
        assert!(g.density.capacity() <= max_cells && g.occupied.capacity() <= max_cells, "{}", g.density.capacity());
    }

    #[test]
    fn updates_decay_and_threshold() {
        let (cam, intr) = camera_at_origin_looking_down_x();
        let mut g = OccupancyGrid::new(OccupancyConfig { cell_m: 0.5, ..Default::default() }, 0.02);
        g.cover_frustum(&cam, &intr, 0.1, 5.0);
        // density only near x = 3 m; every point lies in the cell it is asked for
        let evaluated = g
            .update(1, &mut UpdateBuffers::default(), |pts, sigma| {
                sigma.clear();
                sigma.extend(pts.iter().map(|p| if (p[0] - 3.0).abs() < 0.5 { 50.0 } else { 0.0 }));
                Ok::<_, ()>(())
            })
            .unwrap();
        assert!(evaluated > 0);
        let Cell::At(far) = g.cell_at(&[4.6, 0.1, 0.1]) else { panic!("cell missing") };
        assert!(!g.is_occupied(far));
        let n = g.occupied_count();
        assert!(n > 0 && n < g.cell_count());
        let (keys, dens) = g.to_parts();
        let back = OccupancyGrid::from_parts(g.config.clone(), 0.02, keys, dens).unwrap();
        assert_eq!(back.occupied_count(), n);
    }

    /// An update in batches gives what one batch of every cell gives, and never hands more than
    /// a batch of points at once.
    #[test]
    fn an_update_in_batches_equals_one_in_a_single_batch() {
        let (cam, intr) = camera_at_origin_looking_down_x();
        let config = OccupancyConfig { cell_m: 0.25, random_cells_per_update: 3000, ..Default::default() };
        let mut fresh = OccupancyGrid::new(config, 0.02);
        fresh.cover_frustum(&cam, &intr, 0.1, 5.0);
        // a field whose density depends on the point, so that a point drawn out of turn shows
        let field = |p: &[f32; 3]| if (p[0] - 3.0).abs() < 0.4 { 40.0 + p[1].abs() } else { 0.01 * p[2].abs() };
        let run = |batch: usize, updates: usize| {
            let (mut g, mut buffers) = (fresh.clone(), UpdateBuffers::default());
            let mut largest = 0;
            for u in 0..updates {
                g.update_in_batches(5 + u as u32, &mut buffers, batch, |pts, sigma| {
                    largest = largest.max(pts.len());
                    assert!(pts.iter().all(|p| matches!(fresh.cell_at(p), Cell::At(_))), "points in the grid's cells");
                    sigma.clear();
                    sigma.extend(pts.iter().map(field));
                    Ok::<_, ()>(())
                })
                .unwrap();
            }
            (g.to_parts(), g.occupied_count(), largest)
        };
        let (whole, occupied, largest_whole) = run(usize::MAX, 3);
        assert!(largest_whole > 1000, "{largest_whole} points in one batch");
        let (batched, occupied_batched, largest) = run(97, 3);
        assert!(largest <= 97, "{largest}");
        assert_eq!(occupied, occupied_batched);
        assert!(occupied > 0 && occupied < fresh.cell_count(), "{occupied} of {}", fresh.cell_count());
        assert_eq!(whole.0, batched.0);
        assert!(whole.1.iter().zip(&batched.1).all(|(a, b)| a.to_bits() == b.to_bits()), "the same estimates");
        // an error midway leaves the occupied cells as they were
        let mut g = fresh.clone();
        let before = g.occupied_count();
        let mut calls = 0;
        let failed = g.update_in_batches(5, &mut UpdateBuffers::default(), 97, |pts, sigma| {
            calls += 1;
            if calls == 3 {
                return Err("backend lost");
            }
            sigma.clear();
            sigma.extend(pts.iter().map(|_| 0.0));
            Ok(())
        });
        assert_eq!(failed, Err("backend lost"));
        assert_eq!(g.occupied_count(), before);
    }

    #[test]
    fn exit_distance_reaches_the_next_border() {
        let g = OccupancyGrid::new(OccupancyConfig { cell_m: 1.0, ..Default::default() }, 0.02);
        let s = g.exit_distance(&[0.25, 0.5, 0.5], &[1.0, 0.0, 0.0]);
        assert!((s - 0.75).abs() < 1e-6);
        let s = g.exit_distance(&[0.25, 0.5, 0.5], &[-0.6, 0.8, 0.0]);
        assert!((s - (0.25f32 / 0.6).min(0.5 / 0.8)).abs() < 1e-6);
    }
}
