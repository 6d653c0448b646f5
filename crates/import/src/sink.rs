//! The output side of every importer: the MCAP writer with per-topic sequence numbers, and a
//! time-ordered plan of messages that are built only when they are written (so images are read
//! from disk one at a time).

use std::collections::HashMap;
use std::path::Path;

use egovox_proto::{Named, topics, v1};

use crate::ImportError;
use egovox_recording::{RecordingWriter, WriteSummary, WriterOptions};

/// Order of messages that share a log time: scene state first, then camera frames (in Aria
/// stream order), depth, and the points observed at that time last.
pub(crate) mod prio {
    /// Boxes and meshes.
    pub const SCENE: u8 = 0;
    /// Camera frames; add the stream index.
    pub const FRAME: u8 = 1;
    /// Ground-truth depth; add the stream index.
    pub const DEPTH: u8 = 5;
    /// Semi-dense points.
    pub const POINTS: u8 = 9;
}

/// Index of a stream in Aria order (rgb, slam-left, slam-right), for [`prio`].
pub(crate) fn stream_rank(stream: &str) -> u8 {
    egovox_proto::topics::CAMERA_STREAMS
        .iter()
        .position(|s| *s == stream)
        .unwrap_or(3) as u8
}

/// Messages to write, each a log time, a tie-break priority and an importer-defined item.
pub(crate) struct Plan<K> {
    items: Vec<(i64, u8, u64, K)>,
}

impl<K> Plan<K> {
    pub(crate) fn new() -> Self {
        Self { items: Vec::new() }
    }

    pub(crate) fn push(&mut self, t_ns: i64, prio: u8, item: K) {
        let n = self.items.len() as u64;
        self.items.push((t_ns, prio, n, item));
    }

    /// The items in (time, priority, insertion) order.
    pub(crate) fn into_sorted(
        mut self,
    ) -> std::iter::Peekable<std::vec::IntoIter<(i64, u8, u64, K)>> {
        self.items.sort_by_key(|(t, p, n, _)| (*t, *p, *n));
        self.items.into_iter().peekable()
    }
}

/// The recording being written.
pub(crate) struct Sink {
    writer: RecordingWriter,
    recording_id: String,
    seq: HashMap<String, u64>,
}

impl Sink {
    pub(crate) fn create(
        out: &Path,
        mut options: WriterOptions,
        recording_id: &str,
        kind: &str,
        source: &Path,
    ) -> Result<Self, ImportError> {
        options.recording_id = Some(recording_id.to_string());
        options
            .metadata
            .insert("generator".into(), format!("egovox import {kind}"));
        options
            .metadata
            .insert("source".into(), source.display().to_string());
        options
            .metadata
            .insert("world".into(), "z-up, gravity -z".into());
        Ok(Self {
            writer: RecordingWriter::create(out, options)?,
            recording_id: recording_id.to_string(),
            seq: HashMap::new(),
        })
    }

    /// The header of the next message on `topic` (sequence numbers count per topic from 0).
    pub(crate) fn header(&mut self, topic: &str, stamp_ns: i64) -> Option<v1::Header> {
        let seq = self.seq.entry(topic.to_string()).or_default();
        let h = v1::Header {
            stamp_ns,
            seq: *seq,
            recording_id: self.recording_id.clone(),
        };
        *seq += 1;
        Some(h)
    }

    /// Writes `message` with log and publish time `t_ns` (device time, must be >= 0).
    pub(crate) fn write<M: Named>(
        &mut self,
        topic: &str,
        t_ns: i64,
        message: &M,
    ) -> Result<(), ImportError> {
        let t = u64::try_from(t_ns).map_err(|_| egovox_aria::FormatError::Options {
            detail: format!(
                "message on `{topic}` has the negative device time {t_ns} ns; recordings need times >= 0"
            ),
        })?;
        self.writer.write_message(topic, t, t, message)?;
        Ok(())
    }

    pub(crate) fn finish(self) -> Result<WriteSummary, ImportError> {
        Ok(self.writer.finish()?)
    }
}

/// Ground truth an importer writes beside the sensor stream: boxes, per-frame visibility and the
/// GT mesh.
pub(crate) enum SceneItem {
    /// One `gt/obbs` message (world frame).
    Boxes(Vec<v1::OrientedBox>),
    /// One `gt/visible` message: the instances visible at that time.
    Visible(Vec<i64>),
    /// The `gt/mesh` message (header still to set).
    Mesh(Box<v1::Mesh>),
}

impl SceneItem {
    /// Writes the item at log time `t_ns`.
    pub(crate) fn write(self, sink: &mut Sink, t_ns: i64) -> Result<(), ImportError> {
        match self {
            SceneItem::Boxes(boxes) => {
                let msg = v1::Boxes {
                    header: sink.header(topics::GT_OBBS, t_ns),
                    boxes,
                    window_start_ns: 0,
                    window_end_ns: 0,
                    frame_id: "world".into(),
                    grid: None,
                };
                sink.write(topics::GT_OBBS, t_ns, &msg)
            }
            SceneItem::Visible(instance_ids) => {
                let msg = v1::Visibility {
                    header: sink.header(topics::GT_VISIBLE, t_ns),
                    instance_ids,
                };
                sink.write(topics::GT_VISIBLE, t_ns, &msg)
            }
            SceneItem::Mesh(mut msg) => {
                msg.header = sink.header(topics::GT_MESH, t_ns);
                sink.write(topics::GT_MESH, t_ns, msg.as_ref())
            }
        }
    }
}
