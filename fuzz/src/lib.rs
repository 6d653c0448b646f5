//! Helpers shared by the fuzz targets in `fuzz_targets/`: scratch files for parsers that only
//! read paths, and splitting one input into several files.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// This process's scratch folder, `$TMPDIR/egovox-fuzz-<pid>` (`.ci/fuzz` points TMPDIR at a
/// folder in /dev/shm that it removes afterwards).
pub fn scratch_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("egovox-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("cannot create the fuzz scratch folder");
        d
    })
}

/// A sub-folder of the scratch folder, created on first use.
pub fn scratch_subdir(name: &str) -> PathBuf {
    let d = scratch_dir().join(name);
    std::fs::create_dir_all(&d).expect("cannot create a fuzz scratch sub-folder");
    d
}

/// Writes `data` to `dir/name` (replacing what the previous run left there) and returns the path.
pub fn write_file(dir: &Path, name: &str, data: &[u8]) -> PathBuf {
    let p = dir.join(name);
    // A new file rather than a truncated one: ext4 flushes files rewritten in place on close,
    // which costs about a millisecond a run.
    remove_file(dir, name);
    std::fs::write(&p, data).expect("cannot write a fuzz scratch file");
    p
}

/// Removes `dir/name` when present, so that a run sees the file missing.
pub fn remove_file(dir: &Path, name: &str) {
    let p = dir.join(name);
    if p.exists() {
        std::fs::remove_file(&p).expect("cannot remove a fuzz scratch file");
    }
}

/// The input split at NUL bytes into at most `n` parts (one input feeds several files).
pub fn split_parts(data: &[u8], n: usize) -> Vec<&[u8]> {
    data.splitn(n, |&b| b == 0).collect()
}

/// The first byte (picks a format or a topic) and the rest.
pub fn selector(data: &[u8]) -> Option<(u8, &[u8])> {
    data.split_first().map(|(s, rest)| (*s, rest))
}
