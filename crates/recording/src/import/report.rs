//! What an import read, wrote, skipped and warned about.
//!
//! Nothing is dropped silently: every input row that does not make it into the recording is
//! counted under a reason in its file's [`InputSummary`], and every irregularity is a
//! [`Warning`] with file, line and column. [`ImportReport::to_text`] is the summary the CLI prints.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::error::{ImportError, Location};
use crate::writer::WriteSummary;

/// Warnings kept word for word in a report; later ones are only counted.
pub const MAX_KEPT_WARNINGS: usize = 200;

/// One irregularity in the input that the import worked around.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Warning {
    /// The file.
    pub path: PathBuf,
    /// 1-based line, when the problem is on one line.
    pub line: Option<u64>,
    /// Column or key, when the problem is in one field.
    pub column: Option<String>,
    /// What was wrong and what the import did about it.
    pub message: String,
}

impl std::fmt::Display for Warning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let at = Location {
            path: self.path.clone(),
            line: self.line,
            column: self.column.clone(),
        };
        write!(f, "{at}: {}", self.message)
    }
}

/// Rows of one input file: how many were read, used, and skipped for which reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct InputSummary {
    /// The file.
    pub path: PathBuf,
    /// Data rows (or records, or files of a folder) read.
    pub rows: u64,
    /// Rows that went into the recording (possibly merged with others, e.g. per-frame groups).
    pub used: u64,
    /// Rows left out, by reason (e.g. `EFM3D filter`, `NaN value`, `duplicate timestamp`).
    pub skipped: BTreeMap<String, u64>,
}

impl InputSummary {
    /// Rows skipped for any reason.
    pub fn skipped_total(&self) -> u64 {
        self.skipped.values().sum()
    }
}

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
    /// The first [`MAX_KEPT_WARNINGS`] warnings.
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
}

/// Collects warnings, notes and per-file row counts while an import runs; the readers of this
/// module take one so a caller can use them on their own.
#[derive(Debug, Default)]
pub struct Diagnostics {
    strict: bool,
    inputs: Vec<InputSummary>,
    warnings: Vec<Warning>,
    warning_count: u64,
    notes: Vec<String>,
}

impl Diagnostics {
    /// Empty diagnostics; `strict` turns every warning into an error.
    pub fn new(strict: bool) -> Self {
        Self {
            strict,
            ..Default::default()
        }
    }

    /// Records a warning; in strict mode it is returned as an error instead.
    pub fn warn(&mut self, at: Location, message: impl Into<String>) -> Result<(), ImportError> {
        let message = message.into();
        if self.strict {
            return Err(ImportError::Strict { at, message });
        }
        self.warning_count += 1;
        if self.warnings.len() < MAX_KEPT_WARNINGS {
            self.warnings.push(Warning {
                path: at.path,
                line: at.line,
                column: at.column,
                message,
            });
        }
        Ok(())
    }

    /// Records a warning about a skipped row and counts the row under `reason`.
    pub fn skip_row(
        &mut self,
        at: Location,
        reason: &str,
        message: impl Into<String>,
    ) -> Result<(), ImportError> {
        let path = at.path.clone();
        self.warn(at, message)?;
        self.skipped(&path, reason, 1);
        Ok(())
    }

    /// Counts `n` rows of `path` skipped under `reason`, without a warning (filters).
    pub fn skipped(&mut self, path: &Path, reason: &str, n: u64) {
        if n > 0 {
            *self
                .input(path)
                .skipped
                .entry(reason.to_string())
                .or_default() += n;
        }
    }

    /// The summary of `path`, created on first use.
    pub fn input(&mut self, path: &Path) -> &mut InputSummary {
        let pos = match self.inputs.iter().position(|i| i.path == path) {
            Some(p) => p,
            None => {
                self.inputs.push(InputSummary {
                    path: path.to_path_buf(),
                    ..Default::default()
                });
                self.inputs.len() - 1
            }
        };
        &mut self.inputs[pos]
    }

    /// Adds a note for the whole import.
    pub fn note(&mut self, note: impl Into<String>) {
        let note = note.into();
        if !self.notes.contains(&note) {
            self.notes.push(note);
        }
    }

    /// Warnings kept so far.
    pub fn warnings(&self) -> &[Warning] {
        &self.warnings
    }

    /// All warnings so far, kept or not.
    pub fn warning_count(&self) -> u64 {
        self.warning_count
    }

    /// Per-file summaries so far.
    pub fn inputs(&self) -> &[InputSummary] {
        &self.inputs
    }

    /// Notes so far.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The report of a finished import.
    pub(crate) fn into_report(
        self,
        kind: &str,
        source: &Path,
        output: &Path,
        write: WriteSummary,
    ) -> ImportReport {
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
            inputs: self.inputs,
            warnings: self.warnings,
            warning_count: self.warning_count,
            notes: self.notes,
            write,
        }
    }
}
