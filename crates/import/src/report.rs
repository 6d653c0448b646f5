//! What an import read, wrote, skipped and warned about: the reader's [`Diagnostics`] and the
//! writer's summary of the output. [`ImportReport::to_text`] is the summary the CLI prints.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use egovox_aria::diagnostics::{Diagnostics, InputSummary, Warning};
use egovox_recording::WriteSummary;
use serde::Serialize;

/// The result of an import.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ImportReport {
    /// `ase`, `mps`, `adt` or `atek`.
    pub kind: String,
    /// The source folder.
    pub source: PathBuf,
    /// The recording written.
    pub output: PathBuf,
    /// Messages written per topic.
    pub topics: BTreeMap<String, u64>,
    /// Per input file: rows read, used and skipped.
    pub inputs: Vec<InputSummary>,
    /// The first [`egovox_aria::diagnostics::MAX_KEPT_WARNINGS`] warnings.
    pub warnings: Vec<Warning>,
    /// All warnings, including those not kept.
    pub warning_count: u64,
    /// Decisions that apply to the whole import (files not imported by design, defaults used).
    pub notes: Vec<String>,
    /// The writer's summary of the output file.
    pub write: WriteSummary,
}

impl ImportReport {
    /// The summary of the input whose file name (last path component) is `name`.
    pub fn input(&self, name: &str) -> Option<&InputSummary> {
        self.inputs
            .iter()
            .find(|i| i.path.file_name().is_some_and(|n| n == name))
    }

    /// Messages written on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.topics.get(topic).copied().unwrap_or(0)
    }

    /// The human-readable summary: output, topics, inputs, notes and warnings.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "imported {} {} -> {} ({} messages, {} bytes)",
            self.kind,
            self.source.display(),
            self.output.display(),
            self.write.messages,
            self.write.file_bytes
        );
        let _ = writeln!(s, "topics:");
        for (topic, n) in &self.topics {
            let _ = writeln!(s, "  {topic:<24} {n:>8}");
        }
        let _ = writeln!(s, "inputs:");
        for i in &self.inputs {
            let _ = write!(
                s,
                "  {}: {} rows, {} used",
                i.path.display(),
                i.rows,
                i.used
            );
            if !i.skipped.is_empty() {
                let parts: Vec<String> = i
                    .skipped
                    .iter()
                    .map(|(why, n)| format!("{n} {why}"))
                    .collect();
                let _ = write!(s, ", skipped: {}", parts.join(", "));
            }
            let _ = writeln!(s);
        }
        if !self.notes.is_empty() {
            let _ = writeln!(s, "notes:");
            for n in &self.notes {
                let _ = writeln!(s, "  {n}");
            }
        }
        let _ = writeln!(s, "warnings: {}", self.warning_count);
        for w in &self.warnings {
            let _ = writeln!(s, "  {w}");
        }
        let hidden = self
            .warning_count
            .saturating_sub(self.warnings.len() as u64);
        if hidden > 0 {
            let _ = writeln!(s, "  ... and {hidden} more");
        }
        s
    }

    /// The report of a finished import: what `diag` collected while reading `source` and what
    /// the writer put into `output`.
    pub fn new(
        diag: Diagnostics,
        kind: &str,
        source: &Path,
        output: &Path,
        write: WriteSummary,
    ) -> ImportReport {
        let (inputs, warnings, warning_count, notes) = diag.into_parts();
        ImportReport {
            kind: kind.to_string(),
            source: source.to_path_buf(),
            output: output.to_path_buf(),
            topics: write
                .topics
                .iter()
                .filter(|(_, n)| **n > 0)
                .map(|(t, n)| (t.clone(), *n))
                .collect(),
            inputs,
            warnings,
            warning_count,
            notes,
            write,
        }
    }
}
