//! A recording with sensor, ground-truth, prediction and scene topics, exported for Foxglove and
//! read back: every Foxglove channel has its well-known schema, each message decodes as it, and
//! the last scene is the recording's. The shipped layout names only topics the export writes.

use std::collections::BTreeMap;

use egovox_geom::{CameraCalibration, CameraModelKind, Se3, VoxelGridSpec};
use egovox_proto::{topics, v1};
use egovox_recording::{RecordingReader, RecordingWriter, WriterOptions};
use egovox_viz::{Channel, export_foxglove};
use foxglove::messages as fg;
use prost::Message;

fn header(stamp_ns: i64) -> Option<v1::Header> {
    Some(v1::Header {
        stamp_ns,
        seq: 0,
        recording_id: String::new(),
    })
}

fn frame(k: i64) -> v1::CameraFrame {
    let cal = CameraCalibration::new(
        "camera-rgb",
        CameraModelKind::Linear,
        vec![50.0, 50.0, 32.0, 24.0],
        64,
        48,
        0.0,
        0.0,
        Se3::identity(),
        "",
    )
    .unwrap();
    v1::CameraFrame {
        header: header(k * 100_000_000),
        stream: "rgb".into(),
        image: Some(v1::Image {
            encoding: v1::ImageEncoding::Mono8 as i32,
            width: 64,
            height: 48,
            data: vec![k as u8; 64 * 48],
        }),
        calibration: Some((&cal).into()),
        t_world_device: Some(v1::Pose {
            qw: 1.0,
            tx: 0.1 * k as f64,
            tz: 1.5,
            ..Default::default()
        }),
        gravity_world: None,
        exposure_ns: 0,
    }
}

fn scene(n: usize, stamp_ns: i64) -> v1::Boxes {
    v1::Boxes {
        header: header(stamp_ns),
        boxes: (0..n)
            .map(|i| v1::OrientedBox {
                t_world_object: Some(v1::Pose {
                    qw: 1.0,
                    tx: i as f64,
                    ty: 1.0,
                    tz: 0.4,
                    ..Default::default()
                }),
                size: Some(v1::Vec3 {
                    x: 0.5,
                    y: 0.5,
                    z: 0.8,
                }),
                class_id: 3,
                class_name: "chair".into(),
                instance_id: 100 + i as i64,
                probability: 0.7,
                class_probs: vec![],
            })
            .collect(),
        frame_id: "world".into(),
        ..Default::default()
    }
}

