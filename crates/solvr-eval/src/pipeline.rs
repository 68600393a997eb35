//! The localisation pipeline, one call into a crate per stage, in the spirit of KISS-ICP's
//! `RegisterFrame`:
//!
//! ```text
//! stereo pairs ──depth (solvr-stereo)──fuse (solvr-submap)──▶ Submap
//! Submap ──describe (Describer)──retrieve (solvr-place)──register, verify (solvr-reg)──▶ Localization
//! ```
//!
//! Descriptors sit behind [`Describer`]: [`Classical`] (ScanContext + FPFH keypoints) before a
//! trained model exists, [`Learned`] (`solvr_net::Model::describe`) afterwards. Nothing
//! downstream knows which one it got.

use crate::report::Timings;
use serde::{Deserialize, Serialize};
use solvr_core::{Calibration, Iso3, PointCloud, Result};
use solvr_io::Sequence;
use solvr_place::{
    DescriptorKind, Keypoints, KeypointsRef, MapDb, MapEntry, Query, ScanContext, ScanContextConfig,
};
use solvr_reg::fpfh::FpfhConfig;
use solvr_reg::{CsmConfig, RansacConfig, RegResult, SpectralConfig, Verdict, VerifyConfig};
use solvr_stereo::DepthEstimator;
use solvr_submap::{Submap, SubmapConfig};
use std::time::Instant;

/// Which sensor a cloud comes from (the learned model has one branch each).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Submap,
    Lidar,
}

/// What retrieval and registration need of one cloud.
#[derive(Clone, Debug)]
pub struct Place {
    pub query: Query,
    pub keypoints: Keypoints,
    /// Non-ground points on a coarse grid, for correspondence-free registration (csm); the same
    /// whatever the descriptors.
    pub structure: Vec<[f32; 3]>,
}

pub trait Describer: Send + Sync {
    fn kind(&self) -> DescriptorKind;
    /// How the clouds this describer was trained on were made (learned weights carry it):
    /// the submaps it is given should be made the same way.
    fn recipe(&self) -> Option<&solvr_net::InputRecipe> {
        None
    }
    /// One line for the user: which descriptors these are.
    fn describe_self(&self) -> String;
    /// The global descriptor and keypoints of one cloud.
    fn describe(&self, cloud: &PointCloud, source: Source) -> Result<(Query, Keypoints)>;
    /// Everything retrieval and registration need of one cloud: the description, plus the
    /// structure points csm registers, which are the same whatever the descriptors.
    fn place(&self, cloud: &PointCloud, source: Source) -> Result<Place> {
        let (query, keypoints) = self.describe(cloud, source)?;
        Ok(Place {
            query,
            keypoints,
            structure: solvr_reg::structure_points(cloud, &CsmConfig::default()),
        })
    }
}

/// ScanContext for retrieval, FPFH keypoints for registration: no training needed.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct Classical {
    pub scancontext: ScanContextConfig,
    pub fpfh: FpfhConfig,
    /// A submap is cropped to the map LiDAR's vertical field of view (degrees) first, as the
    /// network crops it: the baseline sees what the network sees. `None`: the whole submap.
    pub submap_elevation_deg: Option<[f32; 2]>,
}

impl Default for Classical {
    fn default() -> Self {
        Self {
            scancontext: ScanContextConfig::default(),
            fpfh: FpfhConfig::default(),
            submap_elevation_deg: Some(solvr_core::elevation::HDL64_ELEVATION_DEG),
        }
    }
}

