//! Buildings along the streets of a block: footprints set back from the sidewalk side by side,
//! walls in the block style's facades, flat or gabled roofs, and hedges in front gardens.

use crate::layout::{BlockStyle, Layout, dist};
use crate::scene::{Frame, SceneBuilder, Span, lerp2, p3};
use crate::texture::{Material, Surface, facade};
use crate::town::{KERB, TownStats, inside};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Buildings along side `k` of the block's lot `inner`, clear of the `footprints` already placed
/// (which they join).
pub(crate) fn buildings_along(
    b: &mut SceneBuilder,
    l: &Layout,
    style: BlockStyle,
    inner: &[[f64; 2]; 4],
    k: usize,
    rng: &mut ChaCha8Rng,
    footprints: &mut Vec<[[f64; 2]; 4]>,
    stats: &mut TownStats,
) {
    let side = Span::new(inner[k], inner[(k + 1) % 4]);
    let mut s = rng.random_range(0.0..3.0);
    let hedge_side = style == BlockStyle::Residential && rng.random_bool(0.5);
    while s < side.len - 6.0 {
        let plot = Plot::random(style, rng);
        let w = plot.width.min(side.len - s);
        let placed = place_building(b, l, style, inner, &side, s, w, &plot, rng, footprints);
        if placed {
            stats.buildings += 1;
        }
        if hedge_side && plot.setback > 2.0 && placed {
            front_hedge(b, l, &side, s, w, rng);
        }
        s += w + plot.gap + if placed { 0.0 } else { 2.0 };
    }
}

/// One building's plot along the street: frontage, depth, setback from the sidewalk, height, and
/// the gap to the next plot (metres).
struct Plot {
    width: f64,
    depth: f64,
    setback: f64,
    height: f64,
    gap: f64,
}

impl Plot {
    fn random(style: BlockStyle, rng: &mut ChaCha8Rng) -> Plot {
        match style {
            BlockStyle::Downtown => Plot::downtown(rng),
            BlockStyle::Residential => Plot::residential(rng),
            _ => Plot::industrial(rng),
        }
    }

    /// Mostly on the sidewalk and wall to wall, with the odd tower and passage.
    fn downtown(rng: &mut ChaCha8Rng) -> Plot {
        let width = rng.random_range(10.0..26.0);
        let depth = rng.random_range(10.0..20.0);
        let setback = if rng.random_bool(0.75) {
            0.0
        } else {
            rng.random_range(0.0..3.0)
        };
        let height = if rng.random_bool(0.2) {
            rng.random_range(20.0..32.0)
        } else {
            rng.random_range(9.0..20.0)
        };
        let gap = if rng.random_bool(0.2) {
            rng.random_range(2.0..6.0)
        } else {
            0.0
        };
        Plot {
            width,
            depth,
            setback,
            height,
            gap,
        }
    }

    fn residential(rng: &mut ChaCha8Rng) -> Plot {
        let width = rng.random_range(8.0..14.0);
        let depth = rng.random_range(8.0..12.0);
        let setback = rng.random_range(3.0..7.0);
        let height = rng.random_range(5.0..9.0);
        let gap = rng.random_range(3.0..9.0);
        Plot {
            width,
            depth,
            setback,
            height,
            gap,
        }
    }

    fn industrial(rng: &mut ChaCha8Rng) -> Plot {
        let width = rng.random_range(18.0..40.0);
        let depth = rng.random_range(14.0..28.0);
        let setback = rng.random_range(2.0..10.0);
        let height = rng.random_range(6.0..13.0);
        let gap = rng.random_range(5.0..15.0);
        Plot {
            width,
            depth,
            setback,
            height,
            gap,
        }
    }
}

/// Builds on the plot `w` wide at `s` along `side` if its footprint fits in the lot, shallower
/// if the full depth does not; false if no depth fits.
fn place_building(
    b: &mut SceneBuilder,
    l: &Layout,
    style: BlockStyle,
    inner: &[[f64; 2]; 4],
    side: &Span,
    s: f64,
    w: f64,
    plot: &Plot,
    rng: &mut ChaCha8Rng,
    footprints: &mut Vec<[[f64; 2]; 4]>,
) -> bool {
    let setback = plot.setback;
    let mut depth = plot.depth;
    for _ in 0..3 {
        let fp = [
            side.at(s, setback),
            side.at(s + w, setback),
            side.at(s + w, setback + depth),
            side.at(s, setback + depth),
        ];
        if w > 5.0
            && fp.iter().all(|q| inside(inner, *q))
            && footprints.iter().all(|f| !overlap(f, &fp))
        {
            building(b, l, &fp, style, plot.height, rng);
            footprints.push(fp);
            return true;
        }
        depth *= 0.65;
    }
    false
}

