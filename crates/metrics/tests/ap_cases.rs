//! Hand-computed detection AP cases.

mod common;

use common::{det_cube, gt_cube};
use egovox_metrics::{DetectionEvalConfig, EvalGroup, evaluate_detections, evaluate_sequence};

fn eval(
    dets: &[egovox_metrics::Detection],
    gts: &[egovox_metrics::GroundTruth],
) -> egovox_metrics::DetectionMetrics {
    evaluate_sequence(dets, gts, &DetectionEvalConfig::default()).unwrap()
}

fn close(a: Option<f64>, b: f64) {
    let a = a.expect("defined");
    assert!((a - b).abs() < 1e-12, "{a} vs {b}");
}

#[test]
fn perfect_detections_give_one() {
    let gts: Vec<_> = (0..5).map(|i| gt_cube(3.0 * i as f64, i % 2)).collect();
    let dets: Vec<_> = (0..5)
        .map(|i| det_cube(3.0 * i as f64, i % 2, 0.5 + 0.1 * i as f64))
        .collect();
    let m = eval(&dets, &gts);
    close(m.map, 1.0);
    close(m.map_25, 1.0);
    close(m.map_50, 1.0);
    close(m.precision, 1.0);
    close(m.recall, 1.0);
    assert_eq!(m.per_class[&0].num_gt, 3);
    assert_eq!(m.per_class[&1].num_pred, 2);
}

#[test]
fn no_detections_give_zero() {
    let m = eval(&[], &[gt_cube(0.0, 0), gt_cube(3.0, 1)]);
    close(m.map, 0.0);
    close(m.recall, 0.0);
    assert_eq!(m.precision, None);
    // No GT at all: nothing to average.
    let m = eval(&[det_cube(0.0, 0, 0.9)], &[]);
    assert_eq!(m.map, None);
    close(m.precision, 0.0);
}

#[test]
fn false_positive_above_true_positive_halves_ap() {
    let m = eval(
        &[det_cube(10.0, 0, 0.9), det_cube(0.0, 0, 0.8)],
        &[gt_cube(0.0, 0)],
    );
    close(m.map, 0.5);
    close(m.precision, 0.5);
    close(m.recall, 1.0);
    let c = &m.per_class[&0].curves[0];
    assert_eq!(c.scores, vec![0.9, 0.8]);
    assert_eq!(c.recall, vec![0.0, 1.0]);
    assert_eq!(c.precision, vec![0.0, 0.5]);
    assert!(c.interpolated.iter().all(|&p| p == 0.5));
    // Below the TP instead, the FP costs nothing.
    close(
        eval(
            &[det_cube(10.0, 0, 0.7), det_cube(0.0, 0, 0.8)],
            &[gt_cube(0.0, 0)],
        )
        .map,
        1.0,
    );
}

#[test]
fn duplicates_match_once() {
    // A duplicate after the TP: AP stays 1, precision drops.
    let m = eval(
        &[det_cube(0.0, 0, 0.9), det_cube(0.0, 0, 0.8)],
        &[gt_cube(0.0, 0)],
    );
    close(m.map, 1.0);
    close(m.precision, 0.5);
    // TP, duplicate, TP on two GT: precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1.
    let m = eval(
        &[
            det_cube(0.0, 0, 0.9),
            det_cube(0.0, 0, 0.8),
            det_cube(5.0, 0, 0.7),
        ],
        &[gt_cube(0.0, 0), gt_cube(5.0, 0)],
    );
    close(m.map, (51.0 + 50.0 * 2.0 / 3.0) / 101.0);
}

#[test]
fn classes_without_gt_are_ignored_in_the_mean() {
    let m = eval(
        &[
            det_cube(0.0, 0, 0.9),
            det_cube(5.0, 7, 0.95),
            det_cube(9.0, 7, 0.3),
        ],
        &[gt_cube(0.0, 0)],
    );
    close(m.map, 1.0);
    assert_eq!(m.per_class[&7].ap, None);
    assert_eq!(m.per_class[&7].num_pred, 2);
    assert!(m.per_class[&7].ap_per_iou.is_empty());
    // ... but their detections are false positives for the pooled precision.
    close(m.precision, 1.0 / 3.0);
    // A wrong class never matches.
    close(eval(&[det_cube(0.0, 1, 0.9)], &[gt_cube(0.0, 0)]).map, 0.0);
}

