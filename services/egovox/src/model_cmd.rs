//! `egovox model inspect|rule-weights`: what a weights file holds, and full-size checkpoints in
//! efm3d's layout from the reference fixtures' deterministic weight rule.

use std::path::PathBuf;

use anyhow::Context;
use egovox_evl::config::EvlConfig;
use egovox_evl::model;

/// `egovox model` subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum ModelCommand {
    /// The variant a weights file matches, its tensor and parameter counts, and (with
    /// --model-config) whether it loads strictly.
    Inspect {
        /// Weights: efm3d's `.pth` checkpoint, safetensors, or a DINOv2 backbone file.
        weights: PathBuf,
        /// Check a strict load against this config.
        #[arg(long)]
        model_config: Option<PathBuf>,
        /// DINOv2 weights to complete the checkpoint with for the strict load.
        #[arg(long)]
        backbone_weights: Option<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Write every state_dict entry of a lite/release config with the deterministic weight rule
    /// of the reference fixtures (safetensors, efm3d's key names): a full-size checkpoint for
    /// tests and benchmarks. Its detections mean nothing.
    RuleWeights {
        #[arg(long)]
        model_config: PathBuf,
        #[arg(short, long)]
        out: PathBuf,
    },
}

/// Runs `egovox model ...`; a strict-load failure of `inspect` exits non-zero.
pub fn run(cmd: ModelCommand) -> anyhow::Result<()> {
    match cmd {
        ModelCommand::Inspect {
            weights,
            model_config,
            backbone_weights,
            json,
        } => {
            let report = model::inspect(
                &weights,
                model_config.as_deref(),
                backbone_weights.as_deref(),
            )?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{report}");
            }
            if let Some((cfg, Err(e))) = &report.strict {
                anyhow::bail!(
                    "{} does not load against {}: {e}",
                    weights.display(),
                    cfg.display()
                );
            }
            Ok(())
        }
        ModelCommand::RuleWeights { model_config, out } => {
            let cfg = EvlConfig::load(&model_config)
                .with_context(|| format!("model config {}", model_config.display()))?;
            let t0 = std::time::Instant::now();
            let n = model::write_rule_weights(&cfg, &out)?;
            let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            println!(
                "wrote {n} tensors of `{}` ({:.1} MB) to {} in {:.1} s",
                cfg.name,
                bytes as f64 / 1e6,
                out.display(),
                t0.elapsed().as_secs_f64()
            );
            Ok(())
        }
    }
}
