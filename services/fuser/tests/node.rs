//! The fuser node on an in-process bus: GT depth of an analytic room through the TSDF source and
//! local occupancy volumes through the occupancy source both give a mesh on the true surface,
//! bad inputs are rejected and counted, the changed blocks go out under the message bound and add
//! up to the final mesh, and the queryables return the current surface.

use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{NodeContext, Pace};
use egovox_fuser::{FuserConfig, FuserSummary, SurfaceSource, run};
use egovox_geom::{Se3, VoxelGridSpec, aria};
use egovox_proto::Message;
use egovox_proto::depth::encode_depth_mm;
use egovox_proto::mesh::MeshBlockSet;
use egovox_proto::volume::encode_volume_f32;
use egovox_proto::{topics, v1};
use egovox_scene::synth::{BoxRoom, evl_voxel_frame};
use egovox_scene::{CameraRays, DepthKind};
use nalgebra::Point3;

const T: Duration = Duration::from_secs(20);

fn header(k: usize) -> v1::Header {
    v1::Header {
        stamp_ns: stamp(k),
        seq: k as u64,
        recording_id: String::new(),
    }
}

fn stamp(k: usize) -> i64 {
    1_000_000_000 + k as i64 * 100_000_000
}

/// Mean distance of the mesh vertices to the room's true surface (m).
fn mean_error(room: &BoxRoom, summary: &FuserSummary) -> f64 {
    let v = &summary.mesh.vertices;
    assert!(!v.is_empty(), "empty mesh");
    v.iter()
        .map(|p| room.surface_distance(&Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)))
        .sum::<f64>()
        / v.len() as f64
}

