//! A bounding-volume hierarchy over triangles: binned-SAH build, stack traversal, nearest-surface
//! queries. Triangles are reordered into leaf order so that a leaf reads one contiguous run.

use crate::geom::{Aabb, Tri, V3, v3};

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Internal node: index of the left child (the right one follows it). Leaf: first triangle.
    first: u32,
    /// Triangles in a leaf; 0 for internal nodes.
    count: u32,
}

pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangles in leaf order.
    pub tris: Vec<Tri>,
    /// `order[i]` = the caller's index of `tris[i]`.
    pub order: Vec<u32>,
}

#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f32,
    /// The caller's triangle index.
    pub tri: u32,
}

const BINS: usize = 12;
const LEAF_MAX: usize = 4;

impl Bvh {
    pub fn build(tris: &[Tri]) -> Bvh {
        let n = tris.len();
        let centroids: Vec<V3> = tris.iter().map(Tri::centroid).collect();
        let boxes: Vec<Aabb> = tris
            .iter()
            .map(|t| {
                let mut b = Aabb::EMPTY;
                for v in t.vertices() {
                    b.grow(v);
                }
                b
            })
            .collect();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        let mut nodes = Vec::with_capacity(2 * n.max(1));
        nodes.push(Node {
            bounds: Aabb::EMPTY,
            first: 0,
            count: n as u32,
        });
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let (first, count) = (nodes[ni].first as usize, nodes[ni].count as usize);
            let items = &mut idx[first..first + count];
            let mut bounds = Aabb::EMPTY;
            let mut cb = Aabb::EMPTY;
            for &i in items.iter() {
                bounds = bounds.union(&boxes[i as usize]);
                cb.grow(centroids[i as usize]);
            }
            nodes[ni].bounds = bounds;
            if count <= LEAF_MAX {
                continue;
            }
            let Some((axis, split)) = best_split(items, &centroids, &boxes, &cb, bounds.area())
            else {
                continue;
            };
            // Partition around the chosen plane.
            let mut l = 0;
            for k in 0..count {
                if centroids[items[k] as usize].get(axis) < split {
                    items.swap(k, l);
                    l += 1;
                }
            }
            if l == 0 || l == count {
                continue;
            }
            let left = nodes.len();
            nodes.push(Node {
                bounds: Aabb::EMPTY,
                first: first as u32,
                count: l as u32,
            });
            nodes.push(Node {
                bounds: Aabb::EMPTY,
                first: (first + l) as u32,
                count: (count - l) as u32,
            });
            nodes[ni].first = left as u32;
            nodes[ni].count = 0;
            stack.push(left);
            stack.push(left + 1);
        }
        let ordered = idx.iter().map(|&i| tris[i as usize]).collect();
        Bvh {
            nodes,
            tris: ordered,
            order: idx,
        }
    }

    /// The nearest hit of the ray `o + t·d` with `t` in (`t_min`, `t_max`). `d` need not be unit.
    pub fn intersect(&self, o: V3, d: V3, t_min: f32, t_max: f32) -> Option<Hit> {
        if self.tris.is_empty() {
            return None;
        }
        let inv = v3(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let mut best_t = t_max;
        let mut best = u32::MAX;
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        let mut ni = 0usize;
        slab(&self.nodes[0].bounds, o, inv, t_min, best_t)?;
        loop {
            let node = &self.nodes[ni];
            if node.count > 0 {
                let f = node.first as usize;
                for k in f..f + node.count as usize {
                    if let Some(t) = self.tris[k].intersect(o, d, t_min, best_t) {
                        best_t = t;
                        best = k as u32;
                    }
                }
            } else {
                let l = node.first as usize;
                let tl = slab(&self.nodes[l].bounds, o, inv, t_min, best_t);
                let tr = slab(&self.nodes[l + 1].bounds, o, inv, t_min, best_t);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, l + 1) } else { (l + 1, l) };
                        if sp < stack.len() {
                            stack[sp] = far as u32;
                            sp += 1;
                        }
                        ni = near;
                        continue;
                    }
                    (Some(_), None) => {
                        ni = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        ni = l + 1;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop, skipping boxes that are now farther than the best hit.
            loop {
                if sp == 0 {
                    return (best != u32::MAX).then(|| Hit {
                        t: best_t,
                        tri: self.order[best as usize],
                    });
                }
                sp -= 1;
                let c = stack[sp] as usize;
                if slab(&self.nodes[c].bounds, o, inv, t_min, best_t).is_some() {
                    ni = c;
                    break;
                }
            }
        }
    }

    /// The distance from `p` to the nearest triangle, if one is closer than `max_dist`.
    pub fn nearest_distance(&self, p: V3, max_dist: f32) -> Option<f32> {
        if self.tris.is_empty() {
            return None;
        }
        let mut best2 = max_dist * max_dist;
        let mut found = false;
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let node = &self.nodes[ni];
            if node.bounds.dist2(p) >= best2 {
                continue;
            }
            if node.count > 0 {
                let f = node.first as usize;
                for t in &self.tris[f..f + node.count as usize] {
                    let q = t.closest_point(p) - p;
                    let d2 = q.dot(q);
                    if d2 < best2 {
                        best2 = d2;
                        found = true;
                    }
                }
            } else {
                let l = node.first as usize;
                let (a, b) = (
                    self.nodes[l].bounds.dist2(p),
                    self.nodes[l + 1].bounds.dist2(p),
                );
                // Push the farther first so the nearer is searched first.
                if a <= b {
                    stack.push(l + 1);
                    stack.push(l);
                } else {
                    stack.push(l);
                    stack.push(l + 1);
                }
            }
        }
        found.then(|| best2.sqrt())
    }
}

