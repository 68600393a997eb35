//! Synthetic pairs with known disparity: accuracy, the left-right check, bad input.

use solvr_core::{Calibration, Gray8, Iso3};
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};

/// Value noise: a random lattice (spacing `cell` px) with smoothstep interpolation, so that it
/// can be sampled at sub-pixel positions.
struct Texture {
    w: usize,
    h: usize,
    grid: Vec<f32>,
    cell: f32,
}

impl Texture {
    fn new(w: usize, h: usize, cell: f32, seed: u64) -> Self {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let grid = (0..w * h)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect();
        Self { w, h, grid, cell }
    }

    fn at(&self, x: f32, y: f32) -> f32 {
        let (gx, gy) = (x / self.cell + 8.0, y / self.cell + 8.0);
        let (ix, iy) = (gx.floor() as usize, gy.floor() as usize);
        let (fx, fy) = (gx - gx.floor(), gy - gy.floor());
        let s = |t: f32| t * t * (3.0 - 2.0 * t);
        let g = |i: usize, j: usize| self.grid[(j % self.h) * self.w + (i % self.w)];
        let top = g(ix, iy) + (g(ix + 1, iy) - g(ix, iy)) * s(fx);
        let bot = g(ix, iy + 1) + (g(ix + 1, iy + 1) - g(ix, iy + 1)) * s(fx);
        top + (bot - top) * s(fy)
    }
}

fn grey(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> Gray8 {
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            data.push((f(x, y) * 255.0).round().clamp(0.0, 255.0) as u8);
        }
    }
    Gray8::new(w, h, data)
}

/// Two octaves of value noise: fine texture for matching, coarse for shading.
fn scene(t1: &Texture, t2: &Texture, x: f32, y: f32) -> f32 {
    0.65 * t1.at(x, y) + 0.35 * t2.at(x, y)
}

fn config(nd: usize) -> SgmConfig {
    SgmConfig {
        max_disparity: nd,
        ..SgmConfig::default()
    }
}

/// A slanted plane d(y) = 18.3 + 12·y/h: every sub-pixel phase occurs.
fn planar_errors(cfg: SgmConfig) -> (Vec<f32>, usize) {
    let (w, h) = (320, 160);
    let t1 = Texture::new(97, 89, 1.7, 1);
    let t2 = Texture::new(31, 29, 9.0, 2);
    let d_of = |y: usize| 18.3 + 12.0 * y as f32 / h as f32;
    let left = grey(w, h, |x, y| scene(&t1, &t2, x as f32, y as f32));
    let right = grey(w, h, |x, y| scene(&t1, &t2, x as f32 + d_of(y), y as f32));
    let disp = Sgm::new(cfg).disparity(&left, &right).unwrap();
    let mut errs = Vec::new();
    let mut interior = 0;
    for y in 8..h - 8 {
        for x in 40..w - 8 {
            interior += 1;
            let d = disp.disp[y * w + x];
            if d.is_finite() {
                errs.push((d - d_of(y)).abs());
            }
        }
    }
    (errs, interior)
}

#[test]
fn planar_disparity_recovered_within_a_quarter_pixel() {
    for paths in [
        solvr_stereo::Paths::Three,
        solvr_stereo::Paths::Five,
        solvr_stereo::Paths::Eight,
    ] {
        let cfg = SgmConfig {
            paths,
            ..config(64)
        };
        let (mut errs, interior) = planar_errors(cfg);
        let density = errs.len() as f32 / interior as f32;
        errs.sort_by(f32::total_cmp);
        let p95 = errs[errs.len() * 95 / 100];
        let mean = errs.iter().sum::<f32>() / errs.len() as f32;
        println!("{paths:?}: density {density:.3}, mean |err| {mean:.3} px, p95 {p95:.3} px");
        assert!(density > 0.95, "{paths:?}: density {density}");
        assert!(p95 < 0.25, "{paths:?}: 95th percentile error {p95} px");
    }
}

