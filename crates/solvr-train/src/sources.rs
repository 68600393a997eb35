//! Training sets from the pipeline's own data: simulated towns (solvr-sim) and KITTI-format
//! sequences (solvr-io), cached on disk.
//!
//! A set holds the *same* clouds localisation sees: anchors are complete submaps fused from
//! SGM depth exactly as `solvr eval` fuses them (solvr-stereo → solvr-submap, one shared
//! [`SubmapConfig`]); candidates are the LiDAR scans, kept one per `scan_spacing_m` of travel.
//! A simulated town contributes both of its runs (mapping and query) to both sides, in the
//! town's one world frame, so revisits from the other run are in the tuples.
//!
//! The cache (`<cache>/sets/<name>-<hash>/`) is plain KITTI: `scans/NNNNNN.bin` + `scans.txt`
//! (`world_from_velo`, KITTI pose lines) and `submaps/…` + `submaps.txt` (`world_from_vvelo`);
//! the hash covers the source, this config, the matcher's and fusion's configs and what this
//! build of the simulator, matcher and fusion makes of a tiny town ([`code_fingerprint`]), so a
//! changed default or a changed algorithm rebuilds. A folder is written under a temporary name
//! and renamed when complete.

use crate::dataset::{Drives, PosedCloud, TrainSet};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result};
use solvr_io::Sequence;
use solvr_localize::SubmapStream;
use solvr_net::{Branch, InputRecipe};
use solvr_stereo::{DepthEstimator, Sgm, SgmConfig};
use solvr_submap::{Mode, SubmapConfig};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SourceConfig {
    /// Blocks along x of each simulated town (the demo's default town has 3).
    pub sim_blocks: usize,
    /// Blocks along y; unset, the town is square. `solvr simulate`'s towns are 4 × 3. Left
    /// out of the cache key when unset, so square towns keep their caches.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sim_blocks_y: Option<usize>,
    /// Frames of each simulated run (mapping and query).
    pub sim_frames: usize,
    /// Partial submaps per complete submap (odd); `solvr demo` uses 3.
    pub window: usize,
    pub mode: Mode,
    /// A scan is kept when it lies this far (m) from the previously kept one.
    pub scan_spacing_m: f64,
    /// Scans are cropped to `scan_radius` (m, xy) and voxel-downsampled at `scan_voxel` (m)
    /// before caching: the network crops at 40 m and quantises far coarser.
    pub scan_radius: f32,
    pub scan_voxel: f32,
    /// Submaps (cached at the fusion's 0.1 m) are voxel-downsampled at this size (m) when loaded
    /// for training; the network's cells are coarser (1°, 0.3 m, 0.2 m) and 5× fewer points make
    /// augmentation and quantisation 5× cheaper. Not part of the cache key.
    pub submap_voxel: f32,
    /// Segmentations of each run into partial submaps, the k-th starting `k ·
    /// min_partial_frames / anchor_phases` frames late: k phases fuse k× the anchors, centred
    /// between one another, from the same depth images (computed once). 1 is the segmentation
    /// localisation uses.
    pub anchor_phases: usize,
    /// Build the scans only, no stereo submaps: what LiDAR-to-LiDAR training
    /// (`data.anchors = "scans"`) uses, at a fraction of a town's cost (no stereo matching or
    /// fusion). Left out of the cache key when off, so other sets keep their caches.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub lidar_only: bool,
}

impl Default for SourceConfig {
    fn default() -> Self {
        Self {
            sim_blocks: 3,
            sim_blocks_y: None,
            sim_frames: 240,
            window: 3,
            mode: Mode::Bayes,
            scan_spacing_m: 2.0,
            scan_radius: 45.0,
            scan_voxel: 0.1,
            submap_voxel: 0.2,
            anchor_phases: 1,
            lidar_only: false,
        }
    }
}

impl SourceConfig {
    pub fn submap_config(&self) -> SubmapConfig {
        SubmapConfig {
            mode: self.mode,
            window: self.window,
            ..SubmapConfig::default()
        }
    }

