//! Small `f32` vector maths for the ray caster: the scene lives within a few hundred metres of the
//! origin, where `f32` resolves well below a millimetre, and it halves the memory traffic.

use std::ops::{Add, Mul, Neg, Sub};

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

#[inline]
pub const fn v3(x: f32, y: f32, z: f32) -> V3 {
    V3 { x, y, z }
}

impl V3 {
    #[inline]
    pub fn dot(self, o: V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub fn cross(self, o: V3) -> V3 {
        v3(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
    #[inline]
    pub fn norm(self) -> f32 {
        self.dot(self).sqrt()
    }
    #[inline]
    pub fn normalized(self) -> V3 {
        let n = self.norm();
        if n > 0.0 { self * (1.0 / n) } else { self }
    }
    #[inline]
    pub fn min(self, o: V3) -> V3 {
        v3(self.x.min(o.x), self.y.min(o.y), self.z.min(o.z))
    }
    #[inline]
    pub fn max(self, o: V3) -> V3 {
        v3(self.x.max(o.x), self.y.max(o.y), self.z.max(o.z))
    }
    #[inline]
    pub fn get(self, axis: usize) -> f32 {
        match axis {
            0 => self.x,
            1 => self.y,
            _ => self.z,
        }
    }
    pub fn from_f64(p: &nalgebra::Vector3<f64>) -> V3 {
        v3(p.x as f32, p.y as f32, p.z as f32)
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        v3(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        v3(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for V3 {
    type Output = V3;
    #[inline]
    fn mul(self, s: f32) -> V3 {
        v3(self.x * s, self.y * s, self.z * s)
    }
}
impl Neg for V3 {
    type Output = V3;
    #[inline]
    fn neg(self) -> V3 {
        v3(-self.x, -self.y, -self.z)
    }
}

/// A triangle stored for the Möller–Trumbore test: one vertex and the two edges from it.
#[derive(Clone, Copy, Debug)]
pub struct Tri {
    pub v0: V3,
    pub e1: V3,
    pub e2: V3,
}

impl Tri {
    pub fn new(a: V3, b: V3, c: V3) -> Tri {
        Tri {
            v0: a,
            e1: b - a,
            e2: c - a,
        }
    }
    pub fn vertices(&self) -> [V3; 3] {
        [self.v0, self.v0 + self.e1, self.v0 + self.e2]
    }
    pub fn centroid(&self) -> V3 {
        self.v0 + (self.e1 + self.e2) * (1.0 / 3.0)
    }
    pub fn area(&self) -> f32 {
        0.5 * self.e1.cross(self.e2).norm()
    }
    pub fn normal(&self) -> V3 {
        self.e1.cross(self.e2).normalized()
    }

    /// Ray parameter of the hit in (`t_min`, `t_max`), two-sided.
    #[inline]
    pub fn intersect(&self, o: V3, d: V3, t_min: f32, t_max: f32) -> Option<f32> {
        let p = d.cross(self.e2);
        let det = self.e1.dot(p);
        if det.abs() < 1e-12 {
            return None;
        }
        let inv = 1.0 / det;
        let s = o - self.v0;
        let u = s.dot(p) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let q = s.cross(self.e1);
        let v = d.dot(q) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let t = self.e2.dot(q) * inv;
        (t > t_min && t < t_max).then_some(t)
    }

    /// The point of the triangle closest to `p` (Ericson, Real-Time Collision Detection 5.1.5).
    pub fn closest_point(&self, p: V3) -> V3 {
        let a = self.v0;
        let b = self.v0 + self.e1;
        let c = self.v0 + self.e2;
        let ab = self.e1;
        let ac = self.e2;
        let ap = p - a;
        let d1 = ab.dot(ap);
        let d2 = ac.dot(ap);
        if d1 <= 0.0 && d2 <= 0.0 {
            return a;
        }
        let bp = p - b;
        let d3 = ab.dot(bp);
        let d4 = ac.dot(bp);
        if d3 >= 0.0 && d4 <= d3 {
            return b;
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            return a + ab * (d1 / (d1 - d3));
        }
        let cp = p - c;
        let d5 = ab.dot(cp);
        let d6 = ac.dot(cp);
        if d6 >= 0.0 && d5 <= d6 {
            return c;
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            return a + ac * (d2 / (d2 - d6));
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
        }
        let denom = 1.0 / (va + vb + vc);
        a + ab * (vb * denom) + ac * (vc * denom)
    }
}

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: v3(f32::INFINITY, f32::INFINITY, f32::INFINITY),
        max: v3(f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY),
    };
    #[inline]
    pub fn grow(&mut self, p: V3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }
    #[inline]
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }
    pub fn area(&self) -> f32 {
        let e = self.max - self.min;
        if e.x < 0.0 {
            return 0.0;
        }
        2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
    }
    /// Squared distance from `p` to the box (0 inside).
    #[inline]
    pub fn dist2(&self, p: V3) -> f32 {
        let dx = (self.min.x - p.x).max(0.0).max(p.x - self.max.x);
        let dy = (self.min.y - p.y).max(0.0).max(p.y - self.max.y);
        let dz = (self.min.z - p.z).max(0.0).max(p.z - self.max.z);
        dx * dx + dy * dy + dz * dz
    }
}

/// Deterministic hash → uniform numbers, so that per-ray noise does not depend on thread order.
#[inline]
pub fn hash64(mut x: u64) -> u64 {
    // splitmix64 finaliser
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Uniform in [0, 1) from a key.
#[inline]
pub fn unit(key: u64) -> f32 {
    (hash64(key) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// Standard normal from a key (Box–Muller).
#[inline]
pub fn gauss(key: u64) -> f32 {
    let h = hash64(key);
    let u1 = ((h >> 40) as f32 + 0.5) * (1.0 / (1u64 << 24) as f32);
    let u2 = ((h & 0xFF_FFFF) as f32) * (1.0 / (1u64 << 24) as f32);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_triangle_at_expected_distance() {
        let t = Tri::new(v3(0.0, -1.0, -1.0), v3(0.0, 1.0, -1.0), v3(0.0, 0.0, 1.0));
        let hit = t.intersect(v3(-5.0, 0.0, 0.0), v3(1.0, 0.0, 0.0), 0.0, 100.0);
        assert!((hit.unwrap() - 5.0).abs() < 1e-5);
        assert!(
            t.intersect(v3(-5.0, 3.0, 0.0), v3(1.0, 0.0, 0.0), 0.0, 100.0)
                .is_none()
        );
    }

    #[test]
    fn closest_point_regions() {
        let t = Tri::new(v3(0.0, 0.0, 0.0), v3(1.0, 0.0, 0.0), v3(0.0, 1.0, 0.0));
        let c = t.closest_point(v3(0.2, 0.2, 3.0));
        assert!((c - v3(0.2, 0.2, 0.0)).norm() < 1e-6);
        assert_eq!(t.closest_point(v3(-1.0, -1.0, 0.0)), v3(0.0, 0.0, 0.0));
        let e = t.closest_point(v3(1.0, 1.0, 0.0));
        assert!((e.x - 0.5).abs() < 1e-6 && (e.y - 0.5).abs() < 1e-6);
    }

    #[test]
    fn gauss_has_unit_variance() {
        let n = 20000;
        let xs: Vec<f32> = (0..n).map(|i| gauss(i as u64 * 7 + 3)).collect();
        let mean = xs.iter().sum::<f32>() / n as f32;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }
}
