//! Foxglove-ready MCAP: a recording's scene and sensor topics re-written in Foxglove schemas.
//!
//! The recording is read in log-time order through a [`SceneView`](crate::SceneView) exactly as
//! the live viewer sees the bus, and every message the [`Emitter`] produces is written at the
//! log time of the input that produced it, so the file opens in Foxglove with the same scene the
//! live viewer showed (boxes, trajectory, frustum, mesh, occupancy, points, image, transforms).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use egovox_recording::{RecordingReader, RecordingWriter, WriterOptions};

use crate::schemas::{Channel, EmitOptions, Emitter};
use crate::view::ViewInput;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Recording(#[from] egovox_recording::RecordingError),
}

/// What an export read and wrote.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ExportSummary {
    pub input: PathBuf,
    pub output: PathBuf,
    /// Input messages used (topics the viewer shows).
    pub used: u64,
    /// Input messages on other topics.
    pub skipped: u64,
    /// Input messages that did not decode or were rejected, with the first reasons.
    pub rejected: u64,
    pub first_errors: Vec<String>,
    /// Foxglove messages written per Foxglove topic.
    pub written: BTreeMap<String, u64>,
    /// Tracked boxes in the last scene.
    pub final_tracks: usize,
}

/// Converts `input` (an egovox recording) into a Foxglove-schema MCAP at `output`.
pub fn export_foxglove(input: &Path, output: &Path) -> Result<ExportSummary, ExportError> {
    let reader = RecordingReader::open(input)?;
    if let Some(r) = reader.recovery() {
        tracing::warn!(path = %input.display(), ?r, "recording is damaged; exporting its readable part");
    }
    let mut writer = RecordingWriter::create(
        output,
        WriterOptions::default()
            .with_recording_id(reader.recording_id().unwrap_or_default())
            .with_metadata("source", input.display().to_string()),
    )?;
    for c in Channel::ALL {
        let s = c.schema();
        writer.add_channel(c.topic(), &s.name, &s.encoding, &s.data, "protobuf")?;
    }
    let names: BTreeMap<Channel, String> =
        Channel::ALL.iter().map(|c| (*c, c.schema().name)).collect();
    let mut summary = ExportSummary {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        ..Default::default()
    };
    let mut emitter = Emitter::new(EmitOptions::default());
    let mut last_log = 0u64;
    let note = |summary: &mut ExportSummary, why: String| {
        summary.rejected += 1;
        if summary.first_errors.len() < 10 {
            summary.first_errors.push(why);
        }
    };
    for msg in reader.messages() {
        let msg = msg?;
        last_log = last_log.max(msg.log_time_ns);
        let input = match ViewInput::decode(&msg.topic, &msg.data) {
            None => {
                summary.skipped += 1;
                continue;
            }
            Some(Err(e)) => {
                note(
                    &mut summary,
                    format!("{} at {} ns: {e}", msg.topic, msg.log_time_ns),
                );
                continue;
            }
            Some(Ok(i)) => i,
        };
        summary.used += 1;
        let (out, bad) = emitter.apply(input, msg.log_time_ns, msg.log_time_ns as i64);
        if !bad.is_empty() {
            note(
                &mut summary,
                format!(
                    "{} at {} ns: {}",
                    msg.topic,
                    msg.log_time_ns,
                    bad.join("; ")
                ),
            );
        }
        write_all(&mut writer, &names, &mut summary, out)?;
    }
    let rest = emitter.flush(last_log);
    write_all(&mut writer, &names, &mut summary, rest)?;
    summary.final_tracks = emitter.view().boxes().len();
    writer.finish()?;
    Ok(summary)
}

/// Writes Foxglove messages at their log times and counts them per topic.
fn write_all(
    writer: &mut RecordingWriter,
    names: &BTreeMap<Channel, String>,
    summary: &mut ExportSummary,
    messages: Vec<crate::Emitted>,
) -> Result<(), ExportError> {
    for e in messages {
        let topic = e.channel.topic();
        writer.write(
            topic,
            &names[&e.channel],
            e.log_time_ns,
            e.log_time_ns,
            &e.data,
        )?;
        *summary.written.entry(topic.to_string()).or_default() += 1;
    }
    Ok(())
}
