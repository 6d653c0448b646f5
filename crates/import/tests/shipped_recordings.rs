//! The recordings shipped in `recordings/`: every channel the pipeline and the evaluator expect,
//! at the stated rates, with payloads that decode.

mod import_support;

use std::path::PathBuf;

use egovox_proto::depth::decode_depth_mm;
use egovox_proto::v1;
use egovox_recording::inspect;
use import_support::{by_topic, decode_all};

fn recordings_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../recordings"))
}

/// Messages per second of a channel over its own span (n - 1 intervals).
fn rate_hz(c: &egovox_recording::ChannelInfo) -> f64 {
    let (a, b) = (c.first_log_time_ns.unwrap(), c.last_log_time_ns.unwrap());
    (c.message_count - 1) as f64 / ((b - a) as f64 * 1e-9)
}

#[test]
fn sim_demo_has_every_stream_and_ground_truth() {
    let path = recordings_dir().join("sim-demo.mcap");
    let report = inspect(&path).unwrap();
    assert!(report.file_size < 25_000_000, "{} bytes", report.file_size);
    assert!(
        (55.0..=65.0).contains(&report.duration_s),
        "{}",
        report.duration_s
    );
    assert!(report.indexed && report.recovered.is_none());
    let channel = |topic: &str| {
        report
            .channels
            .iter()
            .find(|c| c.topic == topic)
            .unwrap_or_else(|| panic!("no {topic} channel"))
    };
    for (topic, ty) in [
        ("sensor/rgb/frame", "egovox.v1.CameraFrame"),
        ("sensor/slam-left/frame", "egovox.v1.CameraFrame"),
        ("sensor/slam-right/frame", "egovox.v1.CameraFrame"),
        ("sensor/points", "egovox.v1.PointObservations"),
    ] {
        let c = channel(topic);
        assert_eq!(c.message_type, ty);
        let hz = rate_hz(c);
        assert!((hz - 10.0).abs() < 0.01, "{topic} at {hz} Hz");
    }
    assert_eq!(channel("gt/obbs").message_type, "egovox.v1.Boxes");
    assert_eq!(channel("gt/mesh").message_type, "egovox.v1.Mesh");
    let depth = channel("gt/depth/rgb");
    assert_eq!(depth.message_type, "egovox.v1.DepthFrame");
    assert!(depth.message_count >= 100);

    let topics = by_topic(&path);
    let rgb: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    let img = rgb[0].image.as_ref().unwrap();
    assert_eq!((img.width, img.height), (240, 240));
    let decoded = image::load_from_memory(&img.data).unwrap();
    assert_eq!((decoded.width(), decoded.height()), (240, 240));
    let slam: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/slam-left/frame");
    let img = slam[0].image.as_ref().unwrap();
    assert_eq!((img.width, img.height), (320, 240));
    let boxes: Vec<v1::Boxes> = decode_all(&topics, "gt/obbs");
    assert!(
        boxes[0].boxes.len() >= 10,
        "{} GT boxes",
        boxes[0].boxes.len()
    );
    let mesh: Vec<v1::Mesh> = decode_all(&topics, "gt/mesh");
    assert!(!mesh[0].indices.is_empty());
    let depth: Vec<v1::DepthFrame> = decode_all(&topics, "gt/depth/rgb");
    let mm = decode_depth_mm(&depth[0]).unwrap();
    assert_eq!(mm.len(), 240 * 240);
    let mut valid: Vec<u16> = mm.iter().copied().filter(|&d| d > 0).collect();
    assert!(
        valid.len() > 240 * 240 / 2,
        "{} pixels with depth",
        valid.len()
    );
    // Indoor ray distances: a byte-swapped or mis-scaled payload fails here.
    valid.sort_unstable();
    let (median, max) = (valid[valid.len() / 2], valid[valid.len() - 1]);
    assert!((300..=8000).contains(&median), "median depth {median} mm");
    assert!(max <= 20_000, "max depth {max} mm");
    let points: Vec<v1::PointObservations> = decode_all(&topics, "sensor/points");
    let mean = points.iter().map(|p| p.uid.len()).sum::<usize>() / points.len();
    assert!((200..=20_000).contains(&mean), "{mean} points per frame");
}

#[test]
fn adt_test_clip_has_real_frames_and_boxes() {
    let path = recordings_dir().join("adt-test-clip.mcap");
    let report = inspect(&path).unwrap();
    let count = |topic: &str| {
        report
            .channels
            .iter()
            .find(|c| c.topic == topic)
            .map_or(0, |c| c.message_count)
    };
    assert_eq!(count("sensor/rgb/frame"), 3);
    assert_eq!(count("sensor/slam-left/frame"), 3);
    assert_eq!(count("sensor/slam-right/frame"), 3);
    assert_eq!(count("gt/obbs"), 6);
}
