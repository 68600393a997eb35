//! Triangle soup with per-triangle surface and texture frame, and the primitives the town is made
//! of (walls, boxes, prisms, blobs, terrain-following patches).

use crate::geom::{Tri, V3, hash64, unit, v3};
use crate::texture::Surface;

/// Texture coordinates of a point p on a triangle: s = (p − o)·ts, t = (p − o)·tt.
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub o: V3,
    pub ts: V3,
    pub tt: V3,
}

impl Frame {
    /// Horizontal surfaces: world x and y.
    pub const GROUND: Frame = Frame {
        o: v3(0.0, 0.0, 0.0),
        ts: v3(1.0, 0.0, 0.0),
        tt: v3(0.0, 1.0, 0.0),
    };
    /// A vertical surface running from `p0` along `dir` (unit, horizontal), t measured up from z0.
    pub fn wall(p0: [f64; 2], dir: [f64; 2], z0: f64, s0: f64) -> Frame {
        let ts = v3(dir[0] as f32, dir[1] as f32, 0.0);
        Frame {
            o: v3(p0[0] as f32, p0[1] as f32, z0 as f32) - ts * s0 as f32,
            ts,
            tt: v3(0.0, 0.0, 1.0),
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct TriInfo {
    pub surface: u32,
    pub normal: V3,
    pub frame: Frame,
}

#[derive(Default)]
pub struct SceneBuilder {
    pub tris: Vec<Tri>,
    pub info: Vec<TriInfo>,
    pub surfaces: Vec<Surface>,
}

pub fn p3(p: [f64; 2], z: f64) -> V3 {
    v3(p[0] as f32, p[1] as f32, z as f32)
}

impl SceneBuilder {
    pub fn surface(&mut self, s: Surface) -> u32 {
        self.surfaces.push(s);
        (self.surfaces.len() - 1) as u32
    }

    pub fn tri(&mut self, a: V3, b: V3, c: V3, surface: u32, frame: Frame) {
        let t = Tri::new(a, b, c);
        if t.area() < 1e-8 {
            return;
        }
        self.info.push(TriInfo {
            surface,
            normal: t.normal(),
            frame,
        });
        self.tris.push(t);
    }

    /// Quad a-b-c-d (in order around its boundary).
    pub fn quad(&mut self, a: V3, b: V3, c: V3, d: V3, surface: u32, frame: Frame) {
        self.tri(a, b, c, surface, frame);
        self.tri(a, c, d, surface, frame);
    }

    /// A vertical wall from `p0` to `p1` between heights `z0` and `z1`; texture t = z − `t0`.
    pub fn wall(&mut self, p0: [f64; 2], p1: [f64; 2], z0: f64, z1: f64, surface: u32, t0: f64) {
        let len = crate::layout::dist(p0, p1);
        if len < 1e-6 {
            return;
        }
        let dir = [(p1[0] - p0[0]) / len, (p1[1] - p0[1]) / len];
        let f = Frame::wall(p0, dir, t0, 0.0);
        self.quad(p3(p0, z0), p3(p1, z0), p3(p1, z1), p3(p0, z1), surface, f);
    }

    /// A box standing on the ground, rotated by `yaw` about z: footprint corners returned CCW.
    pub fn oriented_box(
        &mut self,
        c: [f64; 2],
        yaw: f64,
        half: [f64; 2],
        z: [f64; 2],
        sides: u32,
        top: u32,
    ) -> [[f64; 2]; 4] {
        let (cy, sy) = (yaw.cos(), yaw.sin());
        let corner = |a: f64, b: f64| {
            [
                c[0] + a * half[0] * cy - b * half[1] * sy,
                c[1] + a * half[0] * sy + b * half[1] * cy,
            ]
        };
        let k = [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ];
        for i in 0..4 {
            self.wall(k[i], k[(i + 1) % 4], z[0], z[1], sides, z[0]);
        }
        let f = Frame {
            o: p3(k[0], z[1]),
            ts: v3(cy as f32, sy as f32, 0.0),
            tt: v3(-sy as f32, cy as f32, 0.0),
        };
        self.quad(
            p3(k[0], z[1]),
            p3(k[1], z[1]),
            p3(k[2], z[1]),
            p3(k[3], z[1]),
            top,
            f,
        );
        k
    }

    /// A vertical n-sided prism (trunks, poles).
    pub fn prism(&mut self, c: [f64; 2], r: f64, n: usize, z: [f64; 2], surface: u32) {
        let pt = |i: usize| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            [c[0] + r * a.cos(), c[1] + r * a.sin()]
        };
        for i in 0..n {
            let (a, b) = (pt(i), pt(i + 1));
            // Texture wraps around the circumference so bark streaks run vertically.
            let len = crate::layout::dist(a, b);
            let f = Frame::wall(
                a,
                [(b[0] - a[0]) / len, (b[1] - a[1]) / len],
                z[0],
                -(i as f64) * len,
            );
            self.quad(
                p3(a, z[0]),
                p3(b, z[0]),
                p3(b, z[1]),
                p3(a, z[1]),
                surface,
                f,
            );
        }
        let top = p3(c, z[1]);
        for i in 0..n {
            self.tri(
                p3(pt(i), z[1]),
                p3(pt(i + 1), z[1]),
                top,
                surface,
                Frame::GROUND,
            );
        }
    }

    /// A lumpy ellipsoid: an icosahedron, subdivided once, vertices jittered radially.
    pub fn blob(&mut self, c: V3, radii: V3, jitter: f32, seed: u64, surface: u32) {
        let (verts, faces) = icosphere();
        let pts: Vec<V3> = verts
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let k = 1.0 + jitter * (2.0 * unit(hash64(seed) ^ i as u64) - 1.0);
                c + v3(v.x * radii.x, v.y * radii.y, v.z * radii.z) * k
            })
            .collect();
        let frame = Frame {
            o: c,
            ts: v3(1.0, 0.0, 0.0),
            tt: v3(0.0, 0.0, 1.0),
        };
        for f in faces {
            // Project the texture along the dominant horizontal axis so leaves are not smeared.
            let (a, b, cc) = (pts[f[0]], pts[f[1]], pts[f[2]]);
            let n = (b - a).cross(cc - a);
            let fr = if n.x.abs() > n.y.abs() {
                Frame {
                    ts: v3(0.0, 1.0, 0.0),
                    ..frame
                }
            } else {
                frame
            };
            self.tri(a, b, cc, surface, fr);
        }
    }

