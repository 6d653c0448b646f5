//! The released model structure through the live path: a simulated scene imported into MCAP and
//! replayed in lockstep through the lifter node and the detector node gives the same boxes as
//! the model called directly on the snippets of the same messages (decoded and windowed in
//! recording order, as the lifter receives them in lockstep). That the window's snippet is the
//! scene folder's is crates/evl/tests/live_window.rs. A small model of the released structure
//! with the fixtures' rule weights keeps it to seconds.

use std::path::Path;
use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{NodeContext, Pace};
use egovox_evl::cpu::{HeadSet, InputAblation};
use egovox_evl::live::{SnippetWindow, WindowConfig, decode_frame, world_boxes};
use egovox_evl::model::{EvlModel, ModelFiles};
use egovox_evl::snippet::{Snippet, VoxelGrid};
use egovox_geom::Stream;
use egovox_import::{ImportOptions, import_ase};
use egovox_proto::{topics, v1};
use egovox_recording::RecordingReader;
use egovox_sim::{SimConfig, simulate};

mod common;

async fn ctx(h: &Harness, name: &str) -> NodeContext {
    NodeContext::new(h.bus(), name, Pace::Lockstep, h.shutdown_token().clone())
        .await
        .unwrap()
}

/// The RGB snippet the lifter holds when the RGB frame stamped `stamp` arrives: every message
/// before it in recording order pushed into a window.
fn snippet_at(mcap: &Path, stamp: i64) -> Snippet {
    let reader = RecordingReader::open(mcap).expect("open mcap");
    let mut w = SnippetWindow::new(WindowConfig::new(vec![Stream::Rgb], 10)).expect("window");
    for m in reader.messages() {
        let m = m.expect("message");
        if m.topic.as_ref() == topics::POINTS {
            let p: v1::PointObservations = m.decode().expect("points");
            let t = p.header.as_ref().unwrap().stamp_ns;
            let xyz: Vec<[f32; 3]> = p
                .xyz_world
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            w.push_points(t, &xyz, &p.inv_dist_std, &p.uid)
                .expect("points");
        } else if m.topic.as_ref() == topics::camera_frame_topic("rgb") {
            let msg: v1::CameraFrame = m.decode().expect("frame");
            let f = decode_frame(&msg, Stream::Rgb).expect("decode");
            w.push_frame(Stream::Rgb, f).expect("push");
            if w.latest_time_ns() == Some(stamp) {
                return w.snippet().expect("snippet");
            }
        }
    }
    panic!("no RGB frame at {stamp}");
}

fn scene(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let scene = dir.join("scene");
    let mut cfg = SimConfig::new(21, 2.0);
    cfg.threads = 2;
    simulate(&cfg, &scene).expect("simulate");
    let mcap = dir.join("scene.mcap");
    import_ase(&scene, &mcap, &ImportOptions::default()).expect("import");
    (scene, mcap)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn released_model_gives_the_same_boxes_live_and_direct() {
    let tmp = tempfile::tempdir().unwrap();
    let (config, weights) = common::tiny_released_model(tmp.path());
    let (_, mcap) = scene(tmp.path());
    let h = Harness::new().await.unwrap();
    let mut preds = h.capture::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();

    let mut lcfg = egovox_lifter::LifterNodeConfig::new(config.clone(), weights.clone());
    lcfg.stop_on_eos = true;
    let lifter = tokio::spawn(egovox_lifter::run(ctx(&h, "lifter").await, lcfg));
    let mut dcfg = egovox_detector::DetectorNodeConfig::new(config.clone(), weights.clone());
    dcfg.stop_on_eos = true;
    let detector = tokio::spawn(egovox_detector::run(ctx(&h, "detector").await, dcfg));
    let names = vec!["lifter".to_string(), "detector".to_string()];
    h.bus()
        .wait_for_nodes(&names, Duration::from_secs(30))
        .await
        .unwrap();
    let rcfg = egovox_replayer::ReplayerConfig {
        recording: mcap.clone(),
        rate: 0.0,
        pace: Pace::Lockstep,
        wait_for: vec!["detector".into()],
        timeout_s: 120.0,
        ..Default::default()
    };
    egovox_replayer::run(ctx(&h, "replayer").await, rcfg)
        .await
        .unwrap();
    let l = lifter.await.unwrap().unwrap();
    let d = detector.await.unwrap().unwrap();
    // 20 frames at 10 Hz, stride 0.5 s: snippets end at frames 9, 14 and 19
    assert_eq!((l.volumes, l.rejected), (3, 0), "{l:?}");
    assert_eq!((d.volumes, d.rejected), (3, 0), "{d:?}");

    let model = EvlModel::load(&ModelFiles::new(&config, &weights)).unwrap();
    assert!(matches!(model, EvlModel::Released(_)));
    let mut compared = 0;
    while let Some((_, _, m)) = preds.next(Duration::from_millis(500)).await {
        let m = m.unwrap();
        let stamp = m.header.as_ref().unwrap().stamp_ns;
        let end = stamp;
        let snippet = snippet_at(&mcap, stamp);
        let grid = VoxelGrid::for_snippet(&snippet, &model.cfg().lifter).unwrap();
        let lifted = model
            .lift_volume(&snippet, &grid, InputAblation::default())
            .unwrap();
        let (heads, _, _) = model
            .forward_volume(&lifted.volume, HeadSet::Detection)
            .unwrap();
        let (_, dets) = model.decode(&heads).unwrap();
        let direct = world_boxes(&dets[0], &grid);
        assert_eq!(
            m.boxes.len(),
            direct.len(),
            "boxes of the snippet ending at {end}"
        );
        assert_eq!(direct.len(), 16);
        // The same snippet, so the same boxes in the same order: only the f32 encoding of the
        // published boxes (world coordinates of a few metres) stands between them.
        for (live, want) in m.boxes.iter().zip(&direct) {
            let obb = live.to_obb().unwrap();
            let gap = (obb.t_world_object.translation.vector
                - want.obb.t_world_object.translation.vector)
                .norm();
            assert!(gap < 1e-5, "snippet at {end}: centres {gap} m apart");
            assert!((obb.size - want.obb.size).norm() < 1e-5);
            assert_eq!(live.class_id as u32, want.class_id);
            assert_eq!(live.probability, want.prob);
        }
        compared += 1;
    }
    assert_eq!(compared, 3);
}
