//! Sparse tensors: integer coordinates with a batch index, a tensor stride, hashed lookup and
//! cached kernel maps (the (input row, output row, kernel offset) pairs a convolution visits).
//!
//! Coordinates are in base-voxel units and, at tensor stride `s`, are multiples of `s`
//! (MinkowskiEngine's convention): the stride-2s parent of `c` is `floor(c / 2s)·2s`.
//! Rows are grouped by batch index in ascending order, which every constructor here preserves,
//! so the rows of cloud `b` are the contiguous range `batch_ranges[b]`.

use candle_core::Tensor;
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use solvr_core::{Result, invalid};
use std::ops::Range;
use std::sync::{Arc, Mutex, OnceLock};

/// (batch, a, b, c): the batch index then three spatial coordinates in base-voxel units.
pub type Coord = [i32; 4];

/// The pairs of one convolution in three groupings: by output row (forward), by input row
/// (gradient of the input) and by kernel offset (gradient of the weights).
#[derive(Debug)]
pub struct Csr {
    /// `ptr[r]..ptr[r + 1]` indexes `pairs` for group `r`.
    pub ptr: Vec<u32>,
    /// (other row, kernel offset) for the by-row groupings; (input row, output row) for by-offset.
    pub pairs: Vec<(u32, u32)>,
}

impl Csr {
    fn group(n_groups: usize, items: impl Iterator<Item = (usize, (u32, u32))> + Clone) -> Csr {
        let mut ptr = vec![0u32; n_groups + 1];
        for (g, _) in items.clone() {
            ptr[g + 1] += 1;
        }
        for g in 0..n_groups {
            ptr[g + 1] += ptr[g];
        }
        let mut fill = ptr.clone();
        let mut pairs = vec![(0u32, 0u32); ptr[n_groups] as usize];
        for (g, p) in items {
            pairs[fill[g] as usize] = p;
            fill[g] += 1;
        }
        Csr { ptr, pairs }
    }

    pub fn group_len(&self, g: usize) -> usize {
        (self.ptr[g + 1] - self.ptr[g]) as usize
    }

    pub fn row(&self, g: usize) -> &[(u32, u32)] {
        &self.pairs[self.ptr[g] as usize..self.ptr[g + 1] as usize]
    }
}

/// A convolution's kernel map. Cheap to transpose (the groupings are shared).
#[derive(Debug, Clone)]
pub struct KernelMap {
    pub n_in: usize,
    pub n_out: usize,
    /// Number of kernel offsets (k³).
    pub volume: usize,
    /// Grouped by output row: (input row, offset).
    pub by_out: Arc<Csr>,
    /// Grouped by input row: (output row, offset).
    pub by_in: Arc<Csr>,
    /// Grouped by offset: (row of `by_k_first`, other row); see [`KernelMap::k_pair`].
    pub by_k: Arc<Csr>,
    /// Whether `by_k` pairs are stored as (output, input) (a transposed map).
    k_swapped: bool,
    /// The pairs regrouped for the register-blocked kernels, built on first use.
    blocked: OnceLock<Arc<BlockedPairs>>,
    /// The transposed map (the backward pass's), built on first use.
    transposed: OnceLock<Arc<KernelMap>>,
}

/// The pairs of a map cut into blocks of consecutive output rows and, inside each block,
/// grouped by kernel offset: a tile of pairs that share W[k] then writes rows of one block,
/// so blocks run in parallel on disjoint slices of the output.
#[derive(Debug)]
pub struct BlockedPairs {
    pub block_rows: usize,
    pub volume: usize,
    /// `ptr[b·volume + k]..ptr[b·volume + k + 1]` indexes `pairs` for block b, offset k.
    ptr: Vec<u32>,
    /// (input row, output row).
    pairs: Vec<(u32, u32)>,
}

