//! Bad input: every problem is an error or a warning that names the file, the line and (where
//! there is one) the column, and every skipped row is counted in the report.

mod import_support;

use std::path::Path;

use egovox_aria::{FormatError, read_obb_csv};
use egovox_import::{ImportError, ImportOptions, import_ase, import_mps};

const HEADER: &str = "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device\n";

fn row(t_us: i64, tx: &str) -> String {
    format!("g,{t_us},-1,{tx},0,1.5,0,0,0,1\n")
}

/// An ASE folder with one tiny JPEG per trajectory row.
fn ase(dir: &Path, trajectory: &str, frames: usize) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::write(dir.join("trajectory.csv"), trajectory).unwrap();
    let mut jpg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new(&mut jpg)
        .encode(&[128u8; 8 * 8 * 3], 8, 8, image::ExtendedColorType::Rgb8)
        .unwrap();
    for i in 0..frames {
        std::fs::write(dir.join(format!("rgb/vignette{i:07}.jpg")), &jpg).unwrap();
    }
}

fn strict() -> ImportOptions {
    ImportOptions {
        strict: true,
        ..ImportOptions::default()
    }
}

#[test]
fn missing_column_names_file_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let bad_header = HEADER.replace(",qw_world_device", "");
    ase(
        dir.path(),
        &format!("{bad_header}g,1000,-1,0,0,1.5,0,0,0\n"),
        1,
    );
    let err = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, ImportError::Input(FormatError::MissingColumn { .. })),
        "{msg}"
    );
    assert!(
        msg.contains("trajectory.csv:1: missing column `qw_world_device`"),
        "{msg}"
    );
}

#[test]
fn nan_names_file_and_line_and_the_row_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let traj = format!(
        "{HEADER}{}{}{}",
        row(1000, "0"),
        row(101_000, "nan"),
        row(201_000, "0.2")
    );
    ase(dir.path(), &traj, 3);
    let report = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap();
    let text = report.to_text();
    assert_eq!(report.count("sensor/rgb/frame"), 2, "{text}");
    let w = &report.warnings[0];
    assert_eq!(w.line, Some(3), "{text}");
    assert_eq!(w.column.as_deref(), Some("tx_world_device"));
    assert!(
        w.to_string()
            .contains("trajectory.csv:3: column `tx_world_device`"),
        "{w}"
    );
    let t = report.input("trajectory.csv").unwrap();
    assert_eq!((t.rows, t.used, t.skipped["non-finite value"]), (3, 2, 1));
    // The frame of that row is skipped and counted too.
    let rgb = report.input("rgb").unwrap();
    assert_eq!(
        (rgb.rows, rgb.used, rgb.skipped_total()),
        (3, 2, 1),
        "{text}"
    );
    assert!(text.contains("vignette0000001.jpg"), "{text}");

    let err = import_ase(dir.path(), &dir.path().join("s.mcap"), &strict()).unwrap_err();
    assert!(err.to_string().contains("trajectory.csv:3"), "{err}");
}

#[test]
fn text_in_a_number_field_is_an_error_with_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    ase(
        dir.path(),
        &format!("{HEADER}{}{}", row(1000, "0"), row(101_000, "zero")),
        2,
    );
    let err = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("trajectory.csv:3: column `tx_world_device`: `zero` is not a number"),
        "{msg}"
    );
}

#[test]
fn duplicate_timestamps_warn_and_unsorted_ones_fail() {
    let dir = tempfile::tempdir().unwrap();
    let traj = format!(
        "{HEADER}{}{}{}",
        row(1000, "0"),
        row(1000, "0"),
        row(201_000, "0")
    );
    ase(dir.path(), &traj, 3);
    let report = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap();
    let t = report.input("trajectory.csv").unwrap();
    assert_eq!(t.skipped["duplicate timestamp"], 1);
    assert!(
        report.warnings[0].message.contains("repeats line 2"),
        "{}",
        report.to_text()
    );
    assert_eq!(report.warnings[0].line, Some(3));

    let dir = tempfile::tempdir().unwrap();
    let traj = format!(
        "{HEADER}{}{}{}",
        row(1000, "0"),
        row(201_000, "0"),
        row(101_000, "0")
    );
    ase(dir.path(), &traj, 3);
    let err = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, ImportError::Input(FormatError::Unsorted { .. })),
        "{msg}"
    );
    assert!(
        msg.contains("trajectory.csv:4: column `tracking_timestamp_us`"),
        "{msg}"
    );
    assert!(
        msg.contains("101000 us is before 201000 us of line 3"),
        "{msg}"
    );
}

