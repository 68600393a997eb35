//! The sensors: a KITTI HDL-64E-like LiDAR and a rectified grey stereo pair with ground-truth
//! depth, both by ray casting the town's BVH in parallel. Noise is drawn from a hash of the
//! frame key and the ray index, so a frame renders identically on any number of threads.

use crate::geom::{V3, gauss, hash64, unit, v3};
use crate::texture::{Look, shade};
use crate::town::Town;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use solvr_core::{Calibration, DepthImage, Gray8, Iso3, PointCloud};

/// The LiDAR model (defaults: KITTI's Velodyne HDL-64E).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct LidarConfig {
    pub beams: usize,
    pub elevation_max_deg: f64,
    pub elevation_min_deg: f64,
    /// Elevation where the upper block (finer spacing) meets the lower one, as on the HDL-64E.
    pub elevation_split_deg: f64,
    pub azimuth_steps: usize,
    pub min_range: f64,
    pub max_range: f64,
    /// Range noise σ (m).
    pub range_sigma: f64,
    /// Probability that any return is lost, on top of the material's own losses.
    pub dropout: f64,
    /// False: exact ranges, no dropouts (tests of geometry).
    pub noise: bool,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            beams: 64,
            elevation_max_deg: 2.0,
            elevation_min_deg: -24.8,
            elevation_split_deg: -8.5,
            azimuth_steps: 2083,
            min_range: 2.5,
            max_range: 80.0,
            range_sigma: 0.02,
            dropout: 0.03,
            noise: true,
        }
    }
}

impl LidarConfig {
    /// Beam elevations (rad), top to bottom: half the beams above the split, half below.
    pub fn elevations(&self) -> Vec<f64> {
        let n = self.beams.max(1);
        let upper = n / 2;
        let lower = n - upper;
        let (hi, split, lo) = (
            self.elevation_max_deg,
            self.elevation_split_deg,
            self.elevation_min_deg,
        );
        let mut out = Vec::with_capacity(n);
        // HDL-64E: about 1/3° spacing in the upper block, 1/2° in the lower one.
        let (up_end, low_start) = (split + 0.17, split - 0.33);
        for i in 0..upper {
            out.push(hi + (up_end - hi) * i as f64 / (upper.max(2) - 1) as f64);
        }
        for i in 0..lower {
            out.push(low_start + (lo - low_start) * i as f64 / (lower.max(2) - 1) as f64);
        }
        out.iter().map(|d| d.to_radians()).collect()
    }
}

/// The camera model: shading, sensor noise and the small gain mismatch of a real rig.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraConfig {
    /// Grey-level noise σ (0–255 scale).
    pub noise_sigma: f32,
    /// Right camera gain relative to the left.
    pub right_gain: f32,
    pub ambient: f32,
    pub exposure: f32,
    /// Vignetting: brightness loss at the image corners.
    pub vignetting: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            noise_sigma: 2.0,
            right_gain: 0.97,
            ambient: 0.45,
            exposure: 1.15,
            vignetting: 0.25,
        }
    }
}

/// KITTI odometry's rectified rig for sequences 04–12, at a 0.54 m baseline; LiDAR mounted by
/// KITTI's `Tr`.
pub fn kitti_calibration() -> Calibration {
    Calibration {
        fx: 707.0912,
        fy: 707.0912,
        cx: 601.8873,
        cy: 183.1104,
        baseline: 0.54,
        width: 1226,
        height: 370,
        cam_from_velo: solvr_core::calib::kitti_cam_from_velo(),
        cam_from_velo_is_default: false,
    }
}

/// A rendered stereo frame: rectified left/right grey images and the left camera's true depth.
#[derive(Clone, Debug)]
pub struct StereoFrame {
    pub left: Gray8,
    pub right: Gray8,
    /// z along the optical axis (m); NaN where the ray sees sky. σ is 1 mm (the PNG's step).
    pub depth: DepthImage,
}

pub(crate) struct SurfaceHit {
    pub t: f32,
    pub normal: V3,
    pub look: Look,
}

impl Town {
    pub(crate) fn cast(
        &self,
        o: V3,
        d: V3,
        t_max: f32,
        footprint_per_t: f32,
    ) -> Option<SurfaceHit> {
        let hit = self.bvh.intersect(o, d, 1e-3, t_max)?;
        Some(self.shade_at(hit.tri as usize, o, d, hit.t, footprint_per_t))
    }

