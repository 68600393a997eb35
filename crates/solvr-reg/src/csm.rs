//! Correlative scan matching (Olson 2009, as Cartographer and many LiDAR localisers use it),
//! extended to 3D columns: an exhaustive search over yaw and an xy grid for the pose that puts the
//! most source points into occupied cells of the target, then a finer search and ICP.
//!
//! Why it is here: descriptor correspondences between a stereo submap and a LiDAR scan are almost
//! all wrong (FPFH's mutual matches across the two modalities hold ~0.3 % inliers on the simulated
//! town, see BENCHMARK.md), so spectral matching and RANSAC have nothing to work with. Both clouds
//! are gravity-aligned sensor frames (the virtual LiDAR frame of docs/DESIGN.md, Frames and the LiDAR frame), so
//! the unknown is mostly yaw and an xy shift, which a search covers outright. The ground is removed
//! first: it matches at every shift and would drown the structure that fixes the pose.

use crate::RegResult;
use crate::icp::{IcpConfig, IcpMethod, icp};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, PointCloud, Result, invalid};
use std::sync::atomic::{AtomicU32, Ordering};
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

/// What a map stores of a cloud for [`csm`]: its non-ground points, one per `cfg.cell` voxel
/// (the search quantises at that cell anyway).
pub fn structure_points(cloud: &PointCloud, cfg: &CsmConfig) -> Vec<[f32; 3]> {
    let above = PointCloud::new(above_ground(&cloud.points, cfg));
    solvr_core::voxel::voxel_downsample(&above, cfg.cell).points
}

/// The finite points above `cfg.ground_z`: what every step of the matching looks at.
fn above_ground(points: &[[f32; 3]], cfg: &CsmConfig) -> Vec<[f32; 3]> {
    points
        .iter()
        .copied()
        .filter(|p| p.iter().all(|v| v.is_finite()) && p[2] > cfg.ground_z)
        .collect()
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

/// Source points (above the ground) that land in occupied target cells under (yaw, tx, ty):
/// the fine search's score, one lookup per point and no sorting.
fn point_hits(src: &[[f32; 3]], yaw: f32, tx: f32, ty: f32, grid: &Grid, cfg: &CsmConfig) -> u32 {
    let (s, c) = yaw.sin_cos();
    let inv = 1.0 / cfg.cell;
    src.iter()
        .map(|p| {
            let x = ((c * p[0] - s * p[1] + tx) * inv).floor() as i32;
            let y = ((s * p[0] + c * p[1] + ty) * inv).floor() as i32;
            let z = ((p[2] - cfg.ground_z) * inv).floor() as i32;
            if (0..Z_BINS).contains(&z) {
                (grid.at(x, y) >> z) & 1
            } else {
                0
            }
        })
        .sum()
}

/// Order of coarse hypotheses: score, then the smaller shift, then the smaller yaw index.
fn key(s: u32, sx: i32, sy: i32, k: usize) -> (u32, i32, i64) {
    (s, -(sx * sx + sy * sy), -(k as i64))
}

/// Level h holds, at (x, y), the OR of the target columns in [x, x + 2^h) × [y, y + 2^h): a
/// source column's hits under any shift of a 2^h × 2^h block are bounded by one lookup.
struct Pyramid {
    levels: Vec<Grid>,
}

impl Pyramid {
    fn new(grid: Grid, reach: i32) -> Self {
        let top = ((2 * reach + 1).max(1) as u32)
            .next_power_of_two()
            .trailing_zeros() as usize;
        let pad = 1 << top;
        // Every level covers the same, padded, extent: windows reaching in from the low side.
        let (nx, ny) = (grid.nx + pad, grid.ny + pad);
        let mut cols = vec![0u32; (nx * ny) as usize];
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                cols[((j + pad) * nx + i + pad) as usize] = grid.cols[(j * grid.nx + i) as usize];
            }
        }
        let mut levels = vec![Grid {
            x0: grid.x0 - pad,
            y0: grid.y0 - pad,
            nx,
            ny,
            cols,
        }];
        for h in 1..=top {
            let prev = &levels[h - 1];
            let half = 1 << (h - 1);
            let at = |i: i32, j: i32| {
                if i < nx && j < ny {
                    prev.cols[(j * nx + i) as usize]
                } else {
                    0
                }
            };
            let mut c = vec![0u32; (nx * ny) as usize];
            for j in 0..ny {
                for i in 0..nx {
                    c[(j * nx + i) as usize] =
                        at(i, j) | at(i + half, j) | at(i, j + half) | at(i + half, j + half);
                }
            }
            levels.push(Grid {
                x0: prev.x0,
                y0: prev.y0,
                nx,
                ny,
                cols: c,
            });
        }
        Pyramid { levels }
    }

    /// The best whole-cell shift in [−reach, reach]² of one yaw's columns, depth first with the
    /// most promising block first; blocks whose bound is below the best score are cut (equal
    /// bounds are explored, so ties resolve as in the exhaustive search).
    fn best_shift(
        &self,
        cols: &[(i32, i32, u32)],
        reach: i32,
        k: usize,
        global: &AtomicU32,
    ) -> (u32, i32, i32, usize) {
        let top = self.levels.len() - 1;
        let size = 1 << top;
        let mut stack: Vec<(u32, usize, i32, i32)> = Vec::new();
        let mut sy = -reach;
        while sy <= reach {
            let mut sx = -reach;
            while sx <= reach {
                stack.push((score(cols, &self.levels[top], sx, sy), top, sx, sy));
                sx += size;
            }
            sy += size;
        }
        stack.sort_by_key(|e| e.0);
        let mut best = (0u32, 0i32, 0i32, k);
        let mut children = Vec::with_capacity(4);
        while let Some((bound, h, sx, sy)) = stack.pop() {
            if bound < best.0 || bound < global.load(Ordering::Relaxed) {
                continue;
            }
            if h == 0 {
                if key(bound, sx, sy, k) > key(best.0, best.1, best.2, k) {
                    best = (bound, sx, sy, k);
                    global.fetch_max(bound, Ordering::Relaxed);
                }
                continue;
            }
            let half = 1 << (h - 1);
            children.clear();
            for (dx, dy) in [(0, 0), (half, 0), (0, half), (half, half)] {
                let (cx, cy) = (sx + dx, sy + dy);
                if cx <= reach && cy <= reach {
                    children.push((score(cols, &self.levels[h - 1], cx, cy), h - 1, cx, cy));
                }
            }
            children.sort_by_key(|e| e.0);
            stack.extend_from_slice(&children);
        }
        best
    }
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
    check_search(cfg)?;
    let tgt_cells = cells_of(target, cfg);
    let src = above_ground(source, cfg);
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
    let pyramid = Pyramid::new(grid, reach);
    let (best_sx, best_sy, best_k) = coarse_search(&src, &pyramid, reach, n_yaw, step, cfg)?;
    let coarse = (
        best_k as f32 * step,
        best_sx as f32 * cfg.cell,
        best_sy as f32 * cfg.cell,
    );
    let (fine_s, yaw, tx, ty) = fine_search(&src, &pyramid.levels[0], coarse, cfg);
    let (target_from_source, inliers) =
        refine_by_icp(&src, target, pose(yaw, tx, ty), fine_s as usize, cfg);
    Ok(RegResult {
        target_from_source,
        inliers,
        ms: t0.elapsed().as_secs_f64() * 1e3,
    })
}