#[test]
fn recording_exports_to_foxglove_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("run.mcap");
    let mut w = RecordingWriter::create(&input, WriterOptions::default()).unwrap();
    w.write_message(topics::GT_OBBS, 0, 0, &scene(4, 0))
        .unwrap();
    for k in 0..20i64 {
        let t = (k * 100_000_000) as u64;
        w.write_message(&topics::camera_frame_topic("rgb"), t, t, &frame(k))
            .unwrap();
        let pts = v1::PointObservations {
            header: header(k * 100_000_000),
            uid: vec![k as u64, 1000 + k as u64],
            xyz_world: vec![k as f32, 0.0, 1.0, k as f32, 1.0, 2.0],
            ..Default::default()
        };
        w.write_message(topics::POINTS, t, t, &pts).unwrap();
        if k % 5 == 4 {
            w.write_message(
                topics::SCENE_OBBS,
                t,
                t,
                &scene(1 + k as usize / 5, k * 100_000_000),
            )
            .unwrap();
        }
    }
    let grid = VoxelGridSpec::evl_default(Se3::identity(), 4).unwrap();
    let vol = egovox_proto::volume::encode_volume_f32(
        header(1_000_000_000).unwrap(),
        (&grid).into(),
        1,
        &[0.5; 64],
        "occupancy",
        true,
    )
    .unwrap();
    w.write_message(topics::PRED_OCCUPANCY, 1_000_000_000, 1_000_000_000, &vol)
        .unwrap();
    let mesh = v1::Mesh {
        header: header(1_500_000_000),
        vertices: vec![0., 0., 0., 1., 0., 0., 0., 1., 0.],
        indices: vec![0, 1, 2],
        ..Default::default()
    };
    w.write_message(topics::SCENE_MESH, 1_500_000_000, 1_500_000_000, &mesh)
        .unwrap();
    // a message the viewer rejects (NaN point) is counted, not fatal
    let bad = v1::PointObservations {
        uid: vec![9],
        xyz_world: vec![f32::NAN, 0.0, 0.0],
        ..Default::default()
    };
    w.write_message(topics::POINTS, 1_950_000_000, 1_950_000_000, &bad)
        .unwrap();
    w.finish().unwrap();

    let output = dir.path().join("foxglove.mcap");
    let s = export_foxglove(&input, &output).unwrap();
    assert_eq!(s.rejected, 1, "{:?}", s.first_errors);
    assert_eq!(s.final_tracks, 4);

    let r = RecordingReader::open(&output).unwrap();
    assert!(r.recovery().is_none());
    let schemas: BTreeMap<String, String> = r
        .channels()
        .iter()
        .map(|c| (c.topic.clone(), c.message_type.clone()))
        .collect();
    for c in Channel::ALL {
        assert_eq!(schemas[c.topic()], c.schema().name, "{}", c.topic());
    }
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_scene = None;
    let mut last_points = None;
    for m in r.messages() {
        let m = m.unwrap();
        *counts.entry(m.topic.to_string()).or_default() += 1;
        match &*m.topic {
            "/scene/obbs" => last_scene = Some(fg::SceneUpdate::decode(m.data.as_slice()).unwrap()),
            "/sensor/points" => {
                last_points = Some(fg::PointCloud::decode(m.data.as_slice()).unwrap())
            }
            "/sensor/rgb/image" => {
                let img = fg::CompressedImage::decode(m.data.as_slice()).unwrap();
                assert_eq!(img.format, "png");
                assert_eq!(img.frame_id, "camera-rgb");
            }
            "/tf" => {
                let tf = fg::FrameTransforms::decode(m.data.as_slice()).unwrap();
                assert_eq!(tf.transforms[0].parent_frame_id, "world");
                assert_eq!(tf.transforms[0].child_frame_id, "device");
            }
            "/pred/occupancy" => {
                let g = fg::VoxelGrid::decode(m.data.as_slice()).unwrap();
                assert_eq!((g.column_count, g.row_count), (4, 4));
                assert_eq!(g.data.len(), 64 * 4);
                assert_eq!(g.cell_size.unwrap().x, 1.0);
            }
            "/scene/mesh" => {
                let u = fg::SceneUpdate::decode(m.data.as_slice()).unwrap();
                assert_eq!(u.entities[0].triangles[0].indices, vec![0, 1, 2]);
            }
            _ => {}
        }
    }
    assert_eq!(counts["/sensor/rgb/image"], 20);
    assert_eq!(counts["/tf"], 20);
    assert_eq!(counts["/scene/frustum"], 20);
    assert_eq!(counts["/scene/obbs"], 4);
    assert_eq!(counts["/gt/obbs"], 1);
    assert_eq!(counts["/pred/occupancy"], 1);
    assert_eq!(counts["/scene/mesh"], 1);
    // points: at most once a second of log time, plus the flush at the end
    assert!(counts["/sensor/points"] >= 2 && counts["/sensor/points"] <= 3);
    assert_eq!(
        last_points.unwrap().data.len(),
        40 * 12,
        "every point, once per uid"
    );
    let last = last_scene.unwrap();
    assert_eq!(last.entities.len(), 4);
    assert_eq!(last.entities[3].id, "track-103");
}

#[test]
fn shipped_layout_shows_exported_topics() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/foxglove-layout.json");
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let panels = layout["configById"].as_object().unwrap();
    let mut named = Vec::new();
    for (id, cfg) in panels {
        if id.starts_with("3D!") {
            named.extend(cfg["topics"].as_object().unwrap().keys().cloned());
            assert_eq!(cfg["followTf"], "world");
        }
        if let Some(t) = cfg["imageMode"]["imageTopic"].as_str() {
            named.push(t.to_string());
        }
    }
    assert!(named.len() >= 7);
    for t in named {
        assert!(
            Channel::from_topic(&t).is_some(),
            "layout names {t}, which egovox does not write"
        );
    }
}
