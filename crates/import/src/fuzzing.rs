//! Entry points of the fuzz targets (`fuzz/` at the repository root) into parsers that are
//! private to the importers. Built only with the `fuzzing` feature; not a stable API.

use std::collections::BTreeMap;
use std::path::Path;

use egovox_geom::CameraCalibration;
use egovox_proto::v1;
use serde_json::Value;

use egovox_aria::Diagnostics;
use egovox_aria::{FormatError, Location};

/// ADT `3d_bounding_box.csv` + `scene_objects.csv` (+ `instances.json`) in `src` as the
/// `gt/obbs` messages (time, boxes).
pub fn adt_boxes(
    src: &Path,
    start_ns: i64,
    diag: &mut Diagnostics,
) -> Result<Vec<(i64, Vec<v1::OrientedBox>)>, FormatError> {
    crate::adt::read_adt_boxes(src, start_ns, diag)
}

/// What the AEO importer writes from the GT files in `src`: the `gt/obbs` messages (time,
/// boxes) and the `gt/visible` ones (time, instance ids).
#[expect(clippy::type_complexity, reason = "two lists of timed messages")]
pub fn aeo_ground_truth(
    src: &Path,
    start_ns: i64,
    diag: &mut Diagnostics,
) -> Result<(Vec<(i64, Vec<v1::OrientedBox>)>, Vec<(i64, Vec<i64>)>), FormatError> {
    let mut boxes = Vec::new();
    let mut visible = Vec::new();
    for (t, item) in crate::aeo::read_aeo_ground_truth(src, start_ns, diag)? {
        match item {
            crate::sink::SceneItem::Boxes(b) => boxes.push((t, b)),
            crate::sink::SceneItem::Visible(v) => visible.push((t, v)),
            crate::sink::SceneItem::Mesh(_) => {}
        }
    }
    Ok((boxes, visible))
}

/// ASE `object_instances_to_classes.json`.
pub fn ase_instance_classes(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<BTreeMap<String, String>, FormatError> {
    crate::ase::read_instance_classes(path, diag)
}

/// ASE `ase_scene_language.txt` as GT boxes.
pub fn ase_scene_language(
    path: &Path,
    instance_classes: &BTreeMap<String, String>,
    diag: &mut Diagnostics,
) -> Result<Vec<v1::OrientedBox>, FormatError> {
    crate::ase::scene_language_boxes(path, instance_classes, diag)
}

/// A PLY mesh held in memory; the error is (header line, detail).
pub fn ply(data: &[u8]) -> Result<v1::Mesh, (Option<u64>, String)> {
    egovox_aria::ply::parse_ply(data)
}

/// One camera of the factory calibration record of `tools/vrs_export.py`.
pub fn factory_camera(v: &Value) -> Result<Option<CameraCalibration>, FormatError> {
    egovox_aria::calib::factory_camera(v, &Location::file("factory.json"))
}
