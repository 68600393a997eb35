//! Procedural materials: grey albedo for the cameras and reflectance for the LiDAR, evaluated at a
//! surface point in the surface's own (s, t) coordinates (metres).
//!
//! Every pattern is box-filtered over the pixel footprint `f` (metres on the surface), so that
//! distant bricks and windows fade to their mean instead of aliasing into noise that a stereo
//! matcher could lock onto — real cameras integrate over the pixel too.

use crate::geom::hash64;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Material {
    Road,
    Sidewalk,
    Kerb,
    Grass,
    Concrete,
    Facade,
    Roof,
    Bark,
    Leaves,
    Metal,
    CarPaint,
    CarGlass,
    Hedge,
    Sign,
}

/// Facade styles: plain walls give the untextured surfaces real streets have, the window grids
/// and panels the repetitive ones.
pub mod facade {
    pub const PLAIN: f32 = 0.0;
    pub const WINDOWS: f32 = 1.0;
    pub const BRICK: f32 = 2.0;
    pub const PANELS: f32 = 3.0;
    pub const GLASS: f32 = 4.0;
}

/// One surface's look. `params` depend on the material (see [`shade`]).
#[derive(Clone, Copy, Debug)]
pub struct Surface {
    pub material: Material,
    pub seed: u32,
    /// Base grey albedo in [0, 1].
    pub tone: f32,
    pub params: [f32; 8],
}

impl Surface {
    pub fn new(material: Material, seed: u32, tone: f32) -> Surface {
        Surface {
            material,
            seed,
            tone,
            params: [0.0; 8],
        }
    }
    pub fn with(mut self, params: [f32; 8]) -> Surface {
        self.params = params;
        self
    }
}

/// What a surface point looks like to the sensors.
#[derive(Clone, Copy, Debug)]
pub struct Look {
    pub albedo: f32,
    /// LiDAR reflectance at normal incidence, [0, 1].
    pub reflectance: f32,
    /// Extra probability that a LiDAR return is lost (glass, foliage).
    pub dropout: f32,
}

