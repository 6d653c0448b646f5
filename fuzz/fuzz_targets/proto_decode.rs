//! The protobuf payloads of every topic: the first byte picks the topic, the rest is the payload.
//! Each payload is decoded as the topic's message type (`egovox_proto::topics`) and then handed
//! to the library code the nodes run on a decoded message: the proto -> geometry conversions,
//! depth and volume payload decoding, the lifter's frame check, the fuser's occupancy and TSDF
//! fusion, the evaluator's mesh check and the viewer's scene state. Bad input must come back as
//! an error, never a panic, a hang or an absurd allocation.

#![no_main]

use egovox_geom::Stream;
use egovox_evl::live::decode_frame;
use egovox_geom::{CameraCalibration, VoxelGridSpec};
use egovox_metrics::TriMesh;
use egovox_proto::{Message, topics, v1};
use egovox_proto::depth::decode_depth_mm;
use egovox_proto::volume::decode_volume_f32;
use egovox_scene::{DepthKind, OccupancyConfig, OccupancyFusion, TsdfConfig, TsdfFusion};
use egovox_viz::{SceneView, ViewInput};
use libfuzzer_sys::fuzz_target;

/// Topics on the bus (key suffixes) plus the two queryables' request/reply types.
const TOPICS: &[&str] = &[
    "sensor/rgb/frame",
    "sensor/slam-left/frame",
    "sensor/slam-right/frame",
    "sensor/points",
    "gt/depth/rgb",
    "gt/depth/slam-left",
    "gt/obbs",
    "pred/obbs",
    "scene/obbs",
    "gt/mesh",
    "scene/mesh",
    "lifted",
    "pred/occupancy",
    "eval/metrics",
    "stats/lifter",
    "progress/lifter",
    "replay/clock",
    "replay/clock/lifter",
    topics::CONTROL_REPLAY,
    "scene query",
];

fn stream_of(topic: &str) -> Stream {
    match topic.split('/').nth(1) {
        Some("slam-left") => Stream::SlamLeft,
        Some("slam-right") => Stream::SlamRight,
        _ => Stream::Rgb,
    }
}

fn camera_frame(topic: &str, m: &v1::CameraFrame) {
    // The lifter's check and decode of a frame.
    let _ = decode_frame(m, stream_of(topic));
    if let Some(c) = &m.calibration {
        let _ = CameraCalibration::try_from(c);
    }
    if let Some(p) = &m.t_world_device {
        let _ = p.to_se3();
    }
}

fn depth_frame(m: &v1::DepthFrame) {
    // The fuser's path for GT depth (services/fuser `fuse_depth`).
    let mm = decode_depth_mm(m);
    let cal = m.calibration.as_ref().map(CameraCalibration::try_from);
    let pose = m.t_world_device.as_ref().map(v1::Pose::to_se3);
    let kind = match v1::DepthKind::try_from(m.kind) {
        Ok(v1::DepthKind::ZDepth) => DepthKind::ZDepth,
        _ => DepthKind::RayDistance,
    };
    if let (Ok(mm), Some(Ok(cal)), Some(Ok(pose))) = (mm, cal, pose)
        && (cal.width, cal.height) == (m.width, m.height)
    {
        let mut tsdf = TsdfFusion::new(TsdfConfig::default()).expect("default TSDF settings");
        let t_world_camera = pose * cal.t_device_camera;
        let _ = tsdf.integrate_mm(&mm, kind, &cal, &t_world_camera);
    }
}

fn boxes(m: &v1::Boxes) {
    for b in &m.boxes {
        let _ = b.to_obb();
    }
    if let Some(g) = &m.grid {
        let _ = VoxelGridSpec::try_from(g);
    }
}

fn mesh(m: &v1::Mesh) {
    // The evaluator's check of a mesh.
    let _ = TriMesh::from_flat("fuzz", &m.vertices, &m.indices);
    if let Some(g) = &m.grid {
        let _ = VoxelGridSpec::try_from(g);
    }
}

fn volume(topic: &str, m: &v1::Volume) {
    let values = decode_volume_f32(m);
    let spec = m.grid.as_ref().map(VoxelGridSpec::try_from);
    if let Ok(v) = &values {
        let g = m.grid.as_ref().expect("decoded volumes have a grid");
        let n = m.channels as usize * g.nx as usize * g.ny as usize * g.nz as usize;
        assert_eq!(v.len(), n, "decoded volume size");
        assert!(v.iter().all(|x| x.is_finite()));
    }
    // The fuser's path for occupancy (services/fuser `fuse_volume`).
    if topic == topics::PRED_OCCUPANCY
        && m.channels == 1
        && let (Ok(values), Some(Ok(spec))) = (values, spec)
        && values.iter().all(|v| (0.0..=1.0).contains(v))
    {
        let mut fusion = OccupancyFusion::new(OccupancyConfig::lite()).expect("lite settings");
        let _ = fusion.fuse(&spec, &values);
    }
}

fn decode_and_check(topic: &str, payload: &[u8]) {
    match topics::message_type_for_topic(topic) {
        Some("egovox.v1.CameraFrame") => {
            if let Ok(m) = v1::CameraFrame::decode(payload) {
                camera_frame(topic, &m);
            }
        }
        Some("egovox.v1.PointObservations") => {
            let _ = v1::PointObservations::decode(payload);
        }
        Some("egovox.v1.DepthFrame") => {
            if let Ok(m) = v1::DepthFrame::decode(payload) {
                depth_frame(&m);
            }
        }
        Some("egovox.v1.Boxes") => {
            if let Ok(m) = v1::Boxes::decode(payload) {
                boxes(&m);
            }
        }
        Some("egovox.v1.Mesh") => {
            if let Ok(m) = v1::Mesh::decode(payload) {
                mesh(&m);
            }
        }
        Some("egovox.v1.Volume") => {
            if let Ok(m) = v1::Volume::decode(payload) {
                volume(topic, &m);
            }
        }
        Some("egovox.v1.Metrics") => {
            let _ = v1::Metrics::decode(payload);
        }
        Some("egovox.v1.NodeStatus") => {
            let _ = v1::NodeStatus::decode(payload);
        }
        Some("egovox.v1.Progress") => {
            let _ = v1::Progress::decode(payload);
        }
        Some("egovox.v1.ReplayClock") => {
            let _ = v1::ReplayClock::decode(payload);
        }
        Some(other) => panic!("topic {topic} carries {other}, which this target does not know"),
        None if topic == topics::CONTROL_REPLAY => {
            let _ = v1::ReplayCommand::decode(payload);
            let _ = v1::ReplayState::decode(payload);
        }
        None => {
            let _ = v1::SceneQuery::decode(payload);
        }
    }
    // The viewer: decode by topic, then update its scene state.
    if let Some(Ok(input)) = ViewInput::decode(topic, payload) {
        let mut view = SceneView::new();
        let _ = view.apply(input, 1_000_000_000);
        let _ = (view.boxes(), view.points(), view.mesh(), view.occupancy());
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((sel, payload)) = egovox_fuzz::selector(data) else {
        return;
    };
    let topic = TOPICS[sel as usize % TOPICS.len()];
    decode_and_check(topic, payload);
});
