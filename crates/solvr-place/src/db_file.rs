//! The map database's file: reading and writing the layout documented in `db.rs`, the
//! checksum, and every check a file must pass before its values are used.

use super::{DescriberSpec, DescriptorKind, FORMAT, MapDb, VERSION};
use crate::scancontext::ScanContextConfig;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use solvr_core::{Error, Result, se3};
use std::collections::HashMap;
use std::path::Path;

impl MapDb {
    /// Writes the database atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let n = self.len();
        let frames: Vec<u64> = self.frames.iter().map(|&f| f as u64).collect();
        let offs: Vec<u64> = self.kp_offset.iter().map(|&o| o as u64).collect();
        let poses: Vec<f64> = self.poses.iter().flat_map(se3::iso_to_3x4).collect();
        let k = self.kp_xyz.len();
        let st_offs: Vec<u64> = self.st_offset.iter().map(|&o| o as u64).collect();
        let mut t: Vec<(&str, TensorView<'_>)> = vec![
            ("frame", view(Dtype::U64, vec![n], cast(&frames))?),
            (
                "timestamp",
                view(Dtype::F64, vec![n], cast(&self.timestamps))?,
            ),
            (
                "world_from_velo",
                view(Dtype::F64, vec![n, 12], cast(&poses))?,
            ),
            (
                "global",
                view(Dtype::F32, vec![n, self.global_dim], cast(&self.globals))?,
            ),
            ("kp_offset", view(Dtype::U64, vec![n + 1], cast(&offs))?),
            (
                "kp_xyz",
                view(Dtype::F32, vec![k, 3], cast(self.kp_xyz.as_flattened()))?,
            ),
            (
                "kp_desc",
                view(Dtype::F32, vec![k, self.kp_dim], cast(&self.kp_desc))?,
            ),
            ("st_offset", view(Dtype::U64, vec![n + 1], cast(&st_offs))?),
            (
                "st_xyz",
                view(
                    Dtype::F32,
                    vec![self.st_xyz.len(), 3],
                    cast(self.st_xyz.as_flattened()),
                )?,
            ),
        ];
        if let Some(s) = &self.kp_sigma {
            t.push(("kp_sigma", view(Dtype::F32, vec![k], cast(s))?));
        }
        if self.describer.kind == DescriptorKind::ScanContext {
            let shape = vec![n, self.sc_rings * self.sc_sectors];
            t.push(("scancontext", view(Dtype::F32, shape, cast(&self.sc))?));
        }
        let mut meta = self.file_metadata();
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

    /// The metadata strings of the file, but its checksum.
    fn file_metadata(&self) -> HashMap<String, String> {
        let mut meta: HashMap<String, String> = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("version".into(), VERSION.to_string());
        meta.insert("kind".into(), self.describer.kind.to_string());
        meta.insert(
            "describer".into(),
            serde_json::to_string(&self.describer).expect("a describer spec serialises"),
        );
        meta.insert("name".into(), self.name.clone());
        meta.insert("global_dim".into(), self.global_dim.to_string());
        meta.insert("kp_dim".into(), self.kp_dim.to_string());
        meta.insert("sc_rings".into(), self.sc_rings.to_string());
        meta.insert("sc_sectors".into(), self.sc_sectors.to_string());
        for (key, v) in &self.meta {
            meta.insert(format!("meta.{key}"), v.clone());
        }
        meta
    }

    /// Reads a database written by [`MapDb::save`]; anything else, a truncated or corrupt file or
    /// another format version, is refused with an error naming the file.
    pub fn load(path: &Path) -> Result<MapDb> {
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // SAFETY: the map is only read while `mmap` lives; a concurrent writer would replace the
        // file by rename (atomic writes), which leaves this mapping on the old inode.
        let mmap = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| Error::io(path, e))?;
        let file = File::open(path, &mmap)?;
        file.check_checksum()?;
        file.read()
    }
}

fn view<'a>(dt: Dtype, shape: Vec<usize>, bytes: &'a [u8]) -> Result<TensorView<'a>> {
    TensorView::new(dt, shape, bytes)
        .map_err(|e| Error::invalid(format!("internal: tensor layout: {e}")))
}

