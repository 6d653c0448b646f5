//! Detector node: lifted volumes become world-frame 3D boxes on `pred/obbs`.
//!
//! Each `lifted` volume runs through the model's 3D net and the centerness, box and class heads;
//! the released post-processing (heat-map NMS, threshold, top-k) gives boxes in the voxel frame,
//! moved into the world by the volume's grid pose and published as one `Boxes` message per
//! snippet (stamp = the snippet's last RGB frame, window = its time span, class distribution per
//! box for the tracker). A volume of the wrong shape or with non-finite values is rejected and
//! counted. It relays the clock it follows so the tracker stays in lockstep. No math here.
//!
//! With `occupancy` set the node also runs the occupancy head on the same 3D net output and
//! publishes `pred/occupancy` as the occupancy node would: one trunk for both heads, for graphs
//! that run both in one process (the occupancy node stays for graphs that split them).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use candle_core::{Device, Tensor};
use egovox_bus::{Input, NodeContext};
use egovox_evl::cpu::HeadSet;
use egovox_evl::live::{voxel_grid, world_boxes};
use egovox_evl::model::{EvlModel, ModelFiles};
use egovox_geom::VoxelGridSpec;
use egovox_proto::volume::{decode_volume_f32, encode_volume_f32};
use egovox_proto::{taxonomy, topics, v1};

/// Detector node options (one to one with `egovox node detector` flags).
#[derive(Clone)]
pub struct DetectorNodeConfig {
    pub model_config: PathBuf,
    pub weights: PathBuf,
    /// DINOv2 weights for a released checkpoint without them.
    pub backbone_weights: Option<PathBuf>,
    /// The model already loaded in this process (shared by the model nodes of `egovox run` and
    /// `demo`); when absent the node loads its own from the files above.
    pub preloaded: Option<Arc<EvlModel>>,
    /// Detection threshold on the NMS'd centerness (None: the model config's).
    pub det_thresh: Option<f32>,
    /// Also publish the occupancy head's output on `pred/occupancy` (the 3D net runs once for
    /// both).
    pub occupancy: bool,
    /// The node whose relayed clock paces this one (the lifter).
    pub upstream: Option<String>,
    /// Return at the end of the replayed stream.
    pub stop_on_eos: bool,
}

impl DetectorNodeConfig {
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
            det_thresh: None,
            occupancy: false,
            upstream: Some("lifter".into()),
            stop_on_eos: false,
        }
    }
}

/// What the detector did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct DetectorSummary {
    pub volumes: u64,
    pub rejected: u64,
    pub boxes: u64,
    /// Occupancy volumes published (with `occupancy`).
    pub occupancy_volumes: u64,
    /// 3D net + heads + decoding time (s).
    pub compute_s: f64,
    /// `(stamp, boxes)` of every published snippet.
    pub per_snippet: Vec<(i64, usize)>,
}

/// The `(1, C, D, H, W)` tensor and grid of a lifted volume, checked against the model.
pub fn volume_input(
    vol: &v1::Volume,
    model: &EvlModel,
) -> Result<(Tensor, egovox_evl::snippet::VoxelGrid), String> {
    let g = vol.grid.as_ref().ok_or("volume without grid")?;
    let spec = VoxelGridSpec::try_from(g).map_err(|e| e.to_string())?;
    let grid = voxel_grid(&spec);
    let want_c = model.volume_channels();
    if vol.channels as usize != want_c || grid.dims_dhw != model.cfg().lifter.voxel_size_dhw {
        return Err(format!(
            "volume of {} channels on a {:?} grid, the model takes {want_c} on {:?}",
            vol.channels,
            grid.dims_dhw,
            model.cfg().lifter.voxel_size_dhw
        ));
    }
    let values = decode_volume_f32(vol).map_err(|e| e.to_string())?;
    let [d, h, w] = grid.dims_dhw;
    let t =
        Tensor::from_vec(values, (1, want_c, d, h, w), &Device::Cpu).map_err(|e| e.to_string())?;
    Ok((t, grid))
}

/// The `pred/occupancy` message of a lifted volume: the occupancy head's probabilities (`D*H*W`,
/// one channel) on the volume's grid and time window, zstd-compressed.
pub fn occupancy_volume(vol: &v1::Volume, probs: &[f32]) -> anyhow::Result<v1::Volume> {
    let header = vol.header.clone().unwrap_or_default();
    let grid = vol.grid.unwrap_or_default();
    let mut out = encode_volume_f32(header, grid, 1, probs, "occupancy", true)?;
    out.window_start_ns = vol.window_start_ns;
    out.window_end_ns = vol.window_end_ns;
    Ok(out)
}

