//! The descriptors behind one trait: whatever describes a cloud, retrieval and registration see
//! the same [`Place`].

use serde::{Deserialize, Serialize};
use solvr_core::{PointCloud, Result};
use solvr_net::Branch;
use solvr_place::{DescriptorKind, Keypoints, MapDb, Query, ScanContext, ScanContextConfig};
use solvr_reg::CsmConfig;
use solvr_reg::fpfh::FpfhConfig;
use solvr_submap::SubmapConfig;

/// What retrieval and registration need of one cloud.
#[derive(Clone, Debug)]
pub struct Place {
    pub query: Query,
    pub keypoints: Keypoints,
    /// Non-ground points on a coarse grid, for correspondence-free registration (csm); the same
    /// whatever the descriptors.
    pub structure: Vec<[f32; 3]>,
}

/// One cloud's descriptors, whichever backend makes them: the map and its queries must be
/// described by the same one, so the kind is stored with the map.
pub trait Describer: Send + Sync {
    fn kind(&self) -> DescriptorKind;
    /// How the clouds this describer was trained on were made (learned weights carry it):
    /// the submaps it is given should be made the same way.
    fn recipe(&self) -> Option<&solvr_net::InputRecipe> {
        None
    }
    /// The submaps to give this describer in `mode`: `base` with the window and fusion voxel
    /// of its recipe when it has one; `window` overrides either.
    fn submap_config(
        &self,
        base: &SubmapConfig,
        mode: solvr_submap::Mode,
        window: Option<usize>,
    ) -> SubmapConfig {
        let mut cfg = SubmapConfig {
            mode,
            ..base.clone()
        };
        if let Some(r) = self.recipe() {
            cfg.window = r.window;
            cfg.voxel = r.fusion_voxel;
        }
        if let Some(w) = window {
            cfg.window = w;
        }
        cfg
    }
    /// The ScanContext layout of the descriptions, when they are ScanContexts (the map database
    /// stores it).
    fn scancontext(&self) -> Option<&ScanContextConfig> {
        None
    }
    /// Refuses a map whose scans were described otherwise than this describer describes
    /// queries (another kind, another ScanContext layout): retrieval would compare
    /// incomparable descriptors.
    fn check_map(&self, db: &MapDb) -> Result<()> {
        if db.describer.kind != self.kind() {
            solvr_core::invalid!(
                "the map holds {} descriptors, the queries would be {}",
                db.describer.kind,
                self.kind()
            );
        }
        if let Some(sc) = self.scancontext()
            && (sc.rings, sc.sectors) != (db.sc_rings, db.sc_sectors)
        {
            solvr_core::invalid!(
                "indexed with ScanContext {}×{}, the settings give {}×{}: give localize the settings file index was given",
                db.sc_rings,
                db.sc_sectors,
                sc.rings,
                sc.sectors
            );
        }
        Ok(())
    }
    /// One line for the user: which descriptors these are.
    fn describe_self(&self) -> String;
    /// The global descriptor and keypoints of one cloud.
    fn describe(&self, cloud: &PointCloud, branch: Branch) -> Result<(Query, Keypoints)>;
    /// Everything retrieval and registration need of one cloud: the description, plus the
    /// structure points csm registers, which are the same whatever the descriptors.
    fn place(&self, cloud: &PointCloud, branch: Branch) -> Result<Place> {
        let (query, keypoints) = self.describe(cloud, branch)?;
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
    fn scancontext(&self) -> Option<&ScanContextConfig> {
        Some(&self.scancontext)
    }
    fn describe_self(&self) -> String {
        let crop = match self.submap_elevation_deg {
            Some([lo, hi]) => format!(", submaps cropped to {lo}°..{hi}° elevation"),
            None => ", whole submaps".into(),
        };
        let sc = &self.scancontext;
        format!(
            "classical: ScanContext ({} rings × {} sectors, {} m) + FPFH keypoints{crop}",
            sc.rings, sc.sectors, sc.max_range
        )
    }
    fn describe(&self, cloud: &PointCloud, branch: Branch) -> Result<(Query, Keypoints)> {
        let cropped;
        let cloud = match (branch, self.submap_elevation_deg) {
            (Branch::Submap, Some(fov)) => {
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
    fn describe(&self, cloud: &PointCloud, branch: Branch) -> Result<(Query, Keypoints)> {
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

/// Learned keypoints kept per cloud unless told otherwise, the most salient first: twice the
/// 128 the weights' local losses trained on. With every pose judged by the structure's fit,
/// more keypoints give the true pose more matches to be found by: on the selection towns
/// 128 / 192 / 256 / 384 register 45.9 / 49.7 / 52.0 / 52.3 % of the cross-modal
/// Comprehensive pairs (docs/DESIGN.md, "Hypotheses").
pub const LEARNED_KEYPOINTS: usize = 256;

/// The backend for a descriptor kind: classical (with `classical`'s settings) needs nothing,
/// learned needs weights and keeps `keypoints` per cloud ([`LEARNED_KEYPOINTS`] if `None`).
pub fn make_describer(
    kind: DescriptorKind,
    model: Option<&std::path::Path>,
    keypoints: Option<usize>,
    classical: &Classical,
) -> Result<Box<dyn Describer>> {
    match (kind, model) {
        (DescriptorKind::ScanContext, _) => Ok(Box::new(classical.clone())),
        (DescriptorKind::Learned, Some(m)) => {
            let n = keypoints.unwrap_or(LEARNED_KEYPOINTS);
            Ok(Box::new(Learned::load(m)?.with_keypoints(n)))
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
    fn a_map_of_another_scancontext_layout_is_refused() {
        let default = Classical::default();
        let db = MapDb::new(DescriptorKind::ScanContext, "m", &default.scancontext);
        default.check_map(&db).unwrap();
        let mut fewer = Classical::default();
        fewer.scancontext.rings = 10;
        let e = fewer.check_map(&db).unwrap_err().to_string();
        assert!(e.contains("20×60") && e.contains("10×60"), "{e}");
        let learned = MapDb::new(DescriptorKind::Learned, "m", &default.scancontext);
        assert!(default.check_map(&learned).is_err());
    }

    #[test]
    fn learned_keypoints_default_to_the_products_count_and_follow_the_override() {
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
            let d = make_describer(
                DescriptorKind::Learned,
                Some(&weights),
                n,
                &Classical::default(),
            )
            .unwrap();
            d.describe(&cloud, Branch::Lidar).unwrap().1.xyz.len()
        };
        let (default, few) = (count(None), count(Some(5)));
        assert_eq!(few, 5);
        // More than the 128 the weights were trained with: the product's own default.
        assert!(default > 128 && default <= LEARNED_KEYPOINTS, "{default}");
        assert!(
            make_describer(
                DescriptorKind::Learned,
                None,
                Some(5),
                &Classical::default()
            )
            .is_err(),
            "learned descriptors need weights"
        );
    }
}
