//! The map database: one safetensors file (a documented, self-describing layout), written atomically
//! and read through a memory map.
//!
//! Layout, format version 4 (N entries, K keypoints and P structure points in total):
//!
//! | tensor            | dtype | shape              | content                                        |
//! |-------------------|-------|--------------------|------------------------------------------------|
//! | `frame`           | U64   | N                  | frame index of the scan in its sequence        |
//! | `timestamp`       | F64   | N                  | seconds                                        |
//! | `world_from_velo` | F64   | N × 12             | 3×4 row-major `[R | t]`                        |
//! | `global`          | F32   | N × D              | learned global descriptor, or the ring key     |
//! | `scancontext`     | F32   | N × rings·sectors  | only for kind `scancontext`                    |
//! | `kp_offset`       | U64   | N + 1              | entry i owns keypoints `kp_offset[i]..[i+1]`   |
//! | `kp_xyz`          | F32   | K × 3              | keypoints in the scan's LiDAR frame            |
//! | `kp_desc`         | F32   | K × dim            | local descriptors                              |
//! | `kp_sigma`        | F32   | K                  | saliency, absent when the backend has none     |
//! | `st_offset`       | U64   | N + 1              | entry i owns structure points `st_offset[i]..` |
//! | `st_xyz`          | F32   | P × 3              | the scan's non-ground points on a coarse grid  |
//!
//! Structure points serve correspondence-free registration (`solvr_reg::csm`), whatever the
//! descriptors. Older versions are refused with a request to re-index.
//!
//! Metadata: `format = "solvr-map"`, `version = "4"`, `checksum`, `kind`, `describer` (the
//! [`DescriberSpec`] as JSON: kind, weights, keypoint count, so that `solvr localize` describes
//! its queries as the map was described), `name`, `global_dim`, `kp_dim`, `sc_rings`,
//! `sc_sectors`, plus any caller-supplied `meta.*` strings.
//! `checksum` is the CRC-32 of every other metadata pair and every tensor's name, dtype, shape
//! and bytes, in name order: a flipped byte anywhere is refused on load, not used (a flipped
//! pose byte used to move an entry by metres with exit 0). Values are checked too: finite, poses
//! rotations, frames below 2^40.
//! The tensor data is copied out of the map once on load (safetensors does not align tensors, and
//! retrieval wants aligned `f32` rows); the memory map avoids reading the file through a buffer.

use crate::knn::top_k_l2;
use crate::scancontext::{ScanContext, ScanContextConfig};
use solvr_core::{Iso3, Result};
use std::collections::BTreeMap;

pub const FORMAT: &str = "solvr-map";
pub const VERSION: u32 = 4;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DescriptorKind {
    /// ScanContext for retrieval (ring key + column-shift distance); FPFH keypoints for registration.
    ScanContext,
    /// The network's 256-d global descriptor (L2) and its keypoints.
    Learned,
}

/// What describes a map's scans, and so must describe the queries localised against it: the
/// descriptor kind and, for learned descriptors, the weights and the keypoint count (`index`
/// records it; `None`, in a map written without one: the localiser's default).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DescriberSpec {
    pub kind: DescriptorKind,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<usize>,
}

impl DescriberSpec {
    pub fn of_kind(kind: DescriptorKind) -> Self {
        Self {
            kind,
            model: None,
            keypoints: None,
        }
    }
}

impl std::fmt::Display for DescriptorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DescriptorKind::ScanContext => "scancontext",
            DescriptorKind::Learned => "learned",
        })
    }
}

impl std::str::FromStr for DescriptorKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "scancontext" | "sc" => Ok(DescriptorKind::ScanContext),
            "learned" | "net" => Ok(DescriptorKind::Learned),
            o => Err(format!(
                "unknown descriptor kind {o:?} (scancontext|learned)"
            )),
        }
    }
}

pub use solvr_core::{Keypoints, KeypointsRef};

