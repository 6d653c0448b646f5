//! Egocentric Voxel Lifting (EVL) in candle, with the structure and key names of the released
//! reference model so its checkpoints load by path.
//!
//! Inputs: [`snippet::Snippet`]s of posed, calibrated Aria frames and semi-dense points (`live`
//! keeps them from the bus; `egovox-train` reads them from scene folders). Outputs: the lifted
//! feature volume (`lifter`), dense head outputs and decoded 3D boxes (`net3d`).
//! `weights` loads rule-generated, safetensors or torch weights strictly; `released` assembles
//! the released `lite` / `release` model from the modules; `model` is the one type the nodes
//! hold (`cpu` or released, chosen by the config file). The 3D operators candle lacks come from
//! `egovox-ops`. Training (data loading, targets, losses, the trainer, snippet evaluation) is
//! `egovox-train`'s. This crate never touches the bus or the clock.

pub mod config;
pub mod cpu;
pub mod dpt;
pub mod feature_cache;
pub mod flops;
pub mod lifter;
pub mod live;
pub mod model;
pub mod net3d;
pub mod released;
pub mod snippet;
pub mod vit;
pub mod weights;
