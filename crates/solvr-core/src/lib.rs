//! Shared geometry and types of solvr.
//!
//! Conventions (docs/DESIGN.md, Frames): metres and radians; a transform is named `a_from_b` and maps points
//! of frame `b` into frame `a`, so `world_from_velo = world_from_cam * cam_from_velo`.

pub mod alloc;
pub mod atomic;
pub mod calib;
pub mod cloud;
pub mod depth;
pub mod elevation;
pub mod error;
pub mod ground;
pub mod hash;
pub mod image;
pub mod kdtree;
pub mod keypoints;
mod prefetch;
pub mod se3;
pub mod voxel;

pub use calib::Calibration;
pub use cloud::PointCloud;
pub use depth::DepthImage;
pub use error::{Error, Result};
pub use image::Gray8;
pub use kdtree::KdTree3;
pub use keypoints::{Keypoints, KeypointsRef};
pub use prefetch::prefetch;
pub use se3::Iso3;