#[inline]
fn h2(seed: u32, i: i64, j: i64) -> f32 {
    let k = hash64(
        (seed as u64) << 40
            ^ (i as u64).wrapping_mul(0x9E37_79B9)
            ^ (j as u64).wrapping_mul(0x85EB_CA6B) << 1,
    );
    (k >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// Smooth value noise in [0, 1) with unit wavelength.
#[inline]
fn vnoise(seed: u32, x: f32, y: f32) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (xi as i64, yi as i64);
    let a = h2(seed, i, j);
    let b = h2(seed, i + 1, j);
    let c = h2(seed, i, j + 1);
    let d = h2(seed, i + 1, j + 1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal noise centred on 0 (about ±0.5), octaves from `wavelength` down, each faded out as it
/// approaches the footprint.
fn fbm(seed: u32, s: f32, t: f32, wavelength: f32, octaves: usize, f: f32) -> f32 {
    let mut sum = 0.0;
    let mut amp = 0.5;
    let mut wl = wavelength;
    for o in 0..octaves {
        let fade = band(wl, f);
        if fade <= 0.0 {
            break;
        }
        sum += amp * fade * (vnoise(seed.wrapping_add(o as u32 * 7919), s / wl, t / wl) - 0.5);
        amp *= 0.55;
        wl *= 0.5;
    }
    sum * 2.0
}

/// How much of a feature of size `wl` survives a footprint `f`: 1 when ≥ 4 footprints, 0 below 1.
#[inline]
fn band(wl: f32, f: f32) -> f32 {
    ((wl / f.max(1e-6) - 1.0) / 3.0).clamp(0.0, 1.0)
}

/// Fraction of [x − f/2, x + f/2] covered by the pulses [kP + a, kP + a + w].
#[inline]
fn pulse(x: f32, period: f32, a: f32, w: f32, f: f32) -> f32 {
    let integral = |x: f32| {
        let k = ((x - a) / period).floor();
        k * w + (x - a - k * period).clamp(0.0, w)
    };
    if f < 1e-4 {
        let r = (x - a).rem_euclid(period);
        return if r < w { 1.0 } else { 0.0 };
    }
    ((integral(x + 0.5 * f) - integral(x - 0.5 * f)) / f).clamp(0.0, 1.0)
}

#[inline]
fn mix(a: f32, b: f32, k: f32) -> f32 {
    a + (b - a) * k
}

/// The look of surface `surf` at (s, t) with pixel footprint `f` (use a small value for the LiDAR).
pub fn shade(surf: &Surface, s: f32, t: f32, f: f32) -> Look {
    let sd = surf.seed;
    let base = surf.tone;
    match surf.material {
        Material::Road => road_look(surf, s, t, f),
        Material::Sidewalk => {
            let joints = pulse(s, 0.4, 0.0, 0.015, f).max(pulse(t, 0.4, 0.0, 0.015, f));
            let tile = mix(
                0.5,
                h2(sd, (s / 0.4).floor() as i64, (t / 0.4).floor() as i64),
                band(0.4, f),
            );
            let n = fbm(sd, s, t, 0.5, 4, f) * 0.15;
            let a = base * (1.0 + n + (tile - 0.5) * 0.12) * (1.0 - 0.35 * joints);
            look(a, 0.31 + n * 0.2, 0.0)
        }
        Material::Kerb => {
            let n = fbm(sd, s, t, 0.3, 4, f) * 0.2;
            let joints = pulse(s, 1.0, 0.0, 0.02, f);
            look(base * (1.0 + n) * (1.0 - 0.4 * joints), 0.30, 0.0)
        }
        Material::Grass => {
            let n = fbm(sd, s, t, 1.5, 6, f) * 0.35;
            look(base * (1.0 + n), 0.42 + n * 0.3, 0.03)
        }
        Material::Concrete => {
            let n = fbm(sd, s, t, 2.0, 6, f) * 0.22;
            let slabs = pulse(s, 3.0, 0.0, 0.03, f).max(pulse(t, 3.0, 0.0, 0.03, f));
            look(base * (1.0 + n) * (1.0 - 0.3 * slabs), 0.25 + n * 0.2, 0.0)
        }
        Material::Roof => {
            let n = fbm(sd, s, t, 1.0, 5, f) * 0.25;
            look(base * (1.0 + n), 0.18, 0.0)
        }
        Material::Bark => {
            let n = fbm(sd, s * 4.0, t * 0.5, 0.5, 4, f) * 0.4;
            look(base * (1.0 + n), 0.30, 0.0)
        }
        Material::Leaves | Material::Hedge => {
            let n = fbm(sd, s, t, 0.6, 5, f) * 0.6;
            look(base * (1.0 + n), 0.36 + n * 0.2, 0.08)
        }
        Material::Metal | Material::Sign => {
            let n = fbm(sd, s, t, 0.5, 2, f) * 0.06;
            let r = if surf.material == Material::Sign {
                0.7
            } else {
                0.32
            };
            look(base * (1.0 + n), r, 0.0)
        }
        Material::CarPaint => look(base * (1.0 + fbm(sd, s, t, 1.0, 2, f) * 0.04), 0.10, 0.02),
        Material::CarGlass => look(0.08 + base * 0.2, 0.03, 0.5),
        Material::Facade => facade_look(surf, s, t, f),
    }
}

#[inline]
fn look(albedo: f32, reflectance: f32, dropout: f32) -> Look {
    Look {
        albedo: albedo.clamp(0.02, 0.95),
        reflectance: reflectance.clamp(0.0, 1.0),
        dropout,
    }
}

/// Road params: length, half width, node radius at s=0, at s=L, lanes per direction, lane width,
/// zebra at start (1/0), zebra at end.
#[inline]
fn road_look(surf: &Surface, s: f32, t: f32, f: f32) -> Look {
    let (sd, p) = (surf.seed, &surf.params);
    let (len, half, ra, rb, lanes) = (p[0], p[1], p[2], p[3], p[4]);
    let grain = fbm(sd, s, t, 0.08, 3, f) * 0.10;
    let patches = fbm(sd ^ 0x55, s, t, 6.0, 3, f) * 0.18;
    let mut a = surf.tone * (1.0 + patches + grain);
    let inside = s > ra && s < len - rb && t.abs() < half;
    let mark = if inside && lanes > 0.0 {
        road_markings(p, s, t, f)
    } else {
        0.0
    };
    let mark = mark.clamp(0.0, 1.0);
    a = mix(a, 0.75 + grain * 0.5, mark * 0.85);
    look(a, mix(0.27 + grain * 0.3, 0.6, mark), 0.0)
}

/// Coverage of the paint on the roadway between the intersections (unclamped; see
/// [`road_look`] for `p`).
#[inline]
fn road_markings(p: &[f32; 8], s: f32, t: f32, f: f32) -> f32 {
    let (len, ra, rb, lanes, lane_w) = (p[0], p[2], p[3], p[4], p[5]);
    let mut mark = 0.0f32;
    // Dashed centre line (3 m dash, 9 m period) or a solid double line on wide roads.
    if lanes >= 2.0 {
        mark += pulse(t, 1e6, -0.25, 0.12, f) + pulse(t, 1e6, 0.13, 0.12, f);
        for k in [-1.0f32, 1.0] {
            mark += pulse(t, 1e6, k * lane_w - 0.06, 0.12, f) * pulse(s, 9.0, 0.0, 3.0, f);
        }
    } else {
        mark += pulse(t, 1e6, -0.06, 0.12, f) * pulse(s, 9.0, 0.0, 3.0, f);
    }
    // Edge lines where the driving lanes meet the parking strips.
    let edge = lanes * lane_w;
    mark += pulse(t, 1e6, edge - 0.06, 0.12, f) + pulse(t, 1e6, -edge - 0.06, 0.12, f);
    // Stop line before the far node, right half only.
    if t < 0.0 {
        mark += pulse(s, 1e6, len - rb - 0.6, 0.4, f);
    }
    // Zebra crossings: stripes along the road, 0.5 m on / 0.5 m off.
    for (on, s0) in [(p[6], ra + 0.5), (p[7], len - rb - 4.0)] {
        if on > 0.5 && s > s0 && s < s0 + 3.0 {
            mark += pulse(t, 1.0, 0.0, 0.5, f);
        }
    }
    mark
}

/// Facade params: style, floor height, window period, window width, window height, wall length,
/// ground-floor height, mortar/panel scale.
fn facade_look(surf: &Surface, s: f32, t: f32, f: f32) -> Look {
    let p = &surf.params;
    let sd = surf.seed;
    let (style, floor_h, period, win_w, win_h, wall_len) = (p[0], p[1], p[2], p[3], p[4], p[5]);
    let dirt = fbm(sd ^ 0xD1, s, t, 4.0, 3, f) * 0.10 + fbm(sd ^ 0x7A, s, t, 0.4, 3, f) * 0.04;
    let mut wall = surf.tone * (1.0 + dirt);
    let mut refl = 0.32;
    if style == facade::PLAIN {
        // Untextured render: only very weak, slow variation.
        return Look {
            albedo: (surf.tone * (1.0 + dirt * 0.3)).clamp(0.02, 0.95),
            reflectance: 0.32,
            dropout: 0.0,
        };
    }
    if style == facade::BRICK {
        let row_h = 0.075;
        let row = (t / row_h).floor();
        let shift = if (row as i64) & 1 == 0 { 0.0 } else { 0.12 };
        let mortar = pulse(t, row_h, 0.0, 0.012, f).max(pulse(s + shift, 0.24, 0.0, 0.012, f));
        let brick = mix(
            0.5,
            h2(sd, ((s + shift) / 0.24).floor() as i64, row as i64),
            band(0.24, f),
        );
        wall = wall * (1.0 + (brick - 0.5) * 0.3) * (1.0 - 0.35 * mortar);
        refl = 0.30;
    }
    if style == facade::PANELS {
        let seam = pulse(s, p[7].max(0.5), 0.0, 0.04, f).max(pulse(t, floor_h, 0.0, 0.06, f));
        wall *= 1.0 - 0.45 * seam;
        refl = 0.34;
    }
    // Windows: a grid of floors × columns, leaving a margin at the wall ends and a ground floor.
    let ground = p[6];
    let margin = 0.5 * (wall_len - (wall_len / period).floor() * period);
    let in_wall = s > margin && s < wall_len - margin && t > ground;
    if !in_wall || style == facade::PANELS && p[4] <= 0.0 {
        return Look {
            albedo: wall.clamp(0.02, 0.95),
            reflectance: refl,
            dropout: 0.0,
        };
    }
    let (ws, wt) = (s - margin, t - ground);
    let glass_style = style == facade::GLASS;
    let (ww, wh) = if glass_style {
        (period - 0.12, floor_h - 0.25)
    } else {
        (win_w, win_h)
    };
    let cov_s = pulse(ws, period, 0.5 * (period - ww), ww, f);
    let cov_t = pulse(wt, floor_h, 0.5 * (floor_h - wh), wh, f);
    let cov = cov_s * cov_t;
    let frame = pulse(ws, period, 0.5 * (period - ww) - 0.08, ww + 0.16, f)
        * pulse(wt, floor_h, 0.5 * (floor_h - wh) - 0.08, wh + 0.16, f)
        - cov;
    let (ci, fi) = ((ws / period).floor() as i64, (wt / floor_h).floor() as i64);
    // Each pane differs (curtains, reflections), which is what makes real facades matchable.
    let pane = mix(0.5, h2(sd ^ 0xAB, ci, fi), band(period, f));
    let inner = fbm(
        sd ^ (ci as u32).wrapping_mul(31) ^ (fi as u32),
        ws,
        wt,
        0.6,
        3,
        f,
    ) * 0.3;
    let glass = 0.07 + 0.35 * pane * pane + inner * 0.1;
    let frame_tone = 0.55 + 0.2 * h2(sd, 1, 2);
    let a = wall * (1.0 - cov - frame.max(0.0)) + glass * cov + frame_tone * frame.max(0.0);
    Look {
        albedo: a.clamp(0.02, 0.95),
        reflectance: mix(refl, 0.06, cov),
        dropout: 0.55 * cov,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulse_is_box_filtered() {
        // A pulse of half the period averages to one half under a wide footprint.
        let m = pulse(3.3, 1.0, 0.0, 0.5, 10.0);
        assert!((m - 0.5).abs() < 0.03, "{m}");
        assert_eq!(pulse(0.25, 1.0, 0.0, 0.5, 0.0), 1.0);
        assert_eq!(pulse(0.75, 1.0, 0.0, 0.5, 0.0), 0.0);
    }

    #[test]
    fn distant_bricks_fade_to_their_mean() {
        let s = Surface::new(Material::Facade, 3, 0.5).with([
            facade::BRICK,
            3.0,
            2.5,
            1.2,
            1.5,
            20.0,
            4.0,
            0.0,
        ]);
        let spread = |f: f32| {
            let v: Vec<f32> = (0..200)
                .map(|i| shade(&s, 5.0 + i as f32 * 0.013, 1.0, f).albedo)
                .collect();
            let m = v.iter().sum::<f32>() / v.len() as f32;
            v.iter().map(|x| (x - m).abs()).sum::<f32>() / v.len() as f32
        };
        assert!(spread(0.002) > 3.0 * spread(5.0));
    }
}
