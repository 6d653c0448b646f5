//! egovox-scene: the scene state built from per-snippet predictions.
//!
//! Job: track 3D boxes over time (`ObbTracker`), fuse local occupancy volumes and depth frames
//! into a block-sparse global grid (`OccupancyFusion`, `TsdfFusion`) and mesh it (marching cubes).
//! Inputs: detections, dense local volumes with their `VoxelGridSpec`, depth images with a
//! `CameraCalibration` and pose. Outputs: tracked boxes with stable ids, `Mesh`es, JSON snapshots.
//! It never talks to the bus, never spawns threads of its own beyond rayon's pool, and never
//! panics on data from outside (sizes, values and files are validated and rejected as `SceneError`).

#![warn(missing_docs)]

pub mod bench;
pub mod error;
pub mod grid;
pub mod mcubes;
pub mod mesh;
pub mod occupancy;
mod simplify;
pub mod synth;
pub mod tracker;
pub mod tsdf;

pub use error::SceneError;
pub use grid::{BLOCK_SIDE, BLOCK_VOXELS, BlockGrid, BlockKey};
pub use mcubes::{BlockMesh, IncrementalMesher, Inside, McParams, McVoxel, marching_cubes};
pub use mesh::{Mesh, PlyFormat};
pub use occupancy::{FuseStats, OccupancyConfig, OccupancyFusion, OccupancyVoxel};
pub use tracker::{
    Detection, NmsKeep, ObbTracker, Track, TrackerConfig, TrackerSnapshot, UpdateStats,
};
pub use tsdf::{CameraRays, DepthKind, IntegrateStats, TsdfConfig, TsdfFusion, TsdfVoxel};
