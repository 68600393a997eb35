//! Street furniture and small objects: trees, parked cars, lamps and signs.

use crate::geom::v3;
use crate::layout::{Edge, Layout};
use crate::scene::{SceneBuilder, Span, lerp2};
use crate::texture::{Material, Surface};
use crate::town::{KERB, TownStats};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

pub(crate) fn tree(b: &mut SceneBuilder, p: [f64; 2], z: f64, rng: &mut ChaCha8Rng) {
    let bark = b.surface(Surface::new(
        Material::Bark,
        rng.random(),
        rng.random_range(0.18..0.3),
    ));
    let leaves = b.surface(Surface::new(
        Material::Leaves,
        rng.random(),
        rng.random_range(0.25..0.42),
    ));
    let trunk_h = rng.random_range(1.8..3.5);
    let r = rng.random_range(1.5..3.5);
    b.prism(
        p,
        rng.random_range(0.12..0.3),
        6,
        [z - 0.2, z + trunk_h + 0.5 * r],
        bark,
    );
    let centre = v3(p[0] as f32, p[1] as f32, (z + trunk_h + r) as f32);
    let lumps = rng.random_range(2..5);
    for i in 0..lumps {
        let off = if i == 0 {
            v3(0.0, 0.0, 0.0)
        } else {
            v3(
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.4..0.5),
            ) * r as f32
        };
        let rr = r as f32 * rng.random_range(0.55..0.85);
        let squash = rng.random_range(0.7..1.1);
        b.blob(
            centre + off,
            v3(rr, rr, rr * squash),
            0.18,
            rng.random(),
            leaves,
        );
    }
}

pub(crate) fn car(b: &mut SceneBuilder, p: [f64; 2], yaw: f64, z: f64, rng: &mut ChaCha8Rng) {
    let paint = b.surface(Surface::new(
        Material::CarPaint,
        rng.random(),
        rng.random_range(0.08..0.8),
    ));
    let glass = b.surface(Surface::new(Material::CarGlass, rng.random(), 0.2));
    let tyre = b.surface(Surface::new(Material::Metal, rng.random(), 0.06));
    let (len, wid) = (rng.random_range(3.9..4.9), rng.random_range(1.7..1.95));
    let tall = rng.random_bool(0.2);
    let body_top = z + if tall { 1.2 } else { 1.0 };
    b.oriented_box(
        p,
        yaw,
        [0.5 * len, 0.5 * wid],
        [z + 0.32, body_top],
        paint,
        paint,
    );
    let (c, s) = (yaw.cos(), yaw.sin());
    let back = -0.1 * len;
    let cab = [p[0] + back * c, p[1] + back * s];
    let cab_h = if tall {
        0.75
    } else {
        rng.random_range(0.4..0.55)
    };
    b.oriented_box(
        cab,
        yaw,
        [0.28 * len, 0.45 * wid],
        [body_top, body_top + cab_h],
        glass,
        paint,
    );
    for (fx, fy) in [(0.33, 0.45), (0.33, -0.45), (-0.33, 0.45), (-0.33, -0.45)] {
        let w = [
            p[0] + fx * len * c - fy * wid * s,
            p[1] + fx * len * s + fy * wid * c,
        ];
        b.oriented_box(w, yaw, [0.32, 0.1], [z, z + 0.62], tyre, tyre);
    }
}

pub(crate) fn street_furniture(
    b: &mut SceneBuilder,
    l: &Layout,
    e: usize,
    rng: &mut ChaCha8Rng,
    stats: &mut TownStats,
) {
    let street = Street::new(l, e);
    if street.edge.parking > 0.0 {
        street.parked_cars(b, rng, stats);
    }
    if street.edge.street_trees {
        street.trees(b, rng, stats);
    }
    if street.edge.lamps {
        street.lamps(b, rng, stats);
    }
    street.signs(b, rng, stats);
}

/// A street's centre line, and the radii of the intersections at its ends that furniture keeps
/// clear of.
struct Street<'a> {
    l: &'a Layout,
    edge: Edge,
    line: Span,
    ra: f64,
    rb: f64,
    yaw: f64,
}

