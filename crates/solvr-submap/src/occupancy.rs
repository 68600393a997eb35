//! Sparse Bayesian occupancy map: supereight2's MultiresOFusion simplified to one resolution
//! (docs/DESIGN.md, stage 2). Blocks of 8³ voxels live in an `FxHashMap`; each voxel keeps a running mean of
//! log-odds samples with a capped weight. A depth image is integrated by projecting the voxel
//! centres of the frustum's blocks into the image (not by casting one ray per pixel), in
//! parallel over blocks.

use crate::config::{SensorModel, SigmaSource};
pub use crate::update::sample;
use crate::update::{Frame, View, update_block};
use rayon::prelude::*;
use rustc_hash::{FxHashMap, FxHashSet};
use solvr_core::voxel::floor_i32;
use solvr_core::{Calibration, DepthImage, Iso3, Result, invalid};

/// Log-odds bounds and weight cap of supereight2.
pub const L_MIN: f32 = -5.015;
pub const L_MAX: f32 = 5.015;
pub const W_MAX: u16 = 20;
/// Voxels per block edge.
pub const BLOCK: i32 = 8;
/// The block allocation pass samples pixels at most this fraction of a block apart at the far
/// limit (2 px at 0.1 m voxels on KITTI, 4 px at 0.2 m), so every block of the band is still hit.
const ALLOC_SPACING_BLOCKS: f32 = 1.0 / 6.0;
const BLOCK_VOXELS: usize = (BLOCK * BLOCK * BLOCK) as usize;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Voxel {
    /// Mean log-odds sample.
    pub occ: f32,
    /// Number of samples fused, capped at [`W_MAX`] while integrating (a merged map sums them).
    /// Zero means never observed.
    pub w: u16,
}

impl Voxel {
    #[inline]
    pub fn observed(&self) -> bool {
        self.w > 0
    }
    #[inline]
    pub fn log_odds(&self) -> f32 {
        self.occ * self.w as f32
    }
    #[inline]
    pub fn occupied(&self) -> bool {
        self.w > 0 && self.occ > 0.0
    }
    #[inline]
    pub fn free(&self) -> bool {
        self.w > 0 && self.occ < 0.0
    }
    /// occ ← (occ·(w − 1) + s)/w after w += 1 (below the cap), written as occ + (s − occ)/w.
    #[inline]
    pub fn update(&mut self, s: f32) {
        if self.w < W_MAX {
            self.w += 1;
        }
        let inv_w = INV_W
            .get(self.w as usize)
            .copied()
            .unwrap_or(1.0 / self.w as f32);
        self.occ += (s - self.occ) * inv_w;
    }
}

const INV_W: [f32; W_MAX as usize + 1] = {
    let mut a = [0.0; W_MAX as usize + 1];
    let mut i = 1;
    while i <= W_MAX as usize {
        a[i] = 1.0 / i as f32;
        i += 1;
    }
    a
};

pub type Block = [Voxel; BLOCK_VOXELS];

/// The block of voxel `k` and the voxel's index in it.
#[inline]
pub(crate) fn block_of(k: [i32; 3]) -> ([i32; 3], usize) {
    let b = [k[0] >> 3, k[1] >> 3, k[2] >> 3];
    let i = (k[0] & 7) as usize + 8 * (k[1] & 7) as usize + 64 * (k[2] & 7) as usize;
    (b, i)
}

/// What one integration did, for the benchmarks.
#[derive(Clone, Copy, Debug, Default)]
pub struct IntegrateStats {
    pub blocks_allocated: usize,
    pub blocks_visited: usize,
    pub voxels_updated: usize,
    /// Time spent allocating the band's blocks and updating the visited blocks.
    pub alloc_ms: f64,
    pub update_ms: f64,
}

#[derive(Clone, Debug)]
pub struct OccupancyMap {
    voxel: f32,
    blocks: FxHashMap<[i32; 3], Box<Block>>,
}

