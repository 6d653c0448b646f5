//! Shared helpers of the import tests: where the real Aria samples are, the Python check, and
//! reading a recording back by topic.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use egovox_aria::{PIP_INSTALL, PythonConfig};
use egovox_import::ImportOptions;
use egovox_recording::RecordingReader;

/// The real Aria samples: `testdata/aria` in the repository, or `$EGOVOX_DATA_DIR`.
pub fn data_dir() -> PathBuf {
    std::env::var_os("EGOVOX_DATA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../testdata/aria"))
        })
}

/// The ADT test sequence folder.
pub fn adt_dir() -> PathBuf {
    data_dir().join("adt_test_sequence")
}

/// The MPS sample `slam/` folder.
pub fn mps_dir() -> PathBuf {
    data_dir().join("mps_sample").join("slam")
}

/// True when Python with projectaria-tools is there; false (skip) only with
/// `EGOVOX_SKIP_PYTHON=1`; otherwise the test fails naming the pip command.
pub fn python_with_projectaria() -> bool {
    if std::env::var("EGOVOX_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("EGOVOX_SKIP_PYTHON=1: skipping the VRS part of this test");
        return false;
    }
    let python = std::env::var("EGOVOX_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(&python)
        .args([
            "-c",
            "from projectaria_tools.core import data_provider, calibration",
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => true,
        Ok(o) => panic!(
            "`{python}` cannot import projectaria_tools ({}); install it with `{PIP_INSTALL}` \
             (CI: `python3 -m pip install --no-deps projectaria-tools==2.3.0 numpy`), or set EGOVOX_SKIP_PYTHON=1",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => panic!(
            "cannot run `{python}` ({e}); install Python 3 and `{PIP_INSTALL}`, or set EGOVOX_SKIP_PYTHON=1"
        ),
    }
}

/// Every message of a recording, grouped by topic, payloads decoded later by the caller.
pub fn by_topic(path: &Path) -> BTreeMap<String, Vec<egovox_recording::RecordedMessage>> {
    let r = RecordingReader::open(path).expect("open recording");
    let mut out: BTreeMap<String, Vec<_>> = BTreeMap::new();
    for m in r.messages() {
        let m = m.expect("message");
        out.entry(m.topic.to_string()).or_default().push(m);
    }
    out
}

/// Decodes every message of a topic.
pub fn decode_all<M: prost::Message + Default>(
    topics: &BTreeMap<String, Vec<egovox_recording::RecordedMessage>>,
    topic: &str,
) -> Vec<M> {
    topics
        .get(topic)
        .map(|v| v.iter().map(|m| m.decode::<M>().expect("decode")).collect())
        .unwrap_or_default()
}

/// Import options with the Python of the environment (`$EGOVOX_PYTHON`, `$EGOVOX_TOOLS_DIR`), as
/// the command line passes it: the importers themselves read no environment.
pub fn options() -> ImportOptions {
    ImportOptions {
        python: PythonConfig::from_env(),
        ..ImportOptions::default()
    }
}

/// An AEO-layout sequence folder under `root`: `testdata/aria/aeo_like` (written from the ADT clip
/// by its `make_aeo_like.py`) with the clip's `video.vrs` as `main.vrs`.
pub fn aeo_like_sequence(root: &Path) -> PathBuf {
    let seq = root.join("aeo_seq_clip");
    copy_tree(&data_dir().join("aeo_like"), &seq);
    std::fs::remove_file(seq.join("make_aeo_like.py")).expect("remove the script");
    std::fs::copy(adt_dir().join("video.vrs"), seq.join("main.vrs")).expect("copy main.vrs");
    seq
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create folder");
    for e in std::fs::read_dir(from).expect("read folder") {
        let p = e.expect("entry").path();
        let dst = to.join(p.file_name().expect("name"));
        if p.is_dir() {
            copy_tree(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).expect("copy file");
        }
    }
}