impl Describer for Classical {
    fn kind(&self) -> DescriptorKind {
        DescriptorKind::ScanContext
    }
    fn describe_self(&self) -> String {
        let crop = match self.submap_elevation_deg {
            Some([lo, hi]) => format!(", submaps cropped to {lo}°..{hi}° elevation"),
            None => ", whole submaps".into(),
        };
        format!("classical: ScanContext (20 rings × 60 sectors, 80 m) + FPFH keypoints{crop}")
    }
    fn describe(&self, cloud: &PointCloud, source: Source) -> Result<(Query, Keypoints)> {
        let cropped;
        let cloud = match (source, self.submap_elevation_deg) {
            (Source::Submap, Some(fov)) => {
                let fov = solvr_core::elevation::ElevationWindow::from_deg(fov);
                cropped = cloud.filtered(|p| fov.contains(p));
                &cropped
            }
            _ => cloud,
        };
        let sc = ScanContext::new(cloud, &self.scancontext);
        let kp = solvr_reg::fpfh::fpfh_keypoints(cloud, &self.fpfh);
        Ok((
            Query {
                global: sc.ring_key(),
                scancontext: Some(sc),
            },
            Keypoints {
                xyz: kp.xyz,
                desc: kp.desc,
                dim: kp.dim,
                sigma: kp.sigma,
            },
        ))
    }
}

/// The trained network (both branches).
pub struct Learned {
    pub model: solvr_net::Model,
    pub weights: std::path::PathBuf,
}

impl Learned {
    pub fn load(weights: &std::path::Path) -> Result<Self> {
        Ok(Self {
            model: solvr_net::Model::load(weights)?,
            weights: weights.to_path_buf(),
        })
    }

    /// Keep `n` keypoints per cloud (the most salient) instead of the weights' own count.
    pub fn with_keypoints(mut self, n: usize) -> Self {
        self.model.set_num_keypoints(n);
        self
    }
}

impl Describer for Learned {
    fn kind(&self) -> DescriptorKind {
        DescriptorKind::Learned
    }
    fn describe_self(&self) -> String {
        let r = &self.model.config().recipe;
        format!(
            "learned: {} (trained on window-{} {} submaps)",
            self.weights.display(),
            r.window,
            r.mode
        )
    }
    fn recipe(&self) -> Option<&solvr_net::InputRecipe> {
        Some(&self.model.config().recipe)
    }
    fn describe(&self, cloud: &PointCloud, source: Source) -> Result<(Query, Keypoints)> {
        let branch = match source {
            Source::Submap => solvr_net::Branch::Submap,
            Source::Lidar => solvr_net::Branch::Lidar,
        };
        let d = self.model.describe(cloud, branch)?;
        let dim = d.descriptor_dim();
        Ok((
            Query {
                global: d.global,
                scancontext: None,
            },
            Keypoints {
                xyz: d.keypoints,
                desc: d.descriptors,
                dim,
                sigma: Some(d.sigma),
            },
        ))
    }
}

/// The registration a localiser runs: solvr-reg's methods on the map's stored keypoints.
pub use solvr_reg::Method;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct RegistrationConfig {
    pub method: Method,
    /// Mutual nearest neighbours in descriptor space (docs/DESIGN.md, stage 5: optional). On by default: FPFH's
    /// one-way matches are mostly outliers across modalities.
    pub mutual: bool,
    pub spectral: SpectralConfig,
    pub ransac: RansacConfig,
    pub csm: CsmConfig,
    pub seed: u64,
    /// How a registered pose is judged: the same test whatever the method produced it.
    pub verify: VerifyConfig,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            method: Method::Spectral,
            mutual: true,
            spectral: SpectralConfig::default(),
            ransac: RansacConfig::default(),
            csm: CsmConfig::default(),
            seed: 0,
            verify: VerifyConfig::default(),
        }
    }
}

impl RegistrationConfig {
    /// `target_from_source` of a query place and a map entry (its keypoints and structure
    /// points): from descriptor correspondences (docs/DESIGN.md, stage 5), or by correlative matching.
    pub fn register(
        &self,
        source: &Place,
        target: KeypointsRef<'_>,
        target_structure: &[[f32; 3]],
    ) -> Result<RegResult> {
        let t = Instant::now();
        let (a, b) = match self.method {
            Method::Csm => return solvr_reg::csm(&source.structure, target_structure, &self.csm),
            Method::Spectral | Method::Ransac => {
                let s = source.keypoints.view();
                let pairs = solvr_reg::correspondences(s, target, self.mutual);
                solvr_reg::paired_points(s, target, &pairs)
            }
        };
        let mut r = if self.method == Method::Ransac {
            solvr_reg::ransac(&a, &b, &self.ransac, self.seed)?
        } else {
            solvr_reg::spectral(&a, &b, &self.spectral)?
        };
        // Correspondence search is part of registration time, as in the paper's figure.
        r.ms = t.elapsed().as_secs_f64() * 1e3;
        Ok(r)
    }

