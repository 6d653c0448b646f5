//! The error type of the metrics: every variant says which input was wrong and where.

use std::path::PathBuf;

/// Everything that stops an evaluation. File paths come last in the messages.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A box or score that can never be evaluated (non-finite pose, negative size, NaN score).
    #[error("{what}: {detail}")]
    InvalidBox {
        /// Which box (e.g. `detection 3 of group 0`).
        what: String,
        /// What is wrong with it.
        detail: String,
    },
    /// A mesh that cannot be sampled or measured against.
    #[error("{detail}: {what}")]
    InvalidMesh {
        /// Which mesh (its file, or `predicted mesh`).
        what: String,
        /// What is wrong with it.
        detail: String,
    },
    /// An evaluation setting that makes no sense (no IoU thresholds, zero samples, ...).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A box file row names a class the taxonomy does not have.
    #[error("line {line}: unknown class name `{name}` (known: {known}) in {}", path.display())]
    UnknownClass {
        /// The CSV file.
        path: PathBuf,
        /// 1-based line of the row.
        line: u64,
        /// The class name found.
        name: String,
        /// The class names accepted, comma-separated.
        known: String,
    },
    /// Two names for one class id (efm3d's rule: one name per `sem_id`).
    #[error("sem_id {sem_id} is named {first} and {second}; a class id has one name")]
    ClassConflict {
        /// The class id.
        sem_id: u32,
        /// The first name and where it was given.
        first: String,
        /// The other name and where.
        second: String,
    },
    /// A taxonomy file that cannot be read.
    #[error("{}:{line}: {detail}", path.display())]
    Taxonomy {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// What is wrong.
        detail: String,
    },
    /// A file could not be read.
    #[error("cannot read ({source}): {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// Predictions without scores (every `prob` -1): AP ranks detections by score.
    #[error("{}: every prediction has prob -1 (no probability); AP needs scores", path.display())]
    NoScores {
        /// The prediction file.
        path: PathBuf,
    },
    /// A box or mesh file could not be read or parsed (the message names file, line and column).
    #[error(transparent)]
    Read(#[from] egovox_aria::FormatError),
    /// A file could not be written.
    #[error("cannot write ({source}): {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
}
