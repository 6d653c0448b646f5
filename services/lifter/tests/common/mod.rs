//! Helpers shared by the lifter's tests.

use std::path::{Path, PathBuf};

use egovox_evl::config::{EncoderConfig, EvlConfig};
use egovox_evl::cpu::CpuEvl;

/// A 16^3 model over RGB only, random weights; returns (config path, weights path).
#[allow(dead_code)] // not every test binary uses it
pub fn tiny_model(dir: &Path) -> (PathBuf, PathBuf) {
    let mut cfg = EvlConfig::builtin("cpu").expect("cpu config");
    cfg.name = "tiny".into();
    if let EncoderConfig::SmallCnn(c) = &mut cfg.encoder {
        c.channels = vec![8, 8, 8];
        c.out_dim = 8;
    }
    cfg.lifter.voxel_size_dhw = [16, 16, 16];
    cfg.lifter.free_space_samples = 4;
    cfg.neck.widths = vec![8, 12, 16];
    cfg.neck.out_dim = 8;
    cfg.heads.hidden_dim = 8;
    // every voxel is a candidate, so random weights still give boxes
    cfg.decoding.det_thresh = 0.0;
    cfg.decoding.top_k = 16;
    cfg.validate().expect("tiny config");
    let config = dir.join("tiny.json");
    std::fs::write(&config, serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    let weights = dir.join("tiny.safetensors");
    CpuEvl::new(&cfg, 3).unwrap().save(&weights).unwrap();
    (config, weights)
}

/// A small model of the released structure (DINOv2 with 4 blocks of width 32, DPT to 8
/// channels, the released neck on a 16^3 grid, 16-wide heads) with weights from the reference
/// fixtures' rule, written in efm3d's key layout; returns (config path, weights path).
#[allow(dead_code)] // not every test binary uses it
pub fn tiny_released_model(dir: &Path) -> (PathBuf, PathBuf) {
    let mut cfg = EvlConfig::builtin("lite").expect("lite config");
    cfg.name = "tiny-released".into();
    if let EncoderConfig::Dinov2(v) = &mut cfg.encoder {
        v.embed_dim = 32;
        v.depth = 4;
        v.num_heads = 2;
        v.mlp_ratio = 2.0;
        v.out_blocks = vec![0, 1, 2, 3];
    }
    cfg.upsampler = egovox_evl::config::UpsamplerConfig::Dpt {
        hidden_dim: 16,
        out_dim: 8,
    };
    cfg.lifter.voxel_size_dhw = [16, 16, 16];
    cfg.lifter.free_space_samples = 4;
    // deterministic free space, so the live and the direct run sample the same rays
    cfg.lifter.free_space_mode = egovox_evl::config::FreeSpaceMode::Uniform;
    cfg.heads.hidden_dim = 16;
    cfg.decoding.det_thresh = 0.0;
    cfg.decoding.top_k = 16;
    cfg.validate().expect("tiny released config");
    let config = dir.join("tiny-released.json");
    std::fs::write(&config, serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    let weights = dir.join("tiny-released.safetensors");
    egovox_evl::model::write_rule_weights(&cfg, &weights).unwrap();
    (config, weights)
}
