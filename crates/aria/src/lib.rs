//! Readers of Project Aria and EFM3D data formats.
//!
//! This crate parses files into plain typed values: it knows the formats, not the pipeline. It
//! never writes recordings, talks to the bus or runs a model (the importers in
//! `egovox-recording` turn what it reads into MCAP channels).
//!
//! * [`wds`]: WebDataset shards (tar members grouped into samples by key).
//! * [`torch`]: `torch.save` files of tensors, read from memory (zip + a restricted pickle
//!   machine that builds values and calls nothing).
//! * [`atek`]: ATEK's EFM samples (cameras, trajectory, semi-dense points, GT boxes), the layout
//!   that efm3d's `atek_wds_dataset.py` loads.

pub mod atek;
pub mod torch;
pub mod wds;