/// `world_from_cam` must be a proper rigid transform: a unit quaternion and a finite translation.
pub fn check_pose(pose: &Iso3, what: &str) -> Result<()> {
    let q = pose.rotation.quaternion();
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        invalid!("{what}: pose is not a rotation (quaternion norm {n:.6}, expected 1)");
    }
    let t = pose.translation.vector;
    if !t.iter().all(|v| v.is_finite()) {
        invalid!("{what}: pose has a non-finite translation {t:?}");
    }
    Ok(())
}

/// Checks a depth image against the calibration and returns the number of valid pixels.
/// NaN marks "no depth"; anything else must be a positive finite depth.
pub fn check_depth(
    depth: &DepthImage,
    calib: &Calibration,
    what: &str,
    need_sigma: bool,
) -> Result<usize> {
    if depth.width != calib.width || depth.height != calib.height {
        invalid!(
            "{what}: depth image is {}x{}, the calibration says {}x{}",
            depth.width,
            depth.height,
            calib.width,
            calib.height
        );
    }
    let n = depth.width * depth.height;
    if depth.depth.len() != n || depth.sigma.len() != n {
        invalid!(
            "{what}: depth image holds {} depths and {} sigmas for {}x{} pixels",
            depth.depth.len(),
            depth.sigma.len(),
            depth.width,
            depth.height
        );
    }
    // One branch-free pass (it vectorises), in parallel: this runs on every frame, twice
    // (segmentation and integration). The offending pixel is searched only on failure.
    let bad = |z: f32, s: f32| {
        !z.is_nan() & (!(z.is_finite() & (z > 0.0)) | (need_sigma & !(s.is_finite() & (s >= 0.0))))
    };
    let (valid, any_bad) = depth
        .depth
        .par_chunks(16_384)
        .zip(depth.sigma.par_chunks(16_384))
        .map(|(zs, ss)| {
            let (mut valid, mut any_bad) = (0usize, false);
            for (&z, &s) in zs.iter().zip(ss) {
                valid += !z.is_nan() as usize;
                any_bad |= bad(z, s);
            }
            (valid, any_bad)
        })
        .reduce(|| (0, false), |a, b| (a.0 + b.0, a.1 | b.1));
    if any_bad {
        let i = (0..n)
            .find(|&i| bad(depth.depth[i], depth.sigma[i]))
            .unwrap_or(0);
        let (z, s) = (depth.depth[i], depth.sigma[i]);
        let (u, v) = (i % depth.width, i / depth.width);
        if !(z.is_finite() && z > 0.0) {
            invalid!(
                "{what}: pixel ({u}, {v}): depth {z} is not positive and finite (NaN marks no depth)"
            );
        }
        invalid!(
            "{what}: pixel ({u}, {v}): depth {z} has sigma {s}, not a finite non-negative number"
        );
    }
    if valid == 0 {
        invalid!(
            "{what}: depth image has no valid pixel (all NaN): the depth stage failed on this frame"
        );
    }
    Ok(valid)
}

impl OccupancyMap {
    pub fn new(voxel: f32) -> Self {
        assert!(voxel > 0.0, "voxel size must be positive");
        Self {
            voxel,
            blocks: FxHashMap::default(),
        }
    }

    pub fn voxel(&self) -> f32 {
        self.voxel
    }

    pub fn block_count(&self) -> usize {
        self.blocks.len()
    }

    /// Heap bytes held: the blocks plus the hash table's slots.
    pub fn memory_bytes(&self) -> usize {
        self.blocks.len() * std::mem::size_of::<Block>()
            + self.blocks.capacity() * (std::mem::size_of::<([i32; 3], Box<Block>)>() + 1)
    }

    pub fn voxel_key(&self, p: &[f32; 3]) -> [i32; 3] {
        solvr_core::voxel::voxel_key(p, self.voxel)
    }

    /// The voxel with integer key `k`, `None` when its block is not allocated.
    pub fn get(&self, k: [i32; 3]) -> Option<&Voxel> {
        let (b, i) = block_of(k);
        self.blocks.get(&b).map(|blk| &blk[i])
    }

