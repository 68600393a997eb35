//! Configuration of the submap stage (docs/DESIGN.md, stage 2). Defaults are supereight2's outdoor values where
//! the spec names them; the voxel size and crop radius were chosen by measurement
//! (docs/bench/solvr-submap.md).

use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result, invalid};

/// The paper's ablation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The depth projection of the reference frame alone (voxel-downsampled).
    Single,
    /// All depth projections of the window, concatenated in the world (voxel-downsampled).
    Naive,
    /// The occupancy map; the cloud is its occupied (surface) voxel centres.
    #[default]
    Bayes,
}

impl std::str::FromStr for Mode {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "single" => Ok(Mode::Single),
            "naive" => Ok(Mode::Naive),
            "bayes" => Ok(Mode::Bayes),
            _ => Err(Error::invalid(format!(
                "unknown submap mode {s:?} (expected single, naive or bayes)"
            ))),
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Mode::Single => "single",
            Mode::Naive => "naive",
            Mode::Bayes => "bayes",
        })
    }
}

/// Where a voxel update takes the measurement's σ from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SigmaSource {
    /// σ = clamp(k_σ·z, σ_min, σ_max) (supereight2).
    #[default]
    Linear,
    /// The stereo σ_z of docs/DESIGN.md, stage 1, clamped to the same bounds.
    Stereo,
}

/// The sensor model of the occupancy update. Bounds are in voxels, as supereight2 states them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SensorModel {
    pub near: f32,
    /// Depths beyond this are ignored (they should already be invalid from the stereo stage).
    pub max_depth: f32,
    pub k_sigma: f32,
    pub sigma_min_vox: f32,
    pub sigma_max_vox: f32,
    pub k_tau: f32,
    pub tau_min_vox: f32,
    pub tau_max_vox: f32,
    pub sigma_source: SigmaSource,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            near: 0.8,
            max_depth: 40.0,
            k_sigma: 0.05,
            sigma_min_vox: 1.0,
            sigma_max_vox: 3.0,
            k_tau: 0.05,
            tau_min_vox: 3.0,
            tau_max_vox: 12.0,
            sigma_source: SigmaSource::Linear,
        }
    }
}

impl SensorModel {
    /// (σ, τ) for a measured depth `z` with stereo uncertainty `sigma_z`.
    #[inline]
    pub fn sigma_tau(&self, z: f32, sigma_z: f32, voxel: f32) -> (f32, f32) {
        let raw = match self.sigma_source {
            SigmaSource::Linear => self.k_sigma * z,
            SigmaSource::Stereo => sigma_z,
        };
        let sigma = raw.clamp(self.sigma_min_vox * voxel, self.sigma_max_vox * voxel);
        let tau = (self.k_tau * z).clamp(self.tau_min_vox * voxel, self.tau_max_vox * voxel);
        (sigma, tau)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SubmapConfig {
    pub mode: Mode,
    /// Voxel edge (m) of the occupancy map and of every mode's downsampling.
    pub voxel: f32,
    /// Partial submaps per complete submap (odd; the paper's 7).
    pub window: usize,
    /// Crop radius (m, in the xy plane of the virtual LiDAR frame).
    pub radius: f32,
    /// Rule (a): a partial submap takes at least this many frames.
    pub min_partial_frames: usize,
    /// Rule (b): a frame joins while its volumetric intersection with the previous partial
    /// submap is above this fraction.
    pub min_intersection: f32,
    /// Bayes output: only the surface layer of the occupied voxels (those touching observed free
    /// space) instead of every occupied voxel.
    pub surface_only: bool,
    /// Bayes output: keep only voxels fused from at least this many depth samples (1 keeps every
    /// occupied voxel; more drops surfaces only one or two frames saw, which is where stereo
    /// outliers live). 3 by measurement on KITTI raw 0005 (BENCHMARK.md, cleanliness): precision
    /// 46 → 61 % (naive 55 %), completeness 82 → 69 % (single 62 %).
    pub min_hits: u16,
    pub sensor: SensorModel,
}

impl Default for SubmapConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Bayes,
            voxel: 0.1,
            window: 7,
            radius: 40.0,
            min_partial_frames: 10,
            min_intersection: 0.2,
            surface_only: true,
            min_hits: 3,
            sensor: SensorModel::default(),
        }
    }
}

/// Peak occupancy-map memory of a two-map run (window 1) at 0.1 m on KITTI's 1242 × 375
/// images, and how it grows as the voxel shrinks: `solvr submaps` on the raw drive at window 1
/// peaked at 20, 100, 457 and 1,353 MB at 0.2, 0.1, 0.05 and 0.03 m (surfaces and the free space
/// in front of them, so between the 2 of a surface and the 3 of a volume).
const PEAK_BYTES_AT_10CM: f64 = 100e6;
const VOXEL_EXPONENT: f64 = 2.2;
const KITTI_PIXELS: f64 = 1242.0 * 375.0;

