//! Lifter node: the live camera streams and semi-dense points become lifted feature volumes.
//!
//! Keeps the last `t_frames` frames of every stream the model consumes and the recent point
//! observations (`egovox_evl::live::SnippetWindow`); every `stride_ns` of RGB capture time it
//! runs the model's first half (image encoder, lifting into the gravity-aligned grid anchored at
//! the newest RGB camera, point and free-space masks) and publishes the `(F'+2, D, H, W)` volume
//! on `lifted`, with the grid and the snippet's time window. Frames that cannot be decoded or go
//! back in time are rejected (counted) and the window keeps what it had. It relays the replay
//! clock so the detector and occupancy nodes stay in lockstep behind it. No math here.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_evl::cpu::InputAblation;
use egovox_evl::feature_cache::FrameFeatureCache;
use egovox_evl::live::{SnippetWindow, WindowConfig, decode_frame, grid_spec};
use egovox_evl::model::{EvlModel, ModelFiles};
use egovox_evl::snippet::VoxelGrid;
use egovox_geom::Stream;
use egovox_proto::volume::encode_volume_f32;
use egovox_proto::{topics, v1};

/// Lifter node options (one to one with `egovox node lifter` flags).
#[derive(Clone)]
pub struct LifterNodeConfig {
    /// Model config (JSON) and weights (safetensors or efm3d's torch checkpoint).
    pub model_config: PathBuf,
    pub weights: PathBuf,
    /// DINOv2 weights for a released checkpoint without them.
    pub backbone_weights: Option<PathBuf>,
    /// The model already loaded in this process (shared by the model nodes of `egovox run` and
    /// `demo`); when absent the node loads its own from the files above.
    pub preloaded: Option<Arc<EvlModel>>,
    /// RGB capture time between two lifted volumes (cpu: 0.5 s; the reference: 0.1 s).
    pub stride_ns: i64,
    /// Frames per snippet (EFM3D: 10).
    pub t_frames: usize,
    /// Inputs removed (ablations).
    pub ablation: InputAblation,
    /// zstd-compress the published volumes (for networks; in one process it only costs time).
    pub compress: bool,
    /// Return at the end of the replayed stream.
    pub stop_on_eos: bool,
}

impl LifterNodeConfig {
    pub fn new(model_config: PathBuf, weights: PathBuf) -> Self {
        Self {
            model_config,
            weights,
            backbone_weights: None,
            preloaded: None,
            stride_ns: 500_000_000,
            t_frames: 10,
            ablation: InputAblation::default(),
            compress: false,
            stop_on_eos: false,
        }
    }
}

/// Most semi-dense points one `PointObservations` message may carry (an Aria frame observes a
/// few thousand); larger messages are rejected before any work is done on them.
pub const MAX_POINTS_PER_MESSAGE: usize = 1_000_000;

/// What the lifter did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct LifterSummary {
    pub frames: u64,
    pub point_messages: u64,
    pub rejected: u64,
    pub volumes: u64,
    /// Total encode + lift + masks time (s).
    pub lift_s: f64,
    /// Frames the encoder ran on, and frames whose features came from the cache (encoded for
    /// an earlier, overlapping snippet).
    pub encoded_frames: u64,
    pub reused_frames: u64,
    /// Frames and point messages (`sensor/*`) the inbox dropped because the lifter fell behind
    /// (realtime; clock ticks superseded by newer ones are not counted).
    pub dropped: u64,
}

enum In {
    Frame(Stream, v1::CameraFrame),
    Points(v1::PointObservations),
}

fn stream_of(name: &str) -> Option<Stream> {
    Stream::ALL.into_iter().find(|s| s.name() == name)
}

