//! Measuring the matcher: Middlebury (PFM ground truth) and KITTI against LiDAR, with timing.

pub mod kitti;
pub mod middlebury;

use crate::{Sgm, SgmConfig};
use serde::Serialize;
use solvr_core::{Result, invalid};
use std::path::Path;
use std::time::Instant;

/// CPU time of the whole process (all threads), ms. Wall time on a shared machine measures the
/// neighbours as much as the matcher; CPU time does not (or much less).
#[cfg(unix)]
pub fn process_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec it is given.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

#[cfg(not(unix))]
pub fn process_cpu_ms() -> f64 {
    f64::NAN
}

#[derive(Clone, Debug, Serialize)]
pub struct MiddleburyReport {
    #[serde(flatten)]
    pub metrics: middlebury::MiddleburyMetrics,
    pub ms_per_pair: f64,
    /// Mean process CPU time per pair (all threads).
    pub cpu_ms_per_pair: f64,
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
    let mut cpu = 0.0;
    for _ in 0..repeats.max(1) {
        let (t, c) = (Instant::now(), process_cpu_ms());
        disp = Some(sgm.disparity(&scene.left, &scene.right)?);
        times.push(t.elapsed().as_secs_f32() * 1e3);
        cpu += process_cpu_ms() - c;
    }
    let disp = disp.expect("at least one run");
    Ok(MiddleburyReport {
        metrics: middlebury::metrics(&disp.disp, &scene.gt.data),
        cpu_ms_per_pair: cpu / times.len() as f64,
        ms_per_pair: kitti::median(&mut times),
        ndisp: scene.calib.ndisp,
    })
}

#[derive(Clone, Debug, Serialize)]
pub struct KittiReport {
    #[serde(flatten)]
    pub metrics: kitti::KittiMetrics,
    pub ms_per_pair: f64,
    pub cpu_ms_per_pair: f64,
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
    let with_lidar: Vec<usize> = (0..s.len())
        .filter(|&i| s.has_lidar(i))
        .take(frames)
        .collect();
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
    let mut cpu = 0.0;
    for (n, &i) in chosen.iter().enumerate() {
        let (l, r) = s.stereo(i)?;
        let mut disp = None;
        for _ in 0..repeats.max(1) {
            let (t, c) = (Instant::now(), process_cpu_ms());
            disp = Some(sgm.disparity(&l, &r)?);
            times.push(t.elapsed().as_secs_f32() * 1e3);
            cpu += process_cpu_ms() - c;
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
        cpu_ms_per_pair: cpu / times.len() as f64,
        ms_per_pair: kitti::median(&mut times),
        pairs_timed: chosen.len(),
        sequence: s.name().to_string(),
        samples: acc.samples,
    })
}

/// Runs `f` on a rayon pool of `threads` workers (all cores when `None`), so that timings can be
/// taken at a chosen thread count. Returns the result and the pool's size.
pub fn with_threads<R: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> R + Send,
) -> Result<(R, usize)> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        builder = builder.num_threads(t);
    }
    let pool = builder.build().map_err(|e| {
        solvr_core::Error::invalid(format!("cannot start {threads:?} threads: {e}"))
    })?;
    let n = pool.current_num_threads();
    Ok((pool.install(f), n))
}
