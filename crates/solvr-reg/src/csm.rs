//! Correlative scan matching (Olson 2009, as Cartographer and many LiDAR localisers use it),
//! extended to 3D columns: an exhaustive search over yaw and an xy grid for the pose that puts the
//! most source points into occupied cells of the target, then a finer search and ICP.
//!
//! Why it is here: descriptor correspondences between a stereo submap and a LiDAR scan are almost
//! all wrong (FPFH's mutual matches across the two modalities hold ~0.3 % inliers on the simulated
//! town, see BENCHMARK.md), so spectral matching and RANSAC have nothing to work with. Both clouds
//! are gravity-aligned sensor frames (the virtual LiDAR frame of SPEC §0 and the LiDAR frame), so
//! the unknown is mostly yaw and an xy shift, which a search covers outright. The ground is removed
//! first: it matches at every shift and would drown the structure that fixes the pose.

use crate::RegResult;
use crate::icp::{IcpConfig, IcpMethod, icp};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, PointCloud, Result, invalid};
use std::time::Instant;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CsmConfig {
    /// Grid cell (m), in x, y and z.
    pub cell: f32,
    /// Points at or below this height (m, in each cloud's own sensor frame) are ground and ignored.
    pub ground_z: f32,
    /// Yaw step of the coarse search (degrees); the fine search covers ±1 step at 1°.
    pub yaw_step_deg: f32,
    /// Largest |x|, |y| shift searched (m): the retrieval error the search absorbs.
    pub search_xy: f32,
    /// Fewer non-ground points than this in either cloud is an error (nothing to match).
    pub min_points: usize,
    /// Final refinement on the non-ground points; `None` keeps the grid estimate.
    pub icp: Option<IcpConfig>,
}

impl Default for CsmConfig {
    fn default() -> Self {
        Self {
            cell: 1.0,
            ground_z: -1.3,
            yaw_step_deg: 5.0,
            search_xy: 20.0,
            min_points: 20,
            icp: Some(IcpConfig {
                method: IcpMethod::PointToPoint,
                max_corr_dist: 1.0,
                max_iters: 30,
                tol: 1e-6,
                voxel: 0.0,
                normal_radius: 1.0,
            }),
        }
    }
}

/// Height bins per column (one bit each).
const Z_BINS: i32 = 32;

/// The target as occupied (x, y) columns, each a bitmask of occupied height bins.
struct Grid {
    x0: i32,
    y0: i32,
    nx: i32,
    ny: i32,
    cols: Vec<u32>,
}

impl Grid {
    fn new(cells: &[[i32; 3]]) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        for c in cells {
            x0 = x0.min(c[0]);
            y0 = y0.min(c[1]);
            x1 = x1.max(c[0]);
            y1 = y1.max(c[1]);
        }
        let (nx, ny) = (x1 - x0 + 1, y1 - y0 + 1);
        let mut cols = vec![0u32; (nx * ny) as usize];
        for c in cells {
            cols[((c[1] - y0) * nx + (c[0] - x0)) as usize] |= 1 << c[2];
        }
        Grid {
            x0,
            y0,
            nx,
            ny,
            cols,
        }
    }

    #[inline]
    fn at(&self, x: i32, y: i32) -> u32 {
        let (i, j) = (x - self.x0, y - self.y0);
        if i < 0 || j < 0 || i >= self.nx || j >= self.ny {
            0
        } else {
            self.cols[(j * self.nx + i) as usize]
        }
    }
}

/// Non-ground points as cells (x, y, height bin); points above the top bin are dropped.
fn cells_of(points: &[[f32; 3]], cfg: &CsmConfig) -> Vec<[i32; 3]> {
    let inv = 1.0 / cfg.cell;
    points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()) && p[2] > cfg.ground_z)
        .map(|p| {
            [
                (p[0] * inv).floor() as i32,
                (p[1] * inv).floor() as i32,
                ((p[2] - cfg.ground_z) * inv).floor() as i32,
            ]
        })
        .filter(|c| c[2] < Z_BINS)
        .collect()
}

/// Source points rotated by `yaw` and moved by (tx, ty), as cells.
fn moved_cells(src: &[[f32; 3]], yaw: f32, tx: f32, ty: f32, cfg: &CsmConfig) -> Vec<[i32; 3]> {
    let (s, c) = yaw.sin_cos();
    let moved: Vec<[f32; 3]> = src
        .iter()
        .map(|p| [c * p[0] - s * p[1] + tx, s * p[0] + c * p[1] + ty, p[2]])
        .collect();
    cells_of(&moved, cfg)
}

