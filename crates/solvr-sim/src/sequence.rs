//! A simulated run behind the dataset readers' `Sequence` interface, rendered lazily frame by
//! frame in memory, so that the demo and training run the exact code paths `solvr eval` runs on
//! KITTI without writing a dataset to disk.

use crate::{CameraConfig, LidarConfig, Run, RunConfig, Runs, Town, TownConfig};
use solvr_core::{Calibration, Gray8, Iso3, PointCloud, Result};
use solvr_io::{Format, Sequence};
use std::sync::Arc;

/// One simulated drive, rendered lazily frame by frame.
pub struct SimSequence {
    name: String,
    town: Arc<Town>,
    town_from_cam: Vec<Iso3>,
    town_from_velo: Vec<Iso3>,
    world_from_cam: Vec<Iso3>,
    times: Vec<f64>,
    calib: Calibration,
    lidar: LidarConfig,
    camera: CameraConfig,
    key: u64,
    notes: Vec<String>,
}

impl Sequence for SimSequence {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.times.len()
    }
    fn calib(&self) -> &Calibration {
        &self.calib
    }
    fn timestamp(&self, i: usize) -> f64 {
        self.times[i]
    }
    fn world_from_cam(&self, i: usize) -> Iso3 {
        self.world_from_cam[i]
    }
    fn has_lidar(&self, _i: usize) -> bool {
        true
    }
    fn stereo(&self, i: usize) -> Result<(Gray8, Gray8)> {
        let f = self.town.render_stereo(
            &self.town_from_cam[i],
            &self.calib,
            &self.camera,
            self.key ^ ((i as u64) << 8),
        );
        Ok((f.left, f.right))
    }
    fn lidar(&self, i: usize) -> Result<Option<PointCloud>> {
        Ok(Some(self.town.render_lidar(
            &self.town_from_velo[i],
            &self.lidar,
            self.key ^ ((i as u64) << 8),
        )))
    }
    fn notes(&self) -> &[String] {
        &self.notes
    }
    fn format(&self) -> Format {
        Format::KittiOdometry
    }
}

impl SimSequence {
    /// The left camera's exact depth of frame `i` (what the stereo pair was rendered from),
    /// invalid beyond `max_depth_m` as a matcher's would be: submaps fused from it separate what
    /// stereo noise costs from what the rest of the pipeline does.
    pub fn true_depth(&self, i: usize, max_depth_m: f32) -> solvr_core::DepthImage {
        let (_, mut depth) = self.town.render_camera(
            &self.town_from_cam[i],
            &self.calib,
            &self.camera,
            1.0,
            crate::geom::hash64(self.key ^ ((i as u64) << 8) ^ 0x1EF7),
        );
        for z in &mut depth.depth {
            if *z > max_depth_m {
                *z = f32::NAN;
            }
        }
        depth
    }

    /// `key` seeds the sensor noise; frame i uses `key ^ (i << 8)`.
    pub fn new(
        name: String,
        town: Arc<Town>,
        runs: &Runs,
        run: &Run,
        calib: Calibration,
        key: u64,
    ) -> Self {
        Self {
            name,
            town,
            town_from_cam: run.town_from_cam.clone(),
            town_from_velo: run.town_from_velo.clone(),
            world_from_cam: runs.world_from_cam(run),
            times: run.times.clone(),
            calib,
            lidar: LidarConfig::default(),
            camera: CameraConfig::default(),
            key,
            notes: Vec::new(),
        }
    }
}

/// The mapping and query runs of one town as two sequences, as `solvr demo` and training use
/// them: names `sim/seed{seed}-mapping|query`, noise keys `31·seed + 1|2`.
pub fn town_runs(
    seed: u64,
    town: &TownConfig,
    frames_per_run: usize,
) -> Result<(Arc<Town>, SimSequence, SimSequence)> {
    let town = Arc::new(Town::generate(seed, town));
    let calib = crate::kitti_calibration();
    let run_cfg = RunConfig {
        frames_mapping: frames_per_run,
        frames_query: frames_per_run,
        ..RunConfig::default()
    };
    let runs = crate::plan_runs(&town, &run_cfg, &calib.cam_from_velo)?;
    let seq = |name: &str, run: &Run, key: u64| {
        SimSequence::new(
            format!("sim/seed{seed}-{name}"),
            town.clone(),
            &runs,
            run,
            calib.clone(),
            key,
        )
    };
    let mapping = seq("mapping", &runs.mapping, seed.wrapping_mul(31) + 1);
    let query = seq("query", &runs.query, seed.wrapping_mul(31) + 2);
    Ok((town, mapping, query))
}
