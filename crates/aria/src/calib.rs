//! Camera calibrations of the Aria formats: the VRS factory calibration (as `vrs_export.py`
//! writes it), MPS `online_calibration.jsonl`, egovox's simulator `calibration.json`, and the
//! fixed ASE RGB calibration; plus the mapping of Aria camera labels to egovox stream names.

use std::path::Path;

use egovox_geom::{CameraCalibration, CameraModelKind, Se3, Stream, se3_from_wxyz_t};
use serde_json::Value;

use crate::csv::open_text;
use crate::diagnostics::Diagnostics;
use crate::error::{FormatError, Location};
use std::io::BufRead;

/// Aria cameras that exist but that egovox does not import (eye tracking).
pub const IGNORED_LABELS: [&str; 3] = ["camera-et", "camera-et-left", "camera-et-right"];

/// The stream name (`rgb`, `slam-left`, `slam-right`) of an Aria label or of a stream name.
pub fn stream_of_label(label: &str) -> Option<&'static str> {
    Stream::from_label(label)
        .or_else(|| Stream::from_name(label))
        .map(Stream::name)
}

/// The Aria label of a stream name.
pub fn label_of_stream(stream: &str) -> Option<&'static str> {
    Stream::from_name(stream).map(Stream::label)
}

/// The Aria labels egovox imports, in Aria order (for messages that list them).
pub fn camera_labels() -> [&'static str; 3] {
    Stream::ALL.map(Stream::label)
}

/// Whether a label is an Aria camera that is skipped on purpose.
pub fn is_ignored_label(label: &str) -> bool {
    IGNORED_LABELS.contains(&label)
}

/// The camera model of a stored name: `FISHEYE624`, `Fisheye624`, `FisheyeRadTanThinPrism`
/// (MPS), `LINEAR`, `Linear`, `Pinhole`; None for other models (e.g. `KANNALA_BRANDT_K3`).
pub fn model_of_name(name: &str) -> Option<CameraModelKind> {
    match name.trim().to_ascii_lowercase().as_str() {
        "fisheye624" | "fisheyeradtanthinprism" | "camera_model_fisheye624" => {
            Some(CameraModelKind::Fisheye624)
        }
        "linear" | "pinhole" | "camera_model_linear" => Some(CameraModelKind::Linear),
        _ => None,
    }
}

/// ASE RGB camera (REFERENCE.md section 2) at its native 704x704.
pub fn ase_rgb_calibration() -> CameraCalibration {
    egovox_geom::aria::ase_rgb_704()
}

/// Rescales a calibration to an image of `width` x `height` (CameraCalibration::rescale
/// semantics); the two factors must agree (Fisheye624 has one focal length).
pub fn rescale_to(
    cal: &CameraCalibration,
    width: u32,
    height: u32,
) -> Result<CameraCalibration, String> {
    if (cal.width, cal.height) == (width, height) {
        return Ok(cal.clone());
    }
    let sx = f64::from(width) / f64::from(cal.width);
    let sy = f64::from(height) / f64::from(cal.height);
    if (sx - sy).abs() > 1e-9 * sx.max(sy) {
        return Err(format!(
            "camera `{}` is {}x{}: resizing to {width}x{height} changes the aspect ratio",
            cal.label, cal.width, cal.height
        ));
    }
    let mut out = cal.try_rescale(sx).map_err(|e| e.to_string())?;
    // Rounding inside rescale can be off by one for odd factors; keep the exact target size.
    out.width = width;
    out.height = height;
    Ok(out)
}