    pub(crate) fn block(&self, key: &[i32; 3]) -> Option<&Block> {
        self.blocks.get(key).map(|b| &**b)
    }

    pub fn get_mut_or_insert(&mut self, k: [i32; 3]) -> &mut Voxel {
        let (b, i) = block_of(k);
        &mut self
            .blocks
            .entry(b)
            .or_insert_with(|| Box::new([Voxel::default(); BLOCK_VOXELS]))[i]
    }

    /// Fuses one depth image taken at `world_from_cam` (one pass, parallel over blocks).
    pub fn integrate(
        &mut self,
        depth: &DepthImage,
        world_from_cam: &Iso3,
        calib: &Calibration,
        model: &SensorModel,
    ) -> Result<IntegrateStats> {
        check_pose(world_from_cam, "integrate")?;
        check_depth(
            depth,
            calib,
            "integrate",
            model.sigma_source == SigmaSource::Stereo,
        )?;
        Ok(self.integrate_checked(depth, world_from_cam, calib, model))
    }

    /// [`OccupancyMap::integrate`] for a caller that has already checked the pose and the depth
    /// image (the submap builder checks each frame once, naming it in the error).
    pub(crate) fn integrate_checked(
        &mut self,
        depth: &DepthImage,
        world_from_cam: &Iso3,
        calib: &Calibration,
        model: &SensorModel,
    ) -> IntegrateStats {
        let view = View::new(world_from_cam, calib);
        let far = model.max_depth + model.tau_max_vox * self.voxel;
        let t_alloc = std::time::Instant::now();
        let band = BandRays::new(self.voxel, world_from_cam, &view, model);
        let row_keys: Vec<Vec<[i32; 3]>> = (0..depth.height)
            .into_par_iter()
            .step_by(band.stride)
            .map(|v| band.new_keys_of_row(depth, v, &self.blocks))
            .collect();
        let allocated = self.allocate(&row_keys);
        // Visit every allocated block the frustum touches (old ones too: that is how free space
        // seen by a later frame carves voxels an earlier frame got wrong).
        let alloc_ms = t_alloc.elapsed().as_secs_f64() * 1e3;
        let t_update = std::time::Instant::now();
        let (visited, updated) = self.update_visible(depth, &view, model, far);
        let update_ms = t_update.elapsed().as_secs_f64() * 1e3;
        IntegrateStats {
            blocks_allocated: allocated,
            blocks_visited: visited,
            voxels_updated: updated,
            alloc_ms,
            update_ms,
        }
    }

    /// Allocates the blocks of `keys` (each row's new keys); returns how many were new.
    fn allocate(&mut self, row_keys: &[Vec<[i32; 3]>]) -> usize {
        let mut new_keys: FxHashSet<[i32; 3]> = FxHashSet::default();
        for keys in row_keys {
            new_keys.extend(keys.iter().copied());
        }
        let allocated = new_keys.len();
        // A first frame allocates thousands of 4 KiB blocks: zeroing them is most of the
        // allocation pass, so it runs in parallel and the serial insertion only moves pointers.
        let new_blocks: Vec<([i32; 3], Box<Block>)> = new_keys
            .into_par_iter()
            .map(|k| (k, Box::new([Voxel::default(); BLOCK_VOXELS])))
            .collect();
        self.blocks.reserve(allocated);
        self.blocks.extend(new_blocks);
        allocated
    }