impl SubmapConfig {
    /// The occupancy maps' peak memory (bytes) for images of `pixels`: the window's partial
    /// maps plus the one being fused are alive together. Measured at the default 40 m depth cut.
    pub fn estimated_peak_bytes(&self, pixels: usize) -> f64 {
        let per_two_maps = PEAK_BYTES_AT_10CM * (0.1 / self.voxel as f64).powf(VOXEL_EXPONENT);
        per_two_maps * (self.window + 1) as f64 / 2.0 * pixels as f64 / KITTI_PIXELS
    }

    /// Refuses a run whose estimated peak exceeds 90 % of `available` bytes, before any work:
    /// an allocation that fails halfway aborts the process, and one that swaps never ends.
    pub fn check_memory(&self, pixels: usize, available: Option<u64>) -> Result<()> {
        let Some(available) = available else {
            return Ok(());
        };
        let need = self.estimated_peak_bytes(pixels);
        if need > 0.9 * available as f64 {
            invalid!(
                "voxel {} m with window {} needs about {:.1} GB for its occupancy maps, {:.1} GB \
                 is available: use a larger --voxel (memory grows as voxel^-{VOXEL_EXPONENT}) \
                 or a smaller --window",
                self.voxel,
                self.window,
                need / 1e9,
                available as f64 / 1e9
            );
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.voxel.is_finite() && self.voxel > 0.0) {
            invalid!("voxel size must be positive, got {}", self.voxel);
        }
        if self.window == 0 || self.window.is_multiple_of(2) {
            invalid!(
                "window must be an odd number of partial submaps (1, 3, 5, 7, ...), got {}",
                self.window
            );
        }
        if !(self.radius.is_finite() && self.radius > 0.0) {
            invalid!("crop radius must be positive, got {}", self.radius);
        }
        if self.min_partial_frames == 0 {
            invalid!("min_partial_frames must be at least 1");
        }
        let s = &self.sensor;
        if !(s.near > 0.0 && s.max_depth > s.near) {
            invalid!(
                "sensor range must satisfy 0 < near < max_depth, got near {} max_depth {}",
                s.near,
                s.max_depth
            );
        }
        let ordered = |lo: f32, hi: f32| lo > 0.0 && hi >= lo;
        if !(ordered(s.sigma_min_vox, s.sigma_max_vox) && ordered(s.tau_min_vox, s.tau_max_vox)) {
            invalid!("sensor model bounds must be positive and ordered (min ≤ max)");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_parses_and_round_trips() {
        for m in [Mode::Single, Mode::Naive, Mode::Bayes] {
            assert_eq!(m.to_string().parse::<Mode>().unwrap(), m);
        }
        assert!(
            "fancy"
                .parse::<Mode>()
                .unwrap_err()
                .to_string()
                .contains("single, naive or bayes")
        );
        let c = SubmapConfig {
            window: 4,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("odd"));
        assert!(SubmapConfig::default().validate().is_ok());
    }

    #[test]
    fn memory_estimate_follows_the_measurements_and_refuses_what_does_not_fit() {
        let kitti = 1242 * 375;
        let at = |voxel: f32, window: usize| SubmapConfig {
            voxel,
            window,
            ..Default::default()
        };
        // Within 15 % of the measured window-1 peaks.
        for (voxel, mb) in [(0.2, 20.3), (0.1, 99.9), (0.05, 456.5), (0.03, 1352.7)] {
            let est = at(voxel, 1).estimated_peak_bytes(kitti) / 1e6;
            assert!(
                (est / mb - 1.0).abs() < 0.15,
                "{voxel} m: {est:.0} MB vs {mb} MB"
            );
        }
        let gb = 1u64 << 30;
        assert!(at(0.1, 7).check_memory(kitti, Some(2 * gb)).is_ok());
        let e = at(0.02, 7)
            .check_memory(kitti, Some(8 * gb))
            .unwrap_err()
            .to_string();
        assert!(e.contains("GB") && e.contains("--voxel"), "{e}");
        assert!(at(0.02, 7).check_memory(kitti, None).is_ok());
    }

    #[test]
    fn sigma_tau_clamps() {
        let m = SensorModel::default();
        let (s, t) = m.sigma_tau(1.0, 0.0, 0.1);
        assert!((s - 0.1).abs() < 1e-6 && (t - 0.3).abs() < 1e-6);
        let (s, t) = m.sigma_tau(100.0, 0.0, 0.1);
        assert!((s - 0.3).abs() < 1e-6 && (t - 1.2).abs() < 1e-6);
    }
}
