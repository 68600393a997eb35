//! Cloud-to-cloud registration: FPFH on both clouds, descriptor correspondences, spectral
//! matching or RANSAC, optional ICP; or correlative scan matching, which needs no features.

use crate::csm::{CsmConfig, csm};
use crate::fpfh::{FpfhConfig, fpfh_keypoints};
use crate::icp::{IcpConfig, icp};
use crate::{
    KeypointsRef, RansacConfig, RegResult, SpectralConfig, correspondences, knn_correspondences,
    paired_points, ransac, spectral,
};
use serde::{Deserialize, Serialize};
use solvr_core::voxel::voxel_downsample;
use solvr_core::{PointCloud, Result};
use std::str::FromStr;
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Spectral matching of descriptor correspondences + weighted least squares.
    Spectral,
    /// RANSAC over the same correspondences (the baseline).
    Ransac,
    /// Correlative scan matching on the points' positions (no descriptors): see [`crate::csm`].
    Csm,
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "spectral" => Ok(Method::Spectral),
            "ransac" => Ok(Method::Ransac),
            "csm" => Ok(Method::Csm),
            _ => Err(format!(
                "unknown registration {s:?} (spectral, ransac or csm)"
            )),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Method::Spectral => "spectral",
            Method::Ransac => "ransac",
            Method::Csm => "csm",
        })
    }
}

/// The solver a registration runs and its settings, whatever the keypoints come from: the
/// cloud-to-cloud pipeline ([`PipelineConfig`]) and a localiser's map entries share it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Solver {
    pub method: Method,
    /// Keep only mutual nearest neighbours in descriptor space (without `neighbours`).
    pub mutual: bool,
    /// Pair each keypoint with its this many nearest on the other side, both ways
    /// ([`crate::knn_correspondences`]), instead of the nearest one way (`mutual` or not).
    pub neighbours: Option<usize>,
    pub spectral: SpectralConfig,
    pub ransac: RansacConfig,
    pub csm: CsmConfig,
    pub seed: u64,
}

impl Default for Solver {
    fn default() -> Self {
        Self {
            method: Method::Spectral,
            mutual: true,
            neighbours: None,
            spectral: SpectralConfig::default(),
            ransac: RansacConfig::default(),
            csm: CsmConfig::default(),
            seed: 0,
        }
    }
}

impl Solver {
    /// The descriptor correspondences this solver registers: (source, target) index pairs.
    pub fn pairs<'a, 'b>(
        &self,
        src: impl Into<KeypointsRef<'a>>,
        dst: impl Into<KeypointsRef<'b>>,
    ) -> Vec<(usize, usize)> {
        match self.neighbours {
            Some(k) => knn_correspondences(src, dst, k),
            None => correspondences(src, dst, self.mutual),
        }
    }

    /// [`Solver::solve_pairs`]'s answer first, then up to `k` other hypotheses of the same
    /// method ([`crate::spectral_hypotheses`], [`crate::ransac_hypotheses`]).
    pub fn hypotheses(&self, a: &[[f32; 3]], b: &[[f32; 3]], k: usize) -> Result<Vec<RegResult>> {
        if self.method == Method::Ransac {
            crate::ransac_hypotheses(a, b, &self.ransac, self.seed, k)
        } else {
            crate::spectral_hypotheses(a, b, &self.spectral, k)
        }
    }

    /// `target_from_source` from paired points (`a[i]` ↔ `b[i]`): RANSAC or spectral matching,
    /// by the method (csm registers without correspondences and is not solved here).
    pub fn solve_pairs(&self, a: &[[f32; 3]], b: &[[f32; 3]]) -> Result<RegResult> {
        if self.method == Method::Ransac {
            ransac(a, b, &self.ransac, self.seed)
        } else {
            spectral(a, b, &self.spectral)
        }
    }
}

#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct PipelineConfig {
    pub fpfh: FpfhConfig,
    #[serde(flatten)]
    pub solver: Solver,
    /// Refine against the full clouds.
    pub icp: Option<IcpConfig>,
}

/// Timings and counts of one pipeline run, for reports.
#[derive(Clone, Debug, Default)]
pub struct PipelineStats {
    pub source_keypoints: usize,
    pub target_keypoints: usize,
    pub correspondences: usize,
    pub features_ms: f64,
    pub matching_ms: f64,
    pub solve_ms: f64,
    pub icp_ms: f64,
}

/// `target_from_source` of two clouds; `RegResult::ms` is the whole run, features included.
pub fn register_clouds(
    source: &PointCloud,
    target: &PointCloud,
    cfg: &PipelineConfig,
) -> Result<(RegResult, PipelineStats)> {
    let t0 = Instant::now();
    let (mut res, mut stats) = match cfg.solver.method {
        Method::Csm => solve_csm(source, target, cfg)?,
        Method::Spectral | Method::Ransac => solve_fpfh(source, target, cfg)?,
    };
    let t = Instant::now();
    if let Some(icfg) = &cfg.icp {
        res.target_from_source =
            icp(source, target, &res.target_from_source, icfg)?.target_from_source;
    }
    stats.icp_ms = ms_since(t);
    res.ms = ms_since(t0);
    Ok((res, stats))
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// FPFH on both clouds, descriptor correspondences, spectral matching or RANSAC.
fn solve_fpfh(
    source: &PointCloud,
    target: &PointCloud,
    cfg: &PipelineConfig,
) -> Result<(RegResult, PipelineStats)> {
    let t0 = Instant::now();
    let (ks, kt) = rayon::join(
        || fpfh_keypoints(source, &cfg.fpfh),
        || fpfh_keypoints(target, &cfg.fpfh),
    );
    let features_ms = ms_since(t0);
    let t1 = Instant::now();
    let pairs = cfg.solver.pairs(&ks, &kt);
    let (a, b) = paired_points(&ks, &kt, &pairs);
    let matching_ms = ms_since(t1);
    let t2 = Instant::now();
    let res = cfg.solver.solve_pairs(&a, &b)?;
    let stats = PipelineStats {
        source_keypoints: ks.len(),
        target_keypoints: kt.len(),
        correspondences: pairs.len(),
        features_ms,
        matching_ms,
        solve_ms: ms_since(t2),
        icp_ms: 0.0,
    };
    Ok((res, stats))
}

/// Correlative matching of the clouds downsampled to half a grid cell (finer adds nothing to
/// the grid score and slows the ICP step).
fn solve_csm(
    source: &PointCloud,
    target: &PointCloud,
    cfg: &PipelineConfig,
) -> Result<(RegResult, PipelineStats)> {
    let t0 = Instant::now();
    let down = |c: &PointCloud| voxel_downsample(&c.finite(), 0.5 * cfg.solver.csm.cell).points;
    let (s, t) = rayon::join(|| down(source), || down(target));
    let features_ms = ms_since(t0);
    let t1 = Instant::now();
    let res = csm(&s, &t, &cfg.solver.csm)?;
    let stats = PipelineStats {
        source_keypoints: s.len(),
        target_keypoints: t.len(),
        correspondences: 0,
        features_ms,
        matching_ms: 0.0,
        solve_ms: ms_since(t1),
        icp_ms: 0.0,
    };
    Ok((res, stats))
}
