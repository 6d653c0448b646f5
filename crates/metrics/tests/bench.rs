//! Timings (not assertions): `cargo nextest run -p egovox-metrics --run-ignored only --no-capture
//! -E 'test(bench)'` (use `--release` / `--cargo-profile release` for representative numbers).

mod common;

use std::time::Instant;

use common::obb;
use egovox_metrics::{
    Detection, DetectionEvalConfig, EvalGroup, GroundTruth, SurfaceEvalConfig, TriMesh,
    TriangleBvh, evaluate_detections, evaluate_surface, sample_surface,
};
use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn detection_inputs(n_gt: usize, n_det: usize, rng: &mut ChaCha8Rng) -> EvalGroup {
    let ground_truth: Vec<GroundTruth> = (0..n_gt)
        .map(|_| GroundTruth {
            obb: obb(
                [
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-10.0..10.0),
                    rng.random_range(0.0..3.0),
                ],
                [
                    rng.random_range(0.2..2.0),
                    rng.random_range(0.2..2.0),
                    rng.random_range(0.2..2.0),
                ],
                rng.random_range(-3.0..3.0),
            ),
            class_id: rng.random_range(0..10),
        })
        .collect();
    let detections = (0..n_det)
        .map(|i| {
            let g = &ground_truth[i % n_gt];
            let c = g.obb.center();
            Detection {
                obb: obb(
                    [
                        c.x + rng.random_range(-0.2..0.2),
                        c.y + rng.random_range(-0.2..0.2),
                        c.z,
                    ],
                    [
                        g.obb.size.x,
                        g.obb.size.y * rng.random_range(0.8..1.2),
                        g.obb.size.z,
                    ],
                    rng.random_range(-3.0..3.0),
                ),
                class_id: if rng.random_bool(0.9) {
                    g.class_id
                } else {
                    rng.random_range(0..10)
                },
                score: rng.random(),
            }
        })
        .collect();
    EvalGroup {
        detections,
        ground_truth,
    }
}

fn terrain(n: u32, jitter: f64, rng: &mut ChaCha8Rng) -> TriMesh {
    let mut v = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (8.0 * i as f64 / n as f64, 8.0 * j as f64 / n as f64);
            v.push(Point3::new(
                x,
                y,
                0.1 * (2.0 * x).sin() * y.cos() + rng.random_range(-jitter..=jitter),
            ));
        }
    }
    let id = |i: u32, j: u32| j * (n + 1) + i;
    let mut t = Vec::new();
    for j in 0..n {
        for i in 0..n {
            t.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            t.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    TriMesh::new("terrain", v, t).unwrap()
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[test]
#[ignore = "benchmark: prints timings"]
fn bench_metrics() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut rows: Vec<(String, f64)> = Vec::new();

    let group = detection_inputs(500, 1000, &mut rng);
    let cfg = DetectionEvalConfig {
        max_detections: 1000,
        ..Default::default()
    };
    let t = Instant::now();
    let m = evaluate_detections(std::slice::from_ref(&group), &cfg).unwrap();
    rows.push((
        format!(
            "mAP, 1000 det x 500 GT, 10 classes, 1 group (mAP {:.3})",
            m.map.unwrap()
        ),
        ms(t),
    ));
    let single: Vec<EvalGroup> = vec![EvalGroup {
        detections: group
            .detections
            .iter()
            .map(|d| Detection { class_id: 0, ..*d })
            .collect(),
        ground_truth: group
            .ground_truth
            .iter()
            .map(|g| GroundTruth { class_id: 0, ..*g })
            .collect(),
    }];
    let t = Instant::now();
    evaluate_detections(&single, &cfg).unwrap();
    rows.push(("mAP, 1000 det x 500 GT, 1 class (500k IoUs)".into(), ms(t)));
    let snippets: Vec<EvalGroup> = (0..100)
        .map(|_| detection_inputs(50, 100, &mut rng))
        .collect();
    let t = Instant::now();
    evaluate_detections(&snippets, &DetectionEvalConfig::default()).unwrap();
    rows.push(("mAP, 100 snippets x (100 det x 50 GT)".into(), ms(t)));

    // 224 x 224 quads = 100,352 triangles.
    let gt = terrain(224, 0.0, &mut rng);
    let pred = terrain(224, 0.03, &mut rng);
    let t = Instant::now();
    let bvh = TriangleBvh::build(&gt);
    rows.push((
        format!("BVH build, {} triangles", gt.triangles().len()),
        ms(t),
    ));
    let pts = sample_surface(&pred, 10_000, 0);
    let t = Instant::now();
    let _ = pts.iter().map(|p| bvh.distance(p)).sum::<f64>();
    rows.push(("10k point distances, one thread".into(), ms(t)));
    let t = Instant::now();
    let e = evaluate_surface(&pred, &gt, &SurfaceEvalConfig::default()).unwrap();
    rows.push((
        format!(
            "mesh metrics, 10k samples, 2 x 100k triangles (acc {:.4})",
            e.metrics.acc
        ),
        ms(t),
    ));

    println!("\n{:<70} {:>10}", "case", "ms");
    for (name, v) in rows {
        println!("{name:<70} {v:>10.1}");
    }
}
