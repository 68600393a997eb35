//! The procedural town: streets, kerbs, sidewalks, lots, buildings, trees, poles, signs and parked
//! cars, all triangles in one BVH. The town frame has z up and the ground near z = 0.

use crate::buildings::buildings_along;
use crate::bvh::Bvh;
use crate::geom::{V3, v3};
use crate::layout::{BlockStyle, Layout, TownConfig, dist, rng_for};
use crate::props::{car, street_furniture, tree};
use crate::scene::{Frame, SceneBuilder, Span, TriInfo, lerp2, p3};
use crate::texture::{Material, Surface};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Kerb height (m): sidewalks and lots sit this much above the road.
pub const KERB: f64 = 0.15;

#[derive(Clone, Debug, Default, Serialize)]
pub struct TownStats {
    pub triangles: usize,
    pub streets: usize,
    pub intersections: usize,
    pub buildings: usize,
    pub trees: usize,
    pub poles: usize,
    pub cars: usize,
    pub extent_m: [f64; 2],
}

pub struct Town {
    pub seed: u64,
    pub config: TownConfig,
    pub layout: Layout,
    pub stats: TownStats,
    pub(crate) bvh: Bvh,
    pub(crate) info: Vec<TriInfo>,
    pub(crate) surfaces: Vec<Surface>,
    /// Unit vector towards the sun (town frame).
    pub(crate) sun: V3,
}

impl Town {
    /// The same seed and configuration give the same town, bit for bit.
    pub fn generate(seed: u64, config: &TownConfig) -> Town {
        let layout = Layout::generate(&mut rng_for(seed, 1), config);
        let mut b = SceneBuilder::default();
        let mut stats = TownStats::default();
        let mut rng = rng_for(seed, 2);
        terrain(&mut b, &layout, config, &mut rng);
        let mut rng = rng_for(seed, 3);
        for block in &layout.blocks {
            build_block(&mut b, &layout, block, &mut rng, &mut stats);
        }
        let mut rng = rng_for(seed, 4);
        for e in 0..layout.edges.len() {
            street_furniture(&mut b, &layout, e, &mut rng, &mut stats);
        }
        let mut rng = rng_for(seed, 5);
        let az: f32 = rng.random_range(0.0..std::f32::consts::TAU);
        let el: f32 = rng.random_range(0.5..0.9);
        let sun = v3(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        stats.triangles = b.tris.len();
        stats.streets = layout.edges.len();
        stats.intersections = layout.adjacency.iter().filter(|a| a.len() >= 3).count();
        stats.extent_m = [
            layout.extent[2] - layout.extent[0],
            layout.extent[3] - layout.extent[1],
        ];
        let bvh = Bvh::build(&b.tris);
        Town {
            seed,
            config: config.clone(),
            layout,
            stats,
            bvh,
            info: b.info,
            surfaces: b.surfaces,
            sun,
        }
    }

    /// Road height (m) at (x, y); sidewalks and lots are [`KERB`] higher.
    pub fn ground_height(&self, x: f64, y: f64) -> f64 {
        self.layout.terrain.height(x, y)
    }

    /// Distance (m) from a town-frame point to the nearest surface, if within `max_dist`.
    pub fn surface_distance(&self, p_town: [f64; 3], max_dist: f32) -> Option<f32> {
        let p = v3(p_town[0] as f32, p_town[1] as f32, p_town[2] as f32);
        self.bvh.nearest_distance(p, max_dist)
    }

    pub(crate) fn triangles(&self) -> impl Iterator<Item = (&crate::geom::Tri, &TriInfo)> {
        self.bvh
            .tris
            .iter()
            .zip(self.bvh.order.iter())
            .map(|(t, &i)| (t, &self.info[i as usize]))
    }
}

fn terrain(b: &mut SceneBuilder, l: &Layout, cfg: &TownConfig, rng: &mut ChaCha8Rng) {
    // One road surface per street (its texture frame runs along the street), plus grass outside.
    let road_ids: Vec<u32> = (0..l.edges.len())
        .map(|k| {
            let e = &l.edges[k];
            let (ra, rb) = (l.node_radius(e.a), l.node_radius(e.b));
            let z = |rng: &mut ChaCha8Rng| if rng.random_bool(0.35) { 1.0 } else { 0.0 };
            let s =
                Surface::new(Material::Road, rng.random(), rng.random_range(0.22..0.32)).with([
                    l.edge_length(k) as f32,
                    e.half_width as f32,
                    ra as f32,
                    rb as f32,
                    e.lanes as f32,
                    e.lane_width as f32,
                    z(rng),
                    z(rng),
                ]);
            b.surface(s)
        })
        .collect();
    let grass = b.surface(Surface::new(Material::Grass, rng.random(), 0.3));
    let margin = 30.0;
    let [x0, y0, x1, y1] = l.extent;
    let cell = cfg.terrain_cell.clamp(0.5, 10.0);
    let (nx, ny) = (
        ((x1 - x0 + 2.0 * margin) / cell).ceil() as usize,
        ((y1 - y0 + 2.0 * margin) / cell).ceil() as usize,
    );
    let at = |i: usize, j: usize| [x0 - margin + i as f64 * cell, y0 - margin + j as f64 * cell];
    // Cells fully under a raised block are hidden: skip them (they would pollute the ground truth).
    let outers: Vec<[[f64; 2]; 4]> = l.blocks.iter().map(|bk| outer_polygon(l, bk)).collect();
    for j in 0..ny {
        for i in 0..nx {
            let q = [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)];
            if outers.iter().any(|o| q.iter().all(|p| inside(o, *p))) {
                continue;
            }
            let c = lerp2(q[0], q[2], 0.5);
            let (e, d) = l.nearest_edge(c);
            let e_ = &l.edges[e];
            let surf = if d < e_.half_width + 2.0 * cell {
                road_ids[e]
            } else {
                grass
            };
            let (pa, pb) = (l.nodes[e_.a], l.nodes[e_.b]);
            let frame = ground_frame_along(pa, Span::new(pa, pb).u);
            let h = |p: [f64; 2]| p3(p, l.terrain.height(p[0], p[1]));
            b.quad(h(q[0]), h(q[1]), h(q[2]), h(q[3]), surf, frame);
        }
    }
}

