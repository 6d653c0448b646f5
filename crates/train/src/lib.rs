//! Training and offline evaluation of EVL on folders of ASE-layout scenes (real ASE or the
//! simulator's).
//!
//! * [`data`]: scene folders (images, ray-distance depth, `trajectory.csv`, `calibration.json`,
//!   efm3d OBB CSVs, MPS semi-dense points) read into the model's snippets, augmentation, and
//!   dense targets on the EVL voxel grid shaped like the heads' outputs.
//! * [`train`]: the loss terms, the learning-rate schedule and AdamW, and the deterministic,
//!   resumable training loop of the cpu model.
//! * [`eval`]: snippet-level mAP of a model over scene folders, as efm3d evaluates snippets.
//!
//! The model itself is `egovox-evl`'s; this crate never touches the bus or the clock.

pub mod data;
pub mod eval;
pub mod train;