/// Everything stored for one map scan.
#[derive(Clone, Debug)]
pub struct MapEntry {
    pub frame: usize,
    pub timestamp: f64,
    pub world_from_velo: Iso3,
    pub global: Vec<f32>,
    pub scancontext: Option<ScanContext>,
    pub keypoints: Keypoints,
    /// Points for correspondence-free registration, in the scan's LiDAR frame.
    pub structure: Vec<[f32; 3]>,
}

/// What a query brings to retrieval.
#[derive(Clone, Debug)]
pub struct Query {
    /// Learned global descriptor, or the ring key for ScanContext.
    pub global: Vec<f32>,
    pub scancontext: Option<ScanContext>,
}

#[derive(Clone, Debug)]
pub struct MapDb {
    pub describer: DescriberSpec,
    pub name: String,
    pub global_dim: usize,
    pub kp_dim: usize,
    pub sc_rings: usize,
    pub sc_sectors: usize,
    /// Free-form strings kept in the file (model path, configuration).
    pub meta: BTreeMap<String, String>,
    /// Ring-key pre-selection size used by [`MapDb::retrieve`] (not stored).
    pub sc_candidates: usize,
    frames: Vec<usize>,
    timestamps: Vec<f64>,
    poses: Vec<Iso3>,
    globals: Vec<f32>,
    sc: Vec<f32>,
    kp_offset: Vec<usize>,
    kp_xyz: Vec<[f32; 3]>,
    kp_desc: Vec<f32>,
    kp_sigma: Option<Vec<f32>>,
    st_offset: Vec<usize>,
    st_xyz: Vec<[f32; 3]>,
}