    /// A terrain-following quad patch (corners CCW) at `height(x, y) + dz`, split into cells of
    /// about `cell` metres.
    pub fn patch(
        &mut self,
        q: [[f64; 2]; 4],
        cell: f64,
        height: &dyn Fn(f64, f64) -> f64,
        dz: f64,
        surface: u32,
        frame: Frame,
    ) {
        let l = |a: [f64; 2], b: [f64; 2]| crate::layout::dist(a, b);
        let nu = ((l(q[0], q[1]).max(l(q[3], q[2])) / cell).ceil() as usize).max(1);
        let nv = ((l(q[0], q[3]).max(l(q[1], q[2])) / cell).ceil() as usize).max(1);
        let at = |i: usize, j: usize| {
            let (u, v) = (i as f64 / nu as f64, j as f64 / nv as f64);
            let x = (1.0 - u) * (1.0 - v) * q[0][0]
                + u * (1.0 - v) * q[1][0]
                + u * v * q[2][0]
                + (1.0 - u) * v * q[3][0];
            let y = (1.0 - u) * (1.0 - v) * q[0][1]
                + u * (1.0 - v) * q[1][1]
                + u * v * q[2][1]
                + (1.0 - u) * v * q[3][1];
            p3([x, y], height(x, y) + dz)
        };
        for j in 0..nv {
            for i in 0..nu {
                self.quad(
                    at(i, j),
                    at(i + 1, j),
                    at(i + 1, j + 1),
                    at(i, j + 1),
                    surface,
                    frame,
                );
            }
        }
    }

    /// A kerb face along `p0 → p1`, from the road surface up to `height + dz`, following the terrain.
    pub fn kerb(
        &mut self,
        p0: [f64; 2],
        p1: [f64; 2],
        cell: f64,
        height: &dyn Fn(f64, f64) -> f64,
        dz: f64,
        surface: u32,
    ) {
        let len = crate::layout::dist(p0, p1);
        let n = ((len / cell).ceil() as usize).max(1);
        let dir = [(p1[0] - p0[0]) / len, (p1[1] - p0[1]) / len];
        let f = Frame::wall(p0, dir, 0.0, 0.0);
        for i in 0..n {
            let a = lerp2(p0, p1, i as f64 / n as f64);
            let b = lerp2(p0, p1, (i + 1) as f64 / n as f64);
            let (ha, hb) = (height(a[0], a[1]), height(b[0], b[1]));
            self.quad(
                p3(a, ha - 0.05),
                p3(b, hb - 0.05),
                p3(b, hb + dz),
                p3(a, ha + dz),
                surface,
                f,
            );
        }
    }
}

/// A straight line from `a`, `len` long, with unit direction `u` and left normal `n`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Span {
    pub a: [f64; 2],
    pub u: [f64; 2],
    pub n: [f64; 2],
    pub len: f64,
}

impl Span {
    pub fn new(a: [f64; 2], b: [f64; 2]) -> Span {
        let len = crate::layout::dist(a, b);
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        Span {
            a,
            u,
            n: [-u[1], u[0]],
            len,
        }
    }

    /// The point `s` along the line and `t` to its left.
    pub fn at(&self, s: f64, t: f64) -> [f64; 2] {
        [
            self.a[0] + self.u[0] * s + self.n[0] * t,
            self.a[1] + self.u[1] * s + self.n[1] * t,
        ]
    }

    pub fn yaw(&self) -> f64 {
        self.u[1].atan2(self.u[0])
    }
}

pub fn lerp2(a: [f64; 2], b: [f64; 2], t: f64) -> [f64; 2] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
}

fn icosphere() -> (Vec<V3>, Vec<[usize; 3]>) {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut v: Vec<V3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| v3(x, y, z).normalized())
    .collect();
    let base: [[usize; 3]; 20] = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let mut faces = Vec::with_capacity(80);
    let mut mid = std::collections::BTreeMap::new();
    let mut midpoint = |a: usize, b: usize, v: &mut Vec<V3>| {
        let key = (a.min(b), a.max(b));
        *mid.entry(key).or_insert_with(|| {
            v.push(((v[a] + v[b]) * 0.5).normalized());
            v.len() - 1
        })
    };
    // Subdivide only faces pointing up and out: crowns are seen from below and the side, and
    // the triangle count of a town is dominated by its trees.
    for [a, b, c] in base {
        if (v[a] + v[b] + v[c]).z < -0.5 {
            faces.push([a, b, c]);
            continue;
        }
        let ab = midpoint(a, b, &mut v);
        let bc = midpoint(b, c, &mut v);
        let ca = midpoint(c, a, &mut v);
        faces.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
    }
    (v, faces)
}
