//! A small CSV reader for the Aria formats: a header line, comma-separated fields, optional
//! double quotes (RFC 4180, within one line), transparent gzip for `.gz` files, and errors that
//! name the file, the line and the column.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use crate::error::{FormatError, Location};

/// Opens a file for reading, decompressing it when the name ends in `.gz`.
pub fn open_text(path: &Path) -> Result<Box<dyn BufRead>, FormatError> {
    let file = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let gz = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"));
    Ok(if gz {
        Box::new(BufReader::with_capacity(
            1 << 16,
            flate2::read::MultiGzDecoder::new(file),
        ))
    } else {
        Box::new(BufReader::with_capacity(1 << 16, file))
    })
}

/// Row-by-row reader of a CSV file with a header.
pub struct CsvReader {
    path: PathBuf,
    reader: Box<dyn BufRead>,
    line_no: u64,
    header: Vec<String>,
    raw: String,
    cells: String,
    bounds: Vec<(usize, usize)>,
}

impl CsvReader {
    /// Opens `path` and reads its header line.
    pub fn open(path: &Path) -> Result<Self, FormatError> {
        let mut r = CsvReader {
            path: path.to_path_buf(),
            reader: open_text(path)?,
            line_no: 0,
            header: Vec::new(),
            raw: String::new(),
            cells: String::new(),
            bounds: Vec::new(),
        };
        if !r.read_line()? {
            return Err(FormatError::Empty {
                path: path.to_path_buf(),
                detail: "the file is empty (no CSV header)".into(),
            });
        }
        let raw = r.raw.trim_start_matches('\u{feff}').to_string();
        r.split(&raw)?;
        r.header = (0..r.bounds.len())
            .map(|i| r.cell(i).trim().to_string())
            .collect();
        Ok(r)
    }

    /// Header column names.
    pub fn header(&self) -> &[String] {
        &self.header
    }

    /// Index of a required column.
    pub fn column(&self, name: &str) -> Result<usize, FormatError> {
        self.find(name).ok_or_else(|| FormatError::MissingColumn {
            path: self.path.clone(),
            line: 1,
            column: name.to_string(),
            header: self.header.join(","),
        })
    }

    /// Index of the first of `names` the header has (for renamed columns).
    pub fn column_any(&self, names: &[&str]) -> Result<usize, FormatError> {
        names
            .iter()
            .find_map(|n| self.find(n))
            .ok_or_else(|| FormatError::MissingColumn {
                path: self.path.clone(),
                line: 1,
                column: names.join("` or `"),
                header: self.header.join(","),
            })
    }

    /// Indices of `names` when the header has them all; else, when the header has at least as
    /// many columns, the first `names.len()` positions (efm3d reads its GT CSVs by position and
    /// skips the header, whatever it says). The flag says which: true = by position.
    pub fn columns_or_positions(&self, names: &[&str]) -> Result<(Vec<usize>, bool), FormatError> {
        if let Some(ix) = names
            .iter()
            .map(|n| self.find(n))
            .collect::<Option<Vec<_>>>()
        {
            return Ok((ix, false));
        }
        if self.header.len() >= names.len() {
            return Ok(((0..names.len()).collect(), true));
        }
        Err(FormatError::MissingColumn {
            path: self.path.clone(),
            line: 1,
            column: format!(
                "{} columns ({}), named or by position",
                names.len(),
                names.join(",")
            ),
            header: self.header.join(","),
        })
    }

    /// Index of an optional column.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// Advances to the next non-blank data row; false at the end of the file.
    pub fn next_row(&mut self) -> Result<bool, FormatError> {
        loop {
            if !self.read_line()? {
                return Ok(false);
            }
            if self.raw.trim().is_empty() {
                continue;
            }
            let raw = std::mem::take(&mut self.raw);
            let res = self.split(&raw);
            self.raw = raw;
            res?;
            return Ok(true);
        }
    }

    /// 1-based line number of the current row.
    pub fn line(&self) -> u64 {
        self.line_no
    }

    /// Location of the current row.
    pub fn here(&self) -> Location {
        Location::line(&self.path, self.line_no)
    }

    /// Location of a field of the current row.
    pub fn at(&self, col: usize) -> Location {
        Location::cell(
            &self.path,
            self.line_no,
            self.header
                .get(col)
                .cloned()
                .unwrap_or_else(|| format!("#{}", col + 1)),
        )
    }

    /// The text of field `col` of the current row (trimmed); "" when the row is short.
    pub fn str(&self, col: usize) -> &str {
        if col < self.bounds.len() {
            self.cell(col).trim()
        } else {
            ""
        }
    }

