//! Helpers shared by the lifter's tests.

use std::path::{Path, PathBuf};

use egovox_evl::config::{EncoderConfig, EvlConfig};
use egovox_evl::cpu::CpuEvl;

/// A 16^3 model over RGB only, random weights; returns (config path, weights path).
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
