//! The one error type of this crate.

use std::path::PathBuf;

use egovox_geom::GeomError;

/// Everything that can go wrong in scene state; each message names what was wrong, paths last.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// A voxel size that is not a positive finite number.
    #[error("voxel size must be a positive finite number of metres, got {0}")]
    BadVoxelSize(f64),
    /// A configuration value out of its range.
    #[error("invalid {what}: {reason}")]
    Config {
        /// Which setting.
        what: &'static str,
        /// Why it was rejected.
        reason: String,
    },
    /// A dense local volume whose length does not match its grid.
    #[error("local volume has {got} values but its grid {dims:?} (x, y, z) has {expected}")]
    VolumeSize {
        /// Voxel counts along x, y, z.
        dims: [usize; 3],
        /// Values the grid needs.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A local volume whose world bounding box covers more global blocks than one fusion takes.
    #[error(
        "local volume {dims:?} (x, y, z) spans {blocks} global blocks in the world, more than the {limit} one fusion takes (is its grid extent or pose wrong?)"
    )]
    VolumeTooLarge {
        /// Voxel counts along x, y, z.
        dims: [usize; 3],
        /// Global blocks its world bounding box covers.
        blocks: u128,
        /// [`crate::occupancy::MAX_FUSED_BLOCKS`].
        limit: u64,
    },
    /// A camera placed beyond the coordinates a grid can index.
    #[error(
        "camera '{label}' at ({:.3e}, {:.3e}, {:.3e}) m is more than {limit_m:.3e} m from the grid origin, beyond what {voxel_m} m voxels can index",
        position[0], position[1], position[2]
    )]
    CameraOutOfRange {
        /// Camera label.
        label: String,
        /// Camera centre in the world.
        position: [f64; 3],
        /// Voxel size of the grid.
        voxel_m: f64,
        /// Farthest the grid reaches from its origin along an axis.
        limit_m: f64,
    },
    /// A depth image whose size does not match the camera.
    #[error("depth image of {got} values does not fit camera '{label}' of {width}x{height}")]
    DepthSize {
        /// Camera label.
        label: String,
        /// Camera width (px).
        width: u32,
        /// Camera height (px).
        height: u32,
        /// Values given.
        got: usize,
    },
    /// A tracker update whose stamp is older than the previous one.
    #[error("tracker update at {stamp_ns} ns is older than the previous update at {last_ns} ns")]
    StampWentBack {
        /// Stamp given.
        stamp_ns: i64,
        /// Stamp of the previous update.
        last_ns: i64,
    },
    /// The assignment solver rejected a cost matrix.
    #[error("assignment of {rows} detections to {cols} tracks failed: {reason}")]
    Assignment {
        /// Detections.
        rows: usize,
        /// Tracks.
        cols: usize,
        /// Solver message.
        reason: String,
    },
    /// A tracker snapshot that cannot be used.
    #[error("tracker snapshot rejected: {reason}: {path}")]
    Snapshot {
        /// What is wrong with it.
        reason: String,
        /// The file (empty when it did not come from a file).
        path: PathBuf,
    },
    /// A PLY file that cannot be read.
    #[error("PLY file rejected: {reason}: {path}")]
    Ply {
        /// What is wrong with it.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// A file operation that failed.
    #[error("cannot {action}: {source}: {path}")]
    Io {
        /// What was attempted ("read", "write", "rename").
        action: &'static str,
        /// The OS error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// Invalid geometry (pose, box, grid).
    #[error(transparent)]
    Geom(#[from] GeomError),
}
