//! Tracker node: per-snippet detections (`pred/obbs`) become tracked scene boxes (`scene/obbs`).
//!
//! Every `pred/obbs` message is one tracker update (`egovox_scene::ObbTracker` with the
//! node's `TrackerConfig`: `egovox node tracker` and the demo graph take the model's tuned
//! settings file when there is one, else confirmation in time; `--released` gives the reference's); after each update the scene (confirmed tracks after 3D NMS, `instance_id` = track
//! id) is published on `scene/obbs` and kept for the `scene/obbs` queryable, so a viewer that joins
//! late gets it at once; at the end of the stream the scene is every confirmed track of the
//! sequence (the live one hides tracks unseen for `hide_after_s`). With `state`, the tracker's
//! full state is restored from that file at start (same tracks, same ids) and written back every
//! `snapshot_every` updates and at the end. Invalid
//! boxes are rejected one by one (counted) and the rest of the message is used; a message whose
//! time goes backwards is rejected whole. This crate holds no tracking math.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use egovox_bus::{Input, NodeContext};
use egovox_proto::{taxonomy, topics, v1};
use egovox_scene::{Detection, ObbTracker, Track, TrackerConfig};

/// Tracker node options (one to one with `egovox node tracker` flags).
#[derive(Debug, Clone)]
pub struct TrackerNodeConfig {
    pub tracker: TrackerConfig,
    /// Snapshot file: restored at start when it exists, written periodically and at the end.
    pub state: Option<PathBuf>,
    /// Write the snapshot after this many updates (and at the end of the stream).
    pub snapshot_every: u64,
    /// Return at the end of the replayed stream (otherwise run until shutdown).
    pub stop_on_eos: bool,
    /// The node whose relayed clock paces this one (the detector), or the replayer's clock.
    pub upstream: Option<String>,
}

impl Default for TrackerNodeConfig {
    fn default() -> Self {
        Self {
            tracker: TrackerConfig::released(),
            state: None,
            snapshot_every: 10,
            stop_on_eos: false,
            upstream: None,
        }
    }
}

/// What the tracker did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct TrackerSummary {
    pub updates: u64,
    pub detections: u64,
    pub rejected_boxes: u64,
    pub rejected_messages: u64,
    /// Tracks restored from the snapshot at start.
    pub restored_tracks: usize,
    /// Snippets numbered by the lifter that never arrived (gaps in `pred/obbs` header seq).
    pub missed_snippets: u64,
    /// The last published scene.
    pub scene: v1::Boxes,
}

/// The scene message of a tracker state, stamped `stamp_ns`: the live scene (tracks matched
/// in the last `hide_after_s`).
pub fn scene_boxes(tracker: &ObbTracker, stamp_ns: i64, seq: u64) -> v1::Boxes {
    boxes_message(&tracker.scene_tracks(), stamp_ns, seq)
}

/// The message of a set of tracks.
fn boxes_message(tracks: &[Track], stamp_ns: i64, seq: u64) -> v1::Boxes {
    let boxes = tracks.iter().map(track_box).collect();
    v1::Boxes {
        header: Some(v1::Header {
            stamp_ns,
            seq,
            recording_id: String::new(),
        }),
        boxes,
        window_start_ns: 0,
        window_end_ns: 0,
        frame_id: "world".into(),
        grid: None,
    }
}

fn track_box(t: &Track) -> v1::OrientedBox {
    let name = taxonomy::ASE_CLASSES
        .get(t.class_id as usize)
        .copied()
        .unwrap_or("");
    let mut b = v1::OrientedBox::from_obb(&t.obb, t.class_id as i32, name, t.id as i64, t.prob);
    b.class_probs = t.class_probs.clone();
    b
}

/// Detections of one `pred/obbs` message; invalid boxes come back as reasons.
pub fn detections(msg: &v1::Boxes, num_classes: usize) -> (Vec<Detection>, Vec<String>) {
    let mut out = Vec::with_capacity(msg.boxes.len());
    let mut bad = Vec::new();
    for (i, b) in msg.boxes.iter().enumerate() {
        let obb = match b.to_obb() {
            Ok(o) => o,
            Err(e) => {
                bad.push(format!("box {i}: {e}"));
                continue;
            }
        };
        if b.class_id < 0 || b.class_id as usize >= num_classes {
            bad.push(format!(
                "box {i}: class id {} outside 0..{num_classes}",
                b.class_id
            ));
            continue;
        }
        let class_probs = if b.class_probs.is_empty() {
            None
        } else if b.class_probs.len() == num_classes && b.class_probs.iter().all(|p| p.is_finite())
        {
            Some(b.class_probs.clone())
        } else {
            bad.push(format!(
                "box {i}: class distribution of {} values (finite, {num_classes} expected)",
                b.class_probs.len()
            ));
            continue;
        };
        out.push(Detection {
            obb,
            prob: b.probability,
            class_id: b.class_id as u32,
            class_probs,
        });
    }
    (out, bad)
}

