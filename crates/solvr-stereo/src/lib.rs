//! solvr-stereo: semi-global matching (census cost, 3/4/5/8 paths, gradient-adaptive P2,
//! sub-pixel WTA, left-right + uniqueness checks, speckle filter) and depth with uncertainty
//! (docs/DESIGN.md, stage 1), behind the [`DepthEstimator`] trait so that a learned matcher can replace it.

pub mod census;
pub mod colormap;
pub mod depth;
pub mod eval;
mod sgm;
pub mod speckle;

pub use census::CensusWindow;
pub use depth::{SigmaModel, disparity_to_depth};

/// The band count of [`SgmConfig::reproducible`]: two, so a two-core machine still splits each
/// frame across its cores.
pub const REPRODUCIBLE_BANDS: usize = 2;

use serde::{Deserialize, Serialize};
use solvr_core::{Calibration, DepthImage, Gray8, Result, invalid};

/// Metric depth of the rectified left camera from a rectified pair.
pub trait DepthEstimator: Send + Sync {
    fn estimate(&self, left: &Gray8, right: &Gray8, calib: &Calibration) -> Result<DepthImage>;
}

/// Aggregation paths. `Three` (left→right, right→left, top→down; the default, fastest) and
/// `Five` (+ both top diagonals) run in one top-down pass with no cost volume, like OpenCV's
/// 3WAY / SGBM modes; `Four` and `Eight` add a bottom-up pass over a stored cost volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Paths {
    Three,
    Four,
    Five,
    Eight,
}

