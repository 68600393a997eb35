//! A simulated run behind the dataset readers' `Sequence` interface, rendered lazily frame by
//! frame in memory, so that the demo and training run the exact code paths `solvr eval` runs on
//! KITTI without writing a dataset to disk.

use crate::dataset::FrameKeys;
use crate::{CameraConfig, LidarConfig, Run, RunConfig, RunId, Runs, Town, TownConfig};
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
    noise: Noise,
    notes: Vec<String>,
}

/// How a sequence draws its sensor noise, frame by frame.
#[derive(Clone, Copy, Debug)]
enum Noise {
    /// `key ^ (i << 8)` for both sensors: the towns of [`town_runs`] (training, the demo).
    PerFrame(u64),
    /// The keys `solvr simulate` writes with, so the run equals the written dataset.
    Dataset { seed: u64, run: RunId },
}

impl Noise {
    fn keys(self, i: usize) -> FrameKeys {
        match self {
            Noise::PerFrame(k) => FrameKeys {
                lidar: k ^ ((i as u64) << 8),
                stereo: k ^ ((i as u64) << 8),
            },
            Noise::Dataset { seed, run } => crate::dataset::dataset_keys(seed, run, i),
        }
    }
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
            self.noise.keys(i).stereo,
        );
        Ok((f.left, f.right))
    }
    fn lidar(&self, i: usize) -> Result<Option<PointCloud>> {
        Ok(Some(self.town.render_lidar(
            &self.town_from_velo[i],
            &self.lidar,
            self.noise.keys(i).lidar,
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
        let (_, mut depth) = self.town.render_left(
            &self.town_from_cam[i],
            &self.calib,
            &self.camera,
            self.noise.keys(i).stereo,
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
        Self::with_noise(name, town, runs, run, calib, Noise::PerFrame(key))
    }

    fn with_noise(
        name: String,
        town: Arc<Town>,
        runs: &Runs,
        run: &Run,
        calib: Calibration,
        noise: Noise,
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
            noise,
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
    runs_of(seed, town, frames_per_run, |run| {
        let (name, k) = match run {
            RunId::Mapping => ("mapping", 1),
            RunId::Query => ("query", 2),
        };
        (
            format!("sim/seed{seed}-{name}"),
            Noise::PerFrame(seed.wrapping_mul(31) + k),
        )
    })
}

/// The two runs `solvr simulate --seed SEED --frames N` writes (sequences 00 and 01), rendered
/// in memory with the same sensor noise: an evaluation of these is an evaluation of the written
/// dataset, without writing it. Names `simulate/seed{seed}:00|01`.
pub fn simulated_runs(
    seed: u64,
    town: &TownConfig,
    frames_per_run: usize,
) -> Result<(Arc<Town>, SimSequence, SimSequence)> {
    runs_of(seed, town, frames_per_run, |run| {
        (
            format!("simulate/seed{seed}:{}", run.sequence()),
            Noise::Dataset { seed, run },
        )
    })
}

fn runs_of(
    seed: u64,
    town: &TownConfig,
    frames_per_run: usize,
    label: impl Fn(RunId) -> (String, Noise),
) -> Result<(Arc<Town>, SimSequence, SimSequence)> {
    let town = Arc::new(Town::generate(seed, town));
    let calib = crate::kitti_calibration();
    let run_cfg = RunConfig {
        frames_mapping: frames_per_run,
        frames_query: frames_per_run,
        ..RunConfig::default()
    };
    let runs = crate::plan_runs(&town, &run_cfg, &calib.cam_from_velo)?;
    let seq = |id: RunId, run: &Run| {
        let (name, noise) = label(id);
        SimSequence::with_noise(name, town.clone(), &runs, run, calib.clone(), noise)
    };
    let mapping = seq(RunId::Mapping, &runs.mapping);
    let query = seq(RunId::Query, &runs.query);
    Ok((town, mapping, query))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SimConfig, Simulation};
    use solvr_io::Sequence;

    /// An in-memory run of `simulated_runs` renders what `solvr simulate` writes, frame by frame.
    #[test]
    fn simulated_runs_equal_the_written_dataset() {
        let town = TownConfig {
            blocks_x: 1,
            blocks_y: 1,
            ..TownConfig::default()
        };
        let cfg = SimConfig {
            seed: 5,
            town: town.clone(),
            runs: RunConfig {
                frames_mapping: 6,
                frames_query: 6,
                ..RunConfig::default()
            },
            ..SimConfig::default()
        };
        let sim = Simulation::new(&cfg).unwrap();
        let (_, mapping, query) = simulated_runs(5, &town, 6).unwrap();
        for (seq, id) in [(&mapping, RunId::Mapping), (&query, RunId::Query)] {
            let i = 3;
            assert_eq!(seq.lidar(i).unwrap().unwrap(), sim.lidar(id, i));
            let (l, r) = seq.stereo(i).unwrap();
            let f = sim.stereo(id, i);
            assert_eq!((l.data, r.data), (f.left.data, f.right.data));
            let d = (seq.world_from_cam(i).translation.vector
                - sim.world_from_cam(id, i).translation.vector)
                .norm();
            assert!(d < 1e-9, "{d}");
        }
        assert_eq!(query.name(), "simulate/seed5:01");
    }
}