    /// How these sources make the network's clouds, as the weights record it: the trainer's
    /// sets and every command that feeds the network prepare clouds with this one recipe.
    pub fn recipe(&self) -> InputRecipe {
        InputRecipe {
            window: self.window,
            mode: self.mode.to_string(),
            fusion_voxel: self.submap_config().voxel,
            submap_voxel: self.submap_voxel,
            scan_radius: self.scan_radius,
            scan_voxel: self.scan_voxel,
        }
    }
}

/// Progress of a long build: (what, done, total).
pub type Progress<'a> = &'a (dyn Fn(&str, usize, usize) + Sync);

/// The cache folder of the committed configs, relative to the workspace root.
pub const DEFAULT_CACHE: &str = "target/train-cache";

/// [`sim_set`] with the default sources and cache, silently: for the probes, run from the
/// workspace root, that read the towns the training runs have cached. `WINDOW=k` in the
/// environment reads the towns' submaps of k partials (a training config's `window`) instead of
/// the default 3, so every probe takes it without a flag of its own.
pub fn default_sim_set(seed: u64) -> Result<TrainSet> {
    let defaults = SourceConfig::default();
    let window = std::env::var("WINDOW").ok().and_then(|v| v.parse().ok());
    sim_set(
        seed,
        &SourceConfig {
            window: window.unwrap_or(defaults.window),
            ..defaults
        },
        DEFAULT_CACHE.as_ref(),
        &|_, _, _| {},
    )
}

/// The training set of simulated town `seed` (both runs), built or read from the cache.
pub fn sim_set(
    seed: u64,
    cfg: &SourceConfig,
    cache: &Path,
    progress: Progress,
) -> Result<TrainSet> {
    let town = solvr_sim::TownConfig {
        blocks_x: cfg.sim_blocks,
        blocks_y: cfg.sim_blocks_y.unwrap_or(cfg.sim_blocks),
        ..Default::default()
    };
    let key = format!(
        "sim-{seed}-{}",
        serde_json::to_string(&town).unwrap_or_default()
    );
    let name = format!("sim/seed{seed}");
    // Planning the runs is cheap (the rendering is lazy): done on every load to label drives.
    let (_, mapping, query) = solvr_sim::town_runs(seed, &town, cfg.sim_frames)?;
    let mut set = cached(cache, &name, &key, cfg, || {
        build(&name, &[&mapping, &query], cfg, progress)
    })?;
    set.drives = label_drives(&set, &[&mapping, &query]);
    Ok(set)
}

/// Which run each place of `set` comes from: a scan's frame and a submap's reference frame are
/// one of its run's LiDAR poses (`world_from_vvelo = world_from_cam[ref] · cam_from_velo`),
/// exact up to the cache's text precision. `None` when a place matches no run's frame.
pub fn label_drives(set: &TrainSet, runs: &[&dyn Sequence]) -> Option<Drives> {
    const TOLERANCE_M: f64 = 0.01;
    let frames: Vec<Vec<nalgebra::Vector3<f64>>> = runs
        .iter()
        .map(|r| {
            (0..r.len())
                .map(|i| r.world_from_velo(i).translation.vector)
                .collect()
        })
        .collect();
    let label = |places: &[PosedCloud]| -> Option<Vec<u8>> {
        places
            .iter()
            .map(|p| {
                let t = p.world_from_frame.translation.vector;
                let (run, d) = frames
                    .iter()
                    .enumerate()
                    .flat_map(|(r, f)| f.iter().map(move |x| (r, (x - t).norm())))
                    .min_by(|a, b| a.1.total_cmp(&b.1))?;
                (d <= TOLERANCE_M).then_some(run as u8)
            })
            .collect()
    };
    Some(Drives {
        submaps: label(&set.submaps)?,
        scans: label(&set.scans)?,
    })
}

