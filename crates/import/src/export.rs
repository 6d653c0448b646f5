//! The boxes of a recording in efm3d's CSV format (`egovox_aria::obb_csv`): what `egovox export
//! obbs` writes, and what efm3d's `eval.py` reads beside the GT.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use egovox_aria::FormatError;
use egovox_aria::obb_csv::write_obb_rows;
use egovox_proto::v1;
use egovox_recording::{ReadFilter, RecordingReader, TopicFilter};

use crate::ImportError;

/// What [`export_obbs`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportSummary {
    /// The CSV written.
    pub path: PathBuf,
    /// `Boxes` messages read.
    pub messages: u64,
    /// Rows (boxes) written.
    pub rows: u64,
}

/// Which boxes [`export_obbs`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExportRows {
    /// Every box of every message.
    #[default]
    Every,
    /// One row per instance, its box in the last message that has it: the scene at the end of
    /// the recording (moving objects where they ended), as the sequence-level GT.
    LatestPerInstance,
}

/// Writes the boxes of the `Boxes` messages on `topic` of `recording` to `out` in efm3d's CSV
/// format, one row per box per message (or per instance, see [`ExportRows`]), `time_ns` = the
/// message's header stamp.
pub fn export_obbs(
    recording: &Path,
    topic: &str,
    out: &Path,
    rows: ExportRows,
) -> Result<ExportSummary, ImportError> {
    let reader = RecordingReader::open(recording)?;
    let Some(ch) = reader.channels().iter().find(|c| c.topic == topic) else {
        let topics: Vec<&str> = reader.channels().iter().map(|c| c.topic.as_str()).collect();
        return Err(ImportError::from(FormatError::Options {
            detail: format!(
                "{} has no topic `{topic}` (topics: {})",
                recording.display(),
                topics.join(", ")
            ),
        }));
    };
    if ch.message_type != <v1::Boxes as egovox_proto::Named>::FULL_NAME {
        return Err(ImportError::from(FormatError::Options {
            detail: format!(
                "topic `{topic}` of {} carries `{}`, not egovox.v1.Boxes",
                recording.display(),
                ch.message_type
            ),
        }));
    }
    let wanted = topic.to_string();
    let filter = ReadFilter::new().topics(TopicFilter::predicate(move |t| t == wanted));
    let mut all: Vec<(i64, v1::OrientedBox)> = Vec::new();
    let mut messages = 0;
    for m in reader.read(filter) {
        let m = m?;
        let boxes: v1::Boxes = m.decode().map_err(|e| FormatError::Options {
            detail: format!(
                "{}: message {} on `{topic}` does not decode as Boxes: {e}",
                recording.display(),
                m.sequence
            ),
        })?;
        let t = boxes
            .header
            .as_ref()
            .map_or(m.log_time_ns as i64, |h| h.stamp_ns);
        messages += 1;
        all.extend(boxes.boxes.into_iter().map(|b| (t, b)));
    }
    if rows == ExportRows::LatestPerInstance {
        // The last box of each instance, in the order instances first appeared.
        let mut at: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
        let mut latest: Vec<(i64, v1::OrientedBox)> = Vec::new();
        for (t, b) in all {
            match at.get(&b.instance_id) {
                Some(&i) => latest[i] = (t, b),
                None => {
                    at.insert(b.instance_id, latest.len());
                    latest.push((t, b));
                }
            }
        }
        all = latest;
    }
    let file = File::create(out).map_err(|e| FormatError::io(out, e))?;
    let rows = write_obb_rows(BufWriter::new(file), all.iter().map(|(t, b)| (*t, b)))
        .map_err(|e| FormatError::io(out, e))?;
    Ok(ExportSummary {
        path: out.to_path_buf(),
        messages,
        rows,
    })
}
