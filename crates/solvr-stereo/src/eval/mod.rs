//! Measuring the matcher: Middlebury (PFM ground truth) and KITTI against LiDAR, with timing.

pub mod kitti;
pub mod middlebury;

use crate::{Sgm, SgmConfig};
use serde::Serialize;
use solvr_core::{Result, invalid};
use std::path::Path;
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct MiddleburyReport {
    #[serde(flatten)]
    pub metrics: middlebury::MiddleburyMetrics,
    pub ms_per_pair: f64,
    pub ndisp: usize,
}

/// Runs the matcher on a Middlebury scene with its `ndisp` disparities, `repeats` times for
/// the timing (median).
pub fn eval_middlebury(config: &SgmConfig, dir: &Path, repeats: usize) -> Result<MiddleburyReport> {
    let scene = middlebury::load_scene(dir)?;
    let mut cfg = config.clone();
    cfg.max_disparity = scene.calib.ndisp;
    let sgm = Sgm::new(cfg);
    let mut times = Vec::new();
    let mut disp = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        disp = Some(sgm.disparity(&scene.left, &scene.right)?);
        times.push(t.elapsed().as_secs_f32() * 1e3);
    }
    let disp = disp.expect("at least one run");
    Ok(MiddleburyReport {
        metrics: middlebury::metrics(&disp.disp, &scene.gt.data),
        ms_per_pair: kitti::median(&mut times),
        ndisp: scene.calib.ndisp,
    })
}

#[derive(Clone, Debug, Serialize)]
pub struct KittiReport {
    #[serde(flatten)]
    pub metrics: kitti::KittiMetrics,
    pub ms_per_pair: f64,
    pub pairs_timed: usize,
    pub sequence: String,
    #[serde(skip)]
    pub samples: Vec<kitti::Sample>,
}

/// Runs the matcher on up to `frames` frames that have a LiDAR scan (all frames are timed when
/// the sequence has no LiDAR at all, and the error measures stay empty).
pub fn eval_kitti(
    config: &SgmConfig,
    dataset: &Path,
    seq: Option<&str>,
    frames: usize,
    repeats: usize,
    progress: &dyn Fn(usize),
) -> Result<KittiReport> {
    let s = solvr_io::open(dataset, seq, None)?;
    let sgm = Sgm::new(config.clone());
    let with_lidar: Vec<usize> = (0..s.len()).filter(|&i| s.has_lidar(i)).take(frames).collect();
    let chosen: Vec<usize> = if with_lidar.is_empty() {
        (0..s.len()).take(frames).collect()
    } else {
        with_lidar
    };
    if chosen.is_empty() {
        invalid!("{}: no frames", dataset.display());
    }
    let calib = s.calib().clone();
    let mut acc = kitti::Accumulator::default();
    let mut times = Vec::new();
    for (n, &i) in chosen.iter().enumerate() {
        let (l, r) = s.stereo(i)?;
        let mut disp = None;
        for _ in 0..repeats.max(1) {
            let t = Instant::now();
            disp = Some(sgm.disparity(&l, &r)?);
            times.push(t.elapsed().as_secs_f32() * 1e3);
        }
        let disp = disp.expect("at least one run");
        if let Some(cloud) = s.lidar(i)? {
            let truth = kitti::lidar_truth(&cloud, &calib);
            acc.add(&disp, &calib, &truth);
        }
        progress(n + 1);
    }
    Ok(KittiReport {
        metrics: acc.metrics(),
        ms_per_pair: kitti::median(&mut times),
        pairs_timed: chosen.len(),
        sequence: s.name().to_string(),
        samples: acc.samples,
    })
}

/// Runs `f` on a rayon pool of `threads` workers (all cores when `None`), so that timings can be
/// taken at a chosen thread count. Returns the result and the pool's size.
pub fn with_threads<R: Send>(threads: Option<usize>, f: impl FnOnce() -> R + Send) -> Result<(R, usize)> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        builder = builder.num_threads(t);
    }
    let pool = builder
        .build()
        .map_err(|e| solvr_core::Error::invalid(format!("cannot start {threads:?} threads: {e}")))?;
    let n = pool.current_num_threads();
    Ok((pool.install(f), n))
}