impl BlockedPairs {
    fn build(by_out: &Csr, n_out: usize, volume: usize) -> BlockedPairs {
        // Large enough that most (block, offset) groups fill whole tiles, small enough for
        // load balance; the result does not depend on it (each output row is summed in offset
        // order whatever the block).
        let block_rows = n_out.div_ceil(32).max(128);
        let n_blocks = n_out.div_ceil(block_rows);
        let mut ptr = vec![0u32; n_blocks * volume + 1];
        let mut pairs = vec![(0u32, 0u32); by_out.pairs.len()];
        for b in 0..n_blocks {
            let (o0, o1) = (b * block_rows, ((b + 1) * block_rows).min(n_out));
            let base = by_out.ptr[o0];
            let mut count = vec![0u32; volume + 1];
            for &(_, k) in &by_out.pairs[by_out.ptr[o0] as usize..by_out.ptr[o1] as usize] {
                count[k as usize + 1] += 1;
            }
            for k in 0..volume {
                count[k + 1] += count[k];
                ptr[b * volume + k + 1] = base + count[k + 1];
            }
            for o in o0..o1 {
                for &(i, k) in by_out.row(o) {
                    pairs[(base + count[k as usize]) as usize] = (i, o as u32);
                    count[k as usize] += 1;
                }
            }
        }
        BlockedPairs {
            block_rows,
            volume,
            ptr,
            pairs,
        }
    }

    pub fn n_blocks(&self) -> usize {
        (self.ptr.len() - 1) / self.volume
    }

    pub fn pairs(&self, block: usize, k: usize) -> &[(u32, u32)] {
        let g = block * self.volume + k;
        &self.pairs[self.ptr[g] as usize..self.ptr[g + 1] as usize]
    }
}

impl KernelMap {
    /// Builds the groupings from pairs already sorted by output row.
    pub fn from_sorted_pairs(
        n_in: usize,
        n_out: usize,
        volume: usize,
        out_rows: &[u32],
        in_k: &[(u32, u32)],
    ) -> KernelMap {
        let items_out = out_rows.iter().zip(in_k).map(|(&o, &p)| (o as usize, p));
        let by_out = Csr::group(n_out, items_out);
        let items_in = out_rows
            .iter()
            .zip(in_k)
            .map(|(&o, &(i, k))| (i as usize, (o, k)));
        let by_in = Csr::group(n_in, items_in);
        let items_k = out_rows
            .iter()
            .zip(in_k)
            .map(|(&o, &(i, k))| (k as usize, (i, o)));
        let by_k = Csr::group(volume, items_k);
        KernelMap {
            n_in,
            n_out,
            volume,
            by_out: Arc::new(by_out),
            by_in: Arc::new(by_in),
            by_k: Arc::new(by_k),
            k_swapped: false,
            blocked: OnceLock::new(),
            transposed: OnceLock::new(),
        }
    }

    /// The map of the transposed convolution: inputs and outputs swap, offsets stay.
    pub fn transposed(&self) -> KernelMap {
        KernelMap {
            n_in: self.n_out,
            n_out: self.n_in,
            volume: self.volume,
            by_out: self.by_in.clone(),
            by_in: self.by_out.clone(),
            by_k: self.by_k.clone(),
            k_swapped: !self.k_swapped,
            blocked: OnceLock::new(),
            transposed: OnceLock::new(),
        }
    }

    /// [`KernelMap::transposed`], kept with this map so that every backward pass over it (and
    /// every layer sharing it) reuses one copy and its blocked pairs.
    pub fn transposed_shared(&self) -> Arc<KernelMap> {
        self.transposed
            .get_or_init(|| Arc::new(self.transposed()))
            .clone()
    }

    /// The pairs by (output block, offset), for the register-blocked kernels.
    pub fn blocked(&self) -> &BlockedPairs {
        self.blocked
            .get_or_init(|| Arc::new(BlockedPairs::build(&self.by_out, self.n_out, self.volume)))
    }

    /// The (input row, output row) of the `j`-th pair stored under offset `k`.
    #[inline]
    pub fn k_pair(&self, p: (u32, u32)) -> (u32, u32) {
        if self.k_swapped { (p.1, p.0) } else { p }
    }

    pub fn n_pairs(&self) -> usize {
        self.by_out.pairs.len()
    }

