//! EFM3D's snippet-level protocol, live and offline: the evaluator node fed a recording's
//! `gt/obbs` + `gt/visible` (an imported simulated scene) and the cpu model's detections of some
//! snippets gives the snippet mAP that `egovox eval snippets` (`egovox_train::eval`) computes on
//! the scene folder for the same snippets, where the GT of a snippet is the boxes visible in any
//! of its frames whose centre is in the grid.

use std::path::Path;
use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{NodeContext, Pace};
use egovox_evaluator::{EvaluatorConfig, run};
use egovox_evl::config::EvlConfig;
use egovox_evl::cpu::{CpuEvl, InputAblation};
use egovox_evl::net3d::detections_from_rows;
use egovox_evl::snippet::VoxelGrid;
use egovox_import::{ImportOptions, import_ase};
use egovox_proto::{Named, topics, v1};
use egovox_recording::RecordingReader;
use egovox_train::data::{SceneData, SnippetOptions};
use egovox_train::eval::{SnippetEvalConfig, evaluate_snippets, snippet_end_frames};

fn workspace(rel: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

/// Every message of `topic` in the recording, with its log time.
fn read<M: Named>(rec: &Path, topic: &str) -> Vec<(u64, M)> {
    let r = RecordingReader::open(rec).unwrap();
    r.messages()
        .map(|m| m.unwrap())
        .filter(|m| &*m.topic == topic)
        .map(|m| (m.log_time_ns, m.decode::<M>().unwrap()))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_snippet_map_equals_the_offline_evaluation() {
    let tmp = tempfile::tempdir().unwrap();
    let scenes_dir = tmp.path().join("scenes");
    let scene_dir = scenes_dir.join("scene_7");
    let mut sim = egovox_sim::SimConfig::new(7, 4.0);
    sim.threads = 2;
    egovox_sim::simulate(&sim, &scene_dir).unwrap();
    let rec = tmp.path().join("scene.mcap");
    import_ase(&scene_dir, &rec, &ImportOptions::default()).unwrap();

    let cfg = EvlConfig::load(workspace("crates/evl/configs/cpu.json")).unwrap();
    let mut net = CpuEvl::new(&cfg, 0).unwrap();
    net.load(workspace("models/evl-cpu.safetensors")).unwrap();
    net.set_inference(true);
    let scene = SceneData::open(&scene_dir).unwrap();

    // Offline, as `egovox eval snippets --per-scene 4`.
    let ecfg = SnippetEvalConfig {
        snippets_per_scene: 4,
        ..SnippetEvalConfig::default()
    };
    let offline = evaluate_snippets(&net, std::slice::from_ref(&scene), &ecfg).unwrap();
    assert_eq!(offline.snippets, 4);
    assert!(offline.num_gt > 0);
    let offline_map = offline.metrics.map.expect("GT present");

    // The same snippets' detections in the world frame, with their grids and windows.
    let opts = SnippetOptions {
        t_frames: ecfg.t_frames,
        streams: net.streams(),
        max_points_per_frame: ecfg.max_points_per_frame,
        load_depth: false,
    };
    let mut preds = Vec::new();
    for end in snippet_end_frames(scene.num_frames(), ecfg.t_frames, ecfg.snippets_per_scene) {
        let snippet = scene.snippet_with(end, &opts).unwrap();
        let grid = VoxelGrid::for_snippet(&snippet, &net.cfg.lifter).unwrap();
        let fwd = net
            .forward_ablated(&snippet, &grid, InputAblation::default())
            .unwrap();
        let (_, dets) = net.decode(&fwd.heads).unwrap();
        let spec = egovox_evl::live::grid_spec(&grid).unwrap();
        let boxes = detections_from_rows(&dets[0])
            .into_iter()
            .map(|d| {
                let mut obb = d.obb;
                obb.t_world_object = spec.t_world_voxel * obb.t_world_object;
                v1::OrientedBox::from_obb(&obb, d.class_id as i32, "", -1, d.score as f32)
            })
            .collect();
        let end_ns = *snippet.times_ns.last().unwrap();
        preds.push(v1::Boxes {
            header: Some(v1::Header {
                stamp_ns: end_ns,
                seq: preds.len() as u64,
                recording_id: String::new(),
            }),
            boxes,
            window_start_ns: snippet.times_ns[0],
            window_end_ns: end_ns,
            frame_id: "world".into(),
            grid: Some(v1::GridSpec::from(&spec)),
        });
    }

    // Live: the evaluator node on a bus, GT and visibility from the recording, then the snippets.
    let h = Harness::new().await.unwrap();
    let ctx = NodeContext::new(
        h.bus(),
        "evaluator",
        Pace::Lockstep,
        h.shutdown_token().clone(),
    )
    .await
    .unwrap();
    let node = tokio::spawn(run(
        ctx,
        EvaluatorConfig {
            stop_on_eos: true,
            ..Default::default()
        },
    ));
    h.bus()
        .wait_for_nodes(&["evaluator".to_string()], Duration::from_secs(20))
        .await
        .unwrap();
    // The scene must tell the two rules apart: some box is in a grid without being visible.
    let gt_boxes = read::<v1::Boxes>(&rec, topics::GT_OBBS);
    let all_gt: Vec<egovox_metrics::GroundTruth> = gt_boxes[0]
        .1
        .boxes
        .iter()
        .map(|b| egovox_metrics::GroundTruth {
            obb: b.to_obb().unwrap(),
            class_id: b.class_id as u32,
        })
        .collect();
    let in_grid: usize = preds
        .iter()
        .map(|p| {
            let spec = egovox_geom::VoxelGridSpec::try_from(p.grid.as_ref().unwrap()).unwrap();
            egovox_metrics::streaming::gt_in_grid(&all_gt, &spec).len()
        })
        .sum();
    assert!(
        in_grid > offline.num_gt,
        "in-grid {in_grid} vs visible {}",
        offline.num_gt
    );
    let gt_pub = h.publisher::<v1::Boxes>(topics::GT_OBBS).await.unwrap();
    for (t, m) in read::<v1::Boxes>(&rec, topics::GT_OBBS) {
        gt_pub.put(&m, t).await.unwrap();
    }
    let vis = read::<v1::Visibility>(&rec, topics::GT_VISIBLE);
    assert_eq!(
        vis.len(),
        scene.num_frames(),
        "one visibility message per frame"
    );
    let vis_pub = h
        .publisher::<v1::Visibility>(topics::GT_VISIBLE)
        .await
        .unwrap();
    for (t, m) in vis {
        vis_pub.put(&m, t).await.unwrap();
    }
    let pred_pub = h.publisher::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    for p in &preds {
        let t = p.window_end_ns as u64;
        pred_pub.put(p, t).await.unwrap();
    }
    h.tick(i64::MAX / 2, true).await.unwrap();
    let s = node.await.unwrap().unwrap();
    assert_eq!(s.snippets, 4);
    assert_eq!(s.rejected, 0);
    assert_eq!(
        s.report.detection.snippet_ground_truth,
        egovox_metrics::SnippetGroundTruth::Visible
    );
    let live = s.snippet_metrics.expect("snippet metrics");
    assert_eq!(live.num_groups, offline.metrics.num_groups);
    let live_map = live.map.unwrap();
    assert!(
        (live_map - offline_map).abs() < 1e-9,
        "live snippet mAP {live_map} vs offline {offline_map}"
    );
    for (c, off) in &offline.metrics.per_class {
        let on = &live.per_class[c];
        assert_eq!(on.num_gt, off.num_gt, "class {c}: GT boxes");
    }
}