    /// verify: the fit of the query's structure on the map entry's under an estimated
    /// `target_from_source`.
    pub fn verdict(
        &self,
        source: &Place,
        target_structure: &[[f32; 3]],
        target_from_source: &Iso3,
    ) -> Verdict {
        solvr_reg::verify(
            &source.structure,
            target_structure,
            target_from_source,
            &self.verify,
        )
    }
}

/// depth → fuse: the complete submaps of frames `first..first + n` of a sequence, with depth
/// from a matcher. Frame indices in the result are the sequence's.
pub fn query_submaps(
    seq: &dyn Sequence,
    frames: std::ops::Range<usize>,
    depth: &dyn DepthEstimator,
    config: &SubmapConfig,
    progress: &dyn Fn(usize),
) -> Result<Vec<Submap>> {
    let calib: Calibration = seq.calib().clone();
    let first = frames.start;
    submaps_from_depth(
        seq,
        frames,
        |i| {
            let (l, r) = seq.stereo(first + i)?;
            depth.estimate(&l, &r, &calib)
        },
        config,
        progress,
    )
}

/// fuse: the complete submaps of frames `first..first + n` of a sequence, with frame i's depth
/// from `depth_of(i)` (i counted from `first`; a matcher, or a simulator's exact depth).
pub fn submaps_from_depth(
    seq: &dyn Sequence,
    frames: std::ops::Range<usize>,
    depth_of: impl Fn(usize) -> Result<solvr_core::DepthImage> + Sync,
    config: &SubmapConfig,
    progress: &dyn Fn(usize),
) -> Result<Vec<Submap>> {
    let first = frames.start;
    let n = frames.len();
    let poses: Vec<Iso3> = frames.clone().map(|i| seq.world_from_cam(i)).collect();
    // The next frame's depth is computed while this one is fused.
    let mut subs = solvr_core::pipeline::prefetch(n, depth_of, |next| {
        solvr_submap::build_submaps(next, n, &poses, seq.calib(), config, progress)
    })?;
    for s in &mut subs {
        s.ref_frame += first;
        s.frames = s.frames.start + first..s.frames.end + first;
    }
    Ok(subs)
}

/// Builds the map database from the LiDAR scans of `frames`, skipping scans closer than
/// `min_spacing_m` to the previously kept one (EgoNN's rule) and frames without a scan.
pub fn build_map(
    seq: &dyn Sequence,
    frames: impl IntoIterator<Item = usize>,
    describer: &dyn Describer,
    min_spacing_m: f64,
    progress: &dyn Fn(usize),
) -> Result<MapDb> {
    let mut db = MapDb::new(describer.kind(), seq.name(), &ScanContextConfig::default());
    let frames: Vec<usize> = frames.into_iter().collect();
    let kept: std::collections::HashSet<usize> =
        solvr_io::spaced_lidar_frames(seq, frames.iter().copied(), min_spacing_m)
            .into_iter()
            .collect();
    for (k, &i) in frames.iter().enumerate() {
        progress(k);
        if !kept.contains(&i) {
            continue;
        }
        let pose = seq.world_from_velo(i);
        let Some(cloud) = seq.lidar(i)? else { continue };
        let place = describer.place(&cloud, Source::Lidar)?;
        db.push(MapEntry {
            frame: i,
            timestamp: seq.timestamp(i),
            world_from_velo: pose,
            global: place.query.global,
            scancontext: place.query.scancontext,
            keypoints: place.keypoints,
            structure: place.structure,
        })?;
    }
    Ok(db)
}