    /// The look of triangle `tri` (caller index) where the ray `o + t·d` meets it.
    fn shade_at(&self, tri: usize, o: V3, d: V3, t: f32, footprint_per_t: f32) -> SurfaceHit {
        let info = &self.info[tri];
        let p = o + d * t;
        let q = p - info.frame.o;
        let (s, tt) = (q.dot(info.frame.ts), q.dot(info.frame.tt));
        let dn = d.norm();
        let cos = (info.normal.dot(d) / dn).abs().max(0.1);
        let f = t * footprint_per_t / cos;
        let look = shade(&self.surfaces[info.surface as usize], s, tt, f);
        let normal = if info.normal.dot(d) > 0.0 {
            -info.normal
        } else {
            info.normal
        };
        SurfaceHit { t, normal, look }
    }

    /// One LiDAR sweep from `town_from_velo`: points in the LiDAR frame, intensity = reflectance.
    /// `key` seeds the noise of this frame.
    pub fn render_lidar(&self, town_from_velo: &Iso3, cfg: &LidarConfig, key: u64) -> PointCloud {
        let elev = cfg.elevations();
        let steps = cfg.azimuth_steps.max(1);
        let r = town_from_velo.rotation.to_rotation_matrix();
        let m = r.matrix().cast::<f32>();
        let o = V3::from_f64(&town_from_velo.translation.vector);
        let rows: Vec<Vec<([f32; 3], f32)>> = elev
            .par_iter()
            .enumerate()
            .map(|(b, &e)| {
                let mut row = Vec::with_capacity(steps);
                let (ce, se) = (e.cos() as f32, e.sin() as f32);
                for a in 0..steps {
                    let az = std::f32::consts::TAU * a as f32 / steps as f32 - std::f32::consts::PI;
                    let dv = v3(ce * az.cos(), ce * az.sin(), se);
                    let dw = v3(
                        m[(0, 0)] * dv.x + m[(0, 1)] * dv.y + m[(0, 2)] * dv.z,
                        m[(1, 0)] * dv.x + m[(1, 1)] * dv.y + m[(1, 2)] * dv.z,
                        m[(2, 0)] * dv.x + m[(2, 1)] * dv.y + m[(2, 2)] * dv.z,
                    );
                    let idx = (b * steps + a) as u64;
                    let k = hash64(key ^ idx.wrapping_mul(0x2545_F491_4F6C_DD1D));
                    // 3 mrad beam divergence: the footprint that filters the texture.
                    let Some(h) = self.cast(o, dw, cfg.max_range as f32, 0.003) else {
                        continue;
                    };
                    if (h.t as f64) < cfg.min_range {
                        continue;
                    }
                    let cos = h.normal.dot(-dw).clamp(0.0, 1.0);
                    let mut range = h.t;
                    let mut refl = h.look.reflectance * (0.75 + 0.25 * cos);
                    if cfg.noise {
                        let rr = h.t / cfg.max_range as f32;
                        let p_drop = cfg.dropout as f32
                            + h.look.dropout
                            + 0.4 * (1.0 - cos / 0.15).max(0.0)
                            + 0.3 * rr * rr * rr * (1.0 - refl).max(0.0);
                        if unit(k) < p_drop {
                            continue;
                        }
                        range += cfg.range_sigma as f32 * gauss(k ^ 0x51);
                        refl *= 1.0 + 0.12 * gauss(k ^ 0x77);
                        if range as f64 > cfg.max_range {
                            continue;
                        }
                    }
                    let refl = (refl.clamp(0.0, 0.99) * 100.0).round() / 100.0;
                    row.push(([dv.x * range, dv.y * range, dv.z * range], refl));
                }
                row
            })
            .collect();
        let n: usize = rows.iter().map(Vec::len).sum();
        let mut points = Vec::with_capacity(n);
        let mut intensity = Vec::with_capacity(n);
        for row in rows {
            for (p, i) in row {
                points.push(p);
                intensity.push(i);
            }
        }
        PointCloud::with_intensity(points, intensity)
    }

