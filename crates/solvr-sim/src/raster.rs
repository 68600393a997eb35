//! Visibility for the cameras by z-buffer rasterisation: an order of magnitude cheaper than
//! casting a ray per pixel through the BVH. Only *which* triangle a pixel sees comes from here;
//! its depth is then computed exactly by intersecting the pixel's ray with that triangle's plane,
//! so the ground-truth depth is as exact as the LiDAR's ray casting.

use crate::geom::{Tri, V3};
use nalgebra::Matrix4;
use rayon::prelude::*;
use solvr_core::{Calibration, Iso3};

const NEAR: f64 = 0.1;
const BAND: usize = 16;

struct ScreenTri {
    /// (u, v, 1/z) of the three corners.
    p: [[f64; 3]; 3],
    /// Index into the BVH's triangle array.
    k: u32,
    vmin: f64,
    vmax: f64,
}

/// For each pixel (row-major), the index into `tris` of the visible triangle, or `u32::MAX`.
pub fn visible_triangles(tris: &[Tri], town_from_cam: &Iso3, calib: &Calibration) -> Vec<u32> {
    let (w, h) = (calib.width, calib.height);
    let camera = Projector::new(town_from_cam, calib);
    let screen: Vec<ScreenTri> = tris
        .par_chunks(2048)
        .enumerate()
        .flat_map_iter(|(chunk, ts)| {
            let mut out = Vec::new();
            for (i, t) in ts.iter().enumerate() {
                camera.screen_triangles(t, (chunk * 2048 + i) as u32, &mut out);
            }
            out
        })
        .collect();
    let bins = bin_by_band(&screen, h);
    let mut ids = vec![u32::MAX; w * h];
    ids.par_chunks_mut(w * BAND)
        .enumerate()
        .for_each(|(band, out)| {
            let v0 = band * BAND;
            let v1 = (v0 + BAND).min(h);
            let mut zbuf = vec![0.0f64; out.len()];
            for &i in &bins[band] {
                raster(&screen[i as usize], v0, v1, w, &mut zbuf, out);
            }
        });
    ids
}

/// One camera's view: town frame to camera frame to pixels.
struct Projector {
    cam_from_town: Matrix4<f64>,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    w: usize,
    h: usize,
    /// The frustum's side planes as slopes: u/z at the left and right image edges, v/z at the
    /// top and bottom.
    u_left: f64,
    u_right: f64,
    v_top: f64,
    v_bottom: f64,
}

impl Projector {
    fn new(town_from_cam: &Iso3, calib: &Calibration) -> Projector {
        let (w, h) = (calib.width, calib.height);
        let (fx, fy, cx, cy) = (calib.fx, calib.fy, calib.cx, calib.cy);
        Projector {
            cam_from_town: town_from_cam.inverse().to_homogeneous(),
            fx,
            fy,
            cx,
            cy,
            w,
            h,
            u_left: -cx / fx,
            u_right: (w as f64 - cx) / fx,
            v_top: -cy / fy,
            v_bottom: (h as f64 - cy) / fy,
        }
    }

    #[inline]
    fn to_cam(&self, p: V3) -> [f64; 3] {
        let m = |r: usize, c: usize| self.cam_from_town[(r, c)];
        let (x, y, z) = (p.x as f64, p.y as f64, p.z as f64);
        [
            m(0, 0) * x + m(0, 1) * y + m(0, 2) * z + m(0, 3),
            m(1, 0) * x + m(1, 1) * y + m(1, 2) * z + m(1, 3),
            m(2, 0) * x + m(2, 1) * y + m(2, 2) * z + m(2, 3),
        ]
    }

    /// (u, v, 1/z) of a camera-frame point.
    #[inline]
    fn project(&self, c: [f64; 3]) -> [f64; 3] {
        [
            self.fx * c[0] / c[2] + self.cx,
            self.fy * c[1] / c[2] + self.cy,
            1.0 / c[2],
        ]
    }

    /// Whether all corners (camera frame) are beyond one side plane of the frustum.
    #[inline]
    fn outside_frustum(&self, c: &[[f64; 3]; 3]) -> bool {
        let outside = |f: &dyn Fn(&[f64; 3]) -> bool| c.iter().all(f);
        outside(&|p| p[0] < self.u_left * p[2] - 0.5)
            || outside(&|p| p[0] > self.u_right * p[2] + 0.5)
            || outside(&|p| p[1] < self.v_top * p[2] - 0.5)
            || outside(&|p| p[1] > self.v_bottom * p[2] + 0.5)
    }