/// The kerb line of a block: its quad inset by the half widths of the streets along it.
/// A side without a street that ends at a ring-road corner (an L-junction) is inset too, or the
/// block would cover the outside of the bend; it leaves an alley into the outskirts.
pub fn outer_polygon(l: &Layout, bk: &crate::layout::Block) -> [[f64; 2]; 4] {
    inset(&bk.corners, block_insets(l, bk))
}

fn block_insets(l: &Layout, bk: &crate::layout::Block) -> [f64; 4] {
    let mut d = [0.0; 4];
    for k in 0..4 {
        d[k] = match bk.streets[k] {
            Some(e) => l.edges[e].half_width,
            None => [bk.nodes[k], bk.nodes[(k + 1) % 4]]
                .iter()
                .filter(|&&n| l.adjacency[n].len() == 2)
                .map(|&n| l.node_radius(n) - 1.5)
                .fold(0.0, f64::max),
        };
    }
    d
}

/// The quad `c` (CCW) with each side k moved inwards by `d[k]`.
pub fn inset(c: &[[f64; 2]; 4], d: [f64; 4]) -> [[f64; 2]; 4] {
    let line = |k: usize| {
        let (a, b) = (c[k], c[(k + 1) % 4]);
        let len = dist(a, b);
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let n = [-u[1], u[0]];
        ([a[0] + n[0] * d[k], a[1] + n[1] * d[k]], u)
    };
    let mut out = [[0.0; 2]; 4];
    for (k, o) in out.iter_mut().enumerate() {
        let (p, u) = line((k + 3) % 4);
        let (q, v) = line(k);
        let den = u[0] * v[1] - u[1] * v[0];
        let s = ((q[0] - p[0]) * v[1] - (q[1] - p[1]) * v[0]) / den;
        *o = [p[0] + s * u[0], p[1] + s * u[1]];
    }
    out
}

