//! The map database: one safetensors file (a documented, self-describing layout), written atomically
//! and read through a memory map.
//!
//! Layout, format version 3 (N entries, K keypoints and P structure points in total):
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
//! Metadata: `format = "solvr-map"`, `version = "3"`, `checksum`, `kind`, `name`, `global_dim`, `kp_dim`,
//! `sc_rings`, `sc_sectors`, plus any caller-supplied `meta.*` strings (e.g. the model file).
//! `checksum` is the CRC-32 of every other metadata pair and every tensor's name, dtype, shape
//! and bytes, in name order: a flipped byte anywhere is refused on load, not used (a flipped
//! pose byte used to move an entry by metres with exit 0). Values are checked too: finite, poses
//! rotations, frames below 2^40.
//! The tensor data is copied out of the map once on load (safetensors does not align tensors, and
//! retrieval wants aligned `f32` rows); the memory map avoids reading the file through a buffer.

use crate::knn::top_k_l2;
use crate::scancontext::{ScanContext, ScanContextConfig};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use solvr_core::{Error, Iso3, Result, se3};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

pub const FORMAT: &str = "solvr-map";
pub const VERSION: u32 = 3;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DescriptorKind {
    /// ScanContext for retrieval (ring key + column-shift distance); FPFH keypoints for registration.
    ScanContext,
    /// The network's 256-d global descriptor (L2) and its keypoints.
    Learned,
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
    pub kind: DescriptorKind,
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
            kind,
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
        match (self.kind, &e.scancontext) {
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
        (self.kind == DescriptorKind::ScanContext).then(|| ScanContext {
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
        match (self.kind, &q.scancontext) {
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

    /// Writes the database atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let n = self.len();
        let frames: Vec<u64> = self.frames.iter().map(|&f| f as u64).collect();
        let offs: Vec<u64> = self.kp_offset.iter().map(|&o| o as u64).collect();
        let poses: Vec<f64> = self.poses.iter().flat_map(se3::iso_to_3x4).collect();
        let xyz: &[f32] = bytemuck::cast_slice(&self.kp_xyz);
        let k = self.kp_xyz.len();
        let st_offs: Vec<u64> = self.st_offset.iter().map(|&o| o as u64).collect();
        let st_xyz: &[f32] = bytemuck::cast_slice(&self.st_xyz);
        fn view<'a>(dt: Dtype, shape: Vec<usize>, bytes: &'a [u8]) -> Result<TensorView<'a>> {
            TensorView::new(dt, shape, bytes)
                .map_err(|e| Error::invalid(format!("internal: tensor layout: {e}")))
        }
        let mut t: Vec<(&str, TensorView<'_>)> = vec![
            (
                "frame",
                view(Dtype::U64, vec![n], bytemuck::cast_slice(&frames))?,
            ),
            (
                "timestamp",
                view(Dtype::F64, vec![n], bytemuck::cast_slice(&self.timestamps))?,
            ),
            (
                "world_from_velo",
                view(Dtype::F64, vec![n, 12], bytemuck::cast_slice(&poses))?,
            ),
            (
                "global",
                view(
                    Dtype::F32,
                    vec![n, self.global_dim],
                    bytemuck::cast_slice(&self.globals),
                )?,
            ),
            (
                "kp_offset",
                view(Dtype::U64, vec![n + 1], bytemuck::cast_slice(&offs))?,
            ),
            (
                "kp_xyz",
                view(Dtype::F32, vec![k, 3], bytemuck::cast_slice(xyz))?,
            ),
            (
                "kp_desc",
                view(
                    Dtype::F32,
                    vec![k, self.kp_dim],
                    bytemuck::cast_slice(&self.kp_desc),
                )?,
            ),
            (
                "st_offset",
                view(Dtype::U64, vec![n + 1], bytemuck::cast_slice(&st_offs))?,
            ),
            (
                "st_xyz",
                view(
                    Dtype::F32,
                    vec![self.st_xyz.len(), 3],
                    bytemuck::cast_slice(st_xyz),
                )?,
            ),
        ];
        if let Some(s) = &self.kp_sigma {
            t.push((
                "kp_sigma",
                view(Dtype::F32, vec![k], bytemuck::cast_slice(s))?,
            ));
        }
        if self.kind == DescriptorKind::ScanContext {
            let shape = vec![n, self.sc_rings * self.sc_sectors];
            t.push((
                "scancontext",
                view(Dtype::F32, shape, bytemuck::cast_slice(&self.sc))?,
            ));
        }
        let mut meta: HashMap<String, String> = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("version".into(), VERSION.to_string());
        meta.insert("kind".into(), self.kind.to_string());
        meta.insert("name".into(), self.name.clone());
        meta.insert("global_dim".into(), self.global_dim.to_string());
        meta.insert("kp_dim".into(), self.kp_dim.to_string());
        meta.insert("sc_rings".into(), self.sc_rings.to_string());
        meta.insert("sc_sectors".into(), self.sc_sectors.to_string());
        for (key, v) in &self.meta {
            meta.insert(format!("meta.{key}"), v.clone());
        }
        t.sort_by(|a, b| a.0.cmp(b.0));
        let views = t
            .iter()
            .map(|(name, v)| (*name, v.dtype(), v.shape(), v.data()));
        meta.insert(
            "checksum".into(),
            format!("{:08x}", content_crc(&meta, views)),
        );
        let bytes = safetensors::serialize(t, Some(meta))
            .map_err(|e| Error::file(path, format!("cannot serialise map: {e}")))?;
        solvr_core::atomic::write_atomic(path, &bytes)
    }

    /// Reads a database written by [`MapDb::save`]; anything else, a truncated or corrupt file or
    /// another format version, is refused with an error naming the file.
    pub fn load(path: &Path) -> Result<MapDb> {
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // SAFETY: the map is only read while `mmap` lives; a concurrent writer would replace the
        // file by rename (atomic writes), which leaves this mapping on the old inode.
        let mmap = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| Error::io(path, e))?;
        let bad = |msg: String| Error::file(path, msg);
        if mmap.len() < 8 {
            return Err(bad(format!(
                "not a solvr map database: {} bytes, truncated",
                mmap.len()
            )));
        }
        let (_, header) = SafeTensors::read_metadata(&mmap).map_err(|e| {
            bad(format!(
                "not a solvr map database (truncated or corrupt: {e})"
            ))
        })?;
        let st = SafeTensors::deserialize(&mmap).map_err(|e| {
            bad(format!(
                "not a solvr map database (truncated or corrupt: {e})"
            ))
        })?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("map database metadata lacks {k:?}")))
        };
        let num = |k: &str| -> Result<usize> {
            get(k)?
                .parse::<usize>()
                .map_err(|_| bad(format!("map database metadata {k:?} is not a number")))
        };
        if get("format")? != FORMAT {
            return Err(bad(format!(
                "not a solvr map database (format {:?})",
                meta["format"]
            )));
        }
        let version = num("version")?;
        if version != VERSION as usize {
            return Err(bad(format!(
                "map database format version {version}, this build reads version {VERSION}; rebuild it with `solvr index`"
            )));
        }
        let mut named = st.tensors();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let views = named
            .iter()
            .map(|(name, v)| (name.as_str(), v.dtype(), v.shape(), v.data()));
        let crc = format!("{:08x}", content_crc(&meta, views));
        if get("checksum")? != crc {
            return Err(bad(format!(
                "corrupt map database: checksum {crc}, the file says {}; rebuild it with `solvr index`",
                meta["checksum"]
            )));
        }
        let kind: DescriptorKind = get("kind")?.parse().map_err(bad)?;
        let global_dim = num("global_dim")?;
        let kp_dim = num("kp_dim")?;
        let sc_rings = num("sc_rings")?;
        let sc_sectors = num("sc_sectors")?;

        // The bytes stay in the map: each tensor is converted once, straight into its rows.
        let tensor = |name: &str, dt: Dtype, cols: Option<usize>| {
            let t = st
                .tensor(name)
                .map_err(|_| bad(format!("map database lacks tensor {name:?}")))?;
            if t.dtype() != dt {
                return Err(bad(format!(
                    "tensor {name:?} has dtype {:?}, expected {dt:?}",
                    t.dtype()
                )));
            }
            let shape = t.shape();
            let ok = match cols {
                None => shape.len() == 1,
                Some(c) => shape.len() == 2 && shape[1] == c,
            };
            if !ok {
                return Err(bad(format!(
                    "tensor {name:?} has shape {shape:?}, expected [_, {cols:?}]"
                )));
            }
            Ok::<(usize, &[u8]), Error>((shape[0], t.data()))
        };
        // Tensors are unaligned in the file; the format is little-endian by definition.
        let f32s = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect()
        };
        let f64s = |b: &[u8]| -> Vec<f64> {
            b.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        };
        let u64s = |b: &[u8]| -> Vec<u64> {
            b.chunks_exact(8)
                .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()
        };

        let (n, frames) = tensor("frame", Dtype::U64, None)?;
        let frames: Vec<usize> = u64s(frames).into_iter().map(|v| v as usize).collect();
        let check_rows = |name: &str, rows: usize, want: usize| -> Result<()> {
            if rows != want {
                return Err(bad(format!(
                    "tensor {name:?} has {rows} rows, expected {want}"
                )));
            }
            Ok(())
        };
        let (r, ts) = tensor("timestamp", Dtype::F64, None)?;
        check_rows("timestamp", r, n)?;
        let (r, poses_raw) = tensor("world_from_velo", Dtype::F64, Some(12))?;
        check_rows("world_from_velo", r, n)?;
        let mut poses = Vec::with_capacity(n);
        for (i, m) in f64s(poses_raw).chunks_exact(12).enumerate() {
            poses.push(se3::iso_from_3x4(m).map_err(|e| bad(format!("pose of entry {i}: {e}")))?);
        }
        let (r, globals) = tensor("global", Dtype::F32, Some(global_dim))?;
        check_rows("global", r, n)?;
        // Per-entry point lists: an offset index (n + 1 rows) into one P × 3 tensor.
        let ragged = |offset: &str, xyz: &str, what: &str| -> Result<(Vec<usize>, Vec<[f32; 3]>)> {
            let (r, offs) = tensor(offset, Dtype::U64, None)?;
            check_rows(offset, r, n + 1)?;
            let offs: Vec<usize> = u64s(offs).into_iter().map(|v| v as usize).collect();
            let (p, data) = tensor(xyz, Dtype::F32, Some(3))?;
            if offs[0] != 0 || offs[n] != p || offs.windows(2).any(|w| w[0] > w[1]) {
                return Err(bad(format!(
                    "tensor {offset:?} is not a monotone index into the {what}"
                )));
            }
            let pts = f32s(data)
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            Ok((offs, pts))
        };
        let (kp_offset, kp_xyz) = ragged("kp_offset", "kp_xyz", "keypoints")?;
        let k = kp_xyz.len();
        let (r, desc) = tensor("kp_desc", Dtype::F32, Some(kp_dim))?;
        check_rows("kp_desc", r, k)?;
        let kp_sigma = match st.tensor("kp_sigma") {
            Ok(_) => {
                let (r, s) = tensor("kp_sigma", Dtype::F32, None)?;
                check_rows("kp_sigma", r, k)?;
                Some(f32s(s))
            }
            Err(_) => None,
        };
        let (st_offset, st_xyz) = ragged("st_offset", "st_xyz", "structure points")?;
        let sc = if kind == DescriptorKind::ScanContext {
            let (r, s) = tensor("scancontext", Dtype::F32, Some(sc_rings * sc_sectors))?;
            check_rows("scancontext", r, n)?;
            f32s(s)
        } else {
            Vec::new()
        };
        let finite32 = |name: &str, v: &[f32]| -> Result<()> {
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(bad(format!(
                    "tensor {name:?} holds a non-finite value at {i}"
                ))),
                None => Ok(()),
            }
        };
        let (globals, kp_desc) = (f32s(globals), f32s(desc));
        finite32("global", &globals)?;
        finite32("kp_desc", &kp_desc)?;
        finite32("kp_xyz", kp_xyz.as_flattened())?;
        finite32("st_xyz", st_xyz.as_flattened())?;
        let timestamps = f64s(ts);
        if let Some(i) = timestamps.iter().position(|t| !t.is_finite()) {
            return Err(bad(format!("timestamp of entry {i} is not finite")));
        }
        if let Some(i) = frames.iter().position(|&f| f >= 1 << 40) {
            return Err(bad(format!(
                "frame of entry {i} is {}, out of range",
                frames[i]
            )));
        }
        let user_meta = meta
            .iter()
            .filter_map(|(k, v)| k.strip_prefix("meta.").map(|k| (k.to_string(), v.clone())))
            .collect();
        Ok(MapDb {
            kind,
            name: get("name")?,
            global_dim,
            kp_dim,
            sc_rings,
            sc_sectors,
            meta: user_meta,
            sc_candidates: ScanContextConfig::default().candidates,
            frames,
            timestamps,
            poses,
            globals,
            sc,
            kp_offset,
            kp_xyz,
            kp_desc,
            kp_sigma,
            st_offset,
            st_xyz,
        })
    }
}

/// The CRC-32 of the metadata (but its `checksum`) and the tensors, in the order given.
fn content_crc<'a>(
    meta: &HashMap<String, String>,
    tensors: impl Iterator<Item = (&'a str, Dtype, &'a [usize], &'a [u8])>,
) -> u32 {
    let mut h = crc32fast::Hasher::new();
    let mut pairs: Vec<_> = meta.iter().filter(|(k, _)| *k != "checksum").collect();
    pairs.sort();
    for (k, v) in pairs {
        for s in [k, v] {
            h.update(&(s.len() as u64).to_le_bytes());
            h.update(s.as_bytes());
        }
    }
    for (name, dtype, shape, data) in tensors {
        h.update(&(name.len() as u64).to_le_bytes());
        h.update(name.as_bytes());
        h.update(format!("{dtype:?}").as_bytes());
        for &d in shape {
            h.update(&(d as u64).to_le_bytes());
        }
        h.update(data);
    }
    h.finalize()
}

#[cfg(test)]
#[path = "db_tests.rs"]
mod tests;