    /// Every (input, output, offset) triple, for tests and exports.
    pub fn triples(&self) -> Vec<(u32, u32, u32)> {
        let mut v = Vec::with_capacity(self.n_pairs());
        for o in 0..self.n_out {
            for &(i, k) in self.by_out.row(o) {
                v.push((i, o as u32, k));
            }
        }
        v
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
enum MapKey {
    /// Submanifold convolution with this odd kernel size.
    Sub(u32),
    /// Kernel-2 stride-2 convolution onto the coarser set.
    Down,
    /// Kernel-3 stride-2 convolution onto the same coarser set.
    Down3,
}

/// An immutable set of active sites at one tensor stride, with its hash index and caches.
pub struct CoordSet {
    pub coords: Vec<Coord>,
    pub stride: i32,
    pub batch_ranges: Vec<Range<usize>>,
    index: FxHashMap<Coord, u32>,
    maps: Mutex<FxHashMap<MapKey, Arc<KernelMap>>>,
    coarser: OnceLock<Arc<CoordSet>>,
}

impl std::fmt::Debug for CoordSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CoordSet")
            .field("len", &self.coords.len())
            .field("stride", &self.stride)
            .field("batch_size", &self.batch_ranges.len())
            .finish()
    }
}

impl CoordSet {
    /// `coords` must be unique, grouped by ascending batch index in `0..batch_size`, and
    /// multiples of `stride`.
    pub fn new(coords: Vec<Coord>, stride: i32, batch_size: usize) -> Result<CoordSet> {
        if stride < 1 {
            invalid!("tensor stride {stride} must be ≥ 1");
        }
        let mut batch_ranges = vec![0..0; batch_size];
        let mut index = FxHashMap::default();
        index.reserve(coords.len());
        let mut prev_b = 0i32;
        for (row, c) in coords.iter().enumerate() {
            let b = c[0];
            if b < prev_b || b as usize >= batch_size || b < 0 {
                invalid!("coordinate row {row}: batch index {b} out of order or ≥ {batch_size}");
            }
            if c[1..].iter().any(|v| v.rem_euclid(stride) != 0) {
                invalid!("coordinate row {row}: {c:?} is not a multiple of stride {stride}");
            }
            if index.insert(*c, row as u32).is_some() {
                invalid!("coordinate row {row}: {c:?} appears twice");
            }
            prev_b = b;
        }
        let mut start = 0;
        for (b, range) in batch_ranges.iter_mut().enumerate() {
            let end = start
                + coords[start..]
                    .iter()
                    .take_while(|c| c[0] as usize == b)
                    .count();
            *range = start..end;
            start = end;
        }
        Ok(CoordSet {
            coords,
            stride,
            batch_ranges,
            index,
            maps: Mutex::new(FxHashMap::default()),
            coarser: OnceLock::new(),
        })
    }

    pub fn len(&self) -> usize {
        self.coords.len()
    }

    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    pub fn batch_size(&self) -> usize {
        self.batch_ranges.len()
    }

    pub fn lookup(&self, c: &Coord) -> Option<u32> {
        self.index.get(c).copied()
    }

    /// The batch index of every row, as a u32 tensor (for per-cloud pooling).
    pub fn batch_index(&self) -> Vec<u32> {
        self.coords.iter().map(|c| c[0] as u32).collect()
    }

    fn cached_map(&self, key: &MapKey) -> Option<Arc<KernelMap>> {
        self.maps
            .lock()
            .expect("kernel map cache")
            .get(key)
            .cloned()
    }

    fn cache_map(&self, key: MapKey, map: &Arc<KernelMap>) {
        self.maps
            .lock()
            .expect("kernel map cache")
            .insert(key, map.clone());
    }

    /// The kernel map of the submanifold convolution of odd size `k` (output set = input set).
    /// Offsets are enumerated with the last axis fastest, from −(k−1)/2 to +(k−1)/2.
    pub fn submanifold_map(&self, k: u32) -> Result<Arc<KernelMap>> {
        if k.is_multiple_of(2) {
            invalid!("submanifold kernel size {k} must be odd");
        }
        let key = MapKey::Sub(k);
        if let Some(m) = self.cached_map(&key) {
            return Ok(m);
        }
        let half = (k as i32 - 1) / 2;
        let offsets: Vec<[i32; 3]> = (-half..=half)
            .flat_map(|a| (-half..=half).flat_map(move |b| (-half..=half).map(move |c| [a, b, c])))
            .collect();
        let s = self.stride;
        let rows_per_chunk = 2048;
        let chunks: Vec<(Vec<u32>, Vec<(u32, u32)>)> = self
            .coords
            .par_chunks(rows_per_chunk)
            .enumerate()
            .map(|(ci, chunk)| {
                let mut out_rows = Vec::new();
                let mut in_k = Vec::new();
                for (j, c) in chunk.iter().enumerate() {
                    let o = (ci * rows_per_chunk + j) as u32;
                    for (kk, d) in offsets.iter().enumerate() {
                        let n = [c[0], c[1] + d[0] * s, c[2] + d[1] * s, c[3] + d[2] * s];
                        if let Some(&i) = self.index.get(&n) {
                            out_rows.push(o);
                            in_k.push((i, kk as u32));
                        }
                    }
                }
                (out_rows, in_k)
            })
            .collect();
        let mut out_rows = Vec::new();
        let mut in_k = Vec::new();
        for (o, p) in chunks {
            out_rows.extend(o);
            in_k.extend(p);
        }
        let map = Arc::new(KernelMap::from_sorted_pairs(
            self.len(),
            self.len(),
            offsets.len(),
            &out_rows,
            &in_k,
        ));
        self.cache_map(key, &map);
        Ok(map)
    }