/// A hedge along the front garden of the building at `s` (`w` wide).
fn front_hedge(
    b: &mut SceneBuilder,
    l: &Layout,
    side: &Span,
    s: f64,
    w: f64,
    rng: &mut ChaCha8Rng,
) {
    let hedge = b.surface(Surface::new(
        Material::Hedge,
        rng.random(),
        rng.random_range(0.15..0.3),
    ));
    let c = side.at(s + 0.5 * w, 0.6);
    let z0 = l.terrain.height(c[0], c[1]) + KERB - 0.1;
    let hh = rng.random_range(0.8..1.6);
    b.oriented_box(
        c,
        side.yaw(),
        [0.5 * w - 1.0, 0.35],
        [z0, z0 + hh],
        hedge,
        hedge,
    );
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
    let design = FacadeDesign::random(style, rng);
    walls(b, fp, &design, [base, top], ground, rng);
    roof(b, fp, style, &design, top, ground, rng);
}

/// The facade one building's walls share (the parameters of [`Material::Facade`]).
struct FacadeDesign {
    kind: f32,
    floor_h: f64,
    period: f64,
    win_w: f64,
    win_h: f64,
    ground_floor: f64,
    tone: f32,
    seed: u32,
    panel: f64,
    industrial_windows: f64,
}

impl FacadeDesign {
    fn random(style: BlockStyle, rng: &mut ChaCha8Rng) -> FacadeDesign {
        let kind = facade_kind(style, rng.random_range(0.0..1.0));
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
        FacadeDesign {
            kind,
            floor_h,
            period,
            win_w,
            win_h,
            ground_floor,
            tone,
            seed,
            panel,
            industrial_windows,
        }
    }
}

/// The facade style of a building of block style `style`, from a uniform draw `r` in [0, 1).
fn facade_kind(style: BlockStyle, r: f64) -> f32 {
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
}

/// The four walls from `z[0]` to `z[1]`, their facades' floors counted from `ground`.
fn walls(
    b: &mut SceneBuilder,
    fp: &[[f64; 2]; 4],
    design: &FacadeDesign,
    z: [f64; 2],
    ground: f64,
    rng: &mut ChaCha8Rng,
) {
    let d = design;
    for k in 0..4 {
        let (p0, p1) = (fp[k], fp[(k + 1) % 4]);
        // Side walls of a terrace are often blank; the street face always carries the style.
        let kind_k = if k == 0 || rng.random_bool(0.6) {
            d.kind
        } else {
            facade::PLAIN
        };
        let wh = if d.kind == facade::PANELS {
            d.industrial_windows
        } else {
            d.win_h
        };
        let s = Surface::new(Material::Facade, d.seed.wrapping_add(k as u32), d.tone).with([
            kind_k,
            d.floor_h as f32,
            d.period as f32,
            d.win_w as f32,
            wh as f32,
            dist(p0, p1) as f32,
            d.ground_floor as f32,
            d.panel as f32,
        ]);
        let id = b.surface(s);
        b.wall(p0, p1, z[0], z[1], id, ground);
    }
}

fn roof(
    b: &mut SceneBuilder,
    fp: &[[f64; 2]; 4],
    style: BlockStyle,
    design: &FacadeDesign,
    top: f64,
    ground: f64,
    rng: &mut ChaCha8Rng,
) {
    let roof = b.surface(Surface::new(
        Material::Roof,
        rng.random(),
        rng.random_range(0.15..0.35),
    ));
    let gabled = style == BlockStyle::Residential && rng.random_bool(0.6);
    if gabled {
        gabled_roof(b, fp, roof, design, top, ground);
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

/// Ridge parallel to the street, gables on the two short sides.
fn gabled_roof(
    b: &mut SceneBuilder,
    fp: &[[f64; 2]; 4],
    roof: u32,
    design: &FacadeDesign,
    top: f64,
    ground: f64,
) {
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
    let gable = b.surface(Surface::new(
        Material::Facade,
        design.seed ^ 0xFF,
        design.tone,
    ));
    let f = Frame::wall(fp[1], [0.0, 0.0], ground, 0.0);
    b.tri(p3(fp[1], top), p3(fp[2], top), p3(m1, top + rise), gable, f);
    b.tri(p3(fp[3], top), p3(fp[0], top), p3(m0, top + rise), gable, f);
}
