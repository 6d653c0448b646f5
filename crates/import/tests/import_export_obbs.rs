//! `Boxes` channels -> efm3d OBB CSV -> read back: the same boxes at the same times.

mod import_support;

use egovox_aria::{OBB_CSV_HEADER, read_obb_csv};
use egovox_import::{ExportRows, ImportOptions, export_obbs, import_adt};
use egovox_proto::v1;
use egovox_recording::testgen::{self, TestRecordingSpec};
use egovox_recording::{RecordingWriter, WriterOptions};
use import_support::{adt_dir, by_topic, decode_all};

/// (header stamp, box) of every box of every message on `topic`.
fn boxes_of(path: &std::path::Path, topic: &str) -> Vec<(i64, v1::OrientedBox)> {
    let msgs: Vec<v1::Boxes> = decode_all(&by_topic(path), topic);
    msgs.into_iter()
        .flat_map(|m| {
            let t = m.header.unwrap().stamp_ns;
            m.boxes.into_iter().map(move |b| (t, b))
        })
        .collect()
}

fn roundtrip(path: &std::path::Path, topic: &str) -> usize {
    let csv = path.with_extension("csv");
    let summary = export_obbs(path, topic, &csv, ExportRows::Every).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().next(), Some(OBB_CSV_HEADER));
    let back: Vec<(i64, v1::OrientedBox)> = read_obb_csv(&csv)
        .unwrap()
        .into_iter()
        .map(|r| (r.time_ns, r.obb))
        .collect();
    let expected = boxes_of(path, topic);
    assert_eq!(summary.rows as usize, expected.len());
    assert_eq!(back, expected);
    back.len()
}

#[test]
fn testgen_boxes_roundtrip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    testgen::write_test_recording(
        &path,
        &TestRecordingSpec {
            seconds: 0.5,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(roundtrip(&path, "gt/obbs"), 4);
}

#[test]
fn adt_gt_boxes_roundtrip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("adt.mcap");
    let options = ImportOptions {
        no_images: true,
        ..ImportOptions::default()
    };
    import_adt(&adt_dir(), &path, &options).unwrap();
    assert_eq!(roundtrip(&path, "gt/obbs"), 6 * 349);

    // The scene at the end: one row per instance, each the box of the last message.
    let csv = dir.path().join("scene.csv");
    let s = export_obbs(&path, "gt/obbs", &csv, ExportRows::LatestPerInstance).unwrap();
    assert_eq!((s.messages, s.rows), (6, 349));
    let all = boxes_of(&path, "gt/obbs");
    let last_t = all.iter().map(|(t, _)| *t).max().unwrap();
    let want: Vec<(i64, v1::OrientedBox)> = all.into_iter().filter(|(t, _)| *t == last_t).collect();
    let back: Vec<(i64, v1::OrientedBox)> = read_obb_csv(&csv)
        .unwrap()
        .into_iter()
        .map(|r| (r.time_ns, r.obb))
        .collect();
    assert_eq!(back, want);
}

#[test]
fn awkward_names_and_values_roundtrip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("odd.mcap");
    let mut w = RecordingWriter::create(&path, WriterOptions::default()).unwrap();
    let q = nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, 2.9);
    let b = v1::OrientedBox {
        t_world_object: Some(v1::Pose {
            qw: q.w,
            qx: q.i,
            qy: q.j,
            qz: q.k,
            tx: 1.0 / 3.0,
            ty: -1e-17,
            tz: 12345.678901234567,
        }),
        size: Some(v1::Vec3 {
            x: 0.1 + 0.2,
            y: 2.0,
            z: 1e-3,
        }),
        class_id: -1,
        class_name: "shelf, \"tall\"".into(),
        instance_id: 4541398132583473,
        probability: 0.123_456_79,
        class_probs: Vec::new(),
    };
    for (i, stamp) in [5_i64, 7].iter().enumerate() {
        let msg = v1::Boxes {
            header: Some(v1::Header {
                stamp_ns: *stamp,
                seq: i as u64,
                recording_id: "odd".into(),
            }),
            boxes: vec![
                b.clone(),
                v1::OrientedBox {
                    class_name: String::new(),
                    ..b.clone()
                },
            ],
            ..Default::default()
        };
        w.write_message("pred/obbs", 10 + i as u64, 10 + i as u64, &msg)
            .unwrap();
    }
    w.finish().unwrap();
    assert_eq!(roundtrip(&path, "pred/obbs"), 4);
    // Only Boxes topics export.
    let err = export_obbs(
        &path,
        "sensor/rgb/frame",
        &dir.path().join("x.csv"),
        ExportRows::Every,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("no topic `sensor/rgb/frame`"),
        "{err}"
    );
}