/// Runs the lifter until shutdown (or the end of the stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: LifterNodeConfig) -> anyhow::Result<LifterSummary> {
    let files = ModelFiles {
        config: cfg.model_config.clone(),
        weights: cfg.weights.clone(),
        backbone: cfg.backbone_weights.clone(),
    };
    let model = match &cfg.preloaded {
        Some(m) => m.clone(),
        None => Arc::new(EvlModel::load(&files).context("loading the EVL model")?),
    };
    let streams = model.streams();
    // Each frame is encoded once: overlapping snippets reuse its features (two snippets' worth
    // per stream covers any stride).
    let cache = std::sync::Arc::new(std::sync::Mutex::new(FrameFeatureCache::new(
        2 * cfg.t_frames,
    )));
    let mut window = SnippetWindow::new(WindowConfig::new(streams.clone(), cfg.t_frames))
        .context("snippet window")?;
    let publisher = ctx.publisher::<v1::Volume>(topics::LIFTED).await?;
    let mut inbox = ctx.inbox::<In>().await?;
    // Realtime: the inbox keeps a snippet's worth of frames per stream, so the frames arriving
    // while a snippet is lifted are queued rather than dropped and the window has no gaps (a
    // lifter that cannot keep up still drops, counted, once it is a whole snippet behind).
    let queue = match ctx.pace() {
        egovox_bus::Pace::Realtime => egovox_bus::Queue::LatestWins(cfg.t_frames + 2),
        egovox_bus::Pace::Lockstep => egovox_bus::Queue::Fifo,
    };
    for &s in &streams {
        inbox
            .subscribe_with(
                &topics::camera_frame_topic(s.name()),
                queue,
                move |m: v1::CameraFrame| In::Frame(s, m),
            )
            .await?;
    }
    inbox
        .subscribe_with(topics::POINTS, queue, In::Points)
        .await?;
    inbox.relay_clock().await?;
    ctx.announce().await?;

    let mut summary = LifterSummary::default();
    let mut last_volume_ns: Option<i64> = None;
    while let Some(input) = inbox.next().await {
        let received = match input {
            Input::Message(m) => m,
            Input::EndOfStream(_) if cfg.stop_on_eos => break,
            Input::EndOfStream(_) => continue,
        };
        let log_ns = received.log_time_ns;
        match received.value {
            In::Points(p) => {
                let Some(t) = p.header.as_ref().map(|h| h.stamp_ns) else {
                    summary.rejected += 1;
                    ctx.reject(topics::POINTS, "points without header");
                    continue;
                };
                if p.xyz_world.len() > 3 * MAX_POINTS_PER_MESSAGE {
                    summary.rejected += 1;
                    let n = p.xyz_world.len() / 3;
                    ctx.reject(
                        topics::POINTS,
                        &format!("{n} points in one message (at most {MAX_POINTS_PER_MESSAGE})"),
                    );
                    continue;
                }
                if p.xyz_world.len() % 3 != 0 {
                    summary.rejected += 1;
                    ctx.reject(topics::POINTS, "xyz_world is not a multiple of 3");
                    continue;
                }
                let xyz: Vec<[f32; 3]> = p
                    .xyz_world
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect();
                match window.push_points(t, &xyz, &p.inv_dist_std, &p.uid) {
                    Ok(()) => summary.point_messages += 1,
                    Err(e) => {
                        summary.rejected += 1;
                        ctx.reject(topics::POINTS, &e.to_string());
                    }
                }
            }
            In::Frame(stream, msg) => {
                let topic = received.topic;
                if stream_of(&msg.stream).is_some_and(|s| s != stream) {
                    summary.rejected += 1;
                    ctx.reject(&topic, &format!("frame of stream `{}`", msg.stream));
                    continue;
                }
                let pushed = decode_frame(&msg, stream).and_then(|f| window.push_frame(stream, f));
                if let Err(e) = pushed {
                    summary.rejected += 1;
                    ctx.reject(&topic, &e.to_string());
                    continue;
                }
                summary.frames += 1;
                if stream != Stream::Rgb {
                    continue;
                }
                let Some(now) = window.latest_time_ns() else {
                    continue;
                };
                // 1 ms of slack: frame clocks jitter around the nominal period.
                let due = last_volume_ns.is_none_or(|t| now - t >= cfg.stride_ns - 1_000_000);
                if !due {
                    continue;
                }
                let snippet = match window.snippet() {
                    Ok(s) => s,
                    Err(e) => {
                        tracing::debug!(reason = %e, "no snippet yet");
                        continue;
                    }
                };
                let m = model.clone();
                let ablation = cfg.ablation;
                let task_cache = cache.clone();
                let lifted = tokio::task::spawn_blocking(move || {
                    let grid = VoxelGrid::for_snippet(&snippet, &m.cfg().lifter)?;
                    let mut cache = task_cache
                        .lock()
                        .map_err(|_| anyhow::anyhow!("the feature cache lock is poisoned"))?;
                    let out = m.lift_volume_cached(&snippet, &grid, ablation, &mut cache)?;
                    anyhow::Ok((snippet.times_ns, grid, out))
                })
                .await
                .context("lifting task")?;
                let (times, grid, out) = match lifted {
                    Ok(v) => v,
                    Err(e) => {
                        summary.rejected += 1;
                        ctx.reject(&topic, &format!("lifting failed: {e:#}"));
                        continue;
                    }
                };
                let t = out.times;
                summary.lift_s += t.encode + t.lift + t.masks;
                if let Ok(c) = cache.lock() {
                    (summary.encoded_frames, summary.reused_frames) = (c.misses, c.hits);
                }
                let values: Vec<f32> = out.volume.flatten_all()?.to_vec1()?;
                let channels = out.volume.dim(1)? as u32;
                let spec = grid_spec(&grid)?;
                let header = v1::Header {
                    stamp_ns: now,
                    seq: summary.volumes + 1, // snippet number, from 1
                    recording_id: msg
                        .header
                        .as_ref()
                        .map(|h| h.recording_id.clone())
                        .unwrap_or_default(),
                };
                let mut vol = encode_volume_f32(
                    header,
                    v1::GridSpec::from(&spec),
                    channels,
                    &values,
                    "lifted",
                    cfg.compress,
                )?;
                vol.window_start_ns = times.first().copied().unwrap_or(now);
                vol.window_end_ns = now;
                publisher
                    .put(&vol, log_ns.unwrap_or(now.max(0) as u64))
                    .await?;
                summary.volumes += 1;
                last_volume_ns = Some(now);
            }
        }
    }
    // the end of stream goes on to the nodes that follow this one after the final outputs
    inbox.finish().await;
    summary.dropped = ctx.stats().dropped_on(|t| t.starts_with("sensor/"));
    ctx.close().await;
    Ok(summary)
}
