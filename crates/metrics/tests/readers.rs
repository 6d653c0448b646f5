//! The file readers and the file-level evaluation: errors name file and line, scene- and
//! snippet-level pairing by timestamp, JSON output of real files.

use std::path::{Path, PathBuf};

use egovox_aria::OBB_CSV_HEADER;
use egovox_metrics::{
    DetectionEvalConfig, SurfaceEvalConfig, Taxonomy, evaluate_obb_files, evaluate_ply_files,
    pair_by_time, read_obb_boxes, read_ply_mesh,
};

/// A row of efm3d's CSV: an axis-aligned box of side 1 at (x, 0, 0).
fn row(t: i64, x: f64, name: &str, sem_id: i32, prob: f64) -> String {
    format!("{t},{x},0,0,1,0,0,0,1,1,1,{name},7,{sem_id},{prob}")
}

fn write(dir: &Path, name: &str, header: &str, rows: &[String]) -> PathBuf {
    let p = dir.join(name);
    let mut s = format!("{header}\n");
    for r in rows {
        s.push_str(r);
        s.push('\n');
    }
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn obb_csv_errors_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let header = OBB_CSV_HEADER.replace(",prob", "");
    let p = write(dir.path(), "noprob.csv", &header, &[]);
    let e = read_obb_boxes(&p, Some(&Taxonomy::ase()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("noprob.csv") && e.contains("missing column `prob`"),
        "{e}"
    );

    let p = write(
        dir.path(),
        "unicorn.csv",
        OBB_CSV_HEADER,
        &[
            row(0, 0.0, "chair", 3, 0.9),
            String::new(),
            row(0, 2.0, "unicorn", 3, 0.9),
        ],
    );
    let e = read_obb_boxes(&p, Some(&Taxonomy::ase()))
        .unwrap_err()
        .to_string();
    // Line 4: the header, one box, a blank line, then the bad row.
    assert!(e.starts_with("line 4: unknown class name `unicorn`"), "{e}");
    assert!(e.ends_with("unicorn.csv"), "{e}");

    let p = write(
        dir.path(),
        "bad.csv",
        OBB_CSV_HEADER,
        &[row(0, 0.0, "chair", 3, 0.9).replace(",0,0,1,", ",zero,0,1,")],
    );
    let e = read_obb_boxes(&p, Some(&Taxonomy::ase()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.csv:2"), "{e}");
}

#[test]
fn class_names_resolve_case_insensitively() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "names.csv",
        OBB_CSV_HEADER,
        &[
            row(5, 0.0, "Picture Frame", 21, 0.5),
            row(5, 2.0, "window", 28, 1.0),
        ],
    );
    let b = read_obb_boxes(&p, Some(&Taxonomy::ase())).unwrap();
    assert_eq!(
        b.iter().map(|r| r.class_id).collect::<Vec<_>>(),
        vec![21, 28]
    );
    assert_eq!((b[0].line, b[1].line), (2, 3));
    assert_eq!(b[0].score, 0.5);
}

#[test]
fn scene_and_snippet_files_pair_by_time() {
    let dir = tempfile::tempdir().unwrap();
    // Scene level: one timestamp each, different times -> one group.
    let pred = write(
        dir.path(),
        "tracked.csv",
        OBB_CSV_HEADER,
        &[
            row(100, 0.0, "chair", 3, 0.9),
            row(100, 5.0, "sofa", 1, 0.8),
            row(100, 9.0, "sofa", 1, 0.95),
        ],
    );
    let gt = write(
        dir.path(),
        "gt.csv",
        OBB_CSV_HEADER,
        &[row(0, 0.0, "chair", 3, 1.0), row(0, 5.0, "sofa", 1, 1.0)],
    );
    let r = evaluate_obb_files(&pred, &gt, &DetectionEvalConfig::default(), None).unwrap();
    assert_eq!(r.metrics.num_groups, 1);
    assert_eq!(
        r.summary.to_json(),
        r#"{"map":0.75,"map_25":0.75,"map_50":0.75,"precision_20":0.6666666666666666,"recall_20":1.0,"per_class":{"chair":{"ap":1.0,"num_gt":1,"num_pred":1},"sofa":{"ap":0.5,"num_gt":1,"num_pred":2}}}"#
    );

    // Snippet level: times 1, 2, 3 vs 2, 3, 4 -> groups 2 and 3; 1 and 4 skipped.
    let pred_b = read_obb_boxes(
        &write(
            dir.path(),
            "snip.csv",
            OBB_CSV_HEADER,
            &[
                row(1, 0.0, "chair", 3, 0.9),
                row(2, 0.0, "chair", 3, 0.9),
                row(3, 0.0, "chair", 3, 0.9),
            ],
        ),
        Some(&Taxonomy::ase()),
    )
    .unwrap();
    let gt_b = read_obb_boxes(
        &write(
            dir.path(),
            "snip_gt.csv",
            OBB_CSV_HEADER,
            &[
                row(2, 0.0, "chair", 3, 1.0),
                row(3, 3.0, "chair", 3, 1.0),
                row(4, 0.0, "chair", 3, 1.0),
            ],
        ),
        Some(&Taxonomy::ase()),
    )
    .unwrap();
    let p = pair_by_time(&pred_b, &gt_b);
    assert_eq!(
        p.groups.iter().map(|(t, _)| *t).collect::<Vec<_>>(),
        vec![2, 3]
    );
    assert_eq!((p.pred_only_times, p.gt_only_times), (vec![1], vec![4]));
}

fn ply(dir: &Path, name: &str, body: &str, n_vertex: usize, n_face: usize) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!("ply\nformat ascii 1.0\nelement vertex {n_vertex}\nproperty float x\nproperty float y\nproperty float z\nelement face {n_face}\nproperty list uchar int vertex_indices\nend_header\n{body}"),
    )
    .unwrap();
    p
}