async fn spawn(
    h: &Harness,
    cfg: FuserConfig,
) -> tokio::task::JoinHandle<anyhow::Result<FuserSummary>> {
    let ctx = NodeContext::new(h.bus(), "fuser", Pace::Lockstep, h.shutdown_token().clone())
        .await
        .unwrap();
    let handle = tokio::spawn(run(ctx, cfg));
    h.bus()
        .wait_for_nodes(&["fuser".to_string()], T)
        .await
        .unwrap();
    handle
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gt_depth_frames_fuse_into_the_room_surface() {
    let room = BoxRoom::ase_like();
    let cal = aria::ase_rgb_704().rescale(240.0 / 704.0);
    let rays = CameraRays::new(&cal);
    let h = Harness::new().await.unwrap();
    let mut meshes = h.capture::<v1::Mesh>(topics::SCENE_MESH).await.unwrap();
    let mut updates = h
        .capture::<v1::MeshUpdate>(topics::SCENE_MESH_BLOCKS)
        .await
        .unwrap();
    let bound = 64 * 1024;
    let cfg = FuserConfig {
        source: SurfaceSource::GtDepth,
        mesh_every: 4,
        max_message_bytes: bound,
        // The blocks as extracted, to compare with the whole mesh.
        simplify_m: 0.0,
        stop_on_eos: true,
        ..FuserConfig::default()
    };
    let node = spawn(&h, cfg).await;
    let pubr = h
        .publisher::<v1::DepthFrame>(&topics::gt_depth_topic("rgb"))
        .await
        .unwrap();
    let poses = room.orbit_poses(12);
    for (k, t_world_camera) in poses.iter().enumerate() {
        // The device frame is the camera here: T_device_camera of the calibration is applied by
        // the fuser, so publish T_world_device = T_world_camera * T_device_camera^-1.
        let t_world_device: Se3 = t_world_camera * cal.t_device_camera.inverse();
        let depth = room.render(&rays, t_world_camera, DepthKind::RayDistance);
        let mm: Vec<u16> = depth
            .iter()
            .map(|d| {
                if d.is_finite() {
                    (d * 1000.0).round() as u16
                } else {
                    0
                }
            })
            .collect();
        let msg = v1::DepthFrame {
            header: Some(header(k)),
            stream: "rgb".into(),
            kind: v1::DepthKind::RayDistance as i32,
            encoding: v1::DepthEncoding::PngU16Mm as i32,
            width: cal.width,
            height: cal.height,
            data: encode_depth_mm(&mm, cal.width, cal.height, v1::DepthEncoding::PngU16Mm).unwrap(),
            calibration: Some((&cal).into()),
            t_world_device: Some((&t_world_device).into()),
        };
        pubr.put(&msg, stamp(k) as u64).await.unwrap();
    }
    // A frame whose payload is truncated is rejected, nothing else changes.
    let bad = v1::DepthFrame {
        header: Some(header(12)),
        kind: v1::DepthKind::RayDistance as i32,
        encoding: v1::DepthEncoding::U16Mm as i32,
        width: cal.width,
        height: cal.height,
        data: vec![0; 10],
        calibration: Some((&cal).into()),
        t_world_device: Some((&Se3::identity()).into()),
        ..Default::default()
    };
    pubr.put(&bad, stamp(12) as u64).await.unwrap();
    h.tick(stamp(12), true).await.unwrap();
    let summary = node.await.unwrap().unwrap();
    assert_eq!((summary.fused, summary.rejected), (12, 1));
    // After 4, 8 and 12 inputs; the end adds nothing that changed.
    assert_eq!(summary.meshes_published, 3);
    let err = mean_error(&room, &summary);
    assert!(err < 0.01, "mean vertex error {err} m");
    // One whole mesh, at the end.
    let (_, _, last) = meshes.next(T).await.expect("the final mesh");
    let last = last.unwrap();
    assert!(meshes.next(Duration::from_millis(300)).await.is_none());
    assert_eq!(last.source, "tsdf");
    assert_eq!(last.indices.len(), summary.mesh.triangles.len() * 3);
    assert_eq!(last.vertices.len(), summary.mesh.vertices.len() * 3);
    // The block updates, applied in order, hold the same triangles; each message is bounded.
    let mut set = MeshBlockSet::new();
    let mut messages = 0;
    let mut first_full = None;
    while let Some((_, _, u)) = updates.next(Duration::from_millis(500)).await {
        let u = u.unwrap();
        first_full.get_or_insert(u.full);
        assert!(
            u.encoded_len() <= bound,
            "{} bytes over {bound}",
            u.encoded_len()
        );
        assert_eq!(u.source, "tsdf");
        set.apply(&u).unwrap();
        if u.part + 1 == u.parts {
            assert_eq!(u.total_triangles as usize, set.num_triangles());
            assert_eq!(u.total_blocks as usize, set.len());
        }
        messages += 1;
    }
    assert_eq!(first_full, Some(true), "the first update is full");
    assert!(messages > 3, "{messages} messages: the updates were split");
    assert_eq!(messages, summary.mesh_messages);
    assert_eq!(set.num_triangles(), summary.mesh.triangles.len());
    assert!(summary.max_mesh_message_bytes <= bound as u64);
    // Joined without welding, the blocks repeat the vertices on their faces.
    let (v, i) = set.joined();
    assert!(v.len() >= last.vertices.len());
    assert_eq!(i.len(), last.indices.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn occupancy_volumes_fuse_and_the_queryable_serves_the_mesh() {
    let room = BoxRoom::ase_like();
    let h = Harness::new().await.unwrap();
    let cfg = FuserConfig {
        source: SurfaceSource::Occupancy,
        mesh_every: 3,
        ..FuserConfig::default()
    };
    let node = spawn(&h, cfg).await;
    let pubr = h
        .publisher::<v1::Volume>(topics::PRED_OCCUPANCY)
        .await
        .unwrap();
    let poses = room.orbit_poses(9);
    for (k, t_world_camera) in poses.iter().enumerate() {
        let spec = VoxelGridSpec::evl_default(evl_voxel_frame(t_world_camera), 48).unwrap();
        let occ = room.occupancy_volume(&spec);
        let msg = encode_volume_f32(header(k), (&spec).into(), 1, &occ, "occupancy", true).unwrap();
        pubr.put(&msg, stamp(k) as u64).await.unwrap();
        h.tick(stamp(k), false).await.unwrap();
        h.wait_progress("fuser", stamp(k), T).await.unwrap();
    }
    // Wrong channel count: rejected.
    let spec = VoxelGridSpec::evl_default(evl_voxel_frame(&poses[0]), 4).unwrap();
    let bad = encode_volume_f32(
        header(9),
        (&spec).into(),
        2,
        &[0.5; 128],
        "occupancy",
        false,
    )
    .unwrap();
    pubr.put(&bad, stamp(9) as u64).await.unwrap();
    h.tick(stamp(9), false).await.unwrap();
    h.wait_progress("fuser", stamp(9), T).await.unwrap();

    let replies: Vec<v1::Mesh> = h
        .bus()
        .query(topics::SCENE_MESH, &v1::SceneQuery {}, T)
        .await
        .unwrap();
    assert_eq!(replies.len(), 1);
    assert_eq!(replies[0].source, "occupancy");
    assert!(!replies[0].indices.is_empty(), "a mesh after 9 volumes");
    let blocks: Vec<v1::MeshUpdate> = h
        .bus()
        .query(topics::SCENE_MESH_BLOCKS, &v1::SceneQuery {}, T)
        .await
        .unwrap();
    assert_eq!(blocks.len(), 1);
    assert!(blocks[0].full);
    let mut set = MeshBlockSet::new();
    set.apply(&blocks[0]).unwrap();
    assert_eq!(set.num_triangles() * 3, replies[0].indices.len());
    assert_eq!(blocks[0].total_triangles as usize, set.num_triangles());
    h.shutdown();
    let summary = node.await.unwrap().unwrap();
    assert_eq!((summary.fused, summary.rejected), (9, 1));
    let err = mean_error(&room, &summary);
    assert!(err < 0.05, "mean vertex error {err} m");
    // The room's flat walls go out with far fewer triangles than marching cubes made; the whole
    // mesh at the end keeps them all.
    assert!(
        summary.triangles_sent * 2 < summary.triangles_extracted,
        "{} of {} triangles sent",
        summary.triangles_sent,
        summary.triangles_extracted
    );
    assert!(set.num_triangles() < summary.mesh.triangles.len());
}
