//! The evaluator node on an in-process bus: perfect predictions score 1, a missed box and a
//! false positive move the snippet and sequence mAP as the metric says, GT outside a snippet's
//! grid is not counted against it, an identical mesh has zero error, malformed inputs are
//! rejected and counted, and the report files are written.

use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{NodeContext, Pace};
use egovox_evaluator::{EvaluatorConfig, run};
use egovox_geom::{Obb, Se3, VoxelGridSpec};
use egovox_proto::{topics, v1};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

fn obb(x: f64, y: f64) -> Obb {
    Obb {
        t_world_object: Se3::from_parts(
            Translation3::new(x, y, 0.5),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
        ),
        size: Vector3::new(0.6, 0.5, 1.0),
    }
}

fn boxes(list: &[(Obb, i32, f32)], grid: Option<&VoxelGridSpec>, t: i64) -> v1::Boxes {
    v1::Boxes {
        header: Some(v1::Header {
            stamp_ns: t,
            seq: 0,
            recording_id: String::new(),
        }),
        boxes: list
            .iter()
            .map(|(o, c, p)| v1::OrientedBox::from_obb(o, *c, "", -1, *p))
            .collect(),
        window_start_ns: 0,
        window_end_ns: t,
        frame_id: "world".into(),
        grid: grid.map(v1::GridSpec::from),
    }
}

/// A 4 m cube grid whose voxel frame is the world shifted by `x0` along x.
fn grid(x0: f64) -> VoxelGridSpec {
    VoxelGridSpec::new(
        Se3::from_parts(Translation3::new(x0, 0.0, 0.0), UnitQuaternion::identity()),
        [32, 32, 32],
        Vector3::new(-2.0, -2.0, -2.0),
        Vector3::new(2.0, 2.0, 2.0),
    )
    .unwrap()
}

fn cube_mesh() -> v1::Mesh {
    // a closed unit cube, 12 triangles
    let v: [[f32; 3]; 8] = [
        [0., 0., 0.],
        [1., 0., 0.],
        [1., 1., 0.],
        [0., 1., 0.],
        [0., 0., 1.],
        [1., 0., 1.],
        [1., 1., 1.],
        [0., 1., 1.],
    ];
    let f: [[u32; 3]; 12] = [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ];
    v1::Mesh {
        vertices: v.iter().flatten().copied().collect(),
        indices: f.iter().flatten().copied().collect(),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn evaluator_scores_snippets_scene_and_surface() {
    let tmp = tempfile::tempdir().unwrap();
    let h = Harness::new().await.unwrap();
    let mut metrics = h
        .capture::<v1::Metrics>(topics::EVAL_METRICS)
        .await
        .unwrap();
    let cfg = EvaluatorConfig {
        out_dir: Some(tmp.path().to_path_buf()),
        every: 2,
        stop_on_eos: true,
        ..Default::default()
    };
    let ctx = NodeContext::new(
        h.bus(),
        "evaluator",
        Pace::Lockstep,
        h.shutdown_token().clone(),
    )
    .await
    .unwrap();
    let node = tokio::spawn(run(ctx, cfg));
    h.bus()
        .wait_for_nodes(&["evaluator".to_string()], Duration::from_secs(20))
        .await
        .unwrap();

    // GT: two shelves (class 2) and a chair (class 3) far from every snippet grid
    let (a, b, far) = (obb(0.0, 0.0), obb(1.0, 1.0), obb(20.0, 0.0));
    let gt = boxes(&[(a, 2, 1.0), (b, 2, 1.0), (far, 3, 1.0)], None, 0);
    h.publisher::<v1::Boxes>(topics::GT_OBBS)
        .await
        .unwrap()
        .put(&gt, 1)
        .await
        .unwrap();
    let pred = h.publisher::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    // snippet 1 sees a and b (the far table is outside its grid): both found
    pred.put(
        &boxes(&[(a, 2, 0.9), (b, 2, 0.8)], Some(&grid(0.0)), 10),
        10,
    )
    .await
    .unwrap();
    // snippet 2 sees a and b again: finds a, and a false positive with a higher score
    pred.put(
        &boxes(
            &[(obb(-1.5, -1.5), 2, 0.95), (a, 2, 0.7)],
            Some(&grid(0.0)),
            20,
        ),
        20,
    )
    .await
    .unwrap();
    // a snippet without its grid is rejected
    pred.put(&boxes(&[(a, 2, 0.9)], None, 30), 30)
        .await
        .unwrap();
    // the tracked scene: a, b and the far box, all right
    let scene = boxes(&[(a, 2, 0.9), (b, 2, 0.9), (far, 3, 0.9)], None, 40);
    h.publisher::<v1::Boxes>(topics::SCENE_OBBS)
        .await
        .unwrap()
        .put(&scene, 40)
        .await
        .unwrap();
    h.publisher::<v1::Mesh>(topics::GT_MESH)
        .await
        .unwrap()
        .put(&cube_mesh(), 41)
        .await
        .unwrap();
    let mut bad_mesh = cube_mesh();
    bad_mesh.vertices[0] = f32::NAN;
    let sm = h.publisher::<v1::Mesh>(topics::SCENE_MESH).await.unwrap();
    sm.put(&cube_mesh(), 42).await.unwrap();
    sm.put(&bad_mesh, 43).await.unwrap();
    h.tick(50, true).await.unwrap();

    let s = node.await.unwrap().unwrap();
    assert_eq!(s.snippets, 2);
    assert_eq!(s.rejected, 2, "the grid-less snippet and the NaN mesh");
    let r = &s.report;
    // snippet level, class 2 only (the far box is in no snippet grid): 4 GT, detections in score
    // order FP(0.95), a(0.9), b(0.8), a(0.7) -> precision 0, 1/2, 2/3, 3/4 at recall 0, .25, .5, .75;
    // COCO's envelope gives 0.75 up to recall 0.75 and 0 above: AP = 76 points of 101 * 0.75
    let snip = r.detection.snippet.as_ref().expect("snippet metrics");
    let expect = 76.0 * 0.75 / 101.0;
    assert!((snip.map.unwrap() - expect).abs() < 1e-9, "{snip:?}");
    assert_eq!(snip.per_class["shelf"].num_gt, 4, "class 2 is shelf");
    assert!(
        !snip.per_class.contains_key("chair"),
        "class 3 is in no snippet grid"
    );
    let seq = r.detection.sequence.as_ref().expect("sequence metrics");
    assert!((seq.map.unwrap() - 1.0).abs() < 1e-12, "{seq:?}");
    let surf = r.surface.expect("surface metrics");
    assert!(surf.acc < 1e-9);
    assert!((surf.prec - 1.0).abs() < 1e-12);
    assert_eq!(r.runtime.evaluated_snippets, 2);
    for f in [
        "report.json",
        "report.md",
        "pr_curves.png",
        "ap_per_class.png",
        "surface_errors.png",
    ] {
        assert!(tmp.path().join(f).is_file(), "{f} written");
    }
    let md = std::fs::read_to_string(tmp.path().join("report.md")).unwrap();
    assert!(md.contains("| snippet |") && md.contains("| sequence |"));
    // running metrics after 2 snippets, then the final report
    let mut got = Vec::new();
    while let Some((_, _, m)) = metrics.next(Duration::from_millis(500)).await {
        got.push(m.unwrap());
    }
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!(got[0].values["snippets"], 2.0);
    assert_eq!(
        got[1].report_json,
        r.to_json(),
        "the final message carries the report as written"
    );
    let written = std::fs::read_to_string(tmp.path().join("report.json")).unwrap();
    assert_eq!(written, r.to_json_pretty());
}