fn check_search(cfg: &CsmConfig) -> Result<()> {
    let positive = |v: f32| v > 0.0 && v.is_finite();
    if !(positive(cfg.cell)
        && positive(cfg.yaw_step_deg)
        && cfg.search_xy >= 0.0
        && cfg.search_xy.is_finite())
    {
        invalid!(
            "csm: cell {}, yaw step {}° and search {} m must be positive and finite",
            cfg.cell,
            cfg.yaw_step_deg,
            cfg.search_xy
        );
    }
    Ok(())
}

/// The best (whole-cell shift x, y, yaw index) of every yaw step and every whole-cell shift.
///
/// By branch and bound over a max-pooled pyramid of the grid (Olson 2009): the same optimum as
/// the exhaustive search (`exhaustive` in the tests), tie-breaking included, at a fraction of the
/// lookups. Shifting cells by whole cells is exact, so each yaw quantises the source once. Ties go
/// to the smaller shift, then the smaller yaw.
fn coarse_search(
    src: &[[f32; 3]],
    pyramid: &Pyramid,
    reach: i32,
    n_yaw: usize,
    step: f32,
    cfg: &CsmConfig,
) -> Result<(i32, i32, usize)> {
    // The best score any yaw has reached so far: a block bounded below it cannot hold the
    // optimum, whichever yaw it belongs to.
    let global = AtomicU32::new(0);
    let (best_s, best_sx, best_sy, best_k) = (0..n_yaw)
        .into_par_iter()
        .map(|k| {
            let cols = columns(moved_cells(src, k as f32 * step, 0.0, 0.0, cfg));
            pyramid.best_shift(&cols, reach, k, &global)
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
    Ok((best_sx, best_sy, best_k))
}

/// The best (hits, yaw, tx, ty) within ±1 coarse yaw step at 1° and ±1 cell at quarter cells of
/// the coarse pose `(yaw0, tx0, ty0)`, which stands when nothing scores more.
fn fine_search(
    src: &[[f32; 3]],
    grid: &Grid,
    (yaw0, tx0, ty0): (f32, f32, f32),
    cfg: &CsmConfig,
) -> (u32, f32, f32, f32) {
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
    hyps.par_iter()
        .map(|&(yaw, tx, ty)| (point_hits(src, yaw, tx, ty, grid, cfg), yaw, tx, ty))
        .reduce(|| (0, yaw0, tx0, ty0), |a, b| if b.0 > a.0 { b } else { a })
}

/// `cfg.icp` from the grid estimate, with its fitness as the inliers; the grid estimate and
/// `grid_hits` stand when ICP fails or moves farther than the grid could be wrong by (ICP may
/// wander off in a degenerate scene).
fn refine_by_icp(
    src: &[[f32; 3]],
    target: &[[f32; 3]],
    grid_estimate: Iso3,
    grid_hits: usize,
    cfg: &CsmConfig,
) -> (Iso3, usize) {
    let Some(icfg) = &cfg.icp else {
        return (grid_estimate, grid_hits);
    };
    let Ok(r) = icp(
        &PointCloud::new(src.to_vec()),
        &PointCloud::new(above_ground(target, cfg)),
        &grid_estimate,
        icfg,
    ) else {
        return (grid_estimate, grid_hits);
    };
    let d = r.target_from_source * grid_estimate.inverse();
    if d.translation.vector.norm() <= 2.0 * cfg.cell as f64
        && d.rotation.angle() <= (2.0 * cfg.yaw_step_deg as f64).to_radians()
    {
        (
            r.target_from_source,
            (r.fitness * src.len() as f64).round() as usize,
        )
    } else {
        (grid_estimate, grid_hits)
    }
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
                        pts.push([
                            x,
                            side + rng.random_range(-0.05..0.05),
                            -1.6 + 0.4 * z as f32,
                        ]);
                    }
                }
                x += 0.3;
            }
        }
        for _ in 0..12 {
            let (px, py) = (
                rng.random_range(-35.0f32..35.0),
                rng.random_range(-6.0f32..6.0),
            );
            for z in 0..15 {
                pts.push([px, py, -1.6 + 0.3 * z as f32]);
            }
        }
        for _ in 0..3000 {
            pts.push([
                rng.random_range(-40.0..40.0),
                rng.random_range(-8.0..8.0),
                -1.73,
            ]);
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
        assert!(
            rre_deg(&r.target_from_source, &gt) < 1.0,
            "{:?}",
            r.target_from_source
        );
        assert!(
            rte(&r.target_from_source, &gt) < 0.3,
            "{:?}",
            r.target_from_source
        );
    }

    /// The plain search the branch and bound must agree with.
    fn exhaustive(
        cols: &[(i32, i32, u32)],
        grid: &Grid,
        reach: i32,
        k: usize,
    ) -> (u32, i32, i32, usize) {
        let mut best = (0u32, 0i32, 0i32, k);
        for sy in -reach..=reach {
            for sx in -reach..=reach {
                let s = score(cols, grid, sx, sy);
                if key(s, sx, sy, k) > key(best.0, best.1, best.2, k) {
                    best = (s, sx, sy, k);
                }
            }
        }
        best
    }

    #[test]
    fn branch_and_bound_finds_the_exhaustive_optimum() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let cfg = CsmConfig::default();
        for trial in 0..20i32 {
            let target = street(&mut rng);
            let cells = cells_of(&target, &cfg);
            let yaw = rng.random_range(0.0f32..std::f32::consts::TAU);
            let src: Vec<[f32; 3]> = target
                .iter()
                .step_by(3)
                .map(|p| {
                    [
                        p[0] + rng.random_range(-9.0..9.0) * (trial % 2) as f32,
                        p[1],
                        p[2],
                    ]
                })
                .collect();
            let cols = columns(moved_cells(&src, yaw, 1.3, -0.7, &cfg));
            let reach = 3 + trial;
            let plain = exhaustive(&cols, &Grid::new(&cells), reach, 0);
            let fast = Pyramid::new(Grid::new(&cells), reach).best_shift(
                &cols,
                reach,
                0,
                &AtomicU32::new(0),
            );
            assert_eq!(fast, plain, "trial {trial}, reach {reach}");
        }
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