/// Runs the detector until shutdown (or the end of the stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: DetectorNodeConfig) -> anyhow::Result<DetectorSummary> {
    let model = match &cfg.preloaded {
        Some(m) => m.clone(),
        None => Arc::new(EvlModel::load(&cfg.files()).context("loading the EVL model")?),
    };
    let det_thresh = cfg.det_thresh;
    let publisher = ctx.publisher::<v1::Boxes>(topics::PRED_OBBS).await?;
    let occupancy = match cfg.occupancy {
        true => Some(ctx.publisher::<v1::Volume>(topics::PRED_OCCUPANCY).await?),
        false => None,
    };
    let heads_wanted = match cfg.occupancy {
        true => HeadSet::All,
        false => HeadSet::Detection,
    };
    let mut inbox = ctx
        .inbox_following::<v1::Volume>(cfg.upstream.as_deref())
        .await?;
    inbox.subscribe(topics::LIFTED, |m| m).await?;
    inbox.relay_clock().await?;
    ctx.announce().await?;

    let mut summary = DetectorSummary::default();
    while let Some(input) = inbox.next().await {
        let received = match input {
            Input::Message(m) => m,
            Input::EndOfStream(_) if cfg.stop_on_eos => break,
            Input::EndOfStream(_) => continue,
        };
        let vol = received.value;
        let (input, grid) = match volume_input(&vol, &model) {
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
            let (heads, _, _) = m.forward_volume(&input, heads_wanted)?;
            let (_, dets) = m.decode_at(&heads, det_thresh)?;
            let occ = match heads_wanted {
                HeadSet::All => Some(heads.occ_pr.flatten_all()?.to_vec1::<f32>()?),
                _ => None,
            };
            anyhow::Ok((dets, occ))
        })
        .await
        .context("detection task")?;
        summary.compute_s += t0.elapsed().as_secs_f64();
        let (dets, occ) = match result {
            Ok(d) => d,
            Err(e) => {
                summary.rejected += 1;
                ctx.reject(topics::LIFTED, &format!("detection failed: {e:#}"));
                continue;
            }
        };
        let boxes: Vec<v1::OrientedBox> = dets
            .first()
            .map(|d| world_boxes(d, &grid))
            .unwrap_or_default()
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let name = taxonomy::ASE_CLASSES
                    .get(b.class_id as usize)
                    .copied()
                    .unwrap_or("");
                let mut ob =
                    v1::OrientedBox::from_obb(&b.obb, b.class_id as i32, name, i as i64, b.prob);
                ob.class_probs = b.class_probs.clone();
                ob
            })
            .collect();
        let stamp = vol
            .header
            .as_ref()
            .map(|h| h.stamp_ns)
            .unwrap_or(vol.window_end_ns);
        let occ_msg = match occ.map(|probs| occupancy_volume(&vol, &probs)) {
            Some(Ok(m)) => Some(m),
            Some(Err(e)) => {
                ctx.reject(topics::LIFTED, &format!("occupancy volume: {e:#}"));
                None
            }
            None => None,
        };
        summary.volumes += 1;
        summary.boxes += boxes.len() as u64;
        summary.per_snippet.push((stamp, boxes.len()));
        tracing::debug!(stamp_ns = stamp, boxes = boxes.len(), "snippet detections");
        let msg = v1::Boxes {
            header: Some(v1::Header {
                stamp_ns: stamp,
                // the snippet's number from the lifter, so consumers can count missed snippets
                seq: vol
                    .header
                    .as_ref()
                    .map(|h| h.seq)
                    .filter(|&s| s > 0)
                    .unwrap_or(summary.volumes),
                recording_id: vol
                    .header
                    .as_ref()
                    .map(|h| h.recording_id.clone())
                    .unwrap_or_default(),
            }),
            boxes,
            window_start_ns: vol.window_start_ns,
            window_end_ns: vol.window_end_ns,
            frame_id: "world".into(),
            grid: vol.grid,
        };
        let log_time = received.log_time_ns.unwrap_or(stamp.max(0) as u64);
        if let (Some(p), Some(occ)) = (&occupancy, occ_msg) {
            p.put(&occ, log_time).await?;
            summary.occupancy_volumes += 1;
        }
        publisher.put(&msg, log_time).await?;
    }
    // the end of stream goes on to the nodes that follow this one after the final outputs
    inbox.finish().await;
    ctx.close().await;
    Ok(summary)
}
