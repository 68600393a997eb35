//! A small ray-cast world of rectangles (ground, walls, boxes) with exact depth images and
//! LiDAR-like scans, for tests and examples that need ground truth without the simulator.

use nalgebra::{Point3, Vector3};
use solvr_core::{Calibration, DepthImage, Iso3, PointCloud};

/// A planar patch `{x : n·x = offset}` limited to an axis-aligned box (`lo`..`hi`, world).
#[derive(Clone, Debug)]
pub struct Patch {
    pub normal: Vector3<f64>,
    pub offset: f64,
    pub lo: [f64; 3],
    pub hi: [f64; 3],
}

impl Patch {
    pub fn new(normal: [f64; 3], offset: f64, lo: [f64; 3], hi: [f64; 3]) -> Self {
        let n = Vector3::from(normal);
        let len = n.norm();
        Self {
            normal: n / len,
            offset: offset / len,
            lo,
            hi,
        }
    }

    fn inside(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|a| p[a] >= self.lo[a] - 1e-9 && p[a] <= self.hi[a] + 1e-9)
    }

    /// Ray parameter of the hit, if any.
    pub fn hit(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let den = self.normal.dot(d);
        if den.abs() < 1e-12 {
            return None;
        }
        let t = (self.offset - self.normal.dot(&o.coords)) / den;
        (t > 1e-9 && self.inside(&(o + d * t))).then_some(t)
    }

    /// Distance from `p` to the patch (exact for points that project inside the box).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        let s = self.normal.dot(&p.coords) - self.offset;
        let foot = p - self.normal * s;
        let clamped = Point3::from(Vector3::from_fn(|a, _| {
            foot[a].clamp(self.lo[a], self.hi[a])
        }));
        (p - clamped).norm()
    }
}

#[derive(Clone, Debug, Default)]
pub struct Scene {
    pub patches: Vec<Patch>,
}

/// Deterministic normal samples (splitmix64 + Box–Muller) so tests need no RNG crate.
pub struct Gauss(u64);