#[test]
fn missing_frames_are_counted_with_the_trajectory_line() {
    let dir = tempfile::tempdir().unwrap();
    let traj = format!(
        "{HEADER}{}{}{}",
        row(1000, "0"),
        row(101_000, "0"),
        row(201_000, "0")
    );
    ase(dir.path(), &traj, 3);
    std::fs::remove_file(dir.path().join("rgb/vignette0000001.jpg")).unwrap();
    // A frame with no trajectory row.
    std::fs::copy(
        dir.path().join("rgb/vignette0000000.jpg"),
        dir.path().join("rgb/vignette0000009.jpg"),
    )
    .unwrap();
    let report = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap();
    let text = report.to_text();
    assert_eq!(report.count("sensor/rgb/frame"), 2, "{text}");
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.line == Some(3) && w.message.contains("has no rgb frame")),
        "{text}"
    );
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.path.ends_with("vignette0000009.jpg")),
        "{text}"
    );
    assert_eq!(report.input("rgb").unwrap().skipped["no trajectory row"], 1);
    assert_eq!(
        report.input("trajectory.csv").unwrap().skipped["row without a rgb frame"],
        1
    );
}

#[test]
fn unknown_camera_labels_warn_with_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let mps = dir.path();
    std::fs::write(
        mps.join("closed_loop_trajectory.csv"),
        format!("{HEADER}{}{}", row(1000, "0"), row(2000, "0")),
    )
    .unwrap();
    let cam = |label: &str| {
        format!(
            "{{\"Label\":\"{label}\",\"SerialNumber\":\"s\",\"Projection\":{{\"Name\":\"FisheyeRadTanThinPrism\",\"Params\":[241,320,240,0,0,0,0,0,0,0,0,0,0,0,0]}},\"T_Device_Camera\":{{\"Translation\":[0,0,0],\"UnitQuaternion\":[1,[0,0,0]]}}}}"
        )
    };
    std::fs::write(
        mps.join("online_calibration.jsonl"),
        format!(
            "{{\"tracking_timestamp_us\":1000,\"CameraCalibrations\":[{},{},{}]}}\n",
            cam("camera-slam-left"),
            cam("camera-thermal"),
            cam("camera-et-left")
        ),
    )
    .unwrap();
    let report = import_mps(mps, &dir.path().join("o.mcap"), &ImportOptions::default()).unwrap();
    let text = report.to_text();
    assert_eq!(report.warning_count, 1, "{text}");
    let w = &report.warnings[0];
    assert_eq!(w.line, Some(1));
    assert_eq!(w.column.as_deref(), Some("CameraCalibrations[1].Label"));
    assert!(w.message.contains("camera-thermal"), "{w}");
    let c = report.input("online_calibration.jsonl").unwrap();
    assert_eq!((c.rows, c.used), (3, 1));
    assert_eq!(c.skipped["unknown camera label"], 1);
    assert_eq!(c.skipped["eye-tracking camera"], 1);
    assert_eq!(report.count("sensor/slam-left/frame"), 1);
    assert!(report.input("semidense_points.csv.gz").is_none());

    let err = import_mps(mps, &dir.path().join("s.mcap"), &strict()).unwrap_err();
    assert!(
        err.to_string()
            .contains("online_calibration.jsonl:1: column `CameraCalibrations[1].Label`"),
        "{err}"
    );
}

#[test]
fn bad_points_and_obb_rows_name_their_line() {
    let dir = tempfile::tempdir().unwrap();
    let traj = format!("{HEADER}{}", row(1000, "0"));
    ase(dir.path(), &traj, 1);
    let gz = |name: &str, text: &str| {
        use std::io::Write;
        let f = std::fs::File::create(dir.path().join(name)).unwrap();
        let mut e = flate2::write::GzEncoder::new(f, flate2::Compression::fast());
        e.write_all(text.as_bytes()).unwrap();
        e.finish().unwrap();
    };
    gz(
        "semidense_points.csv.gz",
        "uid,graph_uid,px_world,py_world,pz_world,inv_dist_std,dist_std\n1,g,0,0,0,0.001,0.01\n2,g,NaN,0,0,0.001,0.01\n",
    );
    let report = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap();
    let w = &report.warnings[0];
    assert!(
        w.to_string()
            .contains("semidense_points.csv.gz:3: column `px_world`"),
        "{w}"
    );
    assert_eq!(
        report.input("semidense_points.csv.gz").unwrap().skipped["non-finite value"],
        1
    );

    let csv = dir.path().join("boxes.csv");
    std::fs::write(&csv, "time_ns,tx_world_object\n1,2\n").unwrap();
    let err = read_obb_csv(&csv).unwrap_err().to_string();
    assert!(
        err.contains("boxes.csv:1: missing column `ty_world_object`"),
        "{err}"
    );
}

#[test]
fn missing_source_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let err = import_ase(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("trajectory.csv: missing"), "{err}");
    let err = import_mps(
        dir.path(),
        &dir.path().join("o.mcap"),
        &ImportOptions::default(),
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("closed_loop_trajectory.csv: missing"),
        "{err}"
    );
}
