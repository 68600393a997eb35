//! The inlier ratio of a (submap, scan) pair under the ground-truth transform (docs/DESIGN.md, learning).
//!
//! Definition (this project's; the paper borrows the idea from GeoAdapt without defining it):
//! 0. drop the ground (z ≤ `ground_z`, −1.5 m as the network does; configurable);
//! 1. crop both clouds to `radius` in the xy plane around their own origin (the model's radius);
//! 2. voxel-downsample both at `voxel` (0.3 m; centroids, `solvr_core::voxel::voxel_downsample`);
//! 3. move the submap into the scan's frame by `scan_from_submap`;
//! 4. keep the moved submap points the LiDAR could have measured at all: elevation from the scan's
//!    origin inside `lidar_fov_deg` (the HDL-64E's −24.8° … +2°; `None` keeps all);
//! 5. the ratio is the fraction of those points that have a scan point within `inlier_dist`
//!    (0.5 m). It is therefore directional: "how much of what the scan could see of the submap
//!    it explains". Step 4 matters: a camera sees facades to their roofs, a LiDAR whose beams
//!    top out at +2° does not; on simulated towns ~90 % of a stereo submap lies outside the
//!    scan's field of view, and without step 4 even co-located pairs score under 0.1.
//!
//! An empty submap has ratio 0. Pairs whose origins are farther apart than `2·radius + inlier_dist`
//! in xy cannot share a point after the crop and are not computed (ratio 0), which is exact.

use rayon::prelude::*;
use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};
use solvr_core::elevation::{ElevationWindow, HDL64_ELEVATION_DEG};
use solvr_core::voxel::{voxel_downsample, voxel_key};
use solvr_core::{Iso3, PointCloud, Result};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InlierConfig {
    /// Points at or below this z (m, the (virtual) LiDAR frame) are dropped first, as the network
    /// drops them (solvr-net's `ground_z`); `-inf` keeps the ground. docs/DESIGN.md, learning is silent on the
    /// ground; kept, it dominates the ratio (every pair within ~35 m of flat road scores > 0.3).
    pub ground_z: f32,
    pub radius: f32,
    pub voxel: f32,
    pub inlier_dist: f32,
    /// Vertical field of view of the scanning LiDAR (degrees, [lowest, highest] beam).
    pub lidar_fov_deg: Option<[f32; 2]>,
}

impl Default for InlierConfig {
    fn default() -> Self {
        Self {
            ground_z: -1.5,
            // solvr-net's crop radius (Quantisation::default): the same region the network sees.
            radius: 40.0,
            voxel: 0.3,
            inlier_dist: 0.5,
            lidar_fov_deg: Some(HDL64_ELEVATION_DEG),
        }
    }
}

/// A cloud cropped and downsampled once, reused for every pair it takes part in. Its points are
/// also hashed into cubes of side `inlier_dist`, so "is there a point within `inlier_dist`" is
/// answered exactly from the 27 cubes around a query (several times faster than a kd-tree
/// nearest-neighbour search, which finds the distance we do not need).
pub struct Prepared {
    pub points: Vec<[f32; 3]>,
    cell: f32,
    grid: FxHashMap<[i32; 3], Vec<u32>>,
}

pub fn prepare(cloud: &PointCloud, cfg: &InlierConfig) -> Prepared {
    let g = cfg.ground_z;
    let c = voxel_downsample(
        &cloud.finite().cropped_xy(cfg.radius).filtered(|p| p[2] > g),
        cfg.voxel,
    );
    let cell = cfg.inlier_dist.max(1e-3);
    let mut grid: FxHashMap<[i32; 3], Vec<u32>> = FxHashMap::default();
    for (i, p) in c.points.iter().enumerate() {
        grid.entry(voxel_key(p, cell)).or_default().push(i as u32);
    }
    Prepared {
        points: c.points,
        cell,
        grid,
    }
}

