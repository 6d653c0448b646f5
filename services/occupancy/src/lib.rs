//! Occupancy node: lifted volumes become local occupancy volumes on `pred/occupancy`.
//!
//! Each `lifted` volume runs through the model's 3D net and occupancy head; the sigmoid
//! probabilities (1 channel, the volume's grid and time window) are published zstd-compressed for
//! the fuser. A volume of the wrong shape or with non-finite values is rejected and counted. It
//! relays the clock it follows so the fuser stays in lockstep. No math here.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_detector::{occupancy_volume, volume_input};
use egovox_evl::cpu::HeadSet;
use egovox_evl::model::{EvlModel, ModelFiles};
use egovox_proto::{topics, v1};

/// Occupancy node options (one to one with `egovox node occupancy` flags).
#[derive(Clone)]
pub struct OccupancyNodeConfig {
    pub model_config: PathBuf,
    pub weights: PathBuf,
    /// DINOv2 weights for a released checkpoint without them.
    pub backbone_weights: Option<PathBuf>,
    /// The model already loaded in this process (shared by the model nodes of `egovox run` and
    /// `demo`); when absent the node loads its own from the files above.
    pub preloaded: Option<Arc<EvlModel>>,
    /// The node whose relayed clock paces this one (the lifter).
    pub upstream: Option<String>,
    /// Return at the end of the replayed stream.
    pub stop_on_eos: bool,
}

impl OccupancyNodeConfig {
    /// The model's files.
    pub fn files(&self) -> ModelFiles {
        ModelFiles {
            config: self.model_config.clone(),
            weights: self.weights.clone(),
            backbone: self.backbone_weights.clone(),
        }
    }

    pub fn new(model_config: PathBuf, weights: PathBuf) -> Self {
        Self {
            model_config,
            weights,
            backbone_weights: None,
            preloaded: None,
            upstream: Some("lifter".into()),
            stop_on_eos: false,
        }
    }
}

/// What the occupancy node did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct OccupancySummary {
    pub volumes: u64,
    pub rejected: u64,
    /// 3D net + head time (s).
    pub compute_s: f64,
}

/// Runs the occupancy node until shutdown (or the end of the stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: OccupancyNodeConfig) -> anyhow::Result<OccupancySummary> {
    let model = match &cfg.preloaded {
        Some(m) => m.clone(),
        None => Arc::new(EvlModel::load(&cfg.files()).context("loading the EVL model")?),
    };
    let publisher = ctx.publisher::<v1::Volume>(topics::PRED_OCCUPANCY).await?;
    let mut inbox = ctx
        .inbox_following::<v1::Volume>(cfg.upstream.as_deref())
        .await?;
    inbox.subscribe(topics::LIFTED, |m| m).await?;
    inbox.relay_clock().await?;
    ctx.announce().await?;

    let mut summary = OccupancySummary::default();
    while let Some(input) = inbox.next().await {
        let received = match input {
            Input::Message(m) => m,
            Input::EndOfStream(_) if cfg.stop_on_eos => break,
            Input::EndOfStream(_) => continue,
        };
        let vol = received.value;
        let (input, _grid) = match volume_input(&vol, &model) {
            Ok(v) => v,
            Err(reason) => {
                summary.rejected += 1;
                ctx.reject(topics::LIFTED, &reason);
                continue;
            }
        };
        let m = model.clone();
        let t0 = std::time::Instant::now();
        let result = tokio::task::spawn_blocking(move || {
            let (heads, _, _) = m.forward_volume(&input, HeadSet::Occupancy)?;
            anyhow::Ok(heads.occ_pr.flatten_all()?.to_vec1::<f32>()?)
        })
        .await
        .context("occupancy task")?;
        summary.compute_s += t0.elapsed().as_secs_f64();
        let values = match result {
            Ok(v) => v,
            Err(e) => {
                summary.rejected += 1;
                ctx.reject(topics::LIFTED, &format!("occupancy failed: {e:#}"));
                continue;
            }
        };
        let stamp = vol.header.as_ref().map(|h| h.stamp_ns).unwrap_or_default();
        let out = occupancy_volume(&vol, &values)?;
        publisher
            .put(&out, received.log_time_ns.unwrap_or(stamp.max(0) as u64))
            .await?;
        summary.volumes += 1;
    }
    // the end of stream goes on to the nodes that follow this one after the final outputs
    inbox.finish().await;
    ctx.close().await;
    Ok(summary)
}
