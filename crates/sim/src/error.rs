//! Errors of the simulator: every variant names the file (last) and what went wrong.

use std::path::PathBuf;

/// What can fail while generating or writing a synthetic scene.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file or folder could not be created or written.
    #[error("cannot write {what}: {source}: {}", path.display())]
    Write {
        /// Which output (e.g. "trajectory.csv").
        what: &'static str,
        /// The path that failed.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An image could not be encoded.
    #[error("cannot encode {what}: {message}: {}", path.display())]
    Encode {
        /// Which image kind (e.g. "depth PNG").
        what: &'static str,
        /// The encoder's message.
        message: String,
        /// The file being written.
        path: PathBuf,
    },
    /// A file of a scene folder could not be read.
    #[error("cannot read {what}: {source}: {}", path.display())]
    Read {
        /// Which input (e.g. "gt_scene_obbs.csv").
        what: &'static str,
        /// The path that failed.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A file of a scene folder has content that does not parse.
    #[error("malformed {what} at line {line}: {message}: {}", path.display())]
    Parse {
        /// Which input.
        what: &'static str,
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// The seed is in the held-out evaluation range and was not explicitly allowed.
    #[error(
        "seed {seed} is reserved for held-out evaluation (seeds >= {first}); pass --held-out to generate it on purpose"
    )]
    HeldOutSeed {
        /// The refused seed.
        seed: u64,
        /// First held-out seed.
        first: u64,
    },
    /// A split request leaves the split's seed range.
    #[error("split {split} has seeds {lo}..={hi}; start {start} + count {count} does not fit")]
    SplitRange {
        /// Split name.
        split: &'static str,
        /// First seed of the split.
        lo: u64,
        /// Last seed of the split.
        hi: u64,
        /// Requested offset into the split.
        start: u64,
        /// Requested number of scenes.
        count: u64,
    },
    /// A configuration value is out of range.
    #[error("invalid simulator setting {what}: {message}")]
    Config {
        /// Which setting.
        what: &'static str,
        /// Why it is rejected.
        message: String,
    },
    /// Scene generation could not satisfy its constraints (a bug or an extreme seed).
    #[error("scene generation failed for seed {seed}: {message}")]
    Generate {
        /// The scene seed.
        seed: u64,
        /// What could not be done.
        message: String,
    },
}

impl SimError {
    /// Shorthand for a [`SimError::Write`].
    pub fn write(what: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Write {
            what,
            path: path.into(),
            source,
        }
    }

    /// Shorthand for a [`SimError::Read`].
    pub fn read(what: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Read {
            what,
            path: path.into(),
            source,
        }
    }

    /// Shorthand for a [`SimError::Parse`].
    pub fn parse(
        what: &'static str,
        line: usize,
        message: impl Into<String>,
        path: impl Into<PathBuf>,
    ) -> Self {
        SimError::Parse {
            what,
            line,
            message: message.into(),
            path: path.into(),
        }
    }
}
