//! The error type of the readers: every variant names the input file, and the line and column
//! where there is one, so a bad row can be found with an editor.

use std::fmt;
use std::path::PathBuf;

/// Where in an input a problem is: a file, optionally a 1-based line and a column name.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Location {
    /// The input file (or folder).
    pub path: PathBuf,
    /// 1-based line (CSV row, JSONL record), when the problem is on one line.
    pub line: Option<u64>,
    /// Column (CSV header name or JSON key), when the problem is in one field.
    pub column: Option<String>,
}

impl Location {
    /// A whole file.
    pub fn file(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            line: None,
            column: None,
        }
    }

    /// One line of a file.
    pub fn line(path: impl Into<PathBuf>, line: u64) -> Self {
        Self {
            path: path.into(),
            line: Some(line),
            column: None,
        }
    }

    /// One field of one line.
    pub fn cell(path: impl Into<PathBuf>, line: u64, column: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            line: Some(line),
            column: Some(column.into()),
        }
    }

    /// The same place with a column name added.
    pub fn with_column(mut self, column: impl Into<String>) -> Self {
        self.column = Some(column.into());
        self
    }
}

impl fmt::Display for Location {
    /// `file:line: column `name`` (the parts that are known).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(col) = &self.column {
            write!(f, ": column `{col}`")?;
        }
        Ok(())
    }
}

/// Everything that stops an import. Messages start with `file:line: column` where known.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// An input file or folder could not be opened or read.
    #[error("{}: cannot read ({source})", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A required input file is absent.
    #[error("{}: missing: {what}", path.display())]
    MissingFile {
        /// The path that was looked for.
        path: PathBuf,
        /// What the file is and why it is needed.
        what: String,
    },
    /// A CSV file lacks a required column.
    #[error("{}:{line}: missing column `{column}` (header has: {header})", path.display())]
    MissingColumn {
        /// The CSV file.
        path: PathBuf,
        /// The header line (1).
        line: u64,
        /// The missing column.
        column: String,
        /// The columns the header has, comma-separated.
        header: String,
    },
    /// A field or record could not be parsed, or holds a value that is never valid.
    #[error("{at}: {detail}")]
    Parse {
        /// File, line and column of the bad value.
        at: Location,
        /// What is wrong, with the offending text.
        detail: String,
    },
    /// Timestamps that go backwards (the importers never reorder rows).
    #[error("{at}: {detail}")]
    Unsorted {
        /// File and line of the first out-of-order row.
        at: Location,
        /// The two timestamps.
        detail: String,
    },
    /// A problem that is a warning by default, raised as an error by `strict` imports.
    #[error("{at}: {message} (strict import)")]
    Strict {
        /// Where.
        at: Location,
        /// The warning.
        message: String,
    },
    /// The input holds nothing that can be imported.
    #[error("{}: {detail}", path.display())]
    Empty {
        /// The file or folder.
        path: PathBuf,
        /// What was expected.
        detail: String,
    },
    /// Python or the projectaria-tools package needed to read VRS is missing.
    #[error(
        "cannot read VRS without projectaria-tools: {detail}; install it with `{PIP_INSTALL}` (python: {python})"
    )]
    PythonMissing {
        /// The interpreter that was tried.
        python: String,
        /// What failed.
        detail: String,
    },
    /// The VRS exporter (`tools/vrs_export.py`) failed or produced malformed output.
    #[error("{}: VRS export failed: {detail}", vrs.display())]
    Vrs {
        /// The VRS file.
        vrs: PathBuf,
        /// What went wrong, with the end of the exporter's stderr.
        detail: String,
    },
    /// An image could not be decoded, resized or encoded.
    #[error("{}: image: {detail}", path.display())]
    Image {
        /// The image file (or the VRS file and stream).
        path: PathBuf,
        /// What failed.
        detail: String,
    },
    /// Import options that contradict each other or the data.
    #[error("invalid import options: {detail}")]
    Options {
        /// What is wrong.
        detail: String,
    },
}

/// The command that installs what the VRS path needs (CI installs it with `--no-deps` + numpy).
pub const PIP_INSTALL: &str = "pip install projectaria-tools==2.3.0";

impl FormatError {
    /// A parse error at a cell.
    pub fn parse(at: Location, detail: impl Into<String>) -> Self {
        FormatError::Parse {
            at,
            detail: detail.into(),
        }
    }

    /// An I/O error on a path.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        FormatError::Io {
            path: path.into(),
            source,
        }
    }
}