    /// Appends to `out` the screen triangles of the part of `t` (index `k`) in front of the
    /// near plane, unless it is out of view.
    #[inline]
    fn screen_triangles(&self, t: &Tri, k: u32, out: &mut Vec<ScreenTri>) {
        let c = t.vertices().map(|p| self.to_cam(p));
        if c.iter().all(|p| p[2] < NEAR) || self.outside_frustum(&c) {
            return;
        }
        let q: Vec<[f64; 3]> = clip_near(&c).into_iter().map(|p| self.project(p)).collect();
        let (w, h) = (self.w as f64, self.h as f64);
        for j in 1..q.len().saturating_sub(1) {
            let p = [q[0], q[j], q[j + 1]];
            let vmin = p[0][1].min(p[1][1]).min(p[2][1]);
            let vmax = p[0][1].max(p[1][1]).max(p[2][1]);
            let umin = p[0][0].min(p[1][0]).min(p[2][0]);
            let umax = p[0][0].max(p[1][0]).max(p[2][0]);
            if vmax < -0.5 || vmin > h || umax < -0.5 || umin > w {
                continue;
            }
            out.push(ScreenTri { p, k, vmin, vmax });
        }
    }
}

/// The triangle `c` (camera frame) clipped against the near plane (Sutherland–Hodgman, one
/// plane): a polygon of 0, 3 or 4 corners.
#[inline]
fn clip_near(c: &[[f64; 3]; 3]) -> Vec<[f64; 3]> {
    let mut poly: Vec<[f64; 3]> = Vec::with_capacity(4);
    for j in 0..3 {
        let (a, b) = (c[j], c[(j + 1) % 3]);
        if a[2] >= NEAR {
            poly.push(a);
        }
        if (a[2] >= NEAR) != (b[2] >= NEAR) {
            let s = (NEAR - a[2]) / (b[2] - a[2]);
            poly.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), NEAR]);
        }
    }
    poly
}

/// Indices of the screen triangles touching each band of `BAND` rows, so each band reads only
/// its own.
fn bin_by_band(screen: &[ScreenTri], h: usize) -> Vec<Vec<u32>> {
    let n_bands = h.div_ceil(BAND);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (i, st) in screen.iter().enumerate() {
        let b0 = ((st.vmin.max(0.0) / BAND as f64) as usize).min(n_bands - 1);
        let b1 = ((st.vmax.max(0.0) / BAND as f64) as usize).min(n_bands - 1);
        for bin in &mut bins[b0..=b1] {
            bin.push(i as u32);
        }
    }
    bins
}

fn raster(st: &ScreenTri, v0: usize, v1: usize, w: usize, zbuf: &mut [f64], out: &mut [u32]) {
    let [a, b, c] = st.p;
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area.abs() < 1e-12 {
        return;
    }
    let inv_area = 1.0 / area;
    let ymin = (st.vmin.ceil().max(v0 as f64)) as usize;
    let ymax = (st.vmax.floor().min(v1 as f64 - 1.0)).max(-1.0);
    if ymax < ymin as f64 {
        return;
    }
    let umin = a[0].min(b[0]).min(c[0]).ceil().max(0.0) as usize;
    let umax = a[0].max(b[0]).max(c[0]).floor().min(w as f64 - 1.0);
    if umax < umin as f64 {
        return;
    }
    let umax = umax as usize;
    // Barycentric weights as affine functions of (u, v), already divided by the signed area, so
    // the inside test is the same for either winding.
    let edge = |p: [f64; 3], q: [f64; 3]| {
        let (du, dv) = (q[0] - p[0], q[1] - p[1]);
        // w(u, v) = (du (v − p.v) − dv (u − p.u)) / area
        (
            -dv * inv_area,
            du * inv_area,
            (dv * p[0] - du * p[1]) * inv_area,
        )
    };
    let wa = edge(b, c);
    let wb = edge(c, a);
    let wc = edge(a, b);
    for y in ymin..=ymax as usize {
        let yf = y as f64;
        let row = (y - v0) * w;
        // Narrow the span to where all three weights are ≥ 0.
        let mut lo = umin as f64;
        let mut hi = umax as f64;
        for e in [wa, wb, wc] {
            let base = e.1 * yf + e.2;
            if e.0.abs() < 1e-15 {
                if base < -1e-9 {
                    return_row(&mut lo, &mut hi);
                }
                continue;
            }
            let x0 = -base / e.0;
            if e.0 > 0.0 {
                lo = lo.max((x0 - 1e-9).ceil());
            } else {
                hi = hi.min((x0 + 1e-9).floor());
            }
        }
        if hi < lo {
            continue;
        }
        for x in lo as usize..=hi as usize {
            let xf = x as f64;
            let (ba, bb) = (wa.0 * xf + wa.1 * yf + wa.2, wb.0 * xf + wb.1 * yf + wb.2);
            let bc = 1.0 - ba - bb;
            let iz = ba * a[2] + bb * b[2] + bc * c[2];
            let idx = row + x;
            if iz > zbuf[idx] {
                zbuf[idx] = iz;
                out[idx] = st.k;
            }
        }
    }
}

#[inline]
fn return_row(lo: &mut f64, hi: &mut f64) {
    *lo = 1.0;
    *hi = 0.0;
}

/// Ray parameter where `o + t·d` meets the plane of `t` (the exact depth of a rasterised pixel).
#[inline]
pub fn plane_t(tri: &Tri, o: V3, d: V3) -> Option<f32> {
    let n = tri.e1.cross(tri.e2);
    let den = n.dot(d);
    if den.abs() < 1e-12 {
        return None;
    }
    let t = n.dot(tri.v0 - o) / den;
    (t > 0.0).then_some(t)
}
