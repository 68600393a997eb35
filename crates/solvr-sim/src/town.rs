//! The procedural town: streets, kerbs, sidewalks, lots, buildings, trees, poles, signs and parked
//! cars, all triangles in one BVH. The town frame has z up and the ground near z = 0.

use crate::bvh::Bvh;
use crate::geom::{V3, v3};
use crate::layout::{BlockStyle, Layout, TownConfig, dist, rng_for};
use crate::props::{car, street_furniture, tree};
use crate::scene::{Frame, SceneBuilder, TriInfo, lerp2, p3};
use crate::texture::{Material, Surface, facade};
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
            let len = dist(pa, pb);
            let dir = [(pb[0] - pa[0]) / len, (pb[1] - pa[1]) / len];
            let frame = Frame {
                o: p3(pa, 0.0),
                ts: v3(dir[0] as f32, dir[1] as f32, 0.0),
                tt: v3(-dir[1] as f32, dir[0] as f32, 0.0),
            };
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

/// Separating-axis test for two convex polygons.
fn overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> bool {
    for poly in [a, b] {
        for k in 0..4 {
            let (p, q) = (poly[k], poly[(k + 1) % 4]);
            let n = [-(q[1] - p[1]), q[0] - p[0]];
            let proj = |x: &[[f64; 2]; 4]| {
                x.iter()
                    .map(|v| v[0] * n[0] + v[1] * n[1])
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |m, d| {
                        (m.0.min(d), m.1.max(d))
                    })
            };
            let (ra, rb) = (proj(a), proj(b));
            if ra.1 < rb.0 + 1e-6 || rb.1 < ra.0 + 1e-6 {
                return false;
            }
        }
    }
    true
}