impl Gauss {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn sample(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

impl Scene {
    /// A street: ground at `y = ground_y` (camera frame convention: world = a camera frame with
    /// y down), two facades at x = ±`half_width`, blocks every few metres along z.
    pub fn street(length: f64, half_width: f64, ground_y: f64) -> Self {
        let mut patches = vec![
            Patch::new(
                [0.0, 1.0, 0.0],
                ground_y,
                [-half_width, ground_y, -10.0],
                [half_width, ground_y, length],
            ),
            Patch::new(
                [1.0, 0.0, 0.0],
                -half_width,
                [-half_width, ground_y - 8.0, -10.0],
                [-half_width, ground_y, length],
            ),
            Patch::new(
                [1.0, 0.0, 0.0],
                half_width,
                [half_width, ground_y - 8.0, -10.0],
                [half_width, ground_y, length],
            ),
        ];
        // Boxes (parked cars, kiosks) alternating sides so consecutive views differ.
        let mut z = 4.0;
        let mut side = 1.0;
        while z < length - 2.0 {
            let x0 = side * (half_width - 2.5);
            let (xl, xh) = (x0 - 0.9, x0 + 0.9);
            let (yl, yh) = (ground_y - 1.5, ground_y);
            let (zl, zh) = (z, z + 2.0);
            patches.push(Patch::new([0.0, 0.0, 1.0], zl, [xl, yl, zl], [xh, yh, zl]));
            patches.push(Patch::new([0.0, 0.0, 1.0], zh, [xl, yl, zh], [xh, yh, zh]));
            patches.push(Patch::new([1.0, 0.0, 0.0], xl, [xl, yl, zl], [xl, yh, zh]));
            patches.push(Patch::new([1.0, 0.0, 0.0], xh, [xh, yl, zl], [xh, yh, zh]));
            patches.push(Patch::new([0.0, 1.0, 0.0], yl, [xl, yl, zl], [xh, yl, zh]));
            z += 7.0;
            side = -side;
        }
        Self { patches }
    }

    pub fn raycast(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
        self.patches
            .iter()
            .filter_map(|p| p.hit(o, d))
            .min_by(|a, b| a.total_cmp(b))
    }

    pub fn distance(&self, p: &[f32; 3]) -> f64 {
        let q = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        self.patches
            .iter()
            .map(|s| s.distance(&q))
            .fold(f64::INFINITY, f64::min)
    }

    /// The depth image seen from `world_from_cam`; with `noise = Some((sigma_d_px, seed))` each
    /// depth gets the stereo error σ_z = z²·σ_d/(fx·b) (docs/DESIGN.md, stage 1), which is also stored as sigma.
    pub fn depth_image(
        &self,
        world_from_cam: &Iso3,
        calib: &Calibration,
        max_depth: f64,
        noise: Option<(f64, u64)>,
    ) -> DepthImage {
        let mut img = DepthImage::new(calib.width, calib.height);
        let o = Point3::from(world_from_cam.translation.vector);
        let mut g = noise.map(|(_, seed)| Gauss::new(seed));
        for v in 0..calib.height {
            for u in 0..calib.width {
                let dc = Vector3::new(
                    (u as f64 - calib.cx) / calib.fx,
                    (v as f64 - calib.cy) / calib.fy,
                    1.0,
                );
                let d = world_from_cam.rotation * dc;
                // With dc.z = 1 the ray parameter is the depth z.
                let Some(z) = self.raycast(&o, &d) else {
                    continue;
                };
                if z > max_depth {
                    continue;
                }
                let i = v * calib.width + u;
                let (sigma_d, _) = noise.unwrap_or((0.0, 0));
                let sigma = z * z * sigma_d / (calib.fx * calib.baseline);
                let e = g.as_mut().map_or(0.0, |g| g.sample() * sigma);
                img.depth[i] = (z + e) as f32;
                img.sigma[i] = sigma as f32;
            }
        }
        img
    }

    /// A LiDAR-like scan (velo frame) from `world_from_velo`: `beams` elevations evenly from
    /// −24.8° to +2°, `azimuths` columns over 360°, up to `max_range`.
    pub fn lidar_scan(
        &self,
        world_from_velo: &Iso3,
        beams: usize,
        azimuths: usize,
        max_range: f64,
    ) -> PointCloud {
        let o = Point3::from(world_from_velo.translation.vector);
        let mut pts = Vec::new();
        for b in 0..beams {
            let el = (-24.8 + 26.8 * b as f64 / (beams.max(2) - 1) as f64).to_radians();
            for a in 0..azimuths {
                let az = std::f64::consts::TAU * a as f64 / azimuths as f64;
                let dv = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                let d = world_from_velo.rotation * dv;
                if let Some(t) = self.raycast(&o, &d).filter(|t| *t <= max_range) {
                    let p = dv * t;
                    pts.push([p.x as f32, p.y as f32, p.z as f32]);
                }
            }
        }
        PointCloud::new(pts)
    }
}

/// A small KITTI-like calibration (same optics scaled down) for fast tests.
pub fn small_calib(width: usize, height: usize) -> Calibration {
    let s = width as f64 / 1242.0;
    Calibration {
        fx: 721.5377 * s,
        fy: 721.5377 * s,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
        baseline: 0.537151,
        width,
        height,
        cam_from_velo: solvr_core::calib::kitti_cam_from_velo(),
        cam_from_velo_is_default: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_of_a_wall_is_its_distance() {
        let scene = Scene {
            patches: vec![Patch::new(
                [0.0, 0.0, 1.0],
                5.0,
                [-50.0, -50.0, 5.0],
                [50.0, 50.0, 5.0],
            )],
        };
        let calib = small_calib(64, 20);
        let d = scene.depth_image(&Iso3::identity(), &calib, 40.0, None);
        assert!(d.depth.iter().all(|z| (z - 5.0).abs() < 1e-5));
        assert!((scene.distance(&[0.0, 0.0, 3.0]) - 2.0).abs() < 1e-9);
        let mut g = Gauss::new(1);
        let xs: Vec<f64> = (0..20000).map(|_| g.sample()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
