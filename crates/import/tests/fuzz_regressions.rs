//! Inputs the fuzz targets in `fuzz/` found (reduced by hand or with `cargo fuzz tmin`), each
//! checked for the error that replaced the panic, hang or allocation. See docs/OPERATIONS.md,
//! "Fuzzing".

use std::path::{Path, PathBuf};

use egovox_aria::ply::read_ply;
use egovox_aria::trajectory::{PoseAt, read_mps_trajectory};
use egovox_aria::{Diagnostics, FormatError};

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

const TRAJECTORY_HEADER: &str = "tracking_timestamp_us,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device\n";

/// import_csv: `pose_at(i64::MIN)` overflowed `first - t`; samples 1.8e19 ns apart overflowed
/// the gap between them.
#[test]
fn trajectory_lookups_at_extreme_times() {
    let dir = tempfile::tempdir().unwrap();
    let csv = format!(
        "{TRAJECTORY_HEADER}-9000000000000000,0,0,0,0,0,0,1\n9000000000000000,2,0,0,0,0,0,1\n"
    );
    let path = write(dir.path(), "closed_loop_trajectory.csv", csv.as_bytes());
    let traj = read_mps_trajectory(&path, &mut Diagnostics::new(true)).unwrap();
    assert_eq!(
        traj.pose_at(i64::MIN, 0, 0),
        PoseAt::OutOfRange {
            outside_ns: i64::MIN.abs_diff(-9_000_000_000_000_000_000) as i64
        }
    );
    assert_eq!(
        traj.pose_at(i64::MAX, 0, 0),
        PoseAt::OutOfRange {
            outside_ns: i64::MAX - 9_000_000_000_000_000_000
        }
    );
    // The gap (1.8e19 ns) saturates: wider than any limit but i64::MAX.
    assert_eq!(
        traj.pose_at(0, 0, 1_000_000_000),
        PoseAt::Gap { gap_ns: i64::MAX }
    );
    let (pose, _) = traj.pose_at(0, 0, i64::MAX).pose().unwrap();
    assert!((pose.translation.vector.x - 1.0).abs() < 1e-9, "{pose:?}");
}

fn ply_error(bytes: &[u8]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "mesh.ply", bytes);
    match read_ply(&path) {
        Err(e @ FormatError::Parse { .. }) => e.to_string(),
        other => panic!("expected a parse error, got {other:?}"),
    }
}

/// import_ply: a second `vertex` element (the first with normals) gave a mesh whose normals
/// did not match its vertices.
#[test]
fn ply_with_two_vertex_elements() {
    let e = ply_error(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
          property float nx\nproperty float ny\nproperty float nz\n\
          element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n\
          0 0 0 0 0 1\n1 1 1\n",
    );
    assert!(
        e.contains("mesh.ply:10:") && e.contains("second `vertex` element"),
        "{e}"
    );
}

/// import_ply: a list length field reserved that many indices up front (uint32: 16 GiB), an
/// element count with no properties looped that many times, and negative or fractional face
/// indices were taken as vertex 0.
#[test]
fn ply_counts_and_indices_are_checked() {
    let mut huge_list = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uint uint vertex_indices\nend_header\n".to_vec();
    huge_list.extend_from_slice(&[0; 12]);
    huge_list.extend_from_slice(&u32::MAX.to_le_bytes());
    let e = ply_error(&huge_list);
    assert!(
        e.contains("`vertex_indices` claims 4294967295 items"),
        "{e}"
    );

    let many = b"ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n";
    let e = ply_error(many);
    assert!(e.contains("`vertex` claims 1000000000000 items"), "{e}");
    // With no properties there is nothing to read, whatever the count.
    let dir = tempfile::tempdir().unwrap();
    let empty = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement blank 18446744073709551615\nend_header\n0 0 0\n";
    let mesh = read_ply(&write(dir.path(), "blank.ply", empty)).unwrap();
    assert_eq!(mesh.vertices, [0.0; 3]);

    let negative = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n";
    let e = ply_error(negative);
    assert!(e.contains("holds -1, not a vertex index"), "{e}");
}

/// The frame header of the VRS exporter's pipe: `width * height * channels` overflowed u64
/// (a panic with overflow checks, a wrapped size and an empty frame without), and `nbytes`
/// was allocated whatever it said. Found by reading the code the fuzzing covered.
#[test]
fn vrs_frame_sizes_are_checked() {
    use egovox_aria::PythonConfig;
    use egovox_aria::vrs::VrsExport;

    let dir = tempfile::tempdir().unwrap();
    let vrs = write(dir.path(), "video.vrs", b"not read by the fake exporter");
    write(dir.path(), "vrs_export.py", b"");
    let frame = |w: u64, h: u64, n: u64| {
        format!(
            "{{\"type\": \"device\", \"calibrations\": [], \"streams\": []}}\n\
             {{\"type\": \"frame\", \"label\": \"camera-rgb\", \"width\": {w}, \"height\": {h}, \"channels\": 1, \"nbytes\": {n}, \"dtype\": \"u8\"}}\n"
        )
    };
    for (i, (w, h, n, expect)) in [
        // 2^32 x 2^32 wraps to 0 bytes.
        (1u64 << 32, 1u64 << 32, 0u64, "announces 0 bytes"),
        (65536, 32768, 1 << 31, "over the limit of 1073741824 bytes"),
        (1 << 33, 1, 1 << 33, "over the limit"),
    ]
    .into_iter()
    .enumerate()
    {
        let out = write(
            dir.path(),
            &format!("out{i}.jsonl"),
            frame(w, h, n).as_bytes(),
        );
        let fake = dir.path().join(format!("fake-python-{i}.sh"));
        std::fs::write(&fake, format!("#!/bin/sh\ncat '{}'\n", out.display())).unwrap();
        std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755))
            .unwrap();
        let config = PythonConfig {
            python: Some(fake),
            tools_dir: Some(dir.path().to_path_buf()),
        };
        let mut export = VrsExport::spawn(&vrs, None, &["camera-rgb"], &config, false).unwrap();
        let e = export.next_frame().unwrap_err().to_string();
        assert!(e.contains(expect), "{w}x{h} ({n} bytes): {e}");
    }
}