    /// Fuses the frame into every allocated block within the frustum (parallel over blocks);
    /// returns (blocks visited, voxels updated).
    fn update_visible(
        &mut self,
        depth: &DepthImage,
        view: &View,
        model: &SensorModel,
        far: f32,
    ) -> (usize, usize) {
        let voxel = self.voxel;
        let block_size = voxel * BLOCK as f32;
        // Inverse depth once per pixel: the interpolation works on it (linear on planes).
        let inv_depth: Vec<f32> = depth.depth.par_iter().map(|z| 1.0 / z).collect();
        let half_diag = 0.5 * block_size * 3f32.sqrt();
        let mut visit: Vec<(&[i32; 3], &mut Box<Block>)> = self
            .blocks
            .iter_mut()
            .filter(|(k, _)| {
                let c = [
                    (k[0] as f32 + 0.5) * block_size,
                    (k[1] as f32 + 0.5) * block_size,
                    (k[2] as f32 + 0.5) * block_size,
                ];
                view.sphere_visible(view.to_cam(c), half_diag, model.near, far)
            })
            .collect();
        let visited = visit.len();
        let frame = Frame {
            view,
            depth,
            inv_depth: &inv_depth,
            model,
            voxel,
            far,
            simd: Frame::simd_available(),
        };
        let updated: usize = visit
            .par_iter_mut()
            .map(|(key, block)| update_block(key, block, &frame))
            .sum();
        (visited, updated)
    }

    /// Centres of the occupied voxels (`occ·w > 0`), in the world frame.
    pub fn occupied_centres(&self) -> Vec<[f32; 3]> {
        self.occupied_centres_min(1)
    }

    /// [`Self::occupied_centres`] of the voxels fused from at least `min_hits` samples.
    pub fn occupied_centres_min(&self, min_hits: u16) -> Vec<[f32; 3]> {
        self.collect_centres(|_, _, v| v.occupied() && v.w >= min_hits)
    }

    /// Centres of the occupied voxels that touch observed free space across a face: the surface
    /// layer where the log-odds field crosses zero. The occupied voxels behind it are there only
    /// because the sensor model marks the band up to τ behind a surface as occupied.
    pub fn surface_centres(&self) -> Vec<[f32; 3]> {
        self.surface_centres_min(1)
    }

    /// [`Self::surface_centres`] of the voxels fused from at least `min_hits` samples.
    pub fn surface_centres_min(&self, min_hits: u16) -> Vec<[f32; 3]> {
        self.collect_centres(|map, k, v| {
            v.occupied()
                && v.w >= min_hits
                && [
                    [1, 0, 0],
                    [-1, 0, 0],
                    [0, 1, 0],
                    [0, -1, 0],
                    [0, 0, 1],
                    [0, 0, -1],
                ]
                .iter()
                .any(|d| {
                    map.get([k[0] + d[0], k[1] + d[1], k[2] + d[2]])
                        .is_some_and(Voxel::free)
                })
        })
    }

    fn collect_centres(
        &self,
        keep: impl Fn(&Self, [i32; 3], &Voxel) -> bool + Sync,
    ) -> Vec<[f32; 3]> {
        let mut keys: Vec<&[i32; 3]> = self.blocks.keys().collect();
        // Sorted so the output order does not depend on the hash table's history.
        keys.sort_unstable();
        let parts: Vec<Vec<[f32; 3]>> = keys
            .par_iter()
            .map(|b| {
                let blk = &self.blocks[*b];
                let mut out = Vec::new();
                for (i, v) in blk.iter().enumerate() {
                    if !v.occupied() {
                        continue;
                    }
                    let k = [
                        b[0] * BLOCK + (i % 8) as i32,
                        b[1] * BLOCK + ((i / 8) % 8) as i32,
                        b[2] * BLOCK + (i / 64) as i32,
                    ];
                    if keep(self, k, v) {
                        out.push(solvr_core::voxel::voxel_centre(&k, self.voxel));
                    }
                }
                out
            })
            .collect();
        parts.concat()
    }

    /// Whether the voxel containing world point `p` is occupied.
    pub fn occupied_at(&self, p: &[f32; 3]) -> bool {
        self.get(self.voxel_key(p)).is_some_and(Voxel::occupied)
    }