fn cast<T: bytemuck::Pod>(v: &[T]) -> &[u8] {
    bytemuck::cast_slice(v)
}

/// An opened map file whose header and format version have been checked.
struct File<'a> {
    path: &'a Path,
    st: SafeTensors<'a>,
    meta: HashMap<String, String>,
}

impl<'a> File<'a> {
    fn open(path: &'a Path, bytes: &'a [u8]) -> Result<File<'a>> {
        let bad = |msg: String| Error::file(path, msg);
        if bytes.len() < 8 {
            return Err(bad(format!(
                "not a solvr map database: {} bytes, truncated",
                bytes.len()
            )));
        }
        let corrupt = |e: safetensors::SafeTensorError| {
            bad(format!(
                "not a solvr map database (truncated or corrupt: {e})"
            ))
        };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
        let st = SafeTensors::deserialize(bytes).map_err(corrupt)?;
        let file = File {
            path,
            st,
            meta: header.metadata().clone().unwrap_or_default(),
        };
        if file.get("format")? != FORMAT {
            return Err(file.bad(format!(
                "not a solvr map database (format {:?})",
                file.meta["format"]
            )));
        }
        let version = file.num("version")?;
        if version != VERSION as usize {
            return Err(file.bad(format!(
                "map database format version {version}, this build reads version {VERSION}; rebuild it with `solvr index`"
            )));
        }
        Ok(file)
    }

    fn bad(&self, msg: String) -> Error {
        Error::file(self.path, msg)
    }

    fn get(&self, k: &str) -> Result<String> {
        self.meta
            .get(k)
            .cloned()
            .ok_or_else(|| self.bad(format!("map database metadata lacks {k:?}")))
    }

    fn num(&self, k: &str) -> Result<usize> {
        self.get(k)?
            .parse::<usize>()
            .map_err(|_| self.bad(format!("map database metadata {k:?} is not a number")))
    }

    fn check_checksum(&self) -> Result<()> {
        let mut named = self.st.tensors();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let views = named
            .iter()
            .map(|(name, v)| (name.as_str(), v.dtype(), v.shape(), v.data()));
        let crc = format!("{:08x}", content_crc(&self.meta, views));
        if self.get("checksum")? != crc {
            return Err(self.bad(format!(
                "corrupt map database: checksum {crc}, the file says {}; rebuild it with `solvr index`",
                self.meta["checksum"]
            )));
        }
        Ok(())
    }

    /// A tensor's rows and bytes, after its dtype and shape (`cols`: `None` for a vector).
    /// The bytes stay in the map: each tensor is converted once, straight into its rows.
    fn tensor(&self, name: &str, dt: Dtype, cols: Option<usize>) -> Result<(usize, &'a [u8])> {
        let t = self
            .st
            .tensor(name)
            .map_err(|_| self.bad(format!("map database lacks tensor {name:?}")))?;
        if t.dtype() != dt {
            return Err(self.bad(format!(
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
            return Err(self.bad(format!(
                "tensor {name:?} has shape {shape:?}, expected [_, {cols:?}]"
            )));
        }
        Ok((shape[0], t.data()))
    }

    /// [`tensor`](Self::tensor) with exactly `rows` rows.
    fn rows(&self, name: &str, dt: Dtype, cols: Option<usize>, rows: usize) -> Result<&'a [u8]> {
        let (r, data) = self.tensor(name, dt, cols)?;
        if r != rows {
            return Err(self.bad(format!("tensor {name:?} has {r} rows, expected {rows}")));
        }
        Ok(data)
    }

    /// Per-entry point lists: an offset index (n + 1 rows) into one P × 3 tensor.
    fn ragged(&self, offset: &str, xyz: &str, what: &str, n: usize) -> Result<Ragged> {
        let offs = self.rows(offset, Dtype::U64, None, n + 1)?;
        let offs: Vec<usize> = u64s(offs).into_iter().map(|v| v as usize).collect();
        let (p, data) = self.tensor(xyz, Dtype::F32, Some(3))?;
        if offs[0] != 0 || offs[n] != p || offs.windows(2).any(|w| w[0] > w[1]) {
            return Err(self.bad(format!(
                "tensor {offset:?} is not a monotone index into the {what}"
            )));
        }
        let flat = f32s(data);
        self.finite(xyz, &flat)?;
        let pts = flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        Ok((offs, pts))
    }

    fn finite(&self, name: &str, v: &[f32]) -> Result<()> {
        match v.iter().position(|x| !x.is_finite()) {
            Some(i) => Err(self.bad(format!("tensor {name:?} holds a non-finite value at {i}"))),
            None => Ok(()),
        }
    }

    /// The entries' frames, timestamps and poses, each checked.
    fn entries(&self) -> Result<(Vec<usize>, Vec<f64>, Vec<solvr_core::Iso3>)> {
        let (n, frames) = self.tensor("frame", Dtype::U64, None)?;
        let frames: Vec<usize> = u64s(frames).into_iter().map(|v| v as usize).collect();
        if let Some(i) = frames.iter().position(|&f| f >= 1 << 40) {
            return Err(self.bad(format!("frame of entry {i} is {}, out of range", frames[i])));
        }
        let timestamps = f64s(self.rows("timestamp", Dtype::F64, None, n)?);
        if let Some(i) = timestamps.iter().position(|t| !t.is_finite()) {
            return Err(self.bad(format!("timestamp of entry {i} is not finite")));
        }
        let raw = f64s(self.rows("world_from_velo", Dtype::F64, Some(12), n)?);
        let mut poses = Vec::with_capacity(n);
        for (i, m) in raw.chunks_exact(12).enumerate() {
            poses.push(
                se3::iso_from_3x4(m).map_err(|e| self.bad(format!("pose of entry {i}: {e}")))?,
            );
        }
        Ok((frames, timestamps, poses))
    }

    /// A float tensor of `rows` × `cols` whose values are all finite.
    fn finite_rows(&self, name: &str, cols: Option<usize>, rows: usize) -> Result<Vec<f32>> {
        let v = f32s(self.rows(name, Dtype::F32, cols, rows)?);
        self.finite(name, &v)?;
        Ok(v)
    }

    fn read(&self) -> Result<MapDb> {
        let kind: DescriptorKind = self.get("kind")?.parse().map_err(|e| self.bad(e))?;
        let describer: DescriberSpec = serde_json::from_str(&self.get("describer")?)
            .map_err(|e| self.bad(format!("map database metadata \"describer\": {e}")))?;
        if describer.kind != kind {
            return Err(self.bad(format!(
                "map database metadata disagree: kind {kind}, describer {}",
                describer.kind
            )));
        }
        let global_dim = self.num("global_dim")?;
        let kp_dim = self.num("kp_dim")?;
        let (sc_rings, sc_sectors) = (self.num("sc_rings")?, self.num("sc_sectors")?);
        let (frames, timestamps, poses) = self.entries()?;
        let n = frames.len();
        let globals = self.finite_rows("global", Some(global_dim), n)?;
        let (kp_offset, kp_xyz) = self.ragged("kp_offset", "kp_xyz", "keypoints", n)?;
        let k = kp_xyz.len();
        let kp_desc = self.finite_rows("kp_desc", Some(kp_dim), k)?;
        let kp_sigma = match self.st.tensor("kp_sigma") {
            Ok(_) => Some(f32s(self.rows("kp_sigma", Dtype::F32, None, k)?)),
            Err(_) => None,
        };
        let (st_offset, st_xyz) = self.ragged("st_offset", "st_xyz", "structure points", n)?;
        let sc = if kind == DescriptorKind::ScanContext {
            f32s(self.rows("scancontext", Dtype::F32, Some(sc_rings * sc_sectors), n)?)
        } else {
            Vec::new()
        };
        let meta = self
            .meta
            .iter()
            .filter_map(|(k, v)| k.strip_prefix("meta.").map(|k| (k.to_string(), v.clone())))
            .collect();
        Ok(MapDb {
            describer,
            name: self.get("name")?,
            global_dim,
            kp_dim,
            sc_rings,
            sc_sectors,
            meta,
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

type Ragged = (Vec<usize>, Vec<[f32; 3]>);

// Tensors are unaligned in the file; the format is little-endian by definition.
fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

fn f64s(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

fn u64s(b: &[u8]) -> Vec<u64> {
    b.chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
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
