//! egovox-geom: the geometry every egovox crate shares.
//!
//! Job: rigid poses (SE(3) exp/log), gravity alignment of the EVL voxel frame, the Aria camera
//! models (Fisheye624 and Linear, bit-for-bit with projectaria_tools' verdicts; the same model
//! in efm3d's CameraTW layout with the reference's guards, for the lifter), voxel grid
//! geometry and oriented boxes with exact 3D IoU.
//! Inputs/outputs: plain values (nalgebra f64 types, slices); errors as [`GeomError`].
//! It never does I/O, never logs, never allocates on the per-point camera paths, and never
//! imports the bus or an async runtime: pure, deterministic math only.

#![warn(missing_docs)]

pub mod aria;
pub mod camera;
pub mod error;
pub mod gravity;
pub mod obb;
pub mod se3;
pub mod stream;
pub mod tw;
pub mod voxel;

pub use camera::{CameraCalibration, CameraModelKind};
pub use error::GeomError;
pub use gravity::{
    DEFAULT_GRAVITY_WORLD, gravity_aligned_t_world_voxel, gravity_aligned_t_world_voxel_default,
    paper_gravity_aligned_rotation,
};
pub use obb::{Obb, intersection_volume, iou_3d, try_iou_3d};
pub use se3::{Se3, se3_exp, se3_from_matrix3x4, se3_from_wxyz_t, se3_log, se3_to_wxyz_t};
pub use stream::Stream;
pub use tw::{CameraTw, PoseTw};
pub use voxel::VoxelGridSpec;
