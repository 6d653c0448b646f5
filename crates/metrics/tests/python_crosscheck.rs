//! Cross-checks against independent Python implementations: mAP against
//! `tests/python/ap_reference.py` (numpy + shapely IoU of yaw-only boxes) and the surface
//! distances against trimesh's exact closest-point query on the very same sample points.
//!
//! Needs `python3 -m pip install numpy scipy shapely trimesh rtree`; EGOVOX_SKIP_PYTHON=1 skips.

mod common;

use std::f64::consts::PI;
use std::io::Write;

use common::{obb, python_ready, run_python, script};
use egovox_metrics::{
    Detection, DetectionEvalConfig, EvalGroup, GroundTruth, SurfaceEvalConfig, TriMesh,
    evaluate_detections, evaluate_surface, read_ply_mesh,
};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

/// A yaw-only box with its parameters kept for the JSON case.
#[derive(Clone, Copy)]
struct Params {
    center: [f64; 3],
    size: [f64; 3],
    yaw: f64,
    class_id: u32,
    score: f64,
}

impl Params {
    fn json(&self) -> Value {
        json!({"center": self.center, "size": self.size, "yaw": self.yaw,
               "class_id": self.class_id, "score": self.score})
    }
    fn detection(&self) -> Detection {
        Detection {
            obb: obb(self.center, self.size, self.yaw),
            class_id: self.class_id,
            score: self.score,
        }
    }
    fn gt(&self) -> GroundTruth {
        GroundTruth {
            obb: obb(self.center, self.size, self.yaw),
            class_id: self.class_id,
        }
    }
}

/// (detections, GT) of one group.
type ParamGroup = (Vec<Params>, Vec<Params>);

struct CaseSpec {
    seed: u64,
    groups: usize,
    classes: u32,
    max_gt: usize,
    /// Scores rounded to this step (ties) when > 0.
    score_step: f64,
    max_detections: usize,
}

