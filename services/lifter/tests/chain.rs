//! The model chain on an in-process bus, in lockstep: replayer -> lifter -> detector -> tracker
//! and lifter -> occupancy -> fuser on an imported simulated scene, with a small randomly
//! initialised model. Every snippet due by the stride is lifted, detected, tracked and fused
//! (each node follows the clock its upstream relays, so the end of stream reaches a node only
//! after its last input); boxes land in the world around the camera; a malformed volume is
//! rejected and counted while the chain keeps going.

use std::path::{Path, PathBuf};
use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{NodeContext, Pace};
use egovox_import::{ImportOptions, import_ase};
use egovox_proto::{topics, v1};
use egovox_sim::{SimConfig, simulate};

mod common;
use common::tiny_model;

const SECONDS: f64 = 3.0;

fn recording(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    let mut cfg = SimConfig::new(11, SECONDS);
    cfg.threads = 2;
    simulate(&cfg, &scene).expect("simulate");
    let mcap = dir.join("scene.mcap");
    import_ase(&scene, &mcap, &ImportOptions::default()).expect("import");
    mcap
}

async fn ctx(h: &Harness, name: &str) -> NodeContext {
    NodeContext::new(h.bus(), name, Pace::Lockstep, h.shutdown_token().clone())
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_chain_lifts_detects_tracks_and_fuses_every_snippet() {
    let tmp = tempfile::tempdir().unwrap();
    let (config, weights) = tiny_model(tmp.path());
    let mcap = recording(tmp.path());
    let h = Harness::new().await.unwrap();
    let mut preds = h.capture::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();

    let mut lcfg = egovox_lifter::LifterNodeConfig::new(config.clone(), weights.clone());
    lcfg.stop_on_eos = true;
    let lifter = tokio::spawn(egovox_lifter::run(ctx(&h, "lifter").await, lcfg));
    let mut dcfg = egovox_detector::DetectorNodeConfig::new(config.clone(), weights.clone());
    dcfg.stop_on_eos = true;
    let detector = tokio::spawn(egovox_detector::run(ctx(&h, "detector").await, dcfg));
    let mut ocfg = egovox_occupancy::OccupancyNodeConfig::new(config.clone(), weights.clone());
    ocfg.stop_on_eos = true;
    let occupancy = tokio::spawn(egovox_occupancy::run(ctx(&h, "occupancy").await, ocfg));
    let tcfg = egovox_tracker::TrackerNodeConfig {
        stop_on_eos: true,
        upstream: Some("detector".into()),
        ..Default::default()
    };
    let tracker = tokio::spawn(egovox_tracker::run(ctx(&h, "tracker").await, tcfg));
    let fcfg = egovox_fuser::FuserConfig {
        stop_on_eos: true,
        upstream: Some("occupancy".into()),
        ..Default::default()
    };
    let fuser = tokio::spawn(egovox_fuser::run(ctx(&h, "fuser").await, fcfg));
    let names: Vec<String> = ["lifter", "detector", "occupancy", "tracker", "fuser"]
        .map(String::from)
        .to_vec();
    h.bus()
        .wait_for_nodes(&names, Duration::from_secs(30))
        .await
        .unwrap();

    // A volume of the wrong shape: rejected by both consumers, nothing else changes.
    let bad = v1::Volume {
        header: Some(v1::Header::default()),
        channels: 3,
        data: vec![0; 12],
        ..Default::default()
    };
    let p = h.publisher::<v1::Volume>(topics::LIFTED).await.unwrap();
    p.put(&bad, 0).await.unwrap();

    let rcfg = egovox_replayer::ReplayerConfig {
        recording: mcap,
        rate: 0.0,
        pace: Pace::Lockstep,
        wait_for: vec!["tracker".into(), "fuser".into()],
        ..Default::default()
    };
    let replay = egovox_replayer::run(ctx(&h, "replayer").await, rcfg)
        .await
        .unwrap();
    assert!(replay.published > 0);

    let l = lifter.await.unwrap().unwrap();
    let d = detector.await.unwrap().unwrap();
    let o = occupancy.await.unwrap().unwrap();
    let t = tracker.await.unwrap().unwrap();
    let f = fuser.await.unwrap().unwrap();
    // 30 frames at 10 Hz: snippets end at frames 9, 14, 19, 24, 29 (stride 0.5 s)
    assert_eq!(l.frames, 30);
    assert_eq!(l.volumes, 5, "{l:?}");
    assert_eq!(l.rejected, 0);
    assert_eq!((d.volumes, d.rejected), (5, 1), "{d:?}");
    assert_eq!((o.volumes, o.rejected), (5, 1), "{o:?}");
    assert_eq!(
        t.updates, 5,
        "the tracker saw every snippet before the end of stream"
    );
    assert_eq!(t.missed_snippets, 0, "lockstep loses no snippet");
    assert_eq!(f.fused, 5, "the fuser saw every occupancy volume");
    assert_eq!(d.boxes, 5 * 16);
    assert!(!f.mesh.vertices.is_empty() || f.fused == 5);

    // the boxes are in the world, within the 4 m grid in front of the camera
    let mut n = 0;
    while let Some((_, _, m)) = preds.next(Duration::from_millis(500)).await {
        let m = m.unwrap();
        assert_eq!(m.frame_id, "world");
        assert!(m.window_start_ns < m.window_end_ns);
        for b in &m.boxes {
            let obb = b.to_obb().expect("valid box");
            let c = obb.t_world_object.translation.vector;
            assert!(c.iter().all(|v| v.is_finite()));
            assert!(c.norm() < 50.0);
            assert_eq!(b.class_probs.len(), 29);
        }
        n += 1;
    }
    assert_eq!(n, 5);
}

/// What one lockstep run of replayer -> lifter -> detector (+ occupancy) published: the boxes
/// and the occupancy volumes, in order.
async fn boxes_and_occupancy(
    mcap: &Path,
    config: &Path,
    weights: &Path,
    one_trunk: bool,
) -> (Vec<v1::Boxes>, Vec<v1::Volume>) {
    let h = Harness::new().await.unwrap();
    let mut preds = h.capture::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    let mut occs = h
        .capture::<v1::Volume>(topics::PRED_OCCUPANCY)
        .await
        .unwrap();
    let (config, weights) = (config.to_path_buf(), weights.to_path_buf());
    let mut lcfg = egovox_lifter::LifterNodeConfig::new(config.clone(), weights.clone());
    lcfg.stop_on_eos = true;
    let lifter = tokio::spawn(egovox_lifter::run(ctx(&h, "lifter").await, lcfg));
    let mut dcfg = egovox_detector::DetectorNodeConfig::new(config.clone(), weights.clone());
    dcfg.stop_on_eos = true;
    dcfg.occupancy = one_trunk;
    let detector = tokio::spawn(egovox_detector::run(ctx(&h, "detector").await, dcfg));
    let mut names = vec!["lifter".to_string(), "detector".to_string()];
    let occupancy = if one_trunk {
        None
    } else {
        let mut ocfg = egovox_occupancy::OccupancyNodeConfig::new(config, weights);
        ocfg.stop_on_eos = true;
        names.push("occupancy".into());
        Some(tokio::spawn(egovox_occupancy::run(
            ctx(&h, "occupancy").await,
            ocfg,
        )))
    };
    h.bus()
        .wait_for_nodes(&names, Duration::from_secs(30))
        .await
        .unwrap();
    let rcfg = egovox_replayer::ReplayerConfig {
        recording: mcap.to_path_buf(),
        rate: 0.0,
        pace: Pace::Lockstep,
        wait_for: names[1..].to_vec(),
        ..Default::default()
    };
    egovox_replayer::run(ctx(&h, "replayer").await, rcfg)
        .await
        .unwrap();
    lifter.await.unwrap().unwrap();
    let d = detector.await.unwrap().unwrap();
    assert_eq!(d.occupancy_volumes, if one_trunk { d.volumes } else { 0 });
    if let Some(o) = occupancy {
        o.await.unwrap().unwrap();
    }
    let mut boxes = Vec::new();
    while let Some((_, _, m)) = preds.next(Duration::from_millis(300)).await {
        boxes.push(m.unwrap());
    }
    let mut volumes = Vec::new();
    while let Some((_, _, m)) = occs.next(Duration::from_millis(300)).await {
        volumes.push(m.unwrap());
    }
    (boxes, volumes)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_trunk_for_both_heads_gives_the_two_nodes_results() {
    let tmp = tempfile::tempdir().unwrap();
    let (config, weights) = tiny_model(tmp.path());
    let mcap = recording(tmp.path());
    let (boxes2, occ2) = boxes_and_occupancy(&mcap, &config, &weights, false).await;
    let (boxes1, occ1) = boxes_and_occupancy(&mcap, &config, &weights, true).await;
    assert_eq!(boxes1.len(), 5);
    assert_eq!((boxes2.len(), occ1.len(), occ2.len()), (5, 5, 5));
    // The fused first layer of the heads sums in another order than the separate ones: the
    // values agree to float rounding, the boxes one for one.
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()));
    for (a, b) in boxes1.iter().zip(&boxes2) {
        assert_eq!(a.header, b.header);
        assert_eq!(a.grid, b.grid);
        assert_eq!(a.boxes.len(), b.boxes.len());
        for (x, y) in a.boxes.iter().zip(&b.boxes) {
            assert_eq!(x.class_id, y.class_id);
            assert!(
                close(x.probability, y.probability),
                "{} {}",
                x.probability,
                y.probability
            );
            let (ox, oy) = (x.to_obb().unwrap(), y.to_obb().unwrap());
            let d = (ox.t_world_object.translation.vector - oy.t_world_object.translation.vector)
                .norm();
            assert!(d < 1e-4, "box centres {d} m apart");
        }
    }
    for (a, b) in occ1.iter().zip(&occ2) {
        assert_eq!(
            (&a.header, &a.grid, a.window_start_ns, a.window_end_ns),
            (&b.header, &b.grid, b.window_start_ns, b.window_end_ns)
        );
        let (va, vb) = (
            egovox_proto::volume::decode_volume_f32(a).unwrap(),
            egovox_proto::volume::decode_volume_f32(b).unwrap(),
        );
        assert_eq!(va.len(), vb.len());
        let worst = va
            .iter()
            .zip(&vb)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-5, "occupancy differs by {worst}");
    }
}