/// Point in a convex CCW polygon.
pub fn inside(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    (0..poly.len()).all(|k| {
        let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
        (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= -1e-9
    })
}

fn build_block(
    b: &mut SceneBuilder,
    l: &Layout,
    bk: &crate::layout::Block,
    rng: &mut ChaCha8Rng,
    stats: &mut TownStats,
) {
    let outer = outer_polygon(l, bk);
    let walk = bk
        .streets
        .map(|s| if s.is_some() { bk.sidewalk } else { 0.0 });
    let inner = inset(&outer, walk);
    let surfaces = BlockSurfaces::random(b, bk.style, rng);
    block_ground(b, l, bk, &outer, &inner, &surfaces);
    let mut footprints: Vec<[[f64; 2]; 4]> = Vec::new();
    if bk.style != BlockStyle::Park {
        for k in 0..4 {
            if bk.streets[k].is_some() {
                buildings_along(b, l, bk.style, &inner, k, rng, &mut footprints, stats);
            }
        }
    }
    // Front fences, hedges and low walls along residential and industrial lots: the clutter
    // near the kerb that hides much of the ground from a real street's LiDAR.
    if matches!(bk.style, BlockStyle::Residential | BlockStyle::Industrial) {
        for k in 0..4 {
            if bk.streets[k].is_none() || !rng.random_bool(0.75) {
                continue;
            }
            front_fence(b, l, &Span::new(inner[k], inner[(k + 1) % 4]), rng);
        }
    }
    yard_trees(b, l, bk.style, &inner, &footprints, rng, stats);
    if bk.style == BlockStyle::Industrial {
        parking_lot(b, l, &inner, &footprints, rng, stats);
    }
}

/// The ground surfaces of one block.
struct BlockSurfaces {
    kerb: u32,
    paving: u32,
    lot: u32,
}

impl BlockSurfaces {
    fn random(b: &mut SceneBuilder, style: BlockStyle, rng: &mut ChaCha8Rng) -> BlockSurfaces {
        let kerb = b.surface(Surface::new(
            Material::Kerb,
            rng.random(),
            rng.random_range(0.45..0.6),
        ));
        let paving = b.surface(Surface::new(
            Material::Sidewalk,
            rng.random(),
            rng.random_range(0.4..0.6),
        ));
        let lot_surface = match style {
            BlockStyle::Park | BlockStyle::Residential => {
                Surface::new(Material::Grass, rng.random(), rng.random_range(0.22..0.35))
            }
            _ => Surface::new(
                Material::Concrete,
                rng.random(),
                rng.random_range(0.35..0.55),
            ),
        };
        let lot = b.surface(lot_surface);
        BlockSurfaces { kerb, paving, lot }
    }
}

/// Kerbs along the block's `outer` kerb line, sidewalks between it and the lot `inner` on the
/// sides with a street, and the lot.
fn block_ground(
    b: &mut SceneBuilder,
    l: &Layout,
    bk: &crate::layout::Block,
    outer: &[[f64; 2]; 4],
    inner: &[[f64; 2]; 4],
    surfaces: &BlockSurfaces,
) {
    let h = |x: f64, y: f64| l.terrain.height(x, y);
    let insets = block_insets(l, bk);
    for k in 0..4 {
        let (o0, o1, i0, i1) = (outer[k], outer[(k + 1) % 4], inner[k], inner[(k + 1) % 4]);
        if insets[k] > 0.0 {
            b.kerb(o0, o1, 3.0, &h, KERB, surfaces.kerb);
        }
        if bk.streets[k].is_none() {
            continue;
        }
        let frame = ground_frame_along(o0, Span::new(o0, o1).u);
        b.patch([o0, o1, i1, i0], 3.0, &h, KERB, surfaces.paving, frame);
    }
    b.patch(*inner, 4.0, &h, KERB, surfaces.lot, Frame::GROUND);
}

/// Texture frame of a horizontal surface whose s axis runs from `o` along `dir` (unit).
fn ground_frame_along(o: [f64; 2], dir: [f64; 2]) -> Frame {
    Frame {
        o: p3(o, 0.0),
        ts: v3(dir[0] as f32, dir[1] as f32, 0.0),
        tt: v3(-dir[1] as f32, dir[0] as f32, 0.0),
    }
}

/// A fence, hedge or low wall in segments along the front of the lot side `side`.
fn front_fence(b: &mut SceneBuilder, l: &Layout, side: &Span, rng: &mut ChaCha8Rng) {
    let material = if rng.random_bool(0.5) {
        Material::Hedge
    } else {
        Material::Concrete
    };
    let surf = b.surface(Surface::new(
        material,
        rng.random(),
        rng.random_range(0.25..0.5),
    ));
    let height = rng.random_range(0.8..1.8);
    let len = side.len;
    let mut s = rng.random_range(1.0..4.0);
    while s < len - 3.0 {
        let seg = rng.random_range(6.0..15.0f64).min(len - 1.0 - s);
        let c = side.at(s + 0.5 * seg, 0.4);
        let z0 = l.terrain.height(c[0], c[1]) + KERB - 0.1;
        b.oriented_box(
            c,
            side.yaw(),
            [0.5 * seg, 0.3],
            [z0, z0 + height],
            surf,
            surf,
        );
        s += seg + rng.random_range(2.5..5.0);
    }
}

/// Trees in parks and yards: rejection sampling, clear of buildings.
fn yard_trees(
    b: &mut SceneBuilder,
    l: &Layout,
    style: BlockStyle,
    inner: &[[f64; 2]; 4],
    footprints: &[[[f64; 2]; 4]],
    rng: &mut ChaCha8Rng,
    stats: &mut TownStats,
) {
    let (tries, min_gap) = match style {
        BlockStyle::Park => (160, 6.0),
        BlockStyle::Residential => (40, 7.0),
        BlockStyle::Downtown => (6, 8.0),
        BlockStyle::Industrial => (10, 8.0),
    };
    let (lo, hi) = bbox(inner);
    let mut trees: Vec<[f64; 2]> = Vec::new();
    for _ in 0..tries {
        let p = [
            rng.random_range(lo[0]..hi[0]),
            rng.random_range(lo[1]..hi[1]),
        ];
        let clear = inside(&inset(inner, [1.5; 4]), p)
            && trees.iter().all(|t| dist(*t, p) > min_gap)
            && footprints.iter().all(|f| !inside(&inset(f, [-2.5; 4]), p));
        if clear {
            trees.push(p);
            tree(b, p, l.terrain.height(p[0], p[1]) + KERB, rng);
            stats.trees += 1;
        }
    }
}

/// A parking lot: rows of cars on the concrete, clear of buildings.
fn parking_lot(
    b: &mut SceneBuilder,
    l: &Layout,
    inner: &[[f64; 2]; 4],
    footprints: &[[[f64; 2]; 4]],
    rng: &mut ChaCha8Rng,
    stats: &mut TownStats,
) {
    let c = lerp2(inner[0], inner[2], 0.5);
    let yaw = (inner[1][1] - inner[0][1]).atan2(inner[1][0] - inner[0][0]);
    for row in -2..=2 {
        for col in -6..=6 {
            if rng.random_bool(0.45) {
                continue;
            }
            let (a, bb) = (col as f64 * 2.7, row as f64 * 6.0);
            let p = [
                c[0] + a * yaw.cos() - bb * yaw.sin(),
                c[1] + a * yaw.sin() + bb * yaw.cos(),
            ];
            let clear = inside(&inset(inner, [3.0; 4]), p)
                && footprints.iter().all(|f| !inside(&inset(f, [-3.0; 4]), p));
            if clear {
                car(
                    b,
                    p,
                    yaw + std::f64::consts::FRAC_PI_2,
                    l.terrain.height(p[0], p[1]) + KERB,
                    rng,
                );
                stats.cars += 1;
            }
        }
    }
}

fn bbox(q: &[[f64; 2]; 4]) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in q {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inset_square() {
        let q = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let r = inset(&q, [1.0, 2.0, 3.0, 4.0]);
        assert!((r[0][0] - 4.0).abs() < 1e-9 && (r[0][1] - 1.0).abs() < 1e-9);
        assert!((r[2][0] - 8.0).abs() < 1e-9 && (r[2][1] - 7.0).abs() < 1e-9);
        assert!(inside(&r, [5.0, 5.0]) && !inside(&r, [1.0, 5.0]));
    }

    #[test]
    fn town_has_the_expected_furniture_and_differs_by_seed() {
        let cfg = TownConfig {
            blocks_x: 2,
            blocks_y: 2,
            ..TownConfig::default()
        };
        let a = Town::generate(1, &cfg);
        let b = Town::generate(2, &cfg);
        for t in [&a, &b] {
            assert!(t.stats.buildings > 10, "{:?}", t.stats);
            assert!(
                t.stats.trees > 10 && t.stats.cars > 5 && t.stats.poles > 2,
                "{:?}",
                t.stats
            );
        }
        assert_ne!(a.stats.triangles, b.stats.triangles);
        // The road is at the terrain height.
        let z = a.ground_height(a.layout.nodes[6][0], a.layout.nodes[6][1]);
        let d = a.surface_distance([a.layout.nodes[6][0], a.layout.nodes[6][1], z + 0.5], 5.0);
        assert!((d.unwrap() - 0.5).abs() < 0.02, "{d:?}");
    }
}