impl std::str::FromStr for Paths {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "3" | "three" => Ok(Paths::Three),
            "4" | "four" => Ok(Paths::Four),
            "5" | "five" => Ok(Paths::Five),
            "8" | "eight" => Ok(Paths::Eight),
            _ => Err(format!("unknown path count {s:?} (3, 4, 5 or 8)")),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Subpixel {
    None,
    Parabola,
    Equiangular,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SgmConfig {
    /// Number of disparities searched: d ∈ [0, max_disparity).
    pub max_disparity: usize,
    pub paths: Paths,
    pub census: CensusWindow,
    /// Radius of a box over which the census costs are summed before aggregation (0: none).
    /// A smoother cost curve gives a better sub-pixel fit. P1 and P2 are per box pixel.
    pub cost_box_radius: usize,
    pub p1: u16,
    pub p2: u16,
    /// γ (grey levels) of the adaptive P2 = max(P1, P2·γ/(γ + |ΔI|)); 0 keeps P2 constant.
    pub p2_gradient: f32,
    /// A pixel is dropped unless every disparity more than 1 px from the winner costs at
    /// least (1 + u/100)× the winner (OpenCV's uniquenessRatio); 0 disables.
    pub uniqueness_pct: u32,
    /// Largest |d_L − d_R| (px) kept by the left-right check; negative disables it.
    pub lr_max_diff: i32,
    /// Regions of at most this many pixels are removed as speckles; 0 disables.
    pub speckle_size: usize,
    /// Largest disparity step (px) inside one speckle region.
    pub speckle_range: f32,
    pub subpixel: Subpixel,
    /// Row bands processed in parallel; 0 = one per rayon thread (then the few rows at band
    /// seams differ slightly between thread counts; set it for bit-identical results, as the
    /// training sets and the evaluation do, [`SgmConfig::reproducible`]).
    pub bands: usize,
    /// Rows of path warm-up before a band that does not start at an image edge.
    pub warmup_rows: usize,
    /// Depth uncertainty model (docs/DESIGN.md, stage 1).
    pub sigma: SigmaModel,
    /// Depths beyond this (m) are dropped.
    pub max_depth: f32,
    /// Depths with a larger σ_z (m) are dropped; `None`: no bound.
    pub max_sigma_z: Option<f32>,
}

impl Default for SgmConfig {
    fn default() -> Self {
        Self {
            max_disparity: 128,
            paths: Paths::Three,
            census: CensusWindow::W9x7,
            cost_box_radius: 2,
            p1: 20,
            p2: 70,
            p2_gradient: 20.0,
            uniqueness_pct: 10,
            lr_max_diff: 1,
            speckle_size: 100,
            speckle_range: 2.0,
            subpixel: Subpixel::Equiangular,
            bands: 0,
            warmup_rows: 32,
            sigma: SigmaModel::default(),
            max_depth: 40.0,
            max_sigma_z: None,
        }
    }
}

impl SgmConfig {
    /// These settings with [`REPRODUCIBLE_BANDS`] where they leave the band count to the thread
    /// pool: depth, and all that is made from it, is then the same on any machine.
    pub fn reproducible(mut self) -> Self {
        if self.bands == 0 {
            self.bands = REPRODUCIBLE_BANDS;
        }
        self
    }
}

/// Sub-pixel disparity of the left image (NaN = invalid) and the curvature of the aggregated
/// cost at the winner (0 where no fit was possible), both row-major.
#[derive(Clone, Debug)]
pub struct Disparity {
    pub width: usize,
    pub height: usize,
    pub disp: Vec<f32>,
    pub curvature: Vec<f32>,
}

impl Disparity {
    pub fn valid_count(&self) -> usize {
        self.disp.iter().filter(|d| d.is_finite()).count()
    }
}

pub struct Sgm {
    pub config: SgmConfig,
}

impl Sgm {
    pub fn new(config: SgmConfig) -> Self {
        Self { config }
    }

    /// Disparity of the left image of a rectified pair.
    pub fn disparity(&self, left: &Gray8, right: &Gray8) -> Result<Disparity> {
        let c = &self.config;
        check_image("left", left)?;
        check_image("right", right)?;
        if (left.width, left.height) != (right.width, right.height) {
            invalid!(
                "stereo pair sizes differ: left {}x{}, right {}x{}",
                left.width,
                left.height,
                right.width,
                right.height
            );
        }
        if c.max_disparity == 0 || c.max_disparity >= left.width {
            invalid!(
                "disparity range {} must be at least 1 and smaller than the image width {}",
                c.max_disparity,
                left.width
            );
        }
        if c.max_disparity > 4096 {
            invalid!("disparity range {} is larger than 4096", c.max_disparity);
        }
        let area = ((2 * c.cost_box_radius + 1) * (2 * c.cost_box_radius + 1)) as i32;
        let max_cost = c.census.max_cost() as i32 * area;
        // Eight path costs, each at most max_cost + P2, must add up inside i16.
        if c.cost_box_radius > 3 || (max_cost + c.p2 as i32 * area) * 8 > 30_000 || c.p1 > c.p2 {
            invalid!(
                "P1 {} / P2 {} with cost box radius {} (at most 3) overflow the 16-bit path costs, or P1 > P2",
                c.p1,
                c.p2,
                c.cost_box_radius
            );
        }
        let (w, h, nd) = (left.width, left.height, c.max_disparity);
        let census_l = census::census(&left.data, w, h, c.census);
        let census_r = census::census(&right.data, w, h, c.census);
        let p1 = (c.p1 as i32 * area) as i16;
        let mut p2_lut = [0i16; 256];
        for (g, v) in p2_lut.iter_mut().enumerate() {
            let p2 = if c.p2_gradient > 0.0 {
                (c.p2 as i32 * area) as f32 * c.p2_gradient / (c.p2_gradient + g as f32)
            } else {
                (c.p2 as i32 * area) as f32
            };
            *v = (p2.round() as i16).max(p1);
        }
        let problem = sgm::Problem {
            w,
            h,
            nd,
            left: &left.data,
            census_l: &census_l,
            census_r: &census_r,
            p1,
            p2_lut,
            census_max: c.census.max_cost() as i16,
            box_radius: c.cost_box_radius,
            uniqueness_pct: c.uniqueness_pct.min(99) as i32,
            lr_max_diff: c.lr_max_diff,
            subpixel: c.subpixel,
        };
        let mut disp = vec![f32::NAN; w * h];
        let mut curvature = vec![0f32; w * h];
        sgm::aggregate(
            &problem,
            c.paths,
            c.bands,
            c.warmup_rows,
            &mut disp,
            &mut curvature,
        );
        speckle::filter_speckles(&mut disp, w, h, c.speckle_size, c.speckle_range);
        Ok(Disparity {
            width: w,
            height: h,
            disp,
            curvature,
        })
    }
}

impl DepthEstimator for Sgm {
    fn estimate(&self, left: &Gray8, right: &Gray8, calib: &Calibration) -> Result<DepthImage> {
        calib.validate()?;
        if (calib.width, calib.height) != (left.width, left.height) {
            invalid!(
                "calibration is for {}x{} images, the stereo pair is {}x{}",
                calib.width,
                calib.height,
                left.width,
                left.height
            );
        }
        let disp = self.disparity(left, right)?;
        Ok(disparity_to_depth(
            &disp,
            calib,
            &self.config.sigma,
            self.config.max_depth,
            self.config.max_sigma_z.unwrap_or(f32::INFINITY),
        ))
    }
}

fn check_image(which: &str, img: &Gray8) -> Result<()> {
    if img.width == 0 || img.height == 0 || img.data.len() != img.width * img.height {
        invalid!(
            "{which} image is {}x{} with {} bytes of pixels",
            img.width,
            img.height,
            img.data.len()
        );
    }
    Ok(())
}
