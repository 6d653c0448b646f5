//! Egocentric Voxel Lifting (EVL) in candle, with the structure and key names of the released
//! reference model so its checkpoints load by path.
//!
//! Inputs: snippets of posed, calibrated Aria frames and semi-dense points (`data` builds them from
//! scene folders; the lifter takes them from any source). Outputs: the lifted feature volume
//! (`lifter`), dense head outputs and decoded 3D boxes (`net3d`), and training targets (`data`).
//! `weights` loads rule-generated, safetensors or torch weights strictly; `released` assembles
//! the released `lite` / `release` model from the modules; `model` is the one type the nodes
//! hold (`cpu` or released, chosen by the config file). The 3D operators candle lacks come from
//! `egovox-ops`. This crate never touches the bus or the clock.

pub mod config;
pub mod cpu;
pub mod data;
pub mod dpt;
pub mod eval;
pub mod fixtures;
pub mod flops;
pub mod lifter;
pub mod live;
pub mod model;
pub mod net3d;
pub mod released;
pub mod train;
pub mod vit;
pub mod weights;