    /// The stride-2s set (parents in order of first appearance, so batches stay grouped) and
    /// the kernel-2 stride-2 map from this set onto it. Offset index = 4·da + 2·db + dc with
    /// d = (child − parent)/s ∈ {0, 1}³.
    pub fn downsample(&self) -> (Arc<CoordSet>, Arc<KernelMap>) {
        let coarse = self
            .coarser
            .get_or_init(|| {
                let s2 = self.stride * 2;
                let mut seen = FxHashMap::default();
                let mut parents = Vec::new();
                for c in &self.coords {
                    let p = parent(c, s2);
                    seen.entry(p).or_insert_with(|| {
                        parents.push(p);
                    });
                }
                let bs = self.batch_size();
                Arc::new(CoordSet::new(parents, s2, bs).expect("parents of a valid set are valid"))
            })
            .clone();
        let key = MapKey::Down;
        if let Some(m) = self.cached_map(&key) {
            return (coarse, m);
        }
        let s = self.stride;
        let mut triples: Vec<(u32, u32, u32)> = self
            .coords
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let p = parent(c, 2 * s);
                let o = coarse.lookup(&p).expect("parent present");
                let d = [(c[1] - p[1]) / s, (c[2] - p[2]) / s, (c[3] - p[3]) / s];
                (o, i as u32, (d[0] * 4 + d[1] * 2 + d[2]) as u32)
            })
            .collect();
        triples.sort_unstable();
        let out_rows: Vec<u32> = triples.iter().map(|t| t.0).collect();
        let in_k: Vec<(u32, u32)> = triples.iter().map(|t| (t.1, t.2)).collect();
        let map = Arc::new(KernelMap::from_sorted_pairs(
            self.len(),
            coarse.len(),
            8,
            &out_rows,
            &in_k,
        ));
        self.cache_map(key, &map);
        (coarse, map)
    }
}

impl CoordSet {
    /// The kernel-3 stride-2 map onto the same coarser set as [`CoordSet::downsample`]: coarse
    /// site p (stride 2s) gathers the fine sites p + d·s, d ∈ {−1, 0, 1}³ (offset index
    /// 9·(da+1) + 3·(db+1) + (dc+1), MinkowskiEngine's convention). The windows overlap by one
    /// fine site per axis, so a shift of the input by one fine site changes the coarse features
    /// smoothly instead of regrouping the children (the kernel-2 map aliases).
    pub fn downsample3(&self) -> (Arc<CoordSet>, Arc<KernelMap>) {
        let (coarse, _) = self.downsample();
        let key = MapKey::Down3;
        if let Some(m) = self.cached_map(&key) {
            return (coarse, m);
        }
        let s = self.stride;
        let offsets: Vec<[i32; 3]> = (-1..=1)
            .flat_map(|a| (-1..=1).flat_map(move |b| (-1..=1).map(move |c| [a, b, c])))
            .collect();
        let mut out_rows = Vec::new();
        let mut in_k = Vec::new();
        for (o, p) in coarse.coords.iter().enumerate() {
            for (kk, d) in offsets.iter().enumerate() {
                let n = [p[0], p[1] + d[0] * s, p[2] + d[1] * s, p[3] + d[2] * s];
                if let Some(i) = self.lookup(&n) {
                    out_rows.push(o as u32);
                    in_k.push((i, kk as u32));
                }
            }
        }
        let map = Arc::new(KernelMap::from_sorted_pairs(
            self.len(),
            coarse.len(),
            offsets.len(),
            &out_rows,
            &in_k,
        ));
        self.cache_map(key, &map);
        (coarse, map)
    }
}