/// The training set of one KITTI-format sequence (`PATH[:SEQ]`), built or read from the cache.
pub fn sequence_set(
    spec: &str,
    cfg: &SourceConfig,
    cache: &Path,
    progress: Progress,
) -> Result<TrainSet> {
    let spec: solvr_io::DatasetSpec = spec.parse()?;
    let seq = spec.seq.as_deref();
    let path = spec.path.as_path();
    let canon = path.canonicalize().map_err(|e| Error::io(path, e))?;
    let key = format!("seq-{}-{seq:?}", canon.display());
    let name = format!(
        "{}{}",
        path.display(),
        seq.map(|s| format!(":{s}")).unwrap_or_default()
    );
    cached(cache, &name, &key, cfg, || {
        let s = solvr_io::open(path, seq, None)?;
        build(s.name(), &[s.as_ref()], cfg, progress)
    })
}

/// Scans (spaced) and SGM submaps of every run, all in the runs' shared world frame.
fn build(
    name: &str,
    runs: &[&dyn Sequence],
    cfg: &SourceConfig,
    progress: Progress,
) -> Result<TrainSet> {
    let sgm = Sgm::new(training_sgm());
    let mut set = TrainSet::new(name, Vec::new(), Vec::new());
    for run in runs {
        let kept = solvr_io::spaced_lidar_frames(*run, 0..run.len(), cfg.scan_spacing_m);
        let what = format!("{} scans", run.name());
        let done = std::sync::atomic::AtomicUsize::new(0);
        let recipe = cfg.recipe();
        let scans: Vec<Option<PosedCloud>> = kept
            .par_iter()
            .map(|&i| {
                let p = run.lidar(i)?.map(|c| PosedCloud {
                    cloud: recipe.prepare(&c, Branch::Lidar),
                    world_from_frame: run.world_from_velo(i),
                });
                let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(&what, k, kept.len());
                Ok(p)
            })
            .collect::<Result<_>>()?;
        set.scans.extend(scans.into_iter().flatten());
        if cfg.lidar_only {
            continue;
        }
        let subs = run_submaps(*run, &sgm, cfg, progress)?;
        set.submaps.extend(subs.into_iter().map(|s| PosedCloud {
            cloud: s.cloud,
            world_from_frame: s.world_from_vvelo,
        }));
    }
    Ok(set)
}

/// The SGM submaps of one run, in every phase of [`SourceConfig::anchor_phases`]: the
/// localiser's own depth → fuse ([`SubmapStream`]), so training submaps are made as the
/// product makes them.
fn run_submaps(
    run: &dyn Sequence,
    sgm: &Sgm,
    cfg: &SourceConfig,
    progress: Progress,
) -> Result<Vec<solvr_submap::Submap>> {
    let sub_cfg = cfg.submap_config();
    let what = format!("{} submaps", run.name());
    let n = run.len();
    let phases = cfg.anchor_phases.max(1);
    if phases == 1 {
        return SubmapStream::from_sequence(run, 0..n, sgm, &sub_cfg, &|k| {
            progress(&what, k + 1, n)
        });
    }
    let calib = run.calib().clone();
    let depths: Vec<_> = (0..n)
        .map(|i| {
            progress(&format!("{} depth", run.name()), i + 1, n);
            let (l, r) = run.stereo(i)?;
            sgm.estimate(&l, &r, &calib)
        })
        .collect::<Result<_>>()?;
    let mut subs = Vec::new();
    for k in 0..phases {
        let offset = k * sub_cfg.min_partial_frames / phases;
        let m = n - offset.min(n);
        // A late phase of a short run may not fill a window: it adds nothing.
        if m.div_ceil(sub_cfg.min_partial_frames) < sub_cfg.window {
            continue;
        }
        subs.extend(SubmapStream::from_depth(
            run,
            offset..n,
            |i| Ok(depths[offset + i].clone()),
            &sub_cfg,
            &|j| progress(&what, k * n + j + 1, phases * n),
        )?);
    }
    Ok(subs)
}

/// The matcher of the training sets: SGM's defaults with a fixed number of row bands, so that a
/// set is the same whatever the thread count of the process that builds it (the default, one
/// band per rayon thread, changes the rows at the band seams).
pub fn training_sgm() -> SgmConfig {
    SgmConfig::default().reproducible()
}

