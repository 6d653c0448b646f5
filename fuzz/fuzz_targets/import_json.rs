//! The JSON readers of the importers. The first byte picks the format: egovox's simulator
//! `calibration.json`, MPS `online_calibration.jsonl` (plain or gzip), ASE
//! `object_instances_to_classes.json`, or the factory calibration record of
//! `tools/vrs_export.py` (a camera object or a list of them).
//!
//! Checked beyond "no panic": calibrations that come back are valid (they convert to the wire
//! format and back), online calibrations are sorted by time.

#![no_main]

use egovox_fuzz::{scratch_subdir, selector, write_file};
use egovox_geom::CameraCalibration;
use egovox_proto::v1;
use egovox_aria::calib::{
    default_geometry, read_calibration_json, read_online_calibration,
};
use egovox_aria::Diagnostics;
use egovox_import::fuzzing;
use libfuzzer_sys::fuzz_target;

/// A calibration survives the trip through its wire form (what the importers write).
fn check_calibration(c: &CameraCalibration) {
    let wire = v1::CameraCalibration::from(c);
    let back = CameraCalibration::try_from(&wire);
    assert!(
        back.is_ok(),
        "calibration {} does not convert back: {back:?}",
        c.label
    );
}

fn calibration_json(data: &[u8]) {
    let dir = scratch_subdir("calib");
    let path = write_file(&dir, "calibration.json", data);
    let mut diag = Diagnostics::new(false);
    if let Ok(entries) = read_calibration_json(&path, &mut diag) {
        for e in &entries {
            check_calibration(&e.calibration);
        }
    }
}

fn online(data: &[u8], name: &str) {
    let dir = scratch_subdir("online");
    let path = write_file(&dir, name, data);
    let mut diag = Diagnostics::new(false);
    if let Ok(lines) = read_online_calibration(&path, &mut diag, &default_geometry) {
        assert!(lines.windows(2).all(|w| w[0].t_ns < w[1].t_ns), "unsorted");
        for l in &lines {
            for (_, c) in &l.cameras {
                check_calibration(c);
            }
        }
    }
}

fn instance_classes(data: &[u8]) {
    let dir = scratch_subdir("instances");
    let path = write_file(&dir, "object_instances_to_classes.json", data);
    let _ = fuzzing::ase_instance_classes(&path, &mut Diagnostics::new(false));
}

fn factory(data: &[u8]) {
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
        return;
    };
    let cams = match &v {
        serde_json::Value::Array(a) => a.clone(),
        other => vec![other.clone()],
    };
    for c in &cams {
        if let Ok(Some(cal)) = fuzzing::factory_camera(c) {
            check_calibration(&cal);
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((sel, rest)) = selector(data) else {
        return;
    };
    match sel % 5 {
        0 => calibration_json(rest),
        1 => online(rest, "online_calibration.jsonl"),
        2 => online(rest, "online_calibration.jsonl.gz"),
        3 => instance_classes(rest),
        _ => factory(rest),
    }
});