fn f64_of(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn f64s(v: &Value) -> Option<Vec<f64>> {
    v.as_array()?.iter().map(f64_of).collect()
}

/// Reads one camera of the factory calibration written by `tools/vrs_export.py`.
///
/// Returns Ok(None) for models egovox does not support (the eye-tracking cameras).
pub fn factory_camera(v: &Value, at: &Location) -> Result<Option<CameraCalibration>, FormatError> {
    let bad = |what: &str| FormatError::parse(at.clone(), format!("factory calibration: {what}"));
    let label = v["label"]
        .as_str()
        .ok_or_else(|| bad("camera without `label`"))?;
    let model = v["model"]
        .as_str()
        .ok_or_else(|| bad("camera without `model`"))?;
    let Some(kind) = model_of_name(model) else {
        return Ok(None);
    };
    let params = f64s(&v["params"]).ok_or_else(|| bad("`params` is not a list of numbers"))?;
    let q = f64s(&v["q_device_camera_wxyz"])
        .filter(|q| q.len() == 4)
        .ok_or_else(|| bad("`q_device_camera_wxyz` is not 4 numbers"))?;
    let t = f64s(&v["t_device_camera"])
        .filter(|t| t.len() == 3)
        .ok_or_else(|| bad("`t_device_camera` is not 3 numbers"))?;
    let pose = se3_from_wxyz_t(q[0], q[1], q[2], q[3], [t[0], t[1], t[2]])
        .map_err(|e| bad(&format!("camera `{label}`: {e}")))?;
    let size = |k: &str| v[k].as_u64().and_then(|x| u32::try_from(x).ok());
    let (Some(w), Some(h)) = (size("width"), size("height")) else {
        return Err(bad(&format!("camera `{label}` has no width/height")));
    };
    CameraCalibration::new(
        label,
        kind,
        params,
        w,
        h,
        v["valid_radius"].as_f64().unwrap_or(0.0),
        v["max_solid_angle"].as_f64().unwrap_or(0.0),
        pose,
        v["serial"].as_str().unwrap_or(""),
    )
    .map(Some)
    .map_err(|e| bad(&e.to_string()))
}

/// One line of `online_calibration.jsonl`: the time and the calibrations of the cameras egovox
/// imports.
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineCalibration {
    /// Device time, nanoseconds (`tracking_timestamp_us` * 1000).
    pub t_ns: i64,
    /// Line in the file.
    pub line: u64,
    /// (stream name, calibration) of each imported camera on the line.
    pub cameras: Vec<(&'static str, CameraCalibration)>,
}

/// Width, height, valid radius (px) and maximum solid angle (rad) of a camera.
pub type CameraGeometry = (u32, u32, f64, f64);

/// Gives the [`CameraGeometry`] of a stream from its projection parameters.
pub type GeometryFn<'a> = dyn Fn(&str, &[f64]) -> CameraGeometry + 'a;

/// Image size, valid radius and maximum solid angle of a camera when only projection
/// parameters are known (MPS online calibration without a VRS file).
///
/// RGB: 1408x1408, or 2880x2880 when the principal point is beyond 1000 px; SLAM 640x480. Radius
/// and angle are the factory values of the ADT sample device (RGB 707.5 px at 1408 wide, scaled
/// with the width, and 1.0 rad; SLAM 330 px and 1.4 rad).
pub fn default_geometry(stream: &str, params: &[f64]) -> CameraGeometry {
    if stream == "rgb" {
        let w = if params.get(1).copied().unwrap_or(0.0) > 1000.0 {
            2880
        } else {
            1408
        };
        (w, w, 707.5 / 1408.0 * f64::from(w), 1.0)
    } else {
        (640, 480, 330.0, 1.4)
    }
}

/// Reads MPS `online_calibration.jsonl`.
///
/// Each line: `tracking_timestamp_us` and `CameraCalibrations[]` with `Label`, `Projection {Name,
/// Params}`, `T_Device_Camera {Translation[3], UnitQuaternion [w, [x, y, z]]}` and `SerialNumber`.
/// Image sizes and validity limits come from `geometry` (the VRS factory calibration when there
/// is one, else [`default_geometry`]). Eye-tracking cameras are counted as skipped; unknown labels
/// and models are warnings; unreadable JSON and missing fields are errors naming the line.
pub fn read_online_calibration(
    path: &Path,
    diag: &mut Diagnostics,
    geometry: &GeometryFn<'_>,
) -> Result<Vec<OnlineCalibration>, FormatError> {
    let reader = open_text(path)?;
    let mut out: Vec<OnlineCalibration> = Vec::new();
    let mut cams_read = 0u64;
    let mut cams_used = 0u64;
    for (i, line) in reader.lines().enumerate() {
        let line_no = i as u64 + 1;
        let text = line.map_err(|e| FormatError::io(path, e))?;
        if text.trim().is_empty() {
            continue;
        }
        let at = Location::line(path, line_no);
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| FormatError::parse(at.clone(), format!("not JSON: {e}")))?;
        let t_us = v["tracking_timestamp_us"].as_i64().ok_or_else(|| {
            FormatError::parse(
                at.clone().with_column("tracking_timestamp_us"),
                "missing or not an integer",
            )
        })?;
        let cams = v["CameraCalibrations"].as_array().ok_or_else(|| {
            FormatError::parse(
                at.clone().with_column("CameraCalibrations"),
                "missing or not a list",
            )
        })?;
        let mut cameras = Vec::new();
        for (k, c) in cams.iter().enumerate() {
            cams_read += 1;
            let col = |key: &str| {
                at.clone()
                    .with_column(format!("CameraCalibrations[{k}].{key}"))
            };
            let label = c["Label"]
                .as_str()
                .ok_or_else(|| FormatError::parse(col("Label"), "missing or not a string"))?;
            let Some(stream) = stream_of_label(label) else {
                if is_ignored_label(label) {
                    diag.skipped(path, "eye-tracking camera", 1);
                } else {
                    diag.skip_row(
                        col("Label"),
                        "unknown camera label",
                        format!("unknown camera label `{label}`; camera skipped"),
                    )?;
                }
                continue;
            };
            let name = c["Projection"]["Name"].as_str().unwrap_or("");
            let Some(kind) = model_of_name(name) else {
                diag.skip_row(
                    col("Projection.Name"),
                    "unsupported camera model",
                    format!("camera `{label}`: unsupported model `{name}`; camera skipped"),
                )?;
                continue;
            };
            let params = f64s(&c["Projection"]["Params"]).ok_or_else(|| {
                FormatError::parse(col("Projection.Params"), "missing or not a list of numbers")
            })?;
            let pose = online_pose(&c["T_Device_Camera"])
                .map_err(|d| FormatError::parse(col("T_Device_Camera"), d))?;
            let (w, h, radius, angle) = geometry(stream, &params);
            let cal = CameraCalibration::new(
                label,
                kind,
                params,
                w,
                h,
                radius,
                angle,
                pose,
                c["SerialNumber"].as_str().unwrap_or(""),
            )
            .map_err(|e| FormatError::parse(col("Projection.Params"), e.to_string()))?;
            cameras.push((stream, cal));
            cams_used += 1;
        }
        let t_ns = t_us.saturating_mul(1000);
        if let Some(prev) = out.last()
            && t_ns <= prev.t_ns
        {
            let at = at.clone().with_column("tracking_timestamp_us");
            if t_ns == prev.t_ns {
                diag.skip_row(
                    at,
                    "duplicate timestamp",
                    format!(
                        "timestamp {t_us} us repeats line {}; line skipped",
                        prev.line
                    ),
                )?;
                continue;
            }
            return Err(FormatError::Unsorted {
                at,
                detail: format!(
                    "timestamp {t_us} us is before {} us of line {}",
                    prev.t_ns / 1000,
                    prev.line
                ),
            });
        }
        out.push(OnlineCalibration {
            t_ns,
            line: line_no,
            cameras,
        });
    }
    let input = diag.input(path);
    input.rows += cams_read;
    input.used += cams_used;
    Ok(out)
}

/// `T_Device_Camera {Translation [x, y, z], UnitQuaternion [w, [x, y, z]]}` of MPS JSON.
fn online_pose(v: &Value) -> Result<Se3, String> {
    let t = f64s(&v["Translation"])
        .filter(|t| t.len() == 3)
        .ok_or("`Translation` is not 3 numbers")?;
    let q = v["UnitQuaternion"]
        .as_array()
        .ok_or("`UnitQuaternion` missing")?;
    let w = q
        .first()
        .and_then(f64_of)
        .ok_or("`UnitQuaternion[0]` (w) missing")?;
    let xyz = q
        .get(1)
        .and_then(f64s)
        .filter(|x| x.len() == 3)
        .ok_or("`UnitQuaternion[1]` is not [x, y, z]")?;
    se3_from_wxyz_t(w, xyz[0], xyz[1], xyz[2], [t[0], t[1], t[2]]).map_err(|e| e.to_string())
}

/// One camera of a `calibration.json`, with the folders the simulator says it wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationEntry {
    /// Stream name (`rgb`, `slam-left`, `slam-right`).
    pub stream: &'static str,
    /// The calibration.
    pub calibration: CameraCalibration,
    /// `image_folder`, when given.
    pub image_folder: Option<String>,
    /// `depth_folder`, when given.
    pub depth_folder: Option<String>,
    /// `instance_folder`, when given.
    pub instance_folder: Option<String>,
}

