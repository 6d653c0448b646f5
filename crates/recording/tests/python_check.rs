//! The official Python readers open and decode every message we write.
//!
//! Needs `python3` with `mcap` and `mcap-protobuf-support`; fails with the install command when
//! they are missing, unless `EGOVOX_SKIP_PYTHON=1`.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use egovox_recording::testgen::{self, TestRecordingSpec};
use egovox_recording::{Compression, WriteSummary, WriterOptions};

const INSTALL: &str = "pip install mcap mcap-protobuf-support";

/// Runs the checker on `file` and returns its JSON report, or `None` when skipped.
fn python_check(file: &Path) -> Option<serde_json::Value> {
    if std::env::var("EGOVOX_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("EGOVOX_SKIP_PYTHON=1: skipping the Python mcap check");
        return None;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_mcap.py");
    let out = match Command::new("python3").arg(&script).arg(file).output() {
        Ok(o) => o,
        Err(e) => panic!(
            "cannot run python3 ({e}); install Python 3 and `{INSTALL}`, or set EGOVOX_SKIP_PYTHON=1"
        ),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(0) => {}
        Some(3) => panic!(
            "Python mcap modules missing: {stderr}\nrun `{INSTALL}` (or set EGOVOX_SKIP_PYTHON=1)"
        ),
        _ => panic!("check_mcap.py failed on {}: {stderr}", file.display()),
    }
    Some(serde_json::from_slice(&out.stdout).expect("check_mcap.py prints JSON"))
}

fn assert_counts(report: &serde_json::Value, summary: &WriteSummary) {
    let topics: BTreeMap<String, u64> = serde_json::from_value(report["topics"].clone()).unwrap();
    let expected: BTreeMap<String, u64> = summary
        .topics
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(t, n)| (t.clone(), *n))
        .collect();
    assert_eq!(topics, expected);
    assert_eq!(report["messages"], summary.messages);
    assert_eq!(report["linear_topics"], report["topics"]);
}

#[test]
fn python_mcap_decodes_every_message_of_a_test_recording() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let path = dir.path().join(format!("py-{compression:?}.mcap"));
        let spec = TestRecordingSpec {
            seconds: 2.0,
            recording_id: "py".into(),
            writer: WriterOptions::default()
                .with_chunk_size(1 << 20)
                .with_compression(compression),
            ..Default::default()
        };
        let summary = testgen::write_test_recording(&path, &spec).unwrap();
        let Some(report) = python_check(&path) else {
            return;
        };
        assert_counts(&report, &summary);
        assert_eq!(report["header_stamp_mismatches"], 0);
        assert_eq!(
            report["schemas"]["sensor/rgb/frame"],
            "egovox.v1.CameraFrame"
        );
        assert_eq!(report["schemas"]["gt/obbs"], "egovox.v1.Boxes");
        assert_eq!(report["metadata"]["egovox"]["recording_id"], "py");
    }
}

#[test]
fn python_mcap_reads_a_file_closed_by_drop() {
    // A writer dropped without finish() closes the file; Python must read every message.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dropped.mcap");
    {
        let mut w = egovox_recording::RecordingWriter::create(
            &path,
            WriterOptions::default().with_chunk_size(4096),
        )
        .unwrap();
        for i in 0..50u64 {
            let boxes = egovox_proto::v1::Boxes {
                header: Some(egovox_proto::v1::Header {
                    stamp_ns: i as i64,
                    seq: i,
                    recording_id: String::new(),
                }),
                ..Default::default()
            };
            w.write_message("gt/obbs", i, i, &boxes).unwrap();
        }
    }
    let Some(report) = python_check(&path) else {
        return;
    };
    assert_eq!(report["messages"], 50);
    assert_eq!(report["header_stamp_mismatches"], 0);
}
