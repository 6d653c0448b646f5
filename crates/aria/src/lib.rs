//! Readers of Project Aria and EFM3D data formats.
//!
//! This crate parses files into plain typed values: it knows the formats, not the pipeline. It
//! never writes recordings, talks to the bus or runs a model (`egovox-import` turns what it
//! reads into MCAP channels; the model's data loaders and the metrics read through it too).
//! Every reader takes a [`Diagnostics`] that counts what it skipped and why, and fails with a
//! [`FormatError`] naming file, line and column.
//!
//! * [`calib`]: camera calibrations (MPS online calibration, the factory calibration of a VRS
//!   file, ASE/ADT calibration JSON) as Fisheye624 or linear cameras.
//! * [`trajectory`]: closed-loop trajectories (MPS, ASE, ADT) with pose interpolation.
//! * [`points`]: semi-dense points and their per-frame observations (MPS, ASE).
//! * [`obb_csv`]: efm3d's oriented-box CSV, read and written.
//! * [`ply`]: PLY meshes (GT meshes of ASE and ADT).
//! * [`taxonomy`]: the class taxonomies (ASE, ADT, ATEK) mapped onto EFM3D's classes.
//! * [`vrs`]: VRS recordings through the official `projectaria-tools` Python package.
//! * [`wds`]: WebDataset shards (tar members grouped into samples by key).
//! * [`torch`]: `torch.save` files of tensors, read from memory (zip + a restricted pickle
//!   machine that builds values and calls nothing).
//! * [`atek`]: ATEK's EFM samples (cameras, trajectory, semi-dense points, GT boxes), the layout
//!   that efm3d's `atek_wds_dataset.py` loads.
//! * [`csv`]: the CSV reader the others share (header lookup, typed cells with locations).

pub mod atek;
pub mod calib;
pub mod csv;
pub mod diagnostics;
pub mod error;
pub mod obb_csv;
pub mod ply;
pub mod points;
pub mod taxonomy;
pub mod torch;
pub mod trajectory;
pub mod vrs;
pub mod wds;

pub use diagnostics::{Diagnostics, InputSummary, Warning};
pub use error::{FormatError, Location, PIP_INSTALL};
pub use obb_csv::{OBB_CSV_HEADER, ObbRow, read_obb_csv, write_obb_rows};
pub use vrs::PythonConfig;