const CACHE_VERSION: u32 = 1;

/// A hash of the set this build makes of a one-block town's first 12 frames (scans and
/// window-1 submaps, SGM and fusion as configured by default). Part of every cache key: sets
/// cached by code that rendered, matched or fused differently are never read back, with no
/// version number to remember to bump. Computed once per process, in a few seconds.
pub fn code_fingerprint() -> Result<u64> {
    static FINGERPRINT: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    if let Some(h) = FINGERPRINT.get() {
        return Ok(*h);
    }
    let (h, _) = fingerprint_of(1)?;
    Ok(*FINGERPRINT.get_or_init(|| h))
}

/// A one-block town: the smallest the simulator makes, for the fingerprint and the tests.
fn one_block() -> solvr_sim::TownConfig {
    solvr_sim::TownConfig {
        blocks_x: 1,
        blocks_y: 1,
        ..Default::default()
    }
}

/// The hash, and how many submaps it covers.
fn fingerprint_of(seed: u64) -> Result<(u64, usize)> {
    let town = one_block();
    let cfg = SourceConfig {
        sim_frames: 12,
        window: 1,
        ..SourceConfig::default()
    };
    let (_, mapping, _) = solvr_sim::town_runs(seed, &town, cfg.sim_frames)?;
    let set = build("fingerprint", &[&mapping], &cfg, &|_, _, _| {})?;
    let mut h = crate::inlier::FNV_OFFSET;
    for p in set.submaps.iter().chain(&set.scans) {
        for v in p.cloud.points.iter().flatten() {
            h = crate::inlier::fnv1a(&v.to_le_bytes(), h);
        }
        for v in p.world_from_frame.to_homogeneous().iter() {
            h = crate::inlier::fnv1a(&v.to_le_bytes(), h);
        }
    }
    Ok((h, set.submaps.len()))
}

fn cached(
    cache: &Path,
    name: &str,
    key: &str,
    cfg: &SourceConfig,
    make: impl FnOnce() -> Result<TrainSet>,
) -> Result<TrainSet> {
    let mut keyed = serde_json::to_value(cfg).unwrap_or_default();
    if let Some(m) = keyed.as_object_mut() {
        m.remove("submap_voxel");
    }
    let full_key = serde_json::json!({
        "version": CACHE_VERSION,
        "code": format!("{:016x}", code_fingerprint()?),
        "key": key,
        "source": keyed,
        "sgm": training_sgm(),
        "submap": cfg.submap_config(),
    })
    .to_string();
    let safe: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let safe = &safe[safe.len().saturating_sub(48)..];
    let dir = cache.join("sets").join(format!(
        "{safe}-{:016x}",
        crate::inlier::fnv1a(full_key.as_bytes(), crate::inlier::FNV_OFFSET)
    ));
    let mut set = if dir.join("submaps.txt").is_file() {
        read_set(&dir, name)?
    } else {
        let set = make()?;
        write_set(&dir, &set)?;
        set
    };
    // The network reads geometry only. Dropped before the submaps are downsampled, so neither
    // the downsampling nor the resident set carries them (about 25 MB a town).
    for p in set.scans.iter_mut().chain(set.submaps.iter_mut()) {
        p.cloud.intensity = None;
    }
    let recipe = cfg.recipe();
    set.submaps
        .par_iter_mut()
        .for_each(|p| p.cloud = recipe.prepare(&p.cloud, Branch::Submap));
    Ok(set)
}

fn write_set(dir: &Path, set: &TrainSet) -> Result<()> {
    solvr_io::posed::replace_dir(dir, |tmp| {
        for (sub, places) in [("scans", &set.scans), ("submaps", &set.submaps)] {
            let items = places.iter().map(|p| (&p.cloud, p.world_from_frame));
            solvr_io::posed::write_posed(tmp, sub, items)?;
        }
        Ok(())
    })
}