fn parent(c: &Coord, s2: i32) -> Coord {
    [
        c[0],
        c[1].div_euclid(s2) * s2,
        c[2].div_euclid(s2) * s2,
        c[3].div_euclid(s2) * s2,
    ]
}

/// Features on a coordinate set: `feats` is N×C.
#[derive(Clone, Debug)]
pub struct SparseTensor {
    pub coords: Arc<CoordSet>,
    pub feats: Tensor,
}

impl SparseTensor {
    pub fn new(coords: Arc<CoordSet>, feats: Tensor) -> Result<SparseTensor> {
        let n = feats.dims().first().copied().unwrap_or(0);
        if feats.rank() != 2 || n != coords.len() {
            invalid!(
                "features of shape {:?} do not match {} coordinates",
                feats.dims(),
                coords.len()
            );
        }
        Ok(SparseTensor { coords, feats })
    }

    pub fn with_feats(&self, feats: Tensor) -> SparseTensor {
        SparseTensor {
            coords: self.coords.clone(),
            feats,
        }
    }

    pub fn channels(&self) -> usize {
        self.feats.dims()[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(coords: &[Coord], s: i32, b: usize) -> CoordSet {
        CoordSet::new(coords.to_vec(), s, b).unwrap()
    }

    #[test]
    fn rejects_bad_coordinates() {
        assert!(CoordSet::new(vec![[0, 1, 0, 0]], 2, 1).is_err());
        assert!(CoordSet::new(vec![[0, 0, 0, 0], [0, 0, 0, 0]], 1, 1).is_err());
        assert!(CoordSet::new(vec![[1, 0, 0, 0], [0, 0, 0, 0]], 1, 2).is_err());
        assert!(CoordSet::new(vec![[2, 0, 0, 0]], 1, 2).is_err());
    }

    #[test]
    fn downsample_creates_floor_parents_per_batch() {
        let s = set(
            &[
                [0, 0, 0, 0],
                [0, 1, 1, 1],
                [0, -1, 0, 0],
                [0, 2, 0, -3],
                [1, 0, 0, 0],
            ],
            1,
            2,
        );
        let (c, map) = s.downsample();
        assert_eq!(c.stride, 2);
        assert_eq!(
            c.coords,
            vec![[0, 0, 0, 0], [0, -2, 0, 0], [0, 2, 0, -4], [1, 0, 0, 0]]
        );
        assert_eq!(c.batch_ranges, vec![0..3, 3..4]);
        let mut t = map.triples();
        t.sort();
        // (input, output, offset): [0,1,1,1] is offset 7 of parent 0, [0,2,0,-3] → d=(0,0,1).
        assert_eq!(
            t,
            vec![(0, 0, 0), (1, 0, 7), (2, 1, 4), (3, 2, 1), (4, 3, 0)]
        );
        let (c2, _) = s.downsample();
        assert!(Arc::ptr_eq(&c, &c2), "the coarser set is cached");
        // Kernel 3: the same coarse set; [0,-1,0,0] now also feeds parent 0 (d = (−1,0,0),
        // offset 4) besides its own parent (d = (1,0,0), offset 22); batches never mix.
        let (c3, map3) = s.downsample3();
        assert!(Arc::ptr_eq(&c, &c3));
        let mut t = map3.triples();
        t.sort();
        assert_eq!(
            t,
            vec![
                (0, 0, 13),
                (1, 0, 26),
                (2, 0, 4),
                (2, 1, 22),
                (3, 2, 14),
                (4, 3, 13)
            ]
        );
    }

    #[test]
    fn submanifold_map_finds_neighbours() {
        let s = set(
            &[[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 3], [1, 0, 0, 1]],
            1,
            2,
        );
        let m = s.submanifold_map(3).unwrap();
        // Centre offset is 13; (0,0,+1) is 14; batches never mix.
        let mut t = m.triples();
        t.sort();
        assert_eq!(
            t,
            vec![
                (0, 0, 13),
                (0, 1, 12),
                (1, 0, 14),
                (1, 1, 13),
                (2, 2, 13),
                (3, 3, 13)
            ]
        );
        let tr = m.transposed();
        assert_eq!(tr.by_out.row(0), m.by_in.row(0));
        assert!(Arc::ptr_eq(&m, &s.submanifold_map(3).unwrap()));
    }
}