    /// One camera image and its true depth, seen from `town_from_cam` with `calib`'s intrinsics.
    pub fn render_camera(
        &self,
        town_from_cam: &Iso3,
        calib: &Calibration,
        cfg: &CameraConfig,
        gain: f32,
        key: u64,
    ) -> (Gray8, DepthImage) {
        let (w, h) = (calib.width, calib.height);
        let m = town_from_cam
            .rotation
            .to_rotation_matrix()
            .matrix()
            .cast::<f32>();
        let o = V3::from_f64(&town_from_cam.translation.vector);
        let (fx, fy, cx, cy) = (
            calib.fx as f32,
            calib.fy as f32,
            calib.cx as f32,
            calib.cy as f32,
        );
        let sun = self.sun;
        let mut grey = vec![0u8; w * h];
        let mut depth = vec![f32::NAN; w * h];
        let diag2 = (cx * cx + cy * cy).max(1.0);
        let visible = crate::raster::visible_triangles(&self.bvh.tris, town_from_cam, calib);
        grey.par_chunks_mut(w)
            .zip(depth.par_chunks_mut(w))
            .enumerate()
            .for_each(|(v, (grow, drow))| {
                for u in 0..w {
                    let dc = v3((u as f32 - cx) / fx, (v as f32 - cy) / fy, 1.0);
                    let d = v3(
                        m[(0, 0)] * dc.x + m[(0, 1)] * dc.y + m[(0, 2)] * dc.z,
                        m[(1, 0)] * dc.x + m[(1, 1)] * dc.y + m[(1, 2)] * dc.z,
                        m[(2, 0)] * dc.x + m[(2, 1)] * dc.y + m[(2, 2)] * dc.z,
                    );
                    // With the camera-z component of d equal to 1, the ray parameter is the depth z.
                    let k = visible[v * w + u];
                    let hit = (k != u32::MAX)
                        .then(|| {
                            let t = crate::raster::plane_t(&self.bvh.tris[k as usize], o, d)?;
                            let caller = self.bvh.order[k as usize] as usize;
                            Some(self.shade_at(caller, o, d, t, 1.0 / fx))
                        })
                        .flatten();
                    let radiance = match hit {
                        Some(hit) => {
                            drow[u] = hit.t;
                            let diffuse = hit.normal.dot(sun).max(0.0);
                            // Upward-facing surfaces see more sky.
                            let sky = 0.5 + 0.5 * hit.normal.z.max(0.0);
                            hit.look.albedo * (cfg.ambient * sky + (1.0 - cfg.ambient) * diffuse)
                        }
                        None => {
                            let up = d.z / d.norm();
                            0.62 + 0.25 * up.clamp(0.0, 1.0)
                        }
                    };
                    let r2 = ((u as f32 - cx).powi(2) + (v as f32 - cy).powi(2)) / diag2;
                    let vig = 1.0 - cfg.vignetting * r2;
                    let k = key ^ ((v * w + u) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                    let g =
                        255.0 * radiance * cfg.exposure * gain * vig + cfg.noise_sigma * gauss(k);
                    grow[u] = g.round().clamp(0.0, 255.0) as u8;
                }
            });
        let mut depth_img = DepthImage::new(w, h);
        depth_img.sigma = depth
            .iter()
            .map(|z| if z.is_finite() { 0.001 } else { f32::NAN })
            .collect();
        depth_img.depth = depth;
        (Gray8::new(w, h, grey), depth_img)
    }

    /// Traversal only (no shading), for profiling: the number of pixels that hit a surface.
    pub fn depth_only(&self, town_from_cam: &Iso3, calib: &Calibration) -> usize {
        let m = town_from_cam
            .rotation
            .to_rotation_matrix()
            .matrix()
            .cast::<f32>();
        let o = V3::from_f64(&town_from_cam.translation.vector);
        let (fx, fy, cx, cy) = (
            calib.fx as f32,
            calib.fy as f32,
            calib.cx as f32,
            calib.cy as f32,
        );
        (0..calib.height)
            .into_par_iter()
            .map(|v| {
                (0..calib.width)
                    .filter(|&u| {
                        let dc = v3((u as f32 - cx) / fx, (v as f32 - cy) / fy, 1.0);
                        let d = v3(
                            m[(0, 0)] * dc.x + m[(0, 1)] * dc.y + m[(0, 2)] * dc.z,
                            m[(1, 0)] * dc.x + m[(1, 1)] * dc.y + m[(1, 2)] * dc.z,
                            m[(2, 0)] * dc.x + m[(2, 1)] * dc.y + m[(2, 2)] * dc.z,
                        );
                        self.bvh.intersect(o, d, 1e-3, 2000.0).is_some()
                    })
                    .count()
            })
            .sum()
    }

    /// The left camera's image and exact depth of the stereo pair [`Town::render_stereo`] renders
    /// with the same `key`.
    pub fn render_left(
        &self,
        town_from_cam: &Iso3,
        calib: &Calibration,
        cfg: &CameraConfig,
        key: u64,
    ) -> (Gray8, DepthImage) {
        self.render_camera(town_from_cam, calib, cfg, 1.0, hash64(key ^ 0x1EF7))
    }

    /// A rectified stereo pair from the left camera's pose, with the left camera's true depth.
    pub fn render_stereo(
        &self,
        town_from_cam: &Iso3,
        calib: &Calibration,
        cfg: &CameraConfig,
        key: u64,
    ) -> StereoFrame {
        let (left, depth) = self.render_left(town_from_cam, calib, cfg, key);
        // The right camera sits `baseline` along the left camera's +x.
        let town_from_right = town_from_cam * Iso3::translation(calib.baseline, 0.0, 0.0);
        let (right, _) = self.render_camera(
            &town_from_right,
            calib,
            cfg,
            cfg.right_gain,
            hash64(key ^ 0x7167),
        );
        StereoFrame { left, right, depth }
    }
}