/// Reads egovox's simulator `calibration.json`: per camera `model`, `params`, `width`,
/// `height`, `valid_radius`, `max_solid_angle` and `T_device_camera` (quaternion w, x, y, z and
/// translation).
///
/// Accepted shapes: `{"cameras": [{"label": ..., ...}]}`, `{"cameras": {"camera-rgb": {...}}}`
/// or the same list or map at the top level. `T_device_camera` may be `{"q_wxyz"|"quaternion_wxyz"
/// |"qwxyz"|"rotation_wxyz"|"quaternion"|"q": [w,x,y,z], "t"|"translation"|"t_xyz": [x,y,z]}`
/// or a flat list `[qw, qx, qy, qz, tx, ty, tz]`. Optional `image_folder`, `depth_folder` and
/// `instance_folder` say where the stream's files are.
pub fn read_calibration_json(
    path: &Path,
    diag: &mut Diagnostics,
) -> Result<Vec<CalibrationEntry>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| {
        FormatError::parse(
            Location::line(path, e.line() as u64),
            format!("not JSON: {e}"),
        )
    })?;
    let root = v.get("cameras").unwrap_or(&v);
    let mut entries: Vec<(String, &Value)> = Vec::new();
    match root {
        Value::Array(list) => {
            for (i, c) in list.iter().enumerate() {
                let label = c
                    .get("label")
                    .or_else(|| c.get("name"))
                    .or_else(|| c.get("stream"))
                    .and_then(Value::as_str)
                    .ok_or_else(|| {
                        FormatError::parse(
                            Location::file(path).with_column(format!("cameras[{i}].label")),
                            "camera without a label",
                        )
                    })?;
                entries.push((label.to_string(), c));
            }
        }
        Value::Object(map) => {
            for (k, c) in map {
                if c.is_object() {
                    let label = c.get("label").and_then(Value::as_str).unwrap_or(k);
                    entries.push((label.to_string(), c));
                }
            }
        }
        _ => {
            return Err(FormatError::parse(
                Location::file(path).with_column("cameras"),
                "expected a list or an object of cameras",
            ));
        }
    }
    let mut out = Vec::new();
    for (label, c) in entries {
        diag.input(path).rows += 1;
        let at = Location::file(path).with_column(format!("cameras.{label}"));
        let Some(stream) = stream_of_label(&label) else {
            diag.skip_row(
                at,
                "unknown camera label",
                format!("unknown camera label `{label}`; camera skipped"),
            )?;
            continue;
        };
        let bad = |what: &str| FormatError::parse(at.clone(), what.to_string());
        let model = c
            .get("model")
            .and_then(Value::as_str)
            .ok_or_else(|| bad("`model` missing"))?;
        let kind =
            model_of_name(model).ok_or_else(|| bad(&format!("unsupported model `{model}`")))?;
        let params = c
            .get("params")
            .and_then(f64s)
            .ok_or_else(|| bad("`params` is not a list of numbers"))?;
        let size = |k: &str| {
            c.get(k)
                .and_then(Value::as_u64)
                .and_then(|x| u32::try_from(x).ok())
        };
        let (Some(w), Some(h)) = (size("width"), size("height")) else {
            return Err(bad("`width`/`height` missing"));
        };
        let tdc = c
            .get("T_device_camera")
            .or_else(|| c.get("t_device_camera"))
            .ok_or_else(|| bad("`T_device_camera` missing"))?;
        let pose = json_pose(tdc).map_err(|d| bad(&format!("`T_device_camera`: {d}")))?;
        let num = |k: &str| c.get(k).and_then(Value::as_f64).unwrap_or(0.0);
        let label_full = label_of_stream(stream).unwrap_or(stream);
        let cal = CameraCalibration::new(
            label_full,
            kind,
            params,
            w,
            h,
            num("valid_radius"),
            num("max_solid_angle"),
            pose,
            c.get("serial").and_then(Value::as_str).unwrap_or(""),
        )
        .map_err(|e| bad(&e.to_string()))?;
        diag.input(path).used += 1;
        let folder = |k: &str| c.get(k).and_then(Value::as_str).map(str::to_string);
        out.push(CalibrationEntry {
            stream,
            calibration: cal,
            image_folder: folder("image_folder"),
            depth_folder: folder("depth_folder"),
            instance_folder: folder("instance_folder"),
        });
    }
    Ok(out)
}