#[test]
fn ply_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = ply(dir.path(), "points_only.ply", "0 0 0\n1 0 0\n", 2, 0);
    let e = read_ply_mesh(&p).unwrap_err().to_string();
    assert!(
        e.starts_with("the mesh is empty (2 vertices, no triangles): "),
        "{e}"
    );
    assert!(e.ends_with("points_only.ply"), "{e}");

    let p = ply(
        dir.path(),
        "nan.ply",
        "0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n",
        3,
        1,
    );
    let e = read_ply_mesh(&p).unwrap_err().to_string();
    assert!(e.starts_with("vertex 1 has a non-finite coordinate"), "{e}");
    assert!(e.ends_with("nan.ply"), "{e}");

    let p = ply(dir.path(), "short.ply", "0 0 0\n1 0 0\n", 3, 1);
    assert!(
        read_ply_mesh(&p)
            .unwrap_err()
            .to_string()
            .contains("short.ply")
    );
}

#[test]
fn ply_files_evaluate() {
    let dir = tempfile::tempdir().unwrap();
    let square = |z: f64| format!("0 0 {z}\n1 0 {z}\n1 1 {z}\n0 1 {z}\n4 0 1 2 3\n");
    let pred = ply(dir.path(), "pred.ply", &square(0.02), 4, 1);
    let gt = ply(dir.path(), "gt.ply", &square(0.0), 4, 1);
    let cfg = SurfaceEvalConfig {
        samples: 500,
        ..Default::default()
    };
    let m = evaluate_ply_files(&pred, &gt, &cfg).unwrap().metrics;
    // f32 vertices: 0.02 is stored as 0.0199999995529651641845703125.
    assert!(
        (m.acc - 0.02).abs() < 1e-8 && (m.comp - 0.02).abs() < 1e-8,
        "{m:?}"
    );
    assert_eq!((m.prec, m.recal, m.prec_1cm), (1.0, 1.0, 0.0));
}

#[test]
fn efm3d_files_prob_minus_one_and_classes_from_the_files() {
    let dir = tempfile::tempdir().unwrap();
    // GT as efm3d's reader and mappers mark it: prob -1; a class outside the ASE taxonomy.
    let gt = write(
        dir.path(),
        "gt.csv",
        OBB_CSV_HEADER,
        &[
            row(-1, 0.0, "chair", 3, -1.0),
            row(-1, 5.0, "bookcase", 40, -1.0),
        ],
    );
    let pred = write(
        dir.path(),
        "pred.csv",
        OBB_CSV_HEADER,
        &[
            row(-1, 0.0, "chair", 3, 0.9),
            row(-1, 5.0, "bookcase", 40, 0.7),
        ],
    );
    let r = evaluate_obb_files(&pred, &gt, &DetectionEvalConfig::default(), None).unwrap();
    assert_eq!(r.metrics.map, Some(1.0));
    assert_eq!(r.taxonomy.name(40), Some("bookcase"));
    assert!(r.summary.per_class.contains_key("bookcase"));
    let gt_rows = read_obb_boxes(&gt, None).unwrap();
    assert!(gt_rows.iter().all(|b| !b.has_score()));

    // Against the ASE taxonomy the unknown class is an error naming file and line.
    let e = evaluate_obb_files(
        &pred,
        &gt,
        &DetectionEvalConfig::default(),
        Some(&Taxonomy::ase()),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`bookcase`") && e.contains("gt.csv"), "{e}");

    // A taxonomy file in efm3d's format.
    let tax = dir.path().join("tax.csv");
    std::fs::write(&tax, "sem_name,sem_id\nchair,3\nbookcase,40\n").unwrap();
    let t = Taxonomy::read_csv(&tax).unwrap();
    assert_eq!(t.len(), 2);
    let r = evaluate_obb_files(&pred, &gt, &DetectionEvalConfig::default(), Some(&t)).unwrap();
    assert_eq!(r.metrics.map, Some(1.0));

    // One name per sem_id across both files.
    let clash = write(
        dir.path(),
        "clash.csv",
        OBB_CSV_HEADER,
        &[row(-1, 0.0, "stool", 3, 0.9)],
    );
    let e = evaluate_obb_files(&clash, &gt, &DetectionEvalConfig::default(), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sem_id 3")
            && e.contains("`chair`")
            && e.contains("`stool`")
            && e.contains("clash.csv:2"),
        "{e}"
    );

    // Predictions need scores.
    let e = evaluate_obb_files(&gt, &gt, &DetectionEvalConfig::default(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("prob -1"), "{e}");
}