impl MapDb {
    pub fn new(kind: DescriptorKind, name: impl Into<String>, sc: &ScanContextConfig) -> Self {
        Self {
            describer: DescriberSpec::of_kind(kind),
            name: name.into(),
            global_dim: 0,
            kp_dim: 0,
            sc_rings: sc.rings,
            sc_sectors: sc.sectors,
            meta: BTreeMap::new(),
            sc_candidates: sc.candidates,
            frames: Vec::new(),
            timestamps: Vec::new(),
            poses: Vec::new(),
            globals: Vec::new(),
            sc: Vec::new(),
            kp_offset: vec![0],
            kp_xyz: Vec::new(),
            kp_desc: Vec::new(),
            kp_sigma: None,
            st_offset: vec![0],
            st_xyz: Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Appends one scan; the first entry fixes the descriptor sizes, later ones must match.
    pub fn push(&mut self, e: MapEntry) -> Result<()> {
        let first = self.is_empty();
        if first {
            self.global_dim = e.global.len();
            self.kp_dim = e.keypoints.dim;
            self.kp_sigma = e.keypoints.sigma.as_ref().map(|_| Vec::new());
        }
        if e.global.len() != self.global_dim {
            solvr_core::invalid!(
                "map entry frame {}: global descriptor has {} values, the map {}",
                e.frame,
                e.global.len(),
                self.global_dim
            );
        }
        let kp = &e.keypoints;
        if kp.dim != self.kp_dim || kp.desc.len() != kp.xyz.len() * kp.dim {
            solvr_core::invalid!(
                "map entry frame {}: {} keypoints with {} descriptor values of dim {} (map dim {})",
                e.frame,
                kp.xyz.len(),
                kp.desc.len(),
                kp.dim,
                self.kp_dim
            );
        }
        if !e.structure.iter().flatten().all(|v| v.is_finite()) {
            solvr_core::invalid!(
                "map entry frame {}: a structure point is not finite",
                e.frame
            );
        }
        if kp.sigma.is_some() != self.kp_sigma.is_some()
            || kp.sigma.as_ref().is_some_and(|s| s.len() != kp.xyz.len())
        {
            solvr_core::invalid!("map entry frame {}: saliency missing or mis-sized", e.frame);
        }
        match (self.describer.kind, &e.scancontext) {
            (DescriptorKind::ScanContext, Some(sc))
                if sc.rings == self.sc_rings && sc.sectors == self.sc_sectors =>
            {
                self.sc.extend_from_slice(&sc.data)
            }
            (DescriptorKind::ScanContext, _) => {
                solvr_core::invalid!(
                    "map entry frame {}: ScanContext {}×{} missing or mis-sized",
                    e.frame,
                    self.sc_rings,
                    self.sc_sectors
                )
            }
            _ => {}
        }
        self.frames.push(e.frame);
        self.timestamps.push(e.timestamp);
        self.poses.push(e.world_from_velo);
        self.globals.extend_from_slice(&e.global);
        self.kp_xyz.extend_from_slice(&kp.xyz);
        self.kp_desc.extend_from_slice(&kp.desc);
        if let (Some(all), Some(s)) = (self.kp_sigma.as_mut(), kp.sigma.as_ref()) {
            all.extend_from_slice(s);
        }
        self.kp_offset.push(self.kp_xyz.len());
        self.st_xyz.extend_from_slice(&e.structure);
        self.st_offset.push(self.st_xyz.len());
        Ok(())
    }

    /// The structure points of entry `i` (for `solvr_reg::csm`).
    pub fn structure(&self, i: usize) -> &[[f32; 3]] {
        &self.st_xyz[self.st_offset[i]..self.st_offset[i + 1]]
    }

    pub fn frame(&self, i: usize) -> usize {
        self.frames[i]
    }
    pub fn timestamp(&self, i: usize) -> f64 {
        self.timestamps[i]
    }
    pub fn world_from_velo(&self, i: usize) -> &Iso3 {
        &self.poses[i]
    }
    pub fn poses(&self) -> &[Iso3] {
        &self.poses
    }
    pub fn global(&self, i: usize) -> &[f32] {
        &self.globals[i * self.global_dim..(i + 1) * self.global_dim]
    }
    pub fn scancontext(&self, i: usize) -> Option<ScanContext> {
        let n = self.sc_rings * self.sc_sectors;
        (self.describer.kind == DescriptorKind::ScanContext).then(|| ScanContext {
            rings: self.sc_rings,
            sectors: self.sc_sectors,
            data: self.sc[i * n..(i + 1) * n].to_vec(),
        })
    }
    /// The keypoints of entry `i`, borrowed from the database's arrays.
    pub fn keypoints(&self, i: usize) -> KeypointsRef<'_> {
        let (a, b) = (self.kp_offset[i], self.kp_offset[i + 1]);
        KeypointsRef {
            xyz: &self.kp_xyz[a..b],
            desc: &self.kp_desc[a * self.kp_dim..b * self.kp_dim],
            dim: self.kp_dim,
            sigma: self.kp_sigma.as_ref().map(|s| &s[a..b]),
        }
    }

    /// The `k` map entries nearest to the query, nearest first, as (entry, distance): L2 of the
    /// global descriptors, or for ScanContext the column-shift distance after ring-key
    /// pre-selection of max(k, `sc_candidates`) entries (`sc_candidates` = 0: all entries).
    pub fn retrieve(&self, q: &Query, k: usize) -> Vec<(usize, f32)> {
        match (self.describer.kind, &q.scancontext) {
            (DescriptorKind::ScanContext, Some(qsc)) => {
                let c = if self.sc_candidates == 0 {
                    self.len()
                } else {
                    self.sc_candidates.max(k)
                };
                let pre = top_k_l2(&self.globals, self.global_dim, &q.global, c);
                let mut scored: Vec<(usize, f32)> = pre
                    .into_iter()
                    .map(|(i, _)| (i, qsc.distance(&self.scancontext(i).expect("sc kind")).0))
                    .collect();
                scored.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                scored.truncate(k);
                scored
            }
            _ => top_k_l2(&self.globals, self.global_dim, &q.global, k),
        }
    }
}

#[path = "db_file.rs"]
mod file;

#[cfg(test)]
#[path = "db_tests.rs"]
mod tests;