/// Entry distance of the ray into the box, if it enters within (`t_min`, `t_max`).
#[inline]
fn slab(b: &Aabb, o: V3, inv: V3, t_min: f32, t_max: f32) -> Option<f32> {
    let tx1 = (b.min.x - o.x) * inv.x;
    let tx2 = (b.max.x - o.x) * inv.x;
    let ty1 = (b.min.y - o.y) * inv.y;
    let ty2 = (b.max.y - o.y) * inv.y;
    let tz1 = (b.min.z - o.z) * inv.z;
    let tz2 = (b.max.z - o.z) * inv.z;
    let t0 = tx1.min(tx2).max(ty1.min(ty2)).max(tz1.min(tz2)).max(t_min);
    let t1 = tx1.max(tx2).min(ty1.max(ty2)).min(tz1.max(tz2)).min(t_max);
    (t0 <= t1).then_some(t0)
}

/// The binned-SAH split (axis, plane) of a node, or `None` when splitting costs more than a leaf.
fn best_split(
    items: &[u32],
    centroids: &[V3],
    boxes: &[Aabb],
    cb: &Aabb,
    parent_area: f32,
) -> Option<(usize, f32)> {
    let mut best = (f32::INFINITY, 0usize, 0.0f32);
    for axis in 0..3 {
        let lo = cb.min.get(axis);
        let hi = cb.max.get(axis);
        if hi - lo < 1e-6 {
            continue;
        }
        let scale = BINS as f32 / (hi - lo);
        let mut bin_box = [Aabb::EMPTY; BINS];
        let mut bin_n = [0usize; BINS];
        for &i in items {
            let b = (((centroids[i as usize].get(axis) - lo) * scale) as usize).min(BINS - 1);
            bin_n[b] += 1;
            bin_box[b] = bin_box[b].union(&boxes[i as usize]);
        }
        let mut right_area = [0.0f32; BINS];
        let mut right_n = [0usize; BINS];
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for b in (1..BINS).rev() {
            acc = acc.union(&bin_box[b]);
            n += bin_n[b];
            right_area[b] = acc.area();
            right_n[b] = n;
        }
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for b in 0..BINS - 1 {
            acc = acc.union(&bin_box[b]);
            n += bin_n[b];
            let cost = acc.area() * n as f32 + right_area[b + 1] * right_n[b + 1] as f32;
            if n > 0 && right_n[b + 1] > 0 && cost < best.0 {
                best = (cost, axis, lo + (b + 1) as f32 / scale);
            }
        }
    }
    // Leaf cost: one intersection per triangle; traversal step costs about one intersection.
    let leaf_cost = items.len() as f32;
    let split_cost = 1.0 + best.0 / parent_area.max(1e-12);
    (best.0.is_finite() && (split_cost < leaf_cost || items.len() > 16)).then_some((best.1, best.2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::unit;

    fn random_tris(n: usize) -> Vec<Tri> {
        (0..n)
            .map(|i| {
                let k = i as u64 * 13;
                let c = v3(unit(k) * 100.0, unit(k + 1) * 100.0, unit(k + 2) * 20.0);
                let r = |j: u64| v3(unit(k + j), unit(k + j + 1), unit(k + j + 2)) * 3.0;
                Tri::new(c, c + r(3), c + r(6))
            })
            .collect()
    }

    #[test]
    fn bvh_matches_brute_force() {
        let tris = random_tris(3000);
        let bvh = Bvh::build(&tris);
        for r in 0..500u64 {
            let o = v3(
                unit(r * 5 + 100000) * 100.0,
                unit(r * 5 + 100001) * 100.0,
                10.0,
            );
            let d = v3(
                unit(r * 5 + 100002) - 0.5,
                unit(r * 5 + 100003) - 0.5,
                unit(r * 5 + 100004) - 0.5,
            );
            let brute = tris
                .iter()
                .enumerate()
                .filter_map(|(i, t)| t.intersect(o, d, 0.0, 1e9).map(|t| (t, i)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let fast = bvh.intersect(o, d, 0.0, 1e9);
            match (brute, fast) {
                (None, None) => {}
                (Some((t, i)), Some(h)) => {
                    assert!((t - h.t).abs() < 1e-4, "t {t} vs {}", h.t);
                    assert_eq!(i as u32, h.tri);
                }
                (a, b) => panic!("brute {a:?} vs bvh {b:?}"),
            }
            let p = o + d * 10.0;
            let brute_d = tris
                .iter()
                .map(|t| (t.closest_point(p) - p).norm())
                .fold(f32::INFINITY, f32::min);
            let fast_d = bvh.nearest_distance(p, 1e9).unwrap();
            assert!((brute_d - fast_d).abs() < 1e-4);
        }
    }
}
