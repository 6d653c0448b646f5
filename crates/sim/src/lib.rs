//! egovox-sim: synthetic ASE-like egocentric data with exact ground truth.
//!
//! Job: from a seed, build 1-4 connected furnished rooms, walk a person through them at head
//! height, ray-cast the Aria RGB and SLAM cameras (Fisheye624, real extrinsics) at 10 Hz and
//! write an ASE-layout scene folder: images, GT ray depth and instance masks per stream, the MPS
//! trajectory, semi-dense points with observations, SceneScript, GT OBBs, GT mesh, calibration.
//! Inputs/outputs: a seed and a duration in; files in a folder out (see [`simulate`]).
//! Same seed = same bytes, whatever the thread count. It never touches the bus, never writes
//! MCAP and never reads the clock for anything it writes.

#![warn(missing_docs)]

pub mod cameras;
pub mod error;
pub mod freespace;
pub mod furniture;
pub mod geometry;
pub mod noise;
pub mod output;
pub mod points;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod simulate;
pub mod taxonomy;
pub mod texture;
pub mod topdown;
pub mod trajectory;

pub use cameras::{Stream, calibration};
pub use error::SimError;
pub use scene::{Scene, generate_scene};
pub use simulate::{FIRST_SPLIT_SEED, HELD_OUT_FIRST_SEED, SimConfig, SimOutput, Split, simulate};
pub use taxonomy::{ASE_CLASS_NAMES, ObjectClass};
pub use topdown::render_top_down;
pub use trajectory::{MotionPhase, Trajectory, generate_trajectory};