/// Columns of the cells: (x, y, OR of their height bits), sorted by (x, y).
fn columns(mut cells: Vec<[i32; 3]>) -> Vec<(i32, i32, u32)> {
    cells.sort_unstable();
    let mut out: Vec<(i32, i32, u32)> = Vec::new();
    for c in cells {
        match out.last_mut() {
            Some(last) if last.0 == c[0] && last.1 == c[1] => last.2 |= 1 << c[2],
            _ => out.push((c[0], c[1], 1 << c[2])),
        }
    }
    out
}

/// Occupied source cells that land on occupied target cells.
fn score(cols: &[(i32, i32, u32)], grid: &Grid, sx: i32, sy: i32) -> u32 {
    cols.iter()
        .map(|&(x, y, m)| (m & grid.at(x + sx, y + sy)).count_ones())
        .sum()
}

fn pose(yaw: f32, tx: f32, ty: f32) -> Iso3 {
    Iso3::from_parts(
        Translation3::new(tx as f64, ty as f64, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw as f64),
    )
}

/// `target_from_source` of two gravity-aligned clouds by correlative matching; `inliers` is the
/// number of occupied source cells that land on occupied target cells at the estimate.
pub fn csm(source: &[[f32; 3]], target: &[[f32; 3]], cfg: &CsmConfig) -> Result<RegResult> {
    let t0 = Instant::now();
    if !(cfg.cell > 0.0 && cfg.cell.is_finite())
        || !(cfg.yaw_step_deg > 0.0 && cfg.yaw_step_deg.is_finite())
        || !(cfg.search_xy >= 0.0 && cfg.search_xy.is_finite())
    {
        invalid!(
            "csm: cell {}, yaw step {}° and search {} m must be positive and finite",
            cfg.cell,
            cfg.yaw_step_deg,
            cfg.search_xy
        );
    }
    let tgt_cells = cells_of(target, cfg);
    let src: Vec<[f32; 3]> = source
        .iter()
        .copied()
        .filter(|p| p.iter().all(|v| v.is_finite()) && p[2] > cfg.ground_z)
        .collect();
    if src.len() < cfg.min_points || tgt_cells.len() < cfg.min_points {
        invalid!(
            "csm: {} source and {} target points above the ground, at least {} each are needed",
            src.len(),
            tgt_cells.len(),
            cfg.min_points
        );
    }
    let grid = Grid::new(&tgt_cells);
    let reach = (cfg.search_xy / cfg.cell).ceil() as i32;
    let n_yaw = (360.0 / cfg.yaw_step_deg).round().max(1.0) as usize;
    let step = std::f32::consts::TAU / n_yaw as f32;

    // Coarse: every yaw, every whole-cell shift. Shifting cells by whole cells is exact, so each
    // yaw quantises the source once. Ties go to the smaller shift, then the smaller yaw.
    let key = |s: u32, sx: i32, sy: i32, k: usize| (s, -(sx * sx + sy * sy), -(k as i64));
    let (best_s, best_sx, best_sy, best_k) = (0..n_yaw)
        .into_par_iter()
        .map(|k| {
            let cols = columns(moved_cells(&src, k as f32 * step, 0.0, 0.0, cfg));
            let mut best = (0u32, 0i32, 0i32, k);
            for sy in -reach..=reach {
                for sx in -reach..=reach {
                    let s = score(&cols, &grid, sx, sy);
                    if key(s, sx, sy, k) > key(best.0, best.1, best.2, k) {
                        best = (s, sx, sy, k);
                    }
                }
            }
            best
        })
        .reduce(
            || (0, 0, 0, usize::MAX),
            |a, b| {
                if key(b.0, b.1, b.2, b.3) > key(a.0, a.1, a.2, a.3) {
                    b
                } else {
                    a
                }
            },
        );
    if best_s == 0 || best_k == usize::MAX {
        invalid!("csm: no pose puts a source point on the target");
    }

    // Fine: ±1 coarse yaw step at 1°, ±1 cell at quarter cells.
    let (yaw0, tx0, ty0) = (
        best_k as f32 * step,
        best_sx as f32 * cfg.cell,
        best_sy as f32 * cfg.cell,
    );
    let fine_yaw = cfg.yaw_step_deg.ceil() as i32;
    let hyps: Vec<(f32, f32, f32)> = (-fine_yaw..=fine_yaw)
        .flat_map(|dy| {
            (-4..=4).flat_map(move |ix| {
                (-4..=4).map(move |iy| {
                    (
                        yaw0 + (dy as f32).to_radians(),
                        tx0 + ix as f32 * 0.25 * cfg.cell,
                        ty0 + iy as f32 * 0.25 * cfg.cell,
                    )
                })
            })
        })
        .collect();
    let (fine_s, yaw, tx, ty) = hyps
        .par_iter()
        .map(|&(yaw, tx, ty)| {
            let cols = columns(moved_cells(&src, yaw, tx, ty, cfg));
            (score(&cols, &grid, 0, 0), yaw, tx, ty)
        })
        .reduce(
            || (0, yaw0, tx0, ty0),
            |a, b| if b.0 > a.0 { b } else { a },
        );
    let mut target_from_source = pose(yaw, tx, ty);
    let mut inliers = fine_s.max(best_s) as usize;

    if let Some(icfg) = &cfg.icp {
        let above = |pts: &[[f32; 3]]| {
            PointCloud::new(pts.iter().copied().filter(|p| p[2] > cfg.ground_z).collect())
        };
        // ICP may wander off in a degenerate scene; keep the grid estimate when it moves farther
        // than the grid could be wrong by.
        if let Ok(r) = icp(&above(&src), &above(target), &target_from_source, icfg) {
            let d = r.target_from_source * target_from_source.inverse();
            if d.translation.vector.norm() <= 2.0 * cfg.cell as f64
                && d.rotation.angle() <= (2.0 * cfg.yaw_step_deg as f64).to_radians()
            {
                target_from_source = r.target_from_source;
                inliers = (r.fitness * src.len() as f64).round() as usize;
            }
        }
    }
    Ok(RegResult {
        target_from_source,
        inliers,
        ms: t0.elapsed().as_secs_f64() * 1e3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{rre_deg, rte};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A street: two facades with doorways at irregular spacing, poles and a ground plane.
    fn street(rng: &mut ChaCha8Rng) -> Vec<[f32; 3]> {
        let mut pts = Vec::new();
        for side in [-8.0f32, 8.0] {
            let mut x = -40.0f32;
            while x < 40.0 {
                let gap = rng.random_range(0.0f32..1.0) < 0.2;
                for z in 0..12 {
                    if !gap || z > 8 {
                        pts.push([x, side + rng.random_range(-0.05..0.05), -1.6 + 0.4 * z as f32]);
                    }
                }
                x += 0.3;
            }
        }
        for _ in 0..12 {
            let (px, py) = (rng.random_range(-35.0f32..35.0), rng.random_range(-6.0f32..6.0));
            for z in 0..15 {
                pts.push([px, py, -1.6 + 0.3 * z as f32]);
            }
        }
        for _ in 0..3000 {
            pts.push([rng.random_range(-40.0..40.0), rng.random_range(-8.0..8.0), -1.73]);
        }
        pts
    }

    #[test]
    fn finds_yaw_and_shift_of_a_street_with_outlier_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let target = street(&mut rng);
        let gt = pose(0.7, 6.0, -4.0);
        let inv = gt.inverse().to_homogeneous().cast::<f32>();
        // The source: the target seen from the other pose, a forward half only, with clutter.
        let mut source: Vec<[f32; 3]> = target
            .iter()
            .map(|p| {
                let q = inv.transform_point(&nalgebra::Point3::from(*p));
                [q.x, q.y, q.z]
            })
            .filter(|p| p[0] > -5.0)
            .collect();
        for _ in 0..300 {
            source.push([
                rng.random_range(0.0..30.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-1.0..3.0),
            ]);
        }
        let r = csm(&source, &target, &CsmConfig::default()).unwrap();
        assert!(rre_deg(&r.target_from_source, &gt) < 1.0, "{:?}", r.target_from_source);
        assert!(rte(&r.target_from_source, &gt) < 0.3, "{:?}", r.target_from_source);
    }

    #[test]
    fn bad_input_is_an_error() {
        let cfg = CsmConfig::default();
        let few = vec![[1.0f32, 2.0, 0.0]; 5];
        assert!(csm(&few, &few, &cfg).is_err());
        let ground: Vec<[f32; 3]> = (0..100).map(|i| [i as f32, 0.0, -1.73]).collect();
        let e = csm(&ground, &ground, &cfg).unwrap_err().to_string();
        assert!(e.contains("above the ground"), "{e}");
        let nan = vec![[f32::NAN; 3]; 100];
        assert!(csm(&nan, &nan, &cfg).is_err());
        let bad = CsmConfig {
            cell: 0.0,
            ..CsmConfig::default()
        };
        assert!(csm(&few, &few, &bad).is_err());
    }
}
