//! Import of the real MPS sample (`testdata/aria/mps_sample/slam`), and of MPS + VRS.

mod import_support;

use egovox_import::{ImportOptions, import_mps};
use egovox_proto::v1;
use import_support::{adt_dir, by_topic, decode_all, mps_dir, python_with_projectaria};

/// Points of semidense_points.csv.gz (99,472 rows) passing EFM3D's filter, from pandas:
/// `((p.inv_dist_std <= 0.005) & (p.dist_std <= 0.05)).sum()`.
const FILTERED_POINTS: u64 = 51_201;
/// Rows of closed_loop_trajectory.csv.
const TRAJECTORY_POSES: u64 = 3_000;
/// online_calibration.jsonl: 122 lines x 3 cameras (json.loads per line).
const CALIBRATIONS: u64 = 366;
/// Calibration lines inside the trajectory's time span (149202610..152170985 us): 30.
const LINES_IN_TRAJECTORY: u64 = 30;

#[test]
fn mps_sample_points_trajectory_and_calibrations() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mps.mcap");
    // The parent folder works too: the importer descends into slam/.
    let report = import_mps(
        mps_dir().parent().unwrap(),
        &out,
        &import_support::options(),
    )
    .unwrap();
    let text = report.to_text();
    let traj = report.input("closed_loop_trajectory.csv").unwrap();
    assert_eq!(
        (traj.rows, traj.used),
        (TRAJECTORY_POSES, TRAJECTORY_POSES),
        "{text}"
    );
    let pts = report.input("semidense_points.csv.gz").unwrap();
    assert_eq!(pts.rows, 99_472);
    assert_eq!(pts.used, FILTERED_POINTS);
    assert_eq!(pts.skipped_total(), 99_472 - FILTERED_POINTS);
    let cal = report.input("online_calibration.jsonl").unwrap();
    assert_eq!((cal.rows, cal.used), (CALIBRATIONS, CALIBRATIONS));
    assert_eq!(
        cal.skipped.values().sum::<u64>(),
        CALIBRATIONS - 3 * LINES_IN_TRAJECTORY,
        "calibrations outside the trajectory are counted"
    );
    assert_eq!(report.warning_count, 0, "{text}");

    // Without observations the filtered set is published once.
    assert_eq!(report.count("sensor/points"), 1);
    for s in ["rgb", "slam-left", "slam-right"] {
        assert_eq!(
            report.count(&format!("sensor/{s}/frame")),
            LINES_IN_TRAJECTORY,
            "{text}"
        );
    }
    let topics = by_topic(&out);
    let points: Vec<v1::PointObservations> = decode_all(&topics, "sensor/points");
    let p = &points[0];
    assert_eq!(p.uid.len() as u64, FILTERED_POINTS);
    assert_eq!(p.xyz_world.len() as u64, 3 * FILTERED_POINTS);
    assert!(p.inv_dist_std.iter().all(|v| *v <= 0.005));
    // First kept point (pandas): uid 526 at (-0.533977, -1.769644, 3.373066).
    assert_eq!(p.uid[0], 526);
    assert_eq!(&p.xyz_world[..3], &[-0.533977f32, -1.769644, 3.373066]);
    assert_eq!(p.header.as_ref().unwrap().stamp_ns, 149_202_610_000);

    // Pose-only frames: online calibration, no image, RGB at 2880x2880 (principal point 1461).
    let rgb: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/rgb/frame");
    assert!(rgb.iter().all(|f| f.image.is_none()));
    let c = rgb[0].calibration.as_ref().unwrap();
    assert_eq!((c.width, c.height), (2880, 2880));
    assert_eq!(c.params[0], 1220.01943882295);
    assert_eq!(c.serial, "0450577b730401974401100000000000");
    assert_eq!(rgb[0].header.as_ref().unwrap().stamp_ns, 149_202_610_000);
    // At a trajectory sample time the pose is that row: row 0 t = (0.000292, -0.006405, 0.000467).
    let t = rgb[0].t_world_device.unwrap();
    assert_eq!((t.tx, t.ty, t.tz), (0.000292, -0.006405, 0.000467));
    // projectaria-tools (tests/python/aria_reference_values.py): mps.read_closed_loop_trajectory
    // at the 8th calibration inside the trajectory, 149902610000 ns, a trajectory row.
    let f = &rgb[7];
    assert_eq!(f.header.as_ref().unwrap().stamp_ns, 149_902_610_000);
    let p = f.t_world_device.unwrap();
    for (a, b) in [(p.tx, -0.340332), (p.ty, -0.294172), (p.tz, 0.00537)] {
        assert!((a - b).abs() < 1e-12, "translation {a} vs {b}");
    }
    let q = [
        0.5354283349548982,
        0.44345929596264516,
        0.5679179359521614,
        -0.4406013719628859,
    ];
    let dot = p.qw * q[0] + p.qx * q[1] + p.qy * q[2] + p.qz * q[3];
    assert!((dot.abs() - 1.0).abs() < 1e-12, "rotation differs: {p:?}");
}

#[test]
fn mps_trajectory_with_vrs_images_uses_factory_calibrations() {
    if !python_with_projectaria() {
        return;
    }
    // An MPS folder made of the ADT clip's trajectory (MPS columns) and its video.vrs.
    let dir = tempfile::tempdir().unwrap();
    let mps = dir.path().join("mps");
    std::fs::create_dir(&mps).unwrap();
    std::fs::copy(
        adt_dir().join("aria_trajectory.csv"),
        mps.join("closed_loop_trajectory.csv"),
    )
    .unwrap();
    let out = dir.path().join("mps-vrs.mcap");
    let options = ImportOptions {
        vrs: Some(adt_dir().join("video.vrs")),
        resize_slam: Some((320, 240)),
        ..import_support::options()
    };
    let report = import_mps(&mps, &out, &options).unwrap();
    let text = report.to_text();
    for t in [
        "sensor/rgb/frame",
        "sensor/slam-left/frame",
        "sensor/slam-right/frame",
    ] {
        assert_eq!(report.count(t), 3, "{text}");
    }
    // The ADT world is Y-up: an MPS import keeps it and says so.
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.message.contains("not z-up") && w.line == Some(2)),
        "{text}"
    );
    let topics = by_topic(&out);
    let left: Vec<v1::CameraFrame> = decode_all(&topics, "sensor/slam-left/frame");
    let img = left[0].image.as_ref().unwrap();
    assert_eq!((img.width, img.height), (320, 240));
    assert_eq!(left[0].calibration.as_ref().unwrap().width, 320);
    assert_eq!(left[0].exposure_ns, 5_168_000);
}
