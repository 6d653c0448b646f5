//! The tracker as its own process with `--state`: killed with SIGKILL after a snapshot and started
//! again on the same file, it serves the same scene with the same track ids, and later detections
//! of the same objects keep those ids.

mod common;

use std::collections::BTreeMap;
use std::time::Duration;

use common::*;
use egovox_bus::{Bus, Qos};
use egovox_proto::{topics, v1};

fn boxes(k: i64) -> v1::Boxes {
    let centres = [
        (1.0, 2.0, 0.45, 3),
        (-1.5, 3.0, 0.4, 0),
        (0.5, -2.0, 0.45, 10),
    ];
    let jitter = 0.01 * (k % 3) as f64;
    v1::Boxes {
        header: Some(v1::Header {
            stamp_ns: k * 500_000_000,
            seq: k as u64,
            recording_id: String::new(),
        }),
        boxes: centres
            .iter()
            .map(|&(x, y, z, class)| v1::OrientedBox {
                t_world_object: Some(v1::Pose {
                    qw: 1.0,
                    tx: x + jitter,
                    ty: y,
                    tz: z,
                    ..Default::default()
                }),
                size: Some(v1::Vec3 {
                    x: 0.6,
                    y: 0.6,
                    z: 0.9,
                }),
                class_id: class,
                class_name: String::new(),
                instance_id: -1,
                probability: 0.8,
                class_probs: vec![],
            })
            .collect(),
        window_start_ns: k * 500_000_000 - 900_000_000,
        window_end_ns: k * 500_000_000,
        frame_id: "world".into(),
        grid: None,
    }
}

/// Track id -> centre of the tracker's scene, from its queryable (None: no tracker answered).
async fn scene(bus: &Bus) -> Option<BTreeMap<i64, [f64; 3]>> {
    let replies: Vec<v1::Boxes> = bus
        .query(
            topics::SCENE_OBBS,
            &v1::SceneQuery {},
            Duration::from_secs(2),
        )
        .await
        .ok()?;
    let s = replies.into_iter().next()?;
    let tracks = s
        .boxes
        .iter()
        .map(|b| {
            let p = b.t_world_object.unwrap();
            (b.instance_id, [p.tx, p.ty, p.tz])
        })
        .collect();
    Some(tracks)
}

async fn wait_scene(bus: &Bus, n: usize) -> BTreeMap<i64, [f64; 3]> {
    let deadline = std::time::Instant::now() + STEP_TIMEOUT;
    loop {
        let s = scene(bus).await;
        if let Some(s) = &s
            && s.len() == n
        {
            return s.clone();
        }
        assert!(
            std::time::Instant::now() < deadline,
            "scene never had {n} tracks: {s:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_tracker_restores_its_tracks_and_ids_from_the_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("trackkill");
    let port = free_port();
    let ep = endpoint(port);
    let mut router = start_router(dir.path(), "router", &ns, port).await;
    let state = dir.path().join("tracker.json");
    let tracker_args = [
        "node",
        "tracker",
        "--pace",
        "lockstep",
        "--state",
        state.to_str().unwrap(),
        "--snapshot-every",
        "5",
        "--mode",
        "client",
        "--connect",
        &ep,
        "--namespace",
        &ns,
    ];
    let mut tracker = Proc::spawn("tracker1", dir.path(), &tracker_args);
    let bus = router_client(&ns, port).await;
    bus.wait_for_nodes(&["tracker".to_string()], STEP_TIMEOUT)
        .await
        .unwrap();
    let stats = std::sync::Arc::new(egovox_bus::NodeStats::new("test"));
    let preds = bus
        .publisher::<v1::Boxes>(topics::PRED_OBBS, Qos::lockstep(), stats)
        .await
        .unwrap();
    for k in 1..=10 {
        preds
            .put(&boxes(k), (k * 500_000_000) as u64)
            .await
            .unwrap();
    }
    let before = wait_scene(&bus, 3).await;
    // the snapshot after update 10 is on disk
    let deadline = std::time::Instant::now() + STEP_TIMEOUT;
    while !state.is_file() {
        assert!(std::time::Instant::now() < deadline, "no snapshot written");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;

    // SAFETY: kill(2) on our own child, not yet reaped.
    let rc = unsafe { libc::kill(tracker.pid() as libc::pid_t, libc::SIGKILL) };
    assert_eq!(rc, 0);
    tracker.wait(STEP_TIMEOUT).await;
    let mut tracker = Proc::spawn("tracker2", dir.path(), &tracker_args);
    // the new process has read the snapshot (and then declares its queryable and token)
    let deadline = std::time::Instant::now() + STEP_TIMEOUT;
    while !tracker.stderr().contains("tracker state restored") {
        assert!(
            std::time::Instant::now() < deadline,
            "{}",
            tracker.describe()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    bus.wait_for_nodes(&["tracker".to_string()], STEP_TIMEOUT)
        .await
        .unwrap();
    let restored = wait_scene(&bus, 3).await;
    assert_eq!(
        restored.keys().collect::<Vec<_>>(),
        before.keys().collect::<Vec<_>>(),
        "same track ids after the restart"
    );
    // the same objects seen again keep their ids
    for k in 11..=14 {
        preds
            .put(&boxes(k), (k * 500_000_000) as u64)
            .await
            .unwrap();
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    let after = wait_scene(&bus, 3).await;
    assert_eq!(
        after.keys().collect::<Vec<_>>(),
        before.keys().collect::<Vec<_>>()
    );
    tracker.terminate();
    tracker.wait(STEP_TIMEOUT).await;
    router.terminate();
    router.wait(STEP_TIMEOUT).await;
    let _ = bus.session().close().await;
}