impl Prepared {
    /// Whether some point lies within `dist` (≤ the cube side) of `q`.
    fn has_neighbour(&self, q: &[f32; 3], dist: f32) -> bool {
        let k = voxel_key(q, self.cell);
        let d2 = dist * dist;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(ids) = self.grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz])
                        && ids.iter().any(|&i| {
                            let p = self.points[i as usize];
                            (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
                                <= d2
                        })
                    {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Fraction of `submap` points within `inlier_dist` of a `scan` point once moved by `scan_from_submap`.
/// Sequential on purpose: the callers parallelise over pairs.
pub fn ratio_prepared(
    submap: &Prepared,
    scan: &Prepared,
    scan_from_submap: &Iso3,
    cfg: &InlierConfig,
) -> f32 {
    if submap.points.is_empty() || scan.points.is_empty() {
        return 0.0;
    }
    let m = scan_from_submap.to_homogeneous().cast::<f32>();
    let fov = cfg.lidar_fov_deg.map(ElevationWindow::from_deg);
    let (mut seen, mut inliers) = (0usize, 0usize);
    for p in &submap.points {
        let q = m.transform_point(&nalgebra::Point3::new(p[0], p[1], p[2]));
        if fov.is_some_and(|w| !w.contains(&[q.x, q.y, q.z])) {
            continue;
        }
        seen += 1;
        inliers += scan.has_neighbour(&[q.x, q.y, q.z], cfg.inlier_dist) as usize;
    }
    if seen == 0 {
        return 0.0;
    }
    inliers as f32 / seen as f32
}

/// The inlier ratio of one pair from raw clouds.
pub fn inlier_ratio(
    submap: &PointCloud,
    scan: &PointCloud,
    scan_from_submap: &Iso3,
    cfg: &InlierConfig,
) -> f32 {
    ratio_prepared(
        &prepare(submap, cfg),
        &prepare(scan, cfg),
        scan_from_submap,
        cfg,
    )
}

/// Sparse inlier ratios of every (submap, scan) pair that can overlap: `(submap, scan, ratio)`
/// sorted by (submap, scan), ratios > 0 only.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct InlierTable {
    pub n_submaps: usize,
    pub n_scans: usize,
    pub pairs: Vec<(u32, u32, f32)>,
}

impl InlierTable {
    /// Dense row of ratios for one submap (0 where not stored).
    pub fn row(&self, submap: usize) -> Vec<f32> {
        let mut row = vec![0.0; self.n_scans];
        let lo = self.pairs.partition_point(|p| (p.0 as usize) < submap);
        for p in self.pairs[lo..]
            .iter()
            .take_while(|p| p.0 as usize == submap)
        {
            row[p.1 as usize] = p.2;
        }
        row
    }
}

/// Computes the table for clouds given with their poses (`world_from_vvelo` of each submap,
/// `world_from_velo` of each scan), in parallel over submaps. The result is independent of the
/// thread count (each ratio is a sequential count).
pub fn compute_table(
    submaps: &[(&PointCloud, Iso3)],
    scans: &[(&PointCloud, Iso3)],
    cfg: &InlierConfig,
) -> InlierTable {
    let prep_sub: Vec<Prepared> = submaps.par_iter().map(|(c, _)| prepare(c, cfg)).collect();
    let prep_scan: Vec<Prepared> = scans.par_iter().map(|(c, _)| prepare(c, cfg)).collect();
    let reach = 2.0 * cfg.radius as f64 + cfg.inlier_dist as f64;
    let rows: Vec<Vec<(u32, u32, f32)>> = (0..submaps.len())
        .into_par_iter()
        .map(|a| {
            let world_from_sub = submaps[a].1;
            let mut row = Vec::new();
            for (s, (_, world_from_scan)) in scans.iter().enumerate() {
                // The crop is in each cloud's own xy plane; origins farther apart than `reach`
                // in 3-D are certainly disjoint, which is a sufficient (conservative) test.
                let gap =
                    (world_from_sub.translation.vector - world_from_scan.translation.vector).norm();
                if gap > reach {
                    continue;
                }
                let scan_from_sub = world_from_scan.inverse() * world_from_sub;
                let r = ratio_prepared(&prep_sub[a], &prep_scan[s], &scan_from_sub, cfg);
                if r > 0.0 {
                    row.push((a as u32, s as u32, r));
                }
            }
            row
        })
        .collect();
    InlierTable {
        n_submaps: submaps.len(),
        n_scans: scans.len(),
        pairs: rows.into_iter().flatten().collect(),
    }
}

pub use solvr_core::hash::{FNV_OFFSET, fnv1a};

/// A content key of the clouds, poses and parameters that determine a table.
pub fn table_key(
    submaps: &[(&PointCloud, Iso3)],
    scans: &[(&PointCloud, Iso3)],
    cfg: &InlierConfig,
) -> u64 {
    let mut h = FNV_OFFSET;
    let fov = cfg.lidar_fov_deg.unwrap_or([f32::NAN; 2]);
    for p in [
        cfg.ground_z,
        cfg.radius,
        cfg.voxel,
        cfg.inlier_dist,
        fov[0],
        fov[1],
    ] {
        h = fnv1a(&p.to_le_bytes(), h);
    }
    for set in [submaps, scans] {
        h = fnv1a(&(set.len() as u64).to_le_bytes(), h);
        for (c, pose) in set {
            for p in &c.points {
                for v in p {
                    h = fnv1a(&v.to_le_bytes(), h);
                }
            }
            for v in solvr_core::se3::iso_to_3x4(pose) {
                h = fnv1a(&v.to_le_bytes(), h);
            }
        }
    }
    h
}

/// [`compute_table`] behind a JSON cache file `dir/inlier-<key>.json` (written atomically).
/// A cache file that fails to parse is recomputed and overwritten.
pub fn cached_table(
    dir: &Path,
    submaps: &[(&PointCloud, Iso3)],
    scans: &[(&PointCloud, Iso3)],
    cfg: &InlierConfig,
) -> Result<InlierTable> {
    let key = table_key(submaps, scans, cfg);
    let path = dir.join(format!("inlier-{key:016x}.json"));
    if let Ok(bytes) = std::fs::read(&path)
        && let Ok(t) = serde_json::from_slice::<InlierTable>(&bytes)
        && t.n_submaps == submaps.len()
        && t.n_scans == scans.len()
    {
        return Ok(t);
    }
    let t = compute_table(submaps, scans, cfg);
    std::fs::create_dir_all(dir).map_err(|e| solvr_core::Error::io(dir, e))?;
    let json = serde_json::to_vec(&t).map_err(|e| solvr_core::Error::file(&path, e.to_string()))?;
    solvr_core::atomic::write_atomic(&path, &json)?;
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn grid(n: usize, step: f32, z: f32) -> Vec<[f32; 3]> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                v.push([i as f32 * step, j as f32 * step, z]);
            }
        }
        v
    }

    #[test]
    fn hand_computed_ratio() {
        // The grid lies 0.1 m up, above +2° within 2.9 m of the origin: the field-of-view step
        // has its own test, so it is off here.
        let cfg = InlierConfig {
            lidar_fov_deg: None,
            ..Default::default()
        };
        // Submap: 10×10 grid at 1 m; scan: the same grid's left half (x < 5) shifted by 0.2 m in y.
        let sub = PointCloud::new(grid(10, 1.0, 0.1));
        let scan = PointCloud::new(
            grid(10, 1.0, 0.1)
                .into_iter()
                .filter(|p| p[0] < 4.5)
                .map(|p| [p[0], p[1] + 0.2, p[2]])
                .collect(),
        );
        let r = inlier_ratio(&sub, &scan, &Iso3::identity(), &cfg);
        assert!((r - 0.5).abs() < 1e-6, "{r}");
        // Moving the submap 10 m away leaves no inliers; moving the scan with it restores them.
        let t = Iso3::from_parts(
            Translation3::new(10.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.0),
        );
        assert_eq!(inlier_ratio(&sub, &scan, &t, &cfg), 0.0);
        let scan_moved = scan.transformed(&t);
        let r2 = inlier_ratio(&sub, &scan_moved, &t, &cfg);
        // The moved scan is cropped in its own frame (some points now beyond 30 m? no: < 15 m).
        assert!((r2 - 0.5).abs() < 1e-6, "{r2}");
        assert_eq!(inlier_ratio(&PointCloud::default(), &scan, &t, &cfg), 0.0);
    }

    #[test]
    fn only_points_inside_the_lidar_fov_count() {
        let cfg = InlierConfig::default();
        // 9 points on a wall 10 m ahead from z = -1 to z = 7; the scan has them all, but +2° at
        // 10 m is z = 0.35: only z = -1, 0 are visible (2 of 9), and both are explained.
        let wall: Vec<[f32; 3]> = (0..9).map(|k| [10.0, 0.0, k as f32 - 1.0]).collect();
        let sub = PointCloud::new(wall.clone());
        let r = inlier_ratio(
            &sub,
            &PointCloud::new(wall[..2].to_vec()),
            &Iso3::identity(),
            &cfg,
        );
        assert!((r - 1.0).abs() < 1e-6, "{r}");
        let all = InlierConfig {
            lidar_fov_deg: None,
            ..cfg.clone()
        };
        let r = inlier_ratio(
            &sub,
            &PointCloud::new(wall[..2].to_vec()),
            &Iso3::identity(),
            &all,
        );
        assert!((r - 2.0 / 9.0).abs() < 1e-6, "{r}");
        // A point above the field of view only: nothing visible, ratio 0.
        let high = PointCloud::new(vec![[10.0, 0.0, 5.0]]);
        assert_eq!(inlier_ratio(&high, &high, &Iso3::identity(), &cfg), 0.0);
    }

    #[test]
    fn grid_test_matches_brute_force() {
        let cfg = InlierConfig::default();
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|i| {
                let f = i as f32;
                [
                    (f * 0.37).sin() * 8.0,
                    (f * 0.11).cos() * 8.0,
                    (f * 0.07).sin() * 2.0,
                ]
            })
            .collect();
        let scan = prepare(&PointCloud::new(pts), &cfg);
        for i in 0..500 {
            let f = i as f32;
            let q = [
                (f * 0.23).cos() * 9.0,
                (f * 0.41).sin() * 9.0,
                (f * 0.05).cos() * 2.0,
            ];
            let brute = scan.points.iter().any(|p| {
                (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= 0.25
            });
            assert_eq!(scan.has_neighbour(&q, 0.5), brute, "query {q:?}");
        }
    }

    #[test]
    fn crop_and_voxel_apply() {
        let cfg = InlierConfig {
            radius: 5.0,
            ..Default::default()
        };
        // Points beyond 5 m are cropped from the submap before counting: grid 0..9 m, the
        // retained part x²+y² ≤ 25 is all matched by an identical scan.
        let sub = PointCloud::new(grid(10, 1.0, 0.0));
        let r = inlier_ratio(&sub, &sub, &Iso3::identity(), &cfg);
        assert!((r - 1.0).abs() < 1e-6);
        // Duplicated points collapse in the voxel grid: the ratio is over voxels, not raw points.
        let mut dup = grid(3, 1.0, 0.0);
        dup.extend(std::iter::repeat_n([0.05, 0.05, 0.0], 50));
        let scan = PointCloud::new(vec![[0.1, 0.1, 0.0]]);
        let r = inlier_ratio(&PointCloud::new(dup), &scan, &Iso3::identity(), &cfg);
        assert!((r - 1.0 / 9.0).abs() < 1e-6, "{r}");
    }

    #[test]
    fn table_matches_pairwise_and_caches() {
        let cfg = InlierConfig::default();
        let a = PointCloud::new(grid(20, 0.5, 0.0));
        let poses: Vec<Iso3> = (0..4)
            .map(|i| Iso3::translation(i as f64 * 3.0, 0.0, 0.0))
            .collect();
        // Each cloud is the same world patch expressed in its own frame.
        let clouds: Vec<PointCloud> = poses.iter().map(|p| a.transformed(&p.inverse())).collect();
        let set: Vec<(&PointCloud, Iso3)> =
            clouds.iter().zip(&poses).map(|(c, p)| (c, *p)).collect();
        let t = compute_table(&set, &set, &cfg);
        for (i, j, r) in &t.pairs {
            let want = inlier_ratio(
                &clouds[*i as usize],
                &clouds[*j as usize],
                &(poses[*j as usize].inverse() * poses[*i as usize]),
                &cfg,
            );
            assert_eq!(*r, want);
        }
        assert!(t.row(0)[0] > 0.99);
        let dir = std::env::temp_dir().join(format!("solvr-train-inlier-{}", std::process::id()));
        let c1 = cached_table(&dir, &set, &set, &cfg).unwrap();
        let c2 = cached_table(&dir, &set, &set, &cfg).unwrap();
        assert_eq!(c1, t);
        assert_eq!(c2, t);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