    /// Bayesian fusion of maps built from disjoint sets of frames: the log-odds add (the
    /// measurements are independent), so each merged voxel holds the summed weight and
    /// `occ = Σ occ_k·w_k / Σ w_k`, keeping `log_odds = occ·w`.
    pub fn merged(maps: &[&OccupancyMap]) -> Result<OccupancyMap> {
        let Some(first) = maps.first() else {
            invalid!("merging needs at least one map");
        };
        let voxel = first.voxel;
        if maps.iter().any(|m| m.voxel != voxel) {
            invalid!("cannot merge maps of different voxel sizes");
        }
        let mut keys: Vec<[i32; 3]> = maps.iter().flat_map(|m| m.blocks.keys().copied()).collect();
        keys.par_sort_unstable();
        keys.dedup();
        let blocks: Vec<([i32; 3], Box<Block>)> = keys
            .into_par_iter()
            .map(|k| {
                let mut sum_l = [0f32; BLOCK_VOXELS];
                let mut sum_w = [0u32; BLOCK_VOXELS];
                for m in maps {
                    if let Some(b) = m.blocks.get(&k) {
                        for i in 0..BLOCK_VOXELS {
                            sum_l[i] += b[i].log_odds();
                            sum_w[i] += b[i].w as u32;
                        }
                    }
                }
                let mut out = Box::new([Voxel::default(); BLOCK_VOXELS]);
                for i in 0..BLOCK_VOXELS {
                    if sum_w[i] > 0 {
                        let w = sum_w[i].min(u16::MAX as u32);
                        out[i] = Voxel {
                            occ: sum_l[i] / w as f32,
                            w: w as u16,
                        };
                    }
                }
                (k, out)
            })
            .collect();
        Ok(OccupancyMap {
            voxel,
            blocks: blocks.into_iter().collect(),
        })
    }
}

/// The blocks of the band around each measured surface point (−3σ in front of it to τ
/// behind), found along the rays of a sparse pixel grid.
struct BandRays<'a> {
    view: &'a View,
    model: &'a SensorModel,
    voxel: f32,
    block_size: f32,
    /// world_from_cam: a ray's origin is its translation, its point at scale f is t + f·R·p.
    m: nalgebra::Matrix4<f32>,
    /// Pixel grid step in both directions.
    stride: usize,
}

impl<'a> BandRays<'a> {
    fn new(voxel: f32, world_from_cam: &Iso3, view: &'a View, model: &'a SensorModel) -> Self {
        let block_size = voxel * BLOCK as f32;
        // A block (0.8 m at 0.1 m voxels) spans many pixels even at the far limit (a KITTI pixel
        // is ~5.5 cm at 40 m), so a sparse pixel grid still finds every block of the band.
        let pixel_at_far = model.max_depth / view.fx.max(view.fy);
        let stride =
            ((ALLOC_SPACING_BLOCKS * block_size / pixel_at_far).floor() as usize).clamp(1, 8);
        BandRays {
            view,
            model,
            voxel,
            block_size,
            m: world_from_cam.to_homogeneous().cast::<f32>(),
            stride,
        }
    }

    /// The band's block keys along pixel row `v` that `existing` does not hold yet.
    fn new_keys_of_row(
        &self,
        depth: &DepthImage,
        v: usize,
        existing: &FxHashMap<[i32; 3], Box<Block>>,
    ) -> Vec<[i32; 3]> {
        let mut keys = Vec::new();
        let mut last = [i32::MIN; 3];
        for u in (0..depth.width).step_by(self.stride) {
            let z = depth.depth[v * depth.width + u];
            if !(z >= self.model.near && z <= self.model.max_depth) {
                continue;
            }
            let s = depth.sigma[v * depth.width + u];
            self.ray_keys(u, v, z, s, &mut keys, &mut last);
        }
        // Neighbouring rays hit the same few blocks over and over: a small direct-mapped
        // cache drops most repeats without a sort. Within a partial most of the band's
        // blocks exist already; dropping them here, in parallel, leaves the serial
        // insertion only the new ones.
        let mut seen = [[i32::MIN; 3]; 64];
        keys.retain(|k| {
            let h = (k[0].wrapping_mul(73_856_093)
                ^ k[1].wrapping_mul(19_349_663)
                ^ k[2].wrapping_mul(83_492_791)) as u32 as usize
                % seen.len();
            if seen[h] == *k {
                return false;
            }
            seen[h] = *k;
            !existing.contains_key(k)
        });
        keys
    }