    /// Field `col` as f64; NaN and infinities parse (the caller decides), text is an error.
    pub fn f64(&self, col: usize) -> Result<f64, FormatError> {
        let s = self.present(col)?;
        s.parse::<f64>()
            .map_err(|_| FormatError::parse(self.at(col), format!("`{s}` is not a number")))
    }

    /// Field `col` as i64 (an integer; `1.0e3` style is rejected).
    pub fn i64(&self, col: usize) -> Result<i64, FormatError> {
        let s = self.present(col)?;
        s.parse::<i64>()
            .map_err(|_| FormatError::parse(self.at(col), format!("`{s}` is not an integer")))
    }

    /// Field `col` as u64.
    pub fn u64(&self, col: usize) -> Result<u64, FormatError> {
        let s = self.present(col)?;
        s.parse::<u64>().map_err(|_| {
            FormatError::parse(self.at(col), format!("`{s}` is not a non-negative integer"))
        })
    }

    fn present(&self, col: usize) -> Result<&str, FormatError> {
        if col >= self.bounds.len() {
            return Err(FormatError::parse(
                self.at(col),
                format!(
                    "row has {} fields, the header has {}",
                    self.bounds.len(),
                    self.header.len()
                ),
            ));
        }
        let s = self.cell(col).trim();
        if s.is_empty() {
            return Err(FormatError::parse(self.at(col), "empty field"));
        }
        Ok(s)
    }

    fn cell(&self, i: usize) -> &str {
        let (a, b) = self.bounds[i];
        &self.cells[a..b]
    }

    fn read_line(&mut self) -> Result<bool, FormatError> {
        self.raw.clear();
        let n = self
            .reader
            .read_line(&mut self.raw)
            .map_err(|e| FormatError::io(&self.path, e))?;
        if n == 0 {
            return Ok(false);
        }
        self.line_no += 1;
        while self.raw.ends_with('\n') || self.raw.ends_with('\r') {
            self.raw.pop();
        }
        Ok(true)
    }

    /// Splits one line into fields, unquoting `"..."` fields (`""` is a literal quote).
    fn split(&mut self, line: &str) -> Result<(), FormatError> {
        self.cells.clear();
        self.bounds.clear();
        if !line.contains('"') {
            self.cells.push_str(line);
            let mut start = 0;
            for (i, b) in line.bytes().enumerate() {
                if b == b',' {
                    self.bounds.push((start, i));
                    start = i + 1;
                }
            }
            self.bounds.push((start, line.len()));
            return Ok(());
        }
        let mut chars = line.chars().peekable();
        let mut start = 0;
        loop {
            // Leading spaces before a quoted field are dropped.
            while chars.peek() == Some(&' ') {
                chars.next();
            }
            if chars.peek() == Some(&'"') {
                chars.next();
                loop {
                    match chars.next() {
                        Some('"') if chars.peek() == Some(&'"') => {
                            chars.next();
                            self.cells.push('"');
                        }
                        Some('"') => break,
                        Some(c) => self.cells.push(c),
                        None => {
                            return Err(FormatError::parse(
                                Location::line(&self.path, self.line_no),
                                "unterminated quoted field (quoted line breaks are not supported)",
                            ));
                        }
                    }
                }
                while let Some(&c) = chars.peek() {
                    if c == ',' {
                        break;
                    }
                    chars.next();
                }
            } else {
                while let Some(&c) = chars.peek() {
                    if c == ',' {
                        break;
                    }
                    self.cells.push(c);
                    chars.next();
                }
            }
            self.bounds.push((start, self.cells.len()));
            start = self.cells.len();
            if chars.next().is_none() {
                return Ok(());
            }
        }
    }
}

/// Quotes a CSV field when it holds a comma, a quote or a line break.
pub fn quote(field: &str) -> std::borrow::Cow<'_, str> {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\"")).into()
    } else {
        field.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_fields_and_line_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.csv");
        std::fs::write(&p, "a,b, c\n1,\"x, \"\"y\"\"\",3\n\n4,5\n").unwrap();
        let mut r = CsvReader::open(&p).unwrap();
        assert_eq!(r.header(), ["a", "b", "c"]);
        assert!(r.next_row().unwrap());
        assert_eq!(
            (r.line(), r.str(1), r.f64(2).unwrap()),
            (2, "x, \"y\"", 3.0)
        );
        assert!(r.next_row().unwrap());
        assert_eq!(r.line(), 4);
        let e = r.f64(2).unwrap_err().to_string();
        assert!(e.contains("a.csv:4: column `c`"), "{e}");
        assert!(!r.next_row().unwrap());
        assert_eq!(quote("a,b"), "\"a,b\"");
        assert_eq!(quote("ab"), "ab");
    }
}
