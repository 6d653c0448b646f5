//! The inspect report: serde fields, deterministic order, the table, and damaged files.

use egovox_recording::testgen::{self, TestRecordingSpec};
use egovox_recording::{InspectReport, WriterOptions, inspect};

fn spec() -> TestRecordingSpec {
    TestRecordingSpec {
        seconds: 2.0,
        recording_id: "inspect-me".into(),
        writer: WriterOptions::default().with_chunk_size(512 << 10),
        ..Default::default()
    }
}

#[test]
fn report_describes_channels_times_and_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let spec = spec();
    let summary = testgen::write_test_recording(&path, &spec).unwrap();
    let r = inspect(&path).unwrap();
    assert_eq!(r.file_size, summary.file_bytes);
    assert_eq!(r.messages, 81);
    assert!(r.indexed && r.recovered.is_none());
    assert_eq!(r.recording_id.as_deref(), Some("inspect-me"));
    assert_eq!(r.library, egovox_recording::LIBRARY);
    assert_eq!(r.start_ns, Some(spec.start_ns));
    assert_eq!(r.end_ns, Some(spec.points_time_ns(19)));
    assert!((r.duration_s - 1.903).abs() < 1e-9, "{}", r.duration_s);
    assert_eq!(r.chunks, summary.chunks);
    assert_eq!(r.compression.len(), 1);
    assert_eq!(r.compression[0].compression, "zstd");
    assert_eq!(r.compression[0].chunks, summary.chunks);
    assert!(r.compression[0].compressed_bytes < r.compression[0].uncompressed_bytes);
    let topics: Vec<_> = r.channels.iter().map(|c| c.topic.as_str()).collect();
    let mut sorted = topics.clone();
    sorted.sort();
    assert_eq!(topics, sorted, "channels are sorted by topic");
    let rgb = r
        .channels
        .iter()
        .find(|c| c.topic == "sensor/rgb/frame")
        .unwrap();
    assert_eq!(rgb.message_type, "egovox.v1.CameraFrame");
    assert_eq!(
        (rgb.schema_encoding.as_str(), rgb.message_encoding.as_str()),
        ("protobuf", "protobuf")
    );
    assert_eq!(rgb.message_count, 20);
    assert_eq!(rgb.first_log_time_ns, Some(spec.frame_time_ns(0, 0)));
    assert_eq!(rgb.last_log_time_ns, Some(spec.frame_time_ns(0, 19)));

    let json: serde_json::Value = serde_json::from_str(&r.to_json().unwrap()).unwrap();
    assert_eq!(json["messages"], 81);
    assert_eq!(json["channels"][0]["topic"], "gt/obbs");
    assert_eq!(json["recovered"], serde_json::Value::Null);
    let back: InspectReport = serde_json::from_value(json).unwrap();
    assert_eq!(back, r);
    // Same file, same report, byte for byte.
    assert_eq!(
        inspect(&path).unwrap().to_json().unwrap(),
        r.to_json().unwrap()
    );

    let table = r.to_table();
    assert!(table.contains("messages:    81\n"), "{table}");
    assert!(table.contains("duration:    1.903s\n"), "{table}");
    assert!(
        table.contains("start:       1.000000000 (1000000000 ns)\n"),
        "{table}"
    );
    let rgb_line = table
        .lines()
        .find(|l| l.contains("sensor/rgb/frame"))
        .unwrap();
    assert!(
        rgb_line.contains(" 20 msgs") && rgb_line.contains("(10.00 Hz)"),
        "{rgb_line}"
    );
    assert!(
        rgb_line.ends_with(": egovox.v1.CameraFrame [protobuf]"),
        "{rgb_line}"
    );
    assert!(table.contains("recording_id=inspect-me"), "{table}");
}

#[test]
fn report_of_a_truncated_file_says_what_was_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    testgen::write_test_recording(&path, &spec()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let r = inspect(&cut).unwrap();
    let rec = r.recovered.clone().unwrap();
    assert!(!r.indexed);
    assert_eq!(rec.messages_recovered, r.messages);
    assert!(r.messages > 0 && r.messages < 81);
    assert_eq!(
        r.channels.iter().map(|c| c.message_count).sum::<u64>(),
        r.messages
    );
    let table = r.to_table();
    let line = table.lines().find(|l| l.starts_with("recovered:")).unwrap();
    assert!(line.contains(&format!("{} messages", r.messages)), "{line}");
    assert!(line.contains("no footer"), "{line}");
}
