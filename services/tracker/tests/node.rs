//! The tracker node on an in-process bus: noisy detections of known boxes become stable scene
//! boxes, the queryable answers late joiners, bad boxes are counted, and a restart from the
//! snapshot keeps the tracks and their ids.

use std::time::Duration;

use egovox_bus::Pace;
use egovox_bus::harness::Harness;
use egovox_geom::Obb;
use egovox_proto::{topics, v1};
use egovox_tracker::{TrackerNodeConfig, run};
use nalgebra::Vector3;

const T: Duration = Duration::from_secs(10);

/// Three well-separated boxes: a chair (3), a table (0) and a sofa (10).
fn truth() -> Vec<(Obb, i32)> {
    vec![
        (
            Obb::from_center_size_yaw(
                Vector3::new(1.0, 2.0, 0.45),
                Vector3::new(0.5, 0.5, 0.9),
                0.3,
            ),
            3,
        ),
        (
            Obb::from_center_size_yaw(
                Vector3::new(-1.5, 3.0, 0.4),
                Vector3::new(1.2, 0.8, 0.8),
                -0.2,
            ),
            0,
        ),
        (
            Obb::from_center_size_yaw(
                Vector3::new(0.5, -2.0, 0.45),
                Vector3::new(2.0, 0.9, 0.9),
                1.0,
            ),
            10,
        ),
    ]
}

/// Detections of update `k`: every true box with a few cm of deterministic jitter.
fn detections(k: u64) -> v1::Boxes {
    let boxes = truth()
        .iter()
        .enumerate()
        .map(|(i, (obb, class))| {
            let j = ((k * 7 + i as u64 * 3) % 5) as f64 - 2.0;
            let c = obb.center().coords + Vector3::new(0.01 * j, -0.008 * j, 0.004 * j);
            let b = Obb::from_center_size_yaw(c, obb.size, yaw_of(obb) + 0.01 * j);
            v1::OrientedBox::from_obb(&b, *class, "", -1, 0.8)
        })
        .collect();
    v1::Boxes {
        header: Some(v1::Header {
            stamp_ns: stamp(k),
            seq: k,
            recording_id: String::new(),
        }),
        boxes,
        window_start_ns: stamp(k) - 1_000_000_000,
        window_end_ns: stamp(k),
        frame_id: "world".into(),
        grid: None,
    }
}

fn yaw_of(obb: &Obb) -> f64 {
    let x = obb.t_world_object.rotation * Vector3::x();
    x.y.atan2(x.x)
}

fn stamp(k: u64) -> i64 {
    1_000_000_000 + k as i64 * 500_000_000
}

async fn feed(h: &Harness, node: &str, range: std::ops::Range<u64>) {
    let pubr = h.publisher::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    for k in range {
        pubr.put(&detections(k), stamp(k) as u64).await.unwrap();
        h.tick(stamp(k), false).await.unwrap();
        h.wait_progress(node, stamp(k), T).await.unwrap();
    }
}

fn ids(b: &v1::Boxes) -> Vec<i64> {
    b.boxes.iter().map(|x| x.instance_id).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn noisy_detections_become_stable_tracks_that_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("tracker.json");
    let h = Harness::new().await.unwrap();
    let mut scene = h.capture::<v1::Boxes>(topics::SCENE_OBBS).await.unwrap();
    let cfg = TrackerNodeConfig {
        state: Some(state.clone()),
        snapshot_every: 3,
        ..TrackerNodeConfig::default()
    };
    let c = cfg.clone();
    let node = h
        .spawn("tracker", Pace::Lockstep, move |ctx| async move {
            run(ctx, c).await.map(|_| ()).map_err(|e| e.to_string())
        })
        .await
        .unwrap();
    feed(&h, "tracker", 0..10).await;

    // One scene message per update; tracks confirm after 5 matches (weight > 5).
    let got = scene.take(10, T).await.unwrap();
    assert!(got[3].1.boxes.is_empty(), "not confirmed after 4 updates");
    let last = &got[9].1;
    assert_eq!(last.boxes.len(), 3, "every box once, no duplicates");
    let first_ids = ids(last);
    for (k, (_, s)) in got.iter().enumerate().skip(6) {
        assert_eq!(ids(s), first_ids, "ids stable at update {k}");
    }
    for (obb, class) in truth() {
        let b = last
            .boxes
            .iter()
            .find(|b| b.class_id == class)
            .expect("class found");
        let c = b.to_obb().unwrap().center();
        assert!((c - obb.center()).norm() < 0.03, "{class}: {c}");
    }

    // A late joiner asks the queryable and gets the same scene.
    let replies: Vec<v1::Boxes> = h
        .bus()
        .query(topics::SCENE_OBBS, &v1::SceneQuery {}, T)
        .await
        .unwrap();
    assert_eq!(replies.len(), 1);
    assert_eq!(ids(&replies[0]), first_ids);

    // A bad box (NaN size) is rejected alone; the good ones still update.
    let mut bad = detections(10);
    bad.boxes[0].size = Some(v1::Vec3 {
        x: f64::NAN,
        y: 1.0,
        z: 1.0,
    });
    let pubr = h.publisher::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    pubr.put(&bad, stamp(10) as u64).await.unwrap();
    h.tick(stamp(10), true).await.unwrap();
    h.wait_progress("tracker", stamp(10), T).await.unwrap();
    let (_, after_bad) = scene.take(1, T).await.unwrap().remove(0);
    assert_eq!(ids(&after_bad), first_ids);
    h.shutdown();
    node.await.unwrap().unwrap();
    assert!(state.exists());

    // Restart from the snapshot: same tracks and ids before any new input, and they go on.
    let h2 = Harness::new().await.unwrap();
    let mut scene2 = h2.capture::<v1::Boxes>(topics::SCENE_OBBS).await.unwrap();
    let c = cfg.clone();
    let node2 = h2
        .spawn("tracker", Pace::Lockstep, move |ctx| async move {
            run(ctx, c).await.map(|_| ()).map_err(|e| e.to_string())
        })
        .await
        .unwrap();
    let replies: Vec<v1::Boxes> = h2
        .bus()
        .query(topics::SCENE_OBBS, &v1::SceneQuery {}, T)
        .await
        .unwrap();
    assert_eq!(ids(&replies[0]), first_ids, "restored before any input");
    feed(&h2, "tracker", 11..13).await;
    let got = scene2.take(2, T).await.unwrap();
    assert_eq!(ids(&got[1].1), first_ids, "restored tracks keep their ids");
    h2.shutdown();
    node2.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupt_snapshot_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("tracker.json");
    std::fs::write(&state, "{ not json").unwrap();
    let h = Harness::new().await.unwrap();
    let ctx = egovox_bus::NodeContext::new(
        h.bus(),
        "tracker",
        Pace::Lockstep,
        h.shutdown_token().clone(),
    )
    .await
    .unwrap();
    let cfg = TrackerNodeConfig {
        state: Some(state.clone()),
        ..TrackerNodeConfig::default()
    };
    let err = run(ctx, cfg).await.unwrap_err();
    let text = format!("{err:#}");
    assert!(text.contains("tracker.json"), "{text}");
    assert!(text.contains("cannot restore"), "{text}");
}