/// Runs the tracker until shutdown (or the end of the stream with `stop_on_eos`).
pub async fn run(ctx: NodeContext, cfg: TrackerNodeConfig) -> anyhow::Result<TrackerSummary> {
    let mut summary = TrackerSummary::default();
    let mut tracker = match &cfg.state {
        Some(path) if path.exists() => {
            let t = ObbTracker::load_json(path)
                .with_context(|| format!("cannot restore the tracker from {}", path.display()))?;
            summary.restored_tracks = t.tracks().len();
            tracing::info!(path = %path.display(), tracks = summary.restored_tracks, next_id = t.next_id(), "tracker state restored");
            t
        }
        _ => ObbTracker::new(cfg.tracker.clone()).context("invalid tracker configuration")?,
    };
    let num_classes = tracker.config().num_classes;
    let publisher = ctx.publisher::<v1::Boxes>(topics::SCENE_OBBS).await?;
    let mut seq = 0u64;
    let initial = scene_boxes(&tracker, 0, seq);
    let latest = Arc::new(Mutex::new(initial.clone()));
    let served = latest.clone();
    let _queryable = ctx
        .bus()
        .serve::<v1::SceneQuery, v1::Boxes>(topics::SCENE_OBBS, move |_| {
            served.lock().unwrap_or_else(|e| e.into_inner()).clone()
        })
        .await?;
    summary.scene = initial;

    let mut inbox = ctx
        .inbox_following::<v1::Boxes>(cfg.upstream.as_deref())
        .await?;
    inbox.subscribe(topics::PRED_OBBS, |m| m).await?;
    inbox.relay_clock().await?;
    ctx.announce().await?;

    let mut since_snapshot = 0u64;
    let mut ended = false;
    let mut last_snippet: Option<u64> = None;
    while let Some(input) = inbox.next().await {
        let received = match input {
            Input::Message(m) => m,
            Input::EndOfStream(_) if cfg.stop_on_eos => {
                ended = true;
                break;
            }
            Input::EndOfStream(_) => continue,
        };
        let msg = received.value;
        let Some(stamp_ns) = msg.header.as_ref().map(|h| h.stamp_ns) else {
            summary.rejected_messages += 1;
            ctx.reject(topics::PRED_OBBS, "message without header");
            continue;
        };
        // Snippets are numbered by the lifter: a jump means snippets that never reached the
        // tracker (a detector down or overloaded). A number going back is a new lifter run.
        let snippet = msg.header.as_ref().map_or(0, |h| h.seq);
        if let Some(last) = last_snippet
            && snippet > last + 1
        {
            let missed = snippet - last - 1;
            summary.missed_snippets += missed;
            ctx.stats().add_detail("missed_snippets", missed);
            tracing::warn!(
                missed,
                after = last,
                "snippets missing upstream of the tracker"
            );
        }
        if snippet > 0 {
            last_snippet = Some(snippet);
        }
        let (dets, bad) = detections(&msg, num_classes);
        for reason in &bad {
            ctx.reject(topics::PRED_OBBS, reason);
        }
        summary.rejected_boxes += bad.len() as u64;
        if let Err(e) = tracker.update(stamp_ns, &dets) {
            summary.rejected_messages += 1;
            ctx.reject(topics::PRED_OBBS, &e.to_string());
            continue;
        }
        summary.updates += 1;
        summary.detections += dets.len() as u64;
        seq += 1;
        let scene = scene_boxes(&tracker, stamp_ns, seq);
        *latest.lock().unwrap_or_else(|e| e.into_inner()) = scene.clone();
        publisher
            .put(
                &scene,
                received.log_time_ns.unwrap_or(stamp_ns.max(0) as u64),
            )
            .await?;
        summary.scene = scene;
        since_snapshot += 1;
        if let Some(path) = &cfg.state
            && since_snapshot >= cfg.snapshot_every.max(1)
        {
            since_snapshot = 0;
            // A failed snapshot loses no live state: log it, keep tracking, try again later.
            if let Err(e) = tracker.save_json(path) {
                tracing::error!(error = %e, "tracker snapshot not written");
            }
        }
    }
    // At the end of the stream the scene is the whole sequence's: every confirmed track, also
    // those not seen in the last seconds (sequence-level evaluation scores this one).
    if ended {
        seq += 1;
        let stamp = summary.scene.header.as_ref().map_or(0, |h| h.stamp_ns);
        let scene = boxes_message(&tracker.sequence_tracks(), stamp, seq);
        *latest.lock().unwrap_or_else(|e| e.into_inner()) = scene.clone();
        publisher.put(&scene, stamp.max(0) as u64).await?;
        summary.scene = scene;
    }
    if let Some(path) = &cfg.state {
        tracker
            .save_json(path)
            .with_context(|| format!("final tracker snapshot {}", path.display()))?;
    }
    // the end of stream goes on to the nodes that follow this one after the final outputs
    inbox.finish().await;
    ctx.close().await;
    Ok(summary)
}