fn read_places(dir: &Path, sub: &str) -> Result<Vec<PosedCloud>> {
    Ok(solvr_io::posed::read_posed(dir, sub)?
        .into_iter()
        .map(|(cloud, world_from_frame)| PosedCloud {
            cloud,
            world_from_frame,
        })
        .collect())
}

fn read_set(dir: &Path, name: &str) -> Result<TrainSet> {
    Ok(TrainSet::new(
        name,
        read_places(dir, "submaps")?,
        read_places(dir, "scans")?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use solvr_core::{Iso3, PointCloud};

    #[test]
    fn an_unset_town_height_keeps_the_square_towns_cache_key() {
        let square = serde_json::to_value(SourceConfig::default()).unwrap();
        assert!(square.get("sim_blocks_y").is_none(), "{square}");
        let wide = SourceConfig {
            sim_blocks: 4,
            sim_blocks_y: Some(3),
            ..SourceConfig::default()
        };
        assert_eq!(serde_json::to_value(&wide).unwrap()["sim_blocks_y"], 3);
        let back: SourceConfig = toml::from_str("sim_blocks = 4\nsim_blocks_y = 3").unwrap();
        assert_eq!(back, wide);
    }

    /// A LiDAR-only set has the scans a full set has and no submaps; off, the option leaves
    /// the cache key as it was.
    #[test]
    fn lidar_only_sets_keep_the_scans_and_skip_the_submaps() {
        let key = serde_json::to_value(SourceConfig::default()).unwrap();
        assert!(key.get("lidar_only").is_none(), "{key}");
        let cfg = SourceConfig {
            sim_frames: 12,
            window: 1,
            ..SourceConfig::default()
        };
        let (_, mapping, _) = solvr_sim::town_runs(1, &one_block(), cfg.sim_frames).unwrap();
        let full = build("full", &[&mapping], &cfg, &|_, _, _| {}).unwrap();
        let lidar_cfg = SourceConfig {
            lidar_only: true,
            ..cfg
        };
        let lidar = build("lidar", &[&mapping], &lidar_cfg, &|_, _, _| {}).unwrap();
        assert!(!full.submaps.is_empty() && lidar.submaps.is_empty());
        assert_eq!(lidar.scans.len(), full.scans.len());
        for (a, b) in lidar.scans.iter().zip(&full.scans) {
            assert_eq!(a.cloud.points, b.cloud.points);
        }
    }

    #[test]
    fn code_fingerprint_is_deterministic_and_sees_the_data() {
        let t = std::time::Instant::now();
        let (a, submaps) = fingerprint_of(1).unwrap();
        println!("fingerprint {a:016x} in {:.2} s", t.elapsed().as_secs_f64());
        // Fusion is in the fingerprint only through the submaps.
        assert!(submaps >= 1);
        // Were it not reproducible, no cached set would ever be read back.
        assert_eq!(a, fingerprint_of(1).unwrap().0);
        assert_ne!(a, fingerprint_of(2).unwrap().0);
        assert_eq!(code_fingerprint().unwrap(), a);
    }

    #[test]
    fn spacing_keeps_frames_apart_and_cache_round_trips() {
        let town = one_block();
        let (_, mapping, _) = solvr_sim::town_runs(5, &town, 12).unwrap();
        let kept = solvr_io::spaced_lidar_frames(&mapping, 0..mapping.len(), 2.5);
        assert!(kept.len() >= 3 && kept.len() < 12, "{kept:?}");
        for w in kept.windows(2) {
            let d = (mapping.world_from_velo(w[1]).translation.vector
                - mapping.world_from_velo(w[0]).translation.vector)
                .norm();
            assert!(d >= 2.5, "{d}");
        }
        let cloud = PointCloud::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let pose = mapping.world_from_velo(kept[1]);
        let set = TrainSet {
            name: "t".into(),
            submaps: vec![PosedCloud {
                cloud: cloud.clone(),
                world_from_frame: pose,
            }],
            scans: vec![PosedCloud {
                cloud: PointCloud::with_intensity(cloud.points.clone(), vec![0.5, 0.25]),
                world_from_frame: pose,
            }],
            drives: None,
        };
        let dir = std::env::temp_dir().join(format!("solvr-sources-{}", std::process::id()));
        let cfg = SourceConfig::default();
        let a = cached(&dir, "t", "k", &cfg, || Ok(set.clone())).unwrap();
        // Second call must read the cache, not build.
        let b = cached(&dir, "t", "k", &cfg, || Err(Error::invalid("rebuilt"))).unwrap();
        assert_eq!(a.submaps[0].cloud.points, b.submaps[0].cloud.points);
        let d = (a.submaps[0].world_from_frame.translation.vector
            - b.submaps[0].world_from_frame.translation.vector)
            .norm();
        assert!(d < 1e-6, "{d}");
        // Resident sets hold geometry only, built or read back.
        for s in [&a, &b] {
            assert_eq!(s.scans[0].cloud.points, cloud.points);
            assert!(s.scans[0].cloud.intensity.is_none());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn anchor_phases_fuse_anchors_between_the_first_ones() {
        let town = one_block();
        let (_, mapping, _) = solvr_sim::town_runs(5, &town, 20).unwrap();
        let build_with = |phases| {
            let cfg = SourceConfig {
                window: 1,
                anchor_phases: phases,
                ..SourceConfig::default()
            };
            build("t", &[&mapping], &cfg, &|_, _, _| {})
                .unwrap()
                .submaps
        };
        let (one, two) = (build_with(1), build_with(2));
        assert!(two.len() > one.len(), "{} vs {}", two.len(), one.len());
        // The first phase is the segmentation localisation uses, point for point.
        for (a, b) in one.iter().zip(&two) {
            assert_eq!(a.cloud.points, b.cloud.points);
        }
        let centre = |p: &PosedCloud| p.world_from_frame.translation.vector;
        let late = centre(&two[one.len()]);
        let nearest = one
            .iter()
            .map(|p| (centre(p) - late).norm())
            .fold(f64::INFINITY, f64::min);
        // A late phase's anchor lies between the first phase's, not on one of them.
        assert!(nearest > 1.0, "{nearest}");
    }

    #[test]
    fn drives_are_labelled_by_their_frames_and_split_for_validation() {
        let town = one_block();
        let (_, mapping, query) = solvr_sim::town_runs(5, &town, 12).unwrap();
        let at = |run: &dyn Sequence, i: usize| PosedCloud {
            cloud: PointCloud::new(vec![[1.0, 0.0, 0.0]]),
            // The cache's text precision moves a pose by far less than the tolerance.
            world_from_frame: Iso3::from_parts(
                (run.world_from_velo(i).translation.vector + nalgebra::Vector3::repeat(1e-4))
                    .into(),
                run.world_from_velo(i).rotation,
            ),
        };
        let mut set = TrainSet::new(
            "t",
            vec![at(&mapping, 2), at(&query, 5), at(&query, 7)],
            vec![at(&mapping, 0), at(&mapping, 6), at(&query, 3)],
        );
        let drives = label_drives(&set, &[&mapping, &query]).unwrap();
        assert_eq!(drives.submaps, vec![0, 1, 1]);
        assert_eq!(drives.scans, vec![0, 0, 1]);
        set.drives = Some(drives);
        // Cross-drive: each run's submaps against the other run's scans only.
        assert_eq!(
            crate::validation::validation_splits(&set, true),
            vec![(vec![0], vec![2]), (vec![1, 2], vec![0, 1])]
        );
        assert_eq!(
            crate::validation::validation_splits(&set, false),
            vec![(vec![0, 1, 2], vec![0, 1, 2])]
        );
        // A place on neither run's trajectory leaves the set unlabelled.
        set.scans.push(PosedCloud {
            cloud: PointCloud::new(vec![[1.0, 0.0, 0.0]]),
            world_from_frame: Iso3::translation(1e4, 0.0, 0.0),
        });
        assert_eq!(label_drives(&set, &[&mapping, &query]), None);
    }
}