/// A pose stored as JSON: `{quaternion (w,x,y,z), translation}` under several key spellings,
/// or a flat `[qw, qx, qy, qz, tx, ty, tz]`.
fn json_pose(v: &Value) -> Result<Se3, String> {
    let (q, t) = if let Some(flat) = f64s(v) {
        if flat.len() != 7 {
            return Err(format!("a flat pose needs 7 numbers, got {}", flat.len()));
        }
        (flat[..4].to_vec(), flat[4..].to_vec())
    } else {
        let pick = |keys: &[&str]| keys.iter().find_map(|k| v.get(*k)).and_then(f64s);
        let q = pick(&[
            "q_wxyz",
            "quaternion_wxyz",
            "qwxyz",
            "rotation_wxyz",
            "quaternion",
            "q",
            "rotation",
        ])
        .ok_or("no quaternion (q_wxyz)")?;
        let t = pick(&["t", "translation", "t_xyz"]).ok_or("no translation (t)")?;
        (q, t)
    };
    if q.len() != 4 || t.len() != 3 {
        return Err("quaternion needs 4 numbers (w, x, y, z), translation 3".into());
    }
    se3_from_wxyz_t(q[0], q[1], q[2], q[3], [t[0], t[1], t[2]]).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ase_calibration_rescales_to_240() {
        let c = rescale_to(&ase_rgb_calibration(), 240, 240).unwrap();
        let s = 240.0 / 704.0;
        assert!((c.params[0] - 297.6375381033778 * s).abs() < 1e-12);
        assert!((c.params[1] - (s * (357.6599197217746 + 0.5) - 0.5)).abs() < 1e-12);
        assert_eq!((c.width, c.height), (240, 240));
        assert!(rescale_to(&ase_rgb_calibration(), 240, 200).is_err());
    }

    #[test]
    fn labels_and_models() {
        assert_eq!(stream_of_label("camera-slam-right"), Some("slam-right"));
        assert_eq!(stream_of_label("rgb"), Some("rgb"));
        assert_eq!(stream_of_label("camera-et-left"), None);
        assert_eq!(
            model_of_name("FisheyeRadTanThinPrism"),
            Some(CameraModelKind::Fisheye624)
        );
        assert_eq!(model_of_name("KANNALA_BRANDT_K3"), None);
    }
}
