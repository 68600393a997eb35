//! solvr-sim: a deterministic synthetic town rendered as KITTI's sensors.
//!
//! A seed gives a procedural town (a jittered street grid with loops, T-junctions and ring-road
//! corners, gentle slopes, kerbs and sidewalks, buildings with textured, plain and repetitive
//! facades, trees, lamps, signs and parked cars), ray cast through a BVH in parallel into
//! - a 64-beam LiDAR like KITTI's HDL-64E (+2° … −24.8°, 2,000 azimuth steps, σ 2 cm, dropouts,
//!   80 m, reflectance per material), mounted 1.73 m above the road;
//! - a rectified grey stereo pair with KITTI's geometry (1226×370, fx 707.09, baseline 0.54 m,
//!   LiDAR–camera transform = KITTI's `Tr`) and the left camera's true depth.
//!
//! In process: [`Town::generate`], [`plan_runs`], [`Town::render_lidar`], [`Town::render_stereo`]
//! (or [`Simulation`] for both runs at once). On disk: [`write_dataset`] (KITTI odometry layout).
//!
//! Frames: the town frame has z up (the road near z = 0); the dataset's world frame is the first
//! camera of the mapping run, as in KITTI odometry (see [`Runs`]).

mod buildings;
pub mod bvh;
pub mod dataset;
pub mod geom;
pub mod layout;
mod props;
pub mod raster;
pub mod render;
pub mod runs;
pub mod scene;
pub mod sequence;
pub mod stats;
pub mod surface;
pub mod texture;
pub mod town;

pub use dataset::{
    RunId, SimConfig, SimReport, Simulation, prepare_output, read_depth_png, write_dataset,
};
pub use layout::TownConfig;
pub use render::{CameraConfig, LidarConfig, StereoFrame, kitti_calibration};
pub use runs::{Run, RunConfig, Runs, plan_runs, revisit_distances};
pub use sequence::{SimSequence, simulated_runs, town_runs};
pub use stats::{ScanStats, scan_stats};
pub use town::{Town, TownStats};