#[test]
fn at_most_220_detections_per_class() {
    let gt = [gt_cube(0.0, 0)];
    let fps = |n: usize| {
        (0..n)
            .map(|i| det_cube(10.0 + 2.0 * i as f64, 0, 0.9))
            .collect::<Vec<_>>()
    };
    // 219 FPs above the TP: the TP is the 220th and counts, at precision 1/220.
    let mut dets = fps(219);
    dets.push(det_cube(0.0, 0, 0.1));
    let m = eval(&dets, &gt);
    close(m.map, 1.0 / 220.0);
    assert_eq!(m.per_class[&0].num_pred, 220);
    // One more FP pushes the TP past the cap.
    let mut dets = fps(220);
    dets.push(det_cube(0.0, 0, 0.1));
    let m = eval(&dets, &gt);
    close(m.map, 0.0);
    assert_eq!(m.per_class[&0].num_pred, 220);
    close(m.recall, 0.0);
    // The cap is per class: detections of another class do not push it out.
    let mut dets: Vec<_> = (0..300)
        .map(|i| det_cube(10.0 + 2.0 * i as f64, 1, 0.9))
        .collect();
    dets.push(det_cube(0.0, 0, 0.1));
    close(eval(&dets, &gt).per_class[&0].ap, 1.0);
}

#[test]
fn iou_thresholds_split_the_map() {
    // Unit cubes offset by d along x: IoU = (1 - d) / (1 + d) = 0.32, which passes the
    // thresholds 0.05..0.30 (6 of 10) and fails 0.35..0.50.
    let d = 0.68 / 1.32;
    let m = eval(&[det_cube(d, 0, 0.9)], &[gt_cube(0.0, 0)]);
    close(m.map, 0.6);
    close(m.map_25, 1.0);
    close(m.map_50, 0.0);
    close(m.precision, 1.0);
    assert_eq!(
        m.per_class[&0].ap_per_iou,
        vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    );
}

#[test]
fn snippets_match_only_within_their_group() {
    let g0 = EvalGroup {
        detections: vec![det_cube(0.0, 0, 0.9)],
        ground_truth: vec![],
    };
    let g1 = EvalGroup {
        detections: vec![],
        ground_truth: vec![gt_cube(0.0, 0)],
    };
    let cfg = DetectionEvalConfig::default();
    let m = evaluate_detections(&[g0, g1], &cfg).unwrap();
    close(m.map, 0.0);
    assert_eq!(m.num_groups, 2);
    // Pooled over snippets: snippet 0 perfect, snippet 1 with one FP ranked first.
    let s0 = EvalGroup {
        detections: vec![det_cube(0.0, 0, 0.5)],
        ground_truth: vec![gt_cube(0.0, 0)],
    };
    let s1 = EvalGroup {
        detections: vec![det_cube(7.0, 0, 0.9), det_cube(3.0, 0, 0.2)],
        ground_truth: vec![gt_cube(3.0, 0)],
    };
    let m = evaluate_detections(&[s0, s1], &cfg).unwrap();
    // Pooled order: FP 0.9, TP 0.5, TP 0.2 -> precision 0, 1/2, 2/3 at recall 0, 1/2, 1.
    close(m.map, (51.0 * 2.0 / 3.0 + 50.0 * 2.0 / 3.0) / 101.0);
}

#[test]
fn equal_scores_keep_input_order() {
    let gt = [gt_cube(0.0, 0)];
    let tp_first = eval(&[det_cube(0.0, 0, 0.5), det_cube(9.0, 0, 0.5)], &gt);
    let fp_first = eval(&[det_cube(9.0, 0, 0.5), det_cube(0.0, 0, 0.5)], &gt);
    close(tp_first.map, 1.0);
    close(fp_first.map, 0.5);
    // Same input, same result, bit for bit.
    assert_eq!(
        fp_first,
        eval(&[det_cube(9.0, 0, 0.5), det_cube(0.0, 0, 0.5)], &gt)
    );
}

#[test]
fn invalid_input_is_an_error() {
    let mut d = det_cube(0.0, 0, f64::NAN);
    let e = eval_err(&[d]);
    assert_eq!(e, "detection 0 of group 0: score NaN is not finite");
    d.score = 0.5;
    d.obb.size.x = -1.0;
    assert!(eval_err(&[d]).starts_with("detection 0 of group 0: "));
    let cfg = DetectionEvalConfig {
        iou_thresholds: vec![],
        ..Default::default()
    };
    assert!(evaluate_sequence(&[], &[], &cfg).is_err());
}

fn eval_err(dets: &[egovox_metrics::Detection]) -> String {
    evaluate_sequence(dets, &[], &DetectionEvalConfig::default())
        .unwrap_err()
        .to_string()
}
