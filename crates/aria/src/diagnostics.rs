//! What a reader skipped and warned about.
//!
//! Nothing is dropped silently: every input row that a reader leaves out is counted under a
//! reason in its file's [`InputSummary`], and every irregularity is a [`Warning`] with file, line
//! and column. The importers turn a [`Diagnostics`] into their report.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{FormatError, Location};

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

/// Collects warnings, notes and per-file row counts while files are read (an import, a training
/// scene, an evaluation); every reader of this crate takes one.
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
    pub fn warn(&mut self, at: Location, message: impl Into<String>) -> Result<(), FormatError> {
        let message = message.into();
        if self.strict {
            return Err(FormatError::Strict { at, message });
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
    ) -> Result<(), FormatError> {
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

    /// The inputs, the kept warnings, the count of all warnings and the notes, for a report.
    pub fn into_parts(self) -> (Vec<InputSummary>, Vec<Warning>, u64, Vec<String>) {
        (self.inputs, self.warnings, self.warning_count, self.notes)
    }
}
