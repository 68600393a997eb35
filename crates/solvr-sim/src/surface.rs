//! Ground-truth surface samples: the visible surfaces near the runs as a dense point cloud, the
//! reference the submap cleanliness measure compares against.

use crate::geom::{hash64, unit};
use crate::texture::shade;
use crate::town::Town;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use solvr_core::PointCloud;

/// About one sample per `spacing²` of surface within `radius` (ground plane) of any of `poses`,
/// town frame. Parts buried below the terrain (building footings) are left out.
pub fn sample(town: &Town, spacing: f64, poses: &[[f64; 2]], radius: f64) -> PointCloud {
    let cell = radius.max(1.0);
    let mut grid: FxHashMap<(i64, i64), Vec<[f64; 2]>> = FxHashMap::default();
    for p in poses {
        grid.entry(((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64))
            .or_default()
            .push(*p);
    }
    let near = |x: f64, y: f64| {
        let (i, j) = ((x / cell).floor() as i64, (y / cell).floor() as i64);
        (-1..=1).any(|di| {
            (-1..=1).any(|dj| {
                grid.get(&(i + di, j + dj)).is_some_and(|ps| {
                    ps.iter()
                        .any(|p| (p[0] - x).powi(2) + (p[1] - y).powi(2) <= radius * radius)
                })
            })
        })
    };
    let tris: Vec<_> = town.triangles().collect();
    let per_area = 1.0 / (spacing * spacing).max(1e-6);
    let chunks: Vec<(Vec<[f32; 3]>, Vec<f32>)> = tris
        .par_chunks(4096)
        .enumerate()
        .map(|(c, chunk)| {
            let mut pts = Vec::new();
            let mut refl = Vec::new();
            for (k, (t, info)) in chunk.iter().enumerate() {
                let cen = t.centroid();
                if !near(cen.x as f64, cen.y as f64) {
                    continue;
                }
                let n = (t.area() as f64 * per_area).round() as usize;
                // Small triangles get a sample with probability ∝ area, so density stays even.
                let key = hash64(((c * 4096 + k) as u64) << 20);
                let n = if n == 0 {
                    usize::from((unit(key) as f64) < t.area() as f64 * per_area)
                } else {
                    n
                };
                let surf = &town.surfaces[info.surface as usize];
                for s in 0..n {
                    let (mut a, mut b) = (
                        unit(key ^ (2 * s as u64 + 1)),
                        unit(key ^ (2 * s as u64 + 2)),
                    );
                    if a + b > 1.0 {
                        a = 1.0 - a;
                        b = 1.0 - b;
                    }
                    let p = t.v0 + t.e1 * a + t.e2 * b;
                    if (p.z as f64) < town.ground_height(p.x as f64, p.y as f64) - 0.06 {
                        continue;
                    }
                    let q = p - info.frame.o;
                    let look = shade(surf, q.dot(info.frame.ts), q.dot(info.frame.tt), 0.05);
                    pts.push([p.x, p.y, p.z]);
                    refl.push(look.reflectance);
                }
            }
            (pts, refl)
        })
        .collect();
    let mut points = Vec::new();
    let mut intensity = Vec::new();
    for (p, r) in chunks {
        points.extend(p);
        intensity.extend(r);
    }
    PointCloud::with_intensity(points, intensity)
}