/// GT boxes, detections as noisy copies (some with the wrong class, some duplicated), misses and
/// random false positives: APs land between 0 and 1 and differ across IoU thresholds.
fn make_case(spec: &CaseSpec) -> (Vec<ParamGroup>, Value) {
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut groups = Vec::new();
    for _ in 0..spec.groups {
        let mut gts = Vec::new();
        let mut dets = Vec::new();
        let n_gt = rng.random_range(0..=spec.max_gt);
        let score = |rng: &mut ChaCha8Rng| {
            let s: f64 = rng.random_range(0.01..1.0);
            if spec.score_step > 0.0 {
                (s / spec.score_step).round() * spec.score_step
            } else {
                s
            }
        };
        for _ in 0..n_gt {
            let g = Params {
                center: [
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-6.0..6.0),
                    rng.random_range(0.0..2.0),
                ],
                size: [
                    rng.random_range(0.2..2.0),
                    rng.random_range(0.2..2.0),
                    rng.random_range(0.2..2.0),
                ],
                yaw: rng.random_range(-PI..PI),
                class_id: rng.random_range(0..spec.classes),
                score: 1.0,
            };
            gts.push(g);
            if rng.random_bool(0.2) {
                continue; // missed
            }
            let copies = if rng.random_bool(0.2) { 2 } else { 1 };
            for _ in 0..copies {
                let noise = rng.random_range(0.0..0.4);
                let mut d = g;
                for a in 0..3 {
                    d.center[a] += rng.random_range(-1.0..1.0) * noise * g.size[a];
                    d.size[a] *= 1.0 + rng.random_range(-0.5..0.5) * noise;
                }
                d.yaw += rng.random_range(-0.5..0.5) * noise;
                if rng.random_bool(0.1) {
                    d.class_id = rng.random_range(0..spec.classes);
                }
                d.score = score(&mut rng);
                dets.push(d);
            }
        }
        for _ in 0..rng.random_range(0..6) {
            dets.push(Params {
                center: [
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-6.0..6.0),
                    rng.random_range(0.0..2.0),
                ],
                size: [
                    rng.random_range(0.2..2.0),
                    rng.random_range(0.2..2.0),
                    rng.random_range(0.2..2.0),
                ],
                yaw: rng.random_range(-PI..PI),
                class_id: rng.random_range(0..spec.classes),
                score: score(&mut rng),
            });
        }
        groups.push((dets, gts));
    }
    let case = json!({
        "max_detections": spec.max_detections,
        "groups": groups.iter().map(|(d, g)| json!({
            "detections": d.iter().map(Params::json).collect::<Vec<_>>(),
            "ground_truth": g.iter().map(Params::json).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    });
    (groups, case)
}

fn opt(v: &Value) -> Option<f64> {
    v.as_f64()
}

#[test]
fn map_agrees_with_python_reference() {
    if !python_ready(&["numpy", "shapely"], "numpy shapely") {
        return;
    }
    let specs = [
        CaseSpec {
            seed: 1,
            groups: 1,
            classes: 4,
            max_gt: 40,
            score_step: 0.0,
            max_detections: 220,
        },
        CaseSpec {
            seed: 2,
            groups: 12,
            classes: 6,
            max_gt: 10,
            score_step: 0.0,
            max_detections: 220,
        },
        CaseSpec {
            seed: 3,
            groups: 8,
            classes: 3,
            max_gt: 12,
            score_step: 0.05,
            max_detections: 220,
        },
        CaseSpec {
            seed: 4,
            groups: 5,
            classes: 2,
            max_gt: 15,
            score_step: 0.0,
            max_detections: 4,
        },
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut worst = 0.0f64;
    for spec in &specs {
        let (groups, case) = make_case(spec);
        let path = dir.path().join(format!("case_{}.json", spec.seed));
        std::fs::write(&path, case.to_string()).unwrap();
        let py = run_python(&script("ap_reference.py"), &path);
        let eval_groups: Vec<EvalGroup> = groups
            .iter()
            .map(|(d, g)| EvalGroup {
                detections: d.iter().map(Params::detection).collect(),
                ground_truth: g.iter().map(Params::gt).collect(),
            })
            .collect();
        let cfg = DetectionEvalConfig {
            max_detections: spec.max_detections,
            ..Default::default()
        };
        let m = evaluate_detections(&eval_groups, &cfg).unwrap();
        let pairs = [
            ("map", m.map, opt(&py["map"])),
            ("map_25", m.map_25, opt(&py["map_25"])),
            ("map_50", m.map_50, opt(&py["map_50"])),
            ("precision_20", m.precision, opt(&py["precision_20"])),
            ("recall_20", m.recall, opt(&py["recall_20"])),
        ];
        for (name, ours, theirs) in pairs {
            let (a, b) = (ours.expect(name), theirs.expect(name));
            worst = worst.max((a - b).abs());
            assert!(
                (a - b).abs() < 1e-3,
                "seed {}: {name} {a} vs python {b}",
                spec.seed
            );
        }
        let py_classes = py["per_class"].as_object().unwrap();
        assert_eq!(py_classes.len(), m.per_class.len(), "seed {}", spec.seed);
        for (id, c) in &m.per_class {
            let p = &py_classes[&id.to_string()];
            assert_eq!(c.num_gt as u64, p["num_gt"].as_u64().unwrap());
            assert_eq!(c.num_pred as u64, p["num_pred"].as_u64().unwrap());
            let theirs: Vec<f64> = p["ap_per_iou"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert_eq!(c.ap_per_iou.len(), theirs.len());
            for (k, (a, b)) in c.ap_per_iou.iter().zip(&theirs).enumerate() {
                worst = worst.max((a - b).abs());
                assert!(
                    (a - b).abs() < 1e-3,
                    "seed {} class {id} iou #{k}: {a} vs {b}",
                    spec.seed
                );
            }
        }
        // The case must exercise the metric, not sit at 0 or 1.
        let map = m.map.unwrap();
        assert!(
            map > 0.05 && map < 0.95,
            "seed {}: degenerate case, mAP {map}",
            spec.seed
        );
        eprintln!(
            "seed {}: mAP {map:.6} (python {:.6})",
            spec.seed,
            opt(&py["map"]).unwrap()
        );
    }
    eprintln!("largest |rust - python| over all AP values: {worst:e}");
}

/// A closed UV sphere.
fn sphere(
    center: [f64; 3],
    radius: f64,
    rings: u32,
    segments: u32,
) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
    let mut v = vec![Point3::new(center[0], center[1], center[2] + radius)];
    for r in 1..rings {
        let th = PI * r as f64 / rings as f64;
        for s in 0..segments {
            let ph = 2.0 * PI * s as f64 / segments as f64;
            v.push(Point3::new(
                center[0] + radius * th.sin() * ph.cos(),
                center[1] + radius * th.sin() * ph.sin(),
                center[2] + radius * th.cos(),
            ));
        }
    }
    v.push(Point3::new(center[0], center[1], center[2] - radius));
    let south = v.len() as u32 - 1;
    let idx = |r: u32, s: u32| 1 + (r - 1) * segments + s % segments;
    let mut t = Vec::new();
    for s in 0..segments {
        t.push([0, idx(1, s), idx(1, s + 1)]);
        t.push([south, idx(rings - 1, s + 1), idx(rings - 1, s)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            t.push([idx(r, s), idx(r + 1, s), idx(r + 1, s + 1)]);
            t.push([idx(r, s), idx(r + 1, s + 1), idx(r, s + 1)]);
        }
    }
    (v, t)
}

/// A grid of `n` x `n` quads on z = height(x, y) over [0, size]^2.
fn terrain(
    n: u32,
    size: f64,
    height: impl Fn(f64, f64) -> f64,
) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
    let mut v = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (size * i as f64 / n as f64, size * j as f64 / n as f64);
            v.push(Point3::new(x, y, height(x, y)));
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
    (v, t)
}

/// Writes a binary little-endian PLY (float vertices), the format meshes are exchanged in.
fn write_ply(path: &std::path::Path, v: &[Point3<f64>], t: &[[u32; 3]]) {
    let mut f = std::fs::File::create(path).unwrap();
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        v.len(),
        t.len()
    )
    .unwrap();
    let mut body = Vec::new();
    for p in v {
        for c in [p.x, p.y, p.z] {
            body.extend_from_slice(&(c as f32).to_le_bytes());
        }
    }
    for tri in t {
        body.push(3);
        for &i in tri {
            body.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    f.write_all(&body).unwrap();
}

fn mesh_json(m: &TriMesh) -> Value {
    json!({
        "vertices": m.vertices().iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "faces": m.triangles(),
    })
}

fn points_json(p: &[Point3<f64>]) -> Value {
    Value::from(p.iter().map(|p| vec![p.x, p.y, p.z]).collect::<Vec<_>>())
}

#[test]
fn surface_distances_agree_with_trimesh() {
    if !python_ready(
        &["numpy", "scipy", "trimesh", "rtree"],
        "numpy scipy trimesh rtree",
    ) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    fn jitter(rng: &mut ChaCha8Rng, v: Vec<Point3<f64>>, s: f64) -> Vec<Point3<f64>> {
        v.into_iter()
            .map(|p| {
                p + Vector3::new(
                    rng.random_range(-s..s),
                    rng.random_range(-s..s),
                    rng.random_range(-s..s),
                )
            })
            .collect()
    }
    // (name, pred, gt): a noisy sphere in a shifted sphere, a bumpy terrain against a flat one
    // with half its extent, and a triangle soup against a sphere.
    let (sv, st) = sphere([0.0, 0.0, 1.0], 1.0, 24, 48);
    let (gv, gtt) = sphere([0.02, 0.0, 1.0], 1.0, 32, 64);
    let (tv, tt) = terrain(40, 4.0, |x, y| 0.05 * (3.0 * x).sin() * (2.0 * y).cos());
    let (fv, ft) = terrain(10, 2.0, |_, _| 0.0);
    let mut soup_v = Vec::new();
    let mut soup_t = Vec::new();
    for i in 0..200u32 {
        let o = Point3::new(
            rng.random_range(-1.2..1.2),
            rng.random_range(-1.2..1.2),
            rng.random_range(0.0..2.2),
        );
        for _ in 0..3 {
            soup_v.push(
                o + Vector3::new(
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                ),
            );
        }
        soup_t.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    let cases = [
        (
            "sphere",
            (jitter(&mut rng, sv, 0.01), st),
            (gv.clone(), gtt.clone()),
        ),
        ("terrain", (tv, tt), (fv, ft)),
        ("soup", (soup_v, soup_t), (gv, gtt)),
    ];
    let cfg = SurfaceEvalConfig {
        samples: 3000,
        seed: 5,
        ..Default::default()
    };
    let mut worst = 0.0f64;
    for (name, (pv, pt), (gv, gt)) in cases {
        // Through PLY files, as the command line reads them (vertices become f32).
        let (pp, gp) = (
            dir.path().join(format!("{name}_pred.ply")),
            dir.path().join(format!("{name}_gt.ply")),
        );
        write_ply(&pp, &pv, &pt);
        write_ply(&gp, &gv, &gt);
        let pred = read_ply_mesh(&pp).unwrap();
        let gt = read_ply_mesh(&gp).unwrap();
        let e = evaluate_surface(&pred, &gt, &cfg).unwrap();
        let case = json!({
            "pred": mesh_json(&pred),
            "gt": mesh_json(&gt),
            "pred_samples": points_json(&e.pred_samples),
            "gt_samples": points_json(&e.gt_samples),
        });
        let path = dir.path().join(format!("{name}.json"));
        std::fs::write(&path, case.to_string()).unwrap();
        let py = run_python(&script("mesh_reference.py"), &path);
        // trimesh is not bit-exact: when the two nearest triangles' squared distances differ by
        // less than tol.merge (1e-8 m^2) it keeps the one whose normal faces the point, which
        // can be the farther one by up to 1e-8 / (2 d) m (about 1e-6 m at 5 mm); the exact
        // distance, checked in rational arithmetic, is ours.
        for (key, ours) in [
            ("pred_to_gt", &e.pred_to_gt_m),
            ("gt_to_pred", &e.gt_to_pred_m),
        ] {
            let theirs = py[key].as_array().unwrap();
            assert_eq!(theirs.len(), ours.len());
            for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
                let b = b.as_f64().unwrap();
                worst = worst.max((a - b).abs());
                assert!(
                    (a - b).abs() < 1e-5,
                    "{name} {key}[{i}]: {a} vs trimesh {b}"
                );
            }
        }
        let m = e.metrics;
        for (key, ours) in [("acc", m.acc), ("comp", m.comp)] {
            let b = py[key].as_f64().unwrap();
            assert!((ours - b).abs() < 1e-5, "{name} {key}: {ours} vs {b}");
        }
        // Fractions: a sample within rounding of a threshold could flip; allow one sample.
        for (key, ours) in [
            ("prec", m.prec),
            ("recal", m.recal),
            ("fscore", m.fscore),
            ("prec_1cm", m.prec_1cm),
            ("recal_1cm", m.recal_1cm),
        ] {
            let b = py[key].as_f64().unwrap();
            assert!(
                (ours - b).abs() <= 1.0 / cfg.samples as f64 + 1e-12,
                "{name} {key}: {ours} vs {b}"
            );
        }
        eprintln!("{name}: {m:?}");
    }
    eprintln!("largest |rust - trimesh| distance: {worst:e} m");
}
