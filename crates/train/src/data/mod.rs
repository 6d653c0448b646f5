//! Training data for EVL: scene folders in the ASE layout, 1 s snippets, augmentation and
//! dense voxel targets.
//!
//! Inputs: a scene folder as the simulator (or ASE) writes it (images, ray-distance depth,
//! `trajectory.csv`, `calibration.json`, efm3d OBB CSVs, MPS semi-dense points). Outputs:
//! [`Snippet`]s (images as `(T, C, H, W)` f32 tensors, `CameraTw` rows, lifter poses, points,
//! visible GT boxes, GT depth) and [`Targets`] on the EVL voxel grid shaped like the heads'
//! outputs. Geometry is f64 throughout; only images, points and targets are f32.
//! Nothing here runs a network or writes files.

pub mod augment;
pub mod scene;
pub mod snippet;
pub mod targets;

use std::path::PathBuf;

pub use augment::{
    AugmentRecord, Augmentation, GeometricAugment, PhotometricAugment, PhotometricParams,
};
pub use scene::{NUM_CLASSES, SceneCamera, SceneData};
pub use snippet::SnippetOptions;
pub use targets::{
    OccupancyRays, TargetBuilder, TargetConfig, Targets, VoxelBox, YawConvention,
    canonical_yaw_size,
};
// The snippet types of the model crate, which every part of this one builds or reads.
pub use egovox_evl::snippet::{
    DEFAULT_MAX_POINTS_PER_FRAME, SceneBox, Snippet, SnippetError, StreamSnippet, VoxelGrid,
};

pub use egovox_geom::Stream;

/// Errors of scene loading, snippet sampling and target building. Messages end with the path.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or folder could not be read.
    #[error("cannot read ({source}): {}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Bad content at a line of a text file (`line` is 1-based; 0 = the file as a whole).
    #[error("line {line}: {detail}: {}", path.display())]
    Parse {
        path: PathBuf,
        line: u64,
        detail: String,
    },
    /// A file the requested data needs is absent.
    #[error("missing {what}: {}", path.display())]
    Missing { what: String, path: PathBuf },
    /// An image could not be decoded or has the wrong size.
    #[error("image: {detail}: {}", path.display())]
    Image { path: PathBuf, detail: String },
    /// An error of the Aria file readers (it names file, line and column).
    #[error(transparent)]
    Import(#[from] egovox_aria::FormatError),
    /// A request that does not fit the scene (frame range, stream, sizes).
    #[error("{0}")]
    Request(String),
    #[error(transparent)]
    Geom(#[from] egovox_geom::GeomError),
    #[error(transparent)]
    Lifter(#[from] egovox_evl::lifter::LifterError),
    #[error(transparent)]
    Snippet(#[from] egovox_evl::snippet::SnippetError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