/// The result of localising one submap.
#[derive(Clone, Debug)]
pub struct Localization {
    /// Map entries by descriptor distance, nearest first.
    pub ranked: Vec<(usize, f32)>,
    /// The map entry registered to (the top-1), if the map is not empty.
    pub retrieved: Option<usize>,
    /// `velo_retrieved_from_vvelo`, or the registration error.
    pub registration: Option<std::result::Result<RegResult, String>>,
    /// Whether the registered pose holds (`None` when nothing was registered).
    pub verdict: Option<Verdict>,
    /// Estimated `world_from_vvelo` and `world_from_cam` of the submap's reference frame.
    pub world_from_vvelo: Option<Iso3>,
    pub world_from_cam: Option<Iso3>,
    pub place: Place,
    pub timings: Timings,
}

/// describe → retrieve → register → verify against one map.
pub struct Localizer<'a> {
    pub db: &'a MapDb,
    pub describer: &'a dyn Describer,
    pub registration: &'a RegistrationConfig,
    /// How many entries retrieval ranks (the Recall@N curve needs 25).
    pub top_k: usize,
    pub cam_from_velo: Iso3,
}

impl Localizer<'_> {
    pub fn localize(&self, submap: &Submap) -> Result<Localization> {
        let mut timings = Timings::default();
        let place = timings.time("describe", || {
            self.describer.place(&submap.cloud, Source::Submap)
        })?;
        let ranked = timings.time("retrieve", || self.db.retrieve(&place.query, self.top_k));
        let retrieved = ranked.first().map(|r| r.0);
        let registration = retrieved.map(|j| {
            let r = self
                .registration
                .register(&place, self.db.keypoints(j), self.db.structure(j));
            timings.add("register", r.as_ref().map_or(0.0, |r| r.ms));
            r.map_err(|e| e.to_string())
        });
        let (verdict, world_from_vvelo) = match (retrieved, &registration) {
            (Some(j), Some(Ok(r))) => {
                let v = timings.time("verify", || {
                    let t = &r.target_from_source;
                    self.registration.verdict(&place, self.db.structure(j), t)
                });
                (
                    Some(v),
                    Some(self.db.world_from_velo(j) * r.target_from_source),
                )
            }
            _ => (None, None),
        };
        Ok(Localization {
            ranked,
            retrieved,
            world_from_cam: world_from_vvelo.map(|p| p * self.cam_from_velo.inverse()),
            world_from_vvelo,
            registration,
            verdict,
            place,
            timings,
        })
    }
}

/// The backend for a descriptor kind: classical needs nothing, learned needs weights.
/// `keypoints` overrides the learned model's keypoint count (docs/DESIGN.md, stage 3: 128 by default).
pub fn make_describer(
    kind: DescriptorKind,
    model: Option<&std::path::Path>,
    keypoints: Option<usize>,
) -> Result<Box<dyn Describer>> {
    match (kind, model) {
        (DescriptorKind::ScanContext, _) => Ok(Box::new(Classical::default())),
        (DescriptorKind::Learned, Some(m)) => {
            let learned = Learned::load(m)?;
            Ok(Box::new(match keypoints {
                Some(n) => learned.with_keypoints(n),
                None => learned,
            }))
        }
        (DescriptorKind::Learned, None) => {
            solvr_core::invalid!("learned descriptors need --model WEIGHTS.safetensors")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keypoints_override_caps_the_learned_keypoints() {
        let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../weights/solvr-small.safetensors");
        // Walls on a 40 m square around the sensor: hundreds of stride-8 cells.
        let mut pts = Vec::new();
        for i in 0..400 {
            for k in 0..10 {
                let (s, z) = (-20.0 + 0.1 * i as f32, -1.0 + 0.3 * k as f32);
                pts.extend([[s, 20.0, z], [s, -20.0, z], [20.0, s, z], [-20.0, s, z]]);
            }
        }
        let cloud = PointCloud::new(pts);
        let count = |n: Option<usize>| {
            let d = make_describer(DescriptorKind::Learned, Some(&weights), n).unwrap();
            d.describe(&cloud, Source::Lidar).unwrap().1.xyz.len()
        };
        let (default, few) = (count(None), count(Some(5)));
        assert_eq!(few, 5);
        assert!(default > 5 && default <= 128, "{default}");
        assert!(
            make_describer(DescriptorKind::Learned, None, Some(5)).is_err(),
            "learned descriptors need weights"
        );
    }
}
