//! solvr-submap: stereo submaps (docs/DESIGN.md, stage 2).
//!
//! - [`OccupancyMap`]: a sparse Bayesian occupancy map in the style of supereight2 (8³-voxel
//!   blocks in an `FxHashMap`, log-odds running mean with a capped weight, a depth-dependent
//!   band around the measured surface, free space carved along the ray), integrated by
//!   projecting the voxels of the frustum into the depth image, in parallel over blocks.
//! - [`build_submaps`]: partial submaps by the paper's rule — a frame joins the current partial
//!   while it holds fewer than `min_partial_frames` (10) frames or while the frame's
//!   *volumetric intersection* with the previous partial is above `min_intersection` (20 %).
//!   The volumetric intersection of a depth projection D with a partial S: voxelise D in the
//!   world frame at the map's voxel size (each voxel holding at least one point of D counts
//!   once); the fraction of those voxels that are occupied (`occ·w > 0`) in S's occupancy map.
//!   Complete submaps fuse a sliding window of `window` (7) partials, stride 1, and are
//!   expressed in the virtual LiDAR frame of the centre partial's middle frame:
//!   `world_from_vvelo = world_from_cam[ref] * cam_from_velo` (docs/DESIGN.md, Frames).
//! - Three modes (`single`, `naive`, `bayes`) behind one [`SubmapConfig`]. Bayes fuses the
//!   partials' maps by adding their log-odds (independent frames) and outputs the surface layer
//!   of the occupied voxels (occupied voxels with an observed free face neighbour; with
//!   `surface_only = false`, every occupied voxel centre). Every mode's cloud is on the world
//!   voxel grid of size `voxel` (one point per voxel), then moved into the virtual LiDAR frame
//!   and cropped to `radius` in its xy plane.
//! - [`metrics`]: precision / completeness against a reference (LiDAR scans or true surfaces).
//! - [`synthetic`]: a small ray-cast scene of planes for tests and examples.

pub mod config;
pub mod metrics;
pub mod occupancy;
pub mod submap;
pub mod synthetic;
mod update;

pub use config::{Mode, SensorModel, SigmaSource, SubmapConfig};
pub use occupancy::{IntegrateStats, OccupancyMap, Voxel};
pub use submap::{
    BuildReport, PartialInfo, Submap, build_submaps, build_submaps_report, volumetric_intersection,
};