impl Street<'_> {
    fn new(l: &Layout, e: usize) -> Street<'_> {
        let edge = l.edges[e].clone();
        let line = Span::new(l.nodes[edge.a], l.nodes[edge.b]);
        let (ra, rb) = (l.node_radius(edge.a), l.node_radius(edge.b));
        Street {
            l,
            edge,
            line,
            ra,
            rb,
            yaw: line.yaw(),
        }
    }

    fn ground(&self, p: [f64; 2]) -> f64 {
        self.l.terrain.height(p[0], p[1])
    }

    /// Cars in the parking strips on both sides, with gaps and the odd one parked the other way.
    fn parked_cars(&self, b: &mut SceneBuilder, rng: &mut ChaCha8Rng, stats: &mut TownStats) {
        let edge = &self.edge;
        for side in [-1.0, 1.0] {
            let mut s = self.ra + rng.random_range(1.0..5.0);
            while s < self.line.len - self.rb - 5.0 {
                let clen = 4.4;
                if rng.random_bool(0.88) {
                    let p = self.line.at(
                        s + 0.5 * clen,
                        side * (edge.half_width - 0.5 * edge.parking + 0.1),
                    );
                    let flip = if rng.random_bool(0.15) {
                        std::f64::consts::PI
                    } else {
                        0.0
                    };
                    let yj = rng.random_range(-0.04..0.04);
                    car(b, p, self.yaw + flip + yj, self.ground(p), rng);
                    stats.cars += 1;
                }
                s += clen + rng.random_range(0.5..3.5);
            }
        }
    }

    /// Trees on both sidewalks.
    fn trees(&self, b: &mut SceneBuilder, rng: &mut ChaCha8Rng, stats: &mut TownStats) {
        for side in [-1.0, 1.0] {
            let mut s = self.ra + rng.random_range(3.0..8.0);
            while s < self.line.len - self.rb - 3.0 {
                let p = self.line.at(s, side * (self.edge.half_width + 1.1));
                tree(b, p, self.ground(p) + KERB, rng);
                stats.trees += 1;
                s += rng.random_range(8.0..15.0);
            }
        }
    }

    /// Street lamps alternating between the sidewalks.
    fn lamps(&self, b: &mut SceneBuilder, rng: &mut ChaCha8Rng, stats: &mut TownStats) {
        let metal = b.surface(Surface::new(
            Material::Metal,
            rng.random(),
            rng.random_range(0.3..0.5),
        ));
        let mut s = self.ra + rng.random_range(2.0..10.0);
        let mut side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        while s < self.line.len - self.rb - 2.0 {
            self.lamp(b, s, side, rng.random_range(6.0..8.5), metal);
            stats.poles += 1;
            side = -side;
            s += rng.random_range(22.0..35.0);
        }
    }

    /// A lamp `tall` metres high at `s` along the street, on the sidewalk on `side` (±1).
    fn lamp(&self, b: &mut SceneBuilder, s: f64, side: f64, tall: f64, metal: u32) {
        let p = self.line.at(s, side * (self.edge.half_width + 0.5));
        let z = self.ground(p) + KERB;
        b.prism(p, 0.09, 8, [z - 0.1, z + tall], metal);
        // Arm over the road and the lamp head.
        let arm = self.line.at(s, side * (self.edge.half_width - 0.8));
        let mid = lerp2(p, arm, 0.5);
        b.oriented_box(
            mid,
            self.yaw + std::f64::consts::FRAC_PI_2,
            [0.7, 0.05],
            [z + tall - 0.1, z + tall],
            metal,
            metal,
        );
        b.oriented_box(
            arm,
            self.yaw,
            [0.3, 0.15],
            [z + tall - 0.25, z + tall],
            metal,
            metal,
        );
    }

    /// Signs at the approach to each end that is an intersection, on the right-hand sidewalk.
    fn signs(&self, b: &mut SceneBuilder, rng: &mut ChaCha8Rng, stats: &mut TownStats) {
        let (len, ra, rb) = (self.line.len, self.ra, self.rb);
        for (end, s, t) in [
            (self.edge.b, len - rb - 1.0, -1.0),
            (self.edge.a, ra + 1.0, 1.0),
        ] {
            if self.l.adjacency[end].len() < 3 || !rng.random_bool(0.5) {
                continue;
            }
            self.sign(b, s, t, rng);
            stats.poles += 1;
        }
    }

    /// A sign at `s` along the street on side `t` (±1), facing the traffic driving towards it.
    fn sign(&self, b: &mut SceneBuilder, s: f64, t: f64, rng: &mut ChaCha8Rng) {
        let metal = b.surface(Surface::new(Material::Metal, rng.random(), 0.45));
        let plate = b.surface(Surface::new(
            Material::Sign,
            rng.random(),
            rng.random_range(0.5..0.9),
        ));
        let p = self.line.at(s, t * (self.edge.half_width + 0.6));
        let z = self.ground(p) + KERB;
        b.prism(p, 0.04, 6, [z - 0.1, z + 2.6], metal);
        let facing = self.yaw + if t < 0.0 { 0.0 } else { std::f64::consts::PI };
        let q = [p[0] - 0.06 * facing.cos(), p[1] - 0.06 * facing.sin()];
        b.oriented_box(q, facing, [0.02, 0.35], [z + 2.0, z + 2.7], plate, plate);
    }
}