    /// The block keys along pixel (u, v)'s ray through its band, consecutive repeats dropped.
    #[inline]
    fn ray_keys(
        &self,
        u: usize,
        v: usize,
        z: f32,
        sigma_px: f32,
        keys: &mut Vec<[i32; 3]>,
        last: &mut [i32; 3],
    ) {
        let (view, m) = (self.view, &self.m);
        let inv_block = 1.0 / self.block_size;
        let (sigma, tau) = self.model.sigma_tau(z, sigma_px, self.voxel);
        let p = [
            (u as f32 - view.cx) * z / view.fx,
            (v as f32 - view.cy) * z / view.fy,
            z,
        ];
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let rp = [
            m[(0, 0)] * p[0] + m[(0, 1)] * p[1] + m[(0, 2)] * p[2],
            m[(1, 0)] * p[0] + m[(1, 1)] * p[1] + m[(1, 2)] * p[2],
            m[(2, 0)] * p[0] + m[(2, 1)] * p[1] + m[(2, 2)] * p[2],
        ];
        let (lo, hi) = (-3.0 * sigma, tau);
        let steps = ((hi - lo) / (0.5 * self.block_size)).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let delta = lo + (hi - lo) * k as f32 / steps as f32;
            let f = 1.0 + delta / range;
            let key = [
                floor_i32((m[(0, 3)] + f * rp[0]) * inv_block),
                floor_i32((m[(1, 3)] + f * rp[1]) * inv_block),
                floor_i32((m[(2, 3)] + f * rp[2]) * inv_block),
            ];
            if key != *last {
                keys.push(key);
                *last = key;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_function_matches_spec() {
        let (sigma, tau) = (0.1, 0.4);
        assert_eq!(sample(-0.31, sigma, tau), Some(L_MIN));
        assert!((sample(-0.3, sigma, tau).unwrap() - L_MIN).abs() < 1e-5);
        assert!(
            sample(0.0, sigma, tau).unwrap().abs() < 1e-5,
            "ramp crosses 0 at the surface"
        );
        let plateau = (-L_MIN * tau / (6.0 * sigma)).min(L_MAX);
        assert!((sample(0.25, sigma, tau).unwrap() - plateau).abs() < 1e-5);
        assert_eq!(sample(0.4, sigma, tau), None, "occluded");
        // The ramp is continuous at τ/2 and capped at l_max.
        assert!((sample(0.2 - 1e-4, sigma, tau).unwrap() - plateau).abs() < 1e-2);
        assert!(sample(0.3, 0.01, 1.2).unwrap() <= L_MAX);
    }

    #[test]
    fn voxel_update_is_a_capped_running_mean() {
        let mut v = Voxel::default();
        assert!(!v.observed());
        v.update(2.0);
        v.update(-1.0);
        assert_eq!(v.w, 2);
        assert!((v.occ - 0.5).abs() < 1e-6);
        for _ in 0..100 {
            v.update(L_MIN);
        }
        assert_eq!(v.w, W_MAX);
        assert!(v.free() && v.log_odds() < -90.0);
    }

    #[test]
    fn block_indexing_handles_negative_keys() {
        assert_eq!(block_of([-1, 0, 7]), ([-1, 0, 0], 7 + 64 * 7));
        assert_eq!(block_of([8, -9, 0]), ([1, -2, 0], 8 * 7));
        let mut m = OccupancyMap::new(0.1);
        m.get_mut_or_insert([-1, -1, -1]).update(1.0);
        assert!(m.occupied_at(&[-0.05, -0.05, -0.05]));
        assert!(!m.occupied_at(&[0.05, -0.05, -0.05]));
        assert_eq!(m.occupied_centres().len(), 1);
    }
}