#[test]
fn left_right_check_drops_occluded_pixels() {
    let (w, h) = (240, 120);
    let (d_bg, d_fg) = (10.0f32, 30.0f32);
    let (fg0, fg1) = (100usize, 160usize);
    let bg1 = Texture::new(83, 79, 1.6, 3);
    let bg2 = Texture::new(29, 23, 8.0, 4);
    let fg = Texture::new(71, 67, 1.9, 5);
    let fg_val = |x: f32, y: f32| 0.2 + 0.6 * fg.at(x, y);
    let left = grey(w, h, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        if (fg0..fg1).contains(&x) {
            fg_val(xf, yf)
        } else {
            scene(&bg1, &bg2, xf, yf)
        }
    });
    let right = grey(w, h, |x, y| {
        let (xf, yf) = (x as f32, y as f32);
        let xl_fg = xf + d_fg;
        if xl_fg >= fg0 as f32 && xl_fg < fg1 as f32 {
            fg_val(xl_fg, yf)
        } else {
            scene(&bg1, &bg2, xf + d_bg, yf)
        }
    });
    let occluded = |x: usize| x >= fg0 - (d_fg - d_bg) as usize && x < fg0;
    let run = |lr: i32| {
        let cfg = SgmConfig {
            lr_max_diff: lr,
            uniqueness_pct: 0,
            speckle_size: 0,
            ..config(48)
        };
        let d = Sgm::new(cfg).disparity(&left, &right).unwrap();
        let (mut occ, mut occ_valid, mut vis, mut vis_valid) = (0, 0, 0, 0);
        for y in 6..h - 6 {
            for x in 40..w - 6 {
                // Skip the 2-px bands next to the depth edges, where census windows straddle it.
                if (fg0 - 2..fg0 + 2).contains(&x) || (fg1 - 2..fg1 + 2).contains(&x) {
                    continue;
                }
                let valid = d.disp[y * w + x].is_finite();
                if occluded(x) {
                    occ += 1;
                    occ_valid += valid as usize;
                } else {
                    vis += 1;
                    vis_valid += valid as usize;
                }
            }
        }
        (occ_valid as f32 / occ as f32, vis_valid as f32 / vis as f32)
    };
    let (occ_on, vis_on) = run(1);
    let (occ_off, _) = run(-1);
    println!("valid fraction: occluded {occ_on:.3} (check off: {occ_off:.3}), visible {vis_on:.3}");
    assert!(occ_on < 0.2, "occluded pixels kept: {occ_on}");
    assert!(
        occ_off > 0.8,
        "without the check the occluded pixels get a (wrong) match: {occ_off}"
    );
    assert!(vis_on > 0.9, "visible pixels dropped: {vis_on}");
}

fn calib(w: usize, h: usize, baseline: f64) -> Calibration {
    Calibration {
        fx: 500.0,
        fy: 500.0,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        baseline,
        width: w,
        height: h,
        cam_from_velo: Iso3::identity(),
        cam_from_velo_is_default: true,
    }
}

#[test]
fn depth_of_a_fronto_parallel_plane() {
    let (w, h) = (200, 100);
    let t1 = Texture::new(61, 59, 1.7, 7);
    let t2 = Texture::new(17, 13, 9.0, 8);
    let d = 25.0f32;
    let left = grey(w, h, |x, y| scene(&t1, &t2, x as f32, y as f32));
    let right = grey(w, h, |x, y| scene(&t1, &t2, x as f32 + d, y as f32));
    let c = calib(w, h, 0.5);
    let depth = Sgm::new(config(48)).estimate(&left, &right, &c).unwrap();
    let z_true = (c.fx * c.baseline) as f32 / d;
    let mut rel: Vec<f32> = depth
        .depth
        .iter()
        .filter(|z| z.is_finite())
        .map(|z| (z - z_true).abs() / z_true)
        .collect();
    assert!(rel.len() > w * h / 2);
    rel.sort_by(f32::total_cmp);
    assert!(
        rel[rel.len() / 2] < 0.01,
        "median relative error {}",
        rel[rel.len() / 2]
    );
    let sigma_ok = depth
        .sigma
        .iter()
        .zip(&depth.depth)
        .filter(|(_, z)| z.is_finite())
        .all(|(s, _)| *s > 0.0);
    assert!(sigma_ok, "every valid depth carries a positive σ_z");
    let cloud = depth.project(&c, None);
    assert_eq!(cloud.cloud.points.len(), depth.valid_count());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let a = Gray8::zeros(64, 32);
    let b = Gray8::zeros(63, 32);
    let sgm = Sgm::new(config(16));
    let e = sgm.disparity(&a, &b).unwrap_err().to_string();
    assert!(e.contains("sizes differ") && e.contains("63x32"), "{e}");
    let e = Sgm::new(config(64))
        .disparity(&a, &a)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("disparity range 64") && e.contains("width 64"),
        "{e}"
    );
    let e = sgm
        .estimate(&a, &a, &calib(64, 32, 0.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("baseline"), "{e}");
    let e = sgm
        .estimate(&a, &a, &calib(65, 32, 0.5))
        .unwrap_err()
        .to_string();
    assert!(e.contains("calibration is for 65x32"), "{e}");
    let broken = Gray8 {
        width: 64,
        height: 32,
        data: vec![0; 10],
    };
    assert!(sgm.disparity(&broken, &a).is_err());
    // Flat images are legal input: no texture, so (almost) nothing survives, but no panic.
    assert!(sgm.disparity(&a, &a).is_ok());
}