fn build_block(
    b: &mut SceneBuilder,
    l: &Layout,
    bk: &crate::layout::Block,
    rng: &mut ChaCha8Rng,
    stats: &mut TownStats,
) {
    let h = |x: f64, y: f64| l.terrain.height(x, y);
    let outer = outer_polygon(l, bk);
    let walk = bk
        .streets
        .map(|s| if s.is_some() { bk.sidewalk } else { 0.0 });
    let inner = inset(&outer, walk);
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
    let lot_surface = match bk.style {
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
    let insets = block_insets(l, bk);
    for k in 0..4 {
        let (o0, o1, i0, i1) = (outer[k], outer[(k + 1) % 4], inner[k], inner[(k + 1) % 4]);
        if insets[k] > 0.0 {
            b.kerb(o0, o1, 3.0, &h, KERB, kerb);
        }
        if bk.streets[k].is_none() {
            continue;
        }
        let len = dist(o0, o1);
        let dir = [(o1[0] - o0[0]) / len, (o1[1] - o0[1]) / len];
        let frame = Frame {
            o: p3(o0, 0.0),
            ts: v3(dir[0] as f32, dir[1] as f32, 0.0),
            tt: v3(-dir[1] as f32, dir[0] as f32, 0.0),
        };
        b.patch([o0, o1, i1, i0], 3.0, &h, KERB, paving, frame);
    }
    b.patch(inner, 4.0, &h, KERB, lot, Frame::GROUND);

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
            let (a, e) = (inner[k], inner[(k + 1) % 4]);
            let len = dist(a, e);
            let u = [(e[0] - a[0]) / len, (e[1] - a[1]) / len];
            let n = [-u[1], u[0]];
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
            let mut s = rng.random_range(1.0..4.0);
            while s < len - 3.0 {
                let seg = rng.random_range(6.0..15.0f64).min(len - 1.0 - s);
                let c = [
                    a[0] + u[0] * (s + 0.5 * seg) + n[0] * 0.4,
                    a[1] + u[1] * (s + 0.5 * seg) + n[1] * 0.4,
                ];
                let z0 = h(c[0], c[1]) + KERB - 0.1;
                let yaw = u[1].atan2(u[0]);
                b.oriented_box(c, yaw, [0.5 * seg, 0.3], [z0, z0 + height], surf, surf);
                s += seg + rng.random_range(2.5..5.0);
            }
        }
    }
    // Trees in parks and yards: rejection sampling, clear of buildings.
    let (tries, min_gap) = match bk.style {
        BlockStyle::Park => (160, 6.0),
        BlockStyle::Residential => (40, 7.0),
        BlockStyle::Downtown => (6, 8.0),
        BlockStyle::Industrial => (10, 8.0),
    };
    let (lo, hi) = bbox(&inner);
    let mut trees: Vec<[f64; 2]> = Vec::new();
    for _ in 0..tries {
        let p = [
            rng.random_range(lo[0]..hi[0]),
            rng.random_range(lo[1]..hi[1]),
        ];
        let clear = inside(&inset(&inner, [1.5; 4]), p)
            && trees.iter().all(|t| dist(*t, p) > min_gap)
            && footprints.iter().all(|f| !inside(&inset(f, [-2.5; 4]), p));
        if clear {
            trees.push(p);
            tree(b, p, h(p[0], p[1]) + KERB, rng);
            stats.trees += 1;
        }
    }
    if bk.style == BlockStyle::Industrial {
        // A parking lot: rows of cars on the concrete, clear of buildings.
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
                let clear = inside(&inset(&inner, [3.0; 4]), p)
                    && footprints.iter().all(|f| !inside(&inset(f, [-3.0; 4]), p));
                if clear {
                    car(
                        b,
                        p,
                        yaw + std::f64::consts::FRAC_PI_2,
                        h(p[0], p[1]) + KERB,
                        rng,
                    );
                    stats.cars += 1;
                }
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

#[allow(clippy::too_many_arguments)]
fn buildings_along(
    b: &mut SceneBuilder,
    l: &Layout,
    style: BlockStyle,
    inner: &[[f64; 2]; 4],
    k: usize,
    rng: &mut ChaCha8Rng,
    footprints: &mut Vec<[[f64; 2]; 4]>,
    stats: &mut TownStats,
) {
    let (a, e) = (inner[k], inner[(k + 1) % 4]);
    let len = dist(a, e);
    let u = [(e[0] - a[0]) / len, (e[1] - a[1]) / len];
    let n = [-u[1], u[0]];
    let mut s = rng.random_range(0.0..3.0);
    let hedge_side = style == BlockStyle::Residential && rng.random_bool(0.5);
    while s < len - 6.0 {
        let (w, d, setback, height, gap): (f64, f64, f64, f64, f64) = match style {
            BlockStyle::Downtown => (
                rng.random_range(10.0..26.0),
                rng.random_range(10.0..20.0),
                if rng.random_bool(0.75) {
                    0.0
                } else {
                    rng.random_range(0.0..3.0)
                },
                if rng.random_bool(0.2) {
                    rng.random_range(20.0..32.0)
                } else {
                    rng.random_range(9.0..20.0)
                },
                if rng.random_bool(0.2) {
                    rng.random_range(2.0..6.0)
                } else {
                    0.0
                },
            ),
            BlockStyle::Residential => (
                rng.random_range(8.0..14.0),
                rng.random_range(8.0..12.0),
                rng.random_range(3.0..7.0),
                rng.random_range(5.0..9.0),
                rng.random_range(3.0..9.0),
            ),
            _ => (
                rng.random_range(18.0..40.0),
                rng.random_range(14.0..28.0),
                rng.random_range(2.0..10.0),
                rng.random_range(6.0..13.0),
                rng.random_range(5.0..15.0),
            ),
        };
        let w = w.min(len - s);
        let mut placed = false;
        let mut dd = d;
        for _ in 0..3 {
            let p = |x: f64, y: f64| [a[0] + u[0] * x + n[0] * y, a[1] + u[1] * x + n[1] * y];
            let fp = [
                p(s, setback),
                p(s + w, setback),
                p(s + w, setback + dd),
                p(s, setback + dd),
            ];
            if w > 5.0
                && fp.iter().all(|q| inside(inner, *q))
                && footprints.iter().all(|f| !overlap(f, &fp))
            {
                building(b, l, &fp, style, height, rng);
                footprints.push(fp);
                stats.buildings += 1;
                placed = true;
                break;
            }
            dd *= 0.65;
        }
        if hedge_side && setback > 2.0 && placed {
            let hedge = b.surface(Surface::new(
                Material::Hedge,
                rng.random(),
                rng.random_range(0.15..0.3),
            ));
            let c = [
                a[0] + u[0] * (s + 0.5 * w) + n[0] * 0.6,
                a[1] + u[1] * (s + 0.5 * w) + n[1] * 0.6,
            ];
            let z0 = l.terrain.height(c[0], c[1]) + KERB - 0.1;
            let hh = rng.random_range(0.8..1.6);
            b.oriented_box(
                c,
                u[1].atan2(u[0]),
                [0.5 * w - 1.0, 0.35],
                [z0, z0 + hh],
                hedge,
                hedge,
            );
        }
        s += w + gap + if placed { 0.0 } else { 2.0 };
    }
}

/// A building on footprint `fp` (CCW; side 0 faces the street).
fn building(
    b: &mut SceneBuilder,
    l: &Layout,
    fp: &[[f64; 2]; 4],
    style: BlockStyle,
    height: f64,
    rng: &mut ChaCha8Rng,
) {
    let hs: Vec<f64> = fp.iter().map(|p| l.terrain.height(p[0], p[1])).collect();
    let base = hs.iter().cloned().fold(f64::INFINITY, f64::min) - 0.5;
    let ground = hs.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + KERB;
    let top = ground + height;
    let kind = {
        let r: f64 = rng.random_range(0.0..1.0);
        match style {
            BlockStyle::Downtown if r < 0.45 => facade::WINDOWS,
            BlockStyle::Downtown if r < 0.65 => facade::BRICK,
            BlockStyle::Downtown if r < 0.82 => facade::GLASS,
            BlockStyle::Downtown => facade::PLAIN,
            BlockStyle::Residential if r < 0.4 => facade::PLAIN,
            BlockStyle::Residential if r < 0.7 => facade::BRICK,
            BlockStyle::Residential => facade::WINDOWS,
            _ if r < 0.6 => facade::PANELS,
            _ => facade::PLAIN,
        }
    };
    let floor_h = if style == BlockStyle::Residential {
        rng.random_range(2.7..3.1)
    } else {
        rng.random_range(3.0..3.8)
    };
    let period = rng.random_range(2.2..4.0);
    let win_w = rng.random_range(0.35..0.7) * period;
    let win_h = rng.random_range(0.4..0.65) * floor_h;
    let ground_floor = if style == BlockStyle::Downtown {
        rng.random_range(3.5..4.8)
    } else {
        rng.random_range(0.6..1.0)
    };
    let tone = rng.random_range(0.3..0.75);
    let seed: u32 = rng.random();
    let panel = rng.random_range(0.8..3.0);
    let industrial_windows = if rng.random_bool(0.5) { win_h } else { 0.0 };
    for k in 0..4 {
        let (p0, p1) = (fp[k], fp[(k + 1) % 4]);
        // Side walls of a terrace are often blank; the street face always carries the style.
        let kind_k = if k == 0 || rng.random_bool(0.6) {
            kind
        } else {
            facade::PLAIN
        };
        let wh = if kind == facade::PANELS {
            industrial_windows
        } else {
            win_h
        };
        let s = Surface::new(Material::Facade, seed.wrapping_add(k as u32), tone).with([
            kind_k,
            floor_h as f32,
            period as f32,
            win_w as f32,
            wh as f32,
            dist(p0, p1) as f32,
            ground_floor as f32,
            panel as f32,
        ]);
        let id = b.surface(s);
        b.wall(p0, p1, base, top, id, ground);
    }
    let roof = b.surface(Surface::new(
        Material::Roof,
        rng.random(),
        rng.random_range(0.15..0.35),
    ));
    let gabled = style == BlockStyle::Residential && rng.random_bool(0.6);
    if gabled {
        // Ridge parallel to the street, gables on the two short sides.
        let rise = 0.35 * dist(fp[1], fp[2]);
        let m0 = lerp2(fp[0], fp[3], 0.5);
        let m1 = lerp2(fp[1], fp[2], 0.5);
        b.quad(
            p3(fp[0], top),
            p3(fp[1], top),
            p3(m1, top + rise),
            p3(m0, top + rise),
            roof,
            Frame::GROUND,
        );
        b.quad(
            p3(fp[2], top),
            p3(fp[3], top),
            p3(m0, top + rise),
            p3(m1, top + rise),
            roof,
            Frame::GROUND,
        );
        let gable = b.surface(Surface::new(Material::Facade, seed ^ 0xFF, tone));
        let f = Frame::wall(fp[1], [0.0, 0.0], ground, 0.0);
        b.tri(p3(fp[1], top), p3(fp[2], top), p3(m1, top + rise), gable, f);
        b.tri(p3(fp[3], top), p3(fp[0], top), p3(m0, top + rise), gable, f);
    } else {
        b.quad(
            p3(fp[0], top),
            p3(fp[1], top),
            p3(fp[2], top),
            p3(fp[3], top),
            roof,
            Frame::GROUND,
        );
    }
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
