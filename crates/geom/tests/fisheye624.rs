//! Golden vectors from projectaria_tools: every `*.json` in `$EGOVOX_VECTORS_DIR/fisheye624/`
//! (default `testdata/vectors/fisheye624/` in the repository).

use std::path::{Path, PathBuf};

use egovox_geom::{
    CameraCalibration, CameraModelKind, CameraTw, GeomError, Se3, se3_from_matrix3x4,
};
use nalgebra::{Vector2, Vector3};
use serde_json::Value;

const PROJECT_TOL_PX: f64 = 1e-6;
const UNPROJECT_TOL_RAD: f64 = 1e-9;

fn vectors_dir() -> PathBuf {
    let root = std::env::var_os("EGOVOX_VECTORS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../testdata/vectors"
            ))
        });
    root.join("fisheye624")
}

enum Case {
    Project {
        point: Vector3<f64>,
        pixel_no_checks: Vector2<f64>,
        pixel: Option<Vector2<f64>>,
    },
    Unproject {
        pixel: Vector2<f64>,
        ray: Option<Vector3<f64>>,
        ray_no_checks: Option<Vector3<f64>>,
    },
}

struct GoldenFile {
    name: String,
    calib: CameraCalibration,
    cases: Vec<Case>,
}

fn floats(v: &Value, what: &str, file: &Path) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("{what} is not an array in {}", file.display()))
        .iter()
        .map(|x| {
            x.as_f64()
                .unwrap_or_else(|| panic!("{what} has a non-number in {}", file.display()))
        })
        .collect()
}

fn vec2(v: &Value, what: &str, file: &Path) -> Option<Vector2<f64>> {
    if v.is_null() {
        return None;
    }
    let f = floats(v, what, file);
    assert_eq!(f.len(), 2, "{what} needs 2 values in {}", file.display());
    Some(Vector2::new(f[0], f[1]))
}

fn vec3(v: &Value, what: &str, file: &Path) -> Option<Vector3<f64>> {
    if v.is_null() {
        return None;
    }
    let f = floats(v, what, file);
    assert_eq!(f.len(), 3, "{what} needs 3 values in {}", file.display());
    Some(Vector3::new(f[0], f[1], f[2]))
}

fn parse_calibration(c: &Value, label: &str, file: &Path) -> CameraCalibration {
    let model = c["model"]
        .as_str()
        .unwrap_or_else(|| panic!("calibration.model missing in {}", file.display()));
    let kind =
        CameraModelKind::from_name(model).unwrap_or_else(|e| panic!("{e}: {}", file.display()));
    let dim = |k: &str| -> u32 {
        c[k].as_u64()
            .and_then(|v| u32::try_from(v).ok())
            .unwrap_or_else(|| panic!("calibration.{k} missing in {}", file.display()))
    };
    let opt = |k: &str| c[k].as_f64().unwrap_or(0.0);
    let rows = c["T_device_camera"]
        .as_array()
        .unwrap_or_else(|| panic!("T_device_camera missing in {}", file.display()));
    assert_eq!(
        rows.len(),
        3,
        "T_device_camera needs 3 rows in {}",
        file.display()
    );
    let mut m = [[0.0; 4]; 3];
    for (r, row) in rows.iter().enumerate() {
        let f = floats(row, "T_device_camera row", file);
        assert_eq!(
            f.len(),
            4,
            "T_device_camera rows need 4 values in {}",
            file.display()
        );
        m[r].copy_from_slice(&f);
    }
    let t_device_camera: Se3 =
        se3_from_matrix3x4(&m).unwrap_or_else(|e| panic!("{e}: {}", file.display()));
    CameraCalibration::new(
        label,
        kind,
        floats(&c["params"], "params", file),
        dim("width"),
        dim("height"),
        opt("valid_radius"),
        opt("max_solid_angle"),
        t_device_camera,
        "",
    )
    .unwrap_or_else(|e| panic!("{e}: {}", file.display()))
}

fn load_all() -> Vec<GoldenFile> {
    let dir = vectors_dir();
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot list golden vectors ({e}): {}", dir.display()))
        .map(|e| {
            e.unwrap_or_else(|e| panic!("{e}: {}", dir.display()))
                .path()
        })
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    assert!(
        !paths.is_empty(),
        "no *.json golden vectors in {}",
        dir.display()
    );
    paths
        .iter()
        .map(|path| {
            let text =
                std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{e}: {}", path.display()));
            let doc: Value =
                serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {}", path.display()));
            let name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let calib = parse_calibration(&doc["calibration"], &name, path);
            let cases = doc["cases"]
                .as_array()
                .unwrap_or_else(|| panic!("cases missing in {}", path.display()))
                .iter()
                .map(|c| match c["kind"].as_str() {
                    Some("project") => Case::Project {
                        point: vec3(&c["point"], "point", path)
                            .unwrap_or_else(|| panic!("null point in {}", path.display())),
                        pixel_no_checks: vec2(&c["pixel_no_checks"], "pixel_no_checks", path)
                            .unwrap_or_else(|| {
                                panic!("null pixel_no_checks in {}", path.display())
                            }),
                        pixel: vec2(&c["pixel"], "pixel", path),
                    },
                    Some("unproject") => Case::Unproject {
                        pixel: vec2(&c["pixel"], "pixel", path)
                            .unwrap_or_else(|| panic!("null pixel in {}", path.display())),
                        ray: vec3(&c["ray"], "ray", path),
                        ray_no_checks: vec3(&c["ray_no_checks"], "ray_no_checks", path),
                    },
                    other => panic!("unknown case kind {other:?} in {}", path.display()),
                })
                .collect::<Vec<_>>();
            assert!(!cases.is_empty(), "no cases in {}", path.display());
            GoldenFile { name, calib, cases }
        })
        .collect()
}

fn px_err(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    (a - b).amax()
}

fn ray_angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

#[test]
fn fisheye624_project_matches_golden() {
    for g in load_all() {
        let (mut n, mut max_nc, mut max_checked) = (0, 0.0f64, 0.0f64);
        for case in &g.cases {
            let Case::Project {
                point,
                pixel_no_checks,
                pixel,
            } = case
            else {
                continue;
            };
            n += 1;
            let got = g.calib.project_no_checks(point);
            let e = px_err(&got, pixel_no_checks);
            assert!(
                e <= PROJECT_TOL_PX,
                "{}: project_no_checks({point:?}) = {got:?}, golden {pixel_no_checks:?}",
                g.name
            );
            max_nc = max_nc.max(e);
            match (g.calib.project(point), pixel) {
                (None, None) => {}
                (Some(a), Some(b)) => {
                    let e = px_err(&a, b);
                    assert!(
                        e <= PROJECT_TOL_PX,
                        "{}: project({point:?}) = {a:?}, golden {b:?}",
                        g.name
                    );
                    max_checked = max_checked.max(e);
                }
                (a, b) => panic!("{}: project({point:?}) = {a:?}, golden {b:?}", g.name),
            }
        }
        eprintln!(
            "{}: {n} project cases, max |px err| no_checks {max_nc:.3e}, checked {max_checked:.3e}",
            g.name
        );
    }
}

#[test]
fn fisheye624_unproject_matches_golden() {
    for g in load_all() {
        let (mut n, mut skipped, mut max_nc, mut max_checked) = (0, 0, 0.0f64, 0.0f64);
        for case in &g.cases {
            let Case::Unproject {
                pixel,
                ray,
                ray_no_checks,
            } = case
            else {
                continue;
            };
            n += 1;
            let got = g.calib.unproject_no_checks(pixel);
            assert_eq!(got.z, 1.0, "{}: rays have z = 1", g.name);
            match ray_no_checks {
                Some(r) => {
                    let e = ray_angle(&got, r);
                    assert!(
                        e <= UNPROJECT_TOL_RAD,
                        "{}: unproject_no_checks({pixel:?}) = {got:?}, golden {r:?}",
                        g.name
                    );
                    max_nc = max_nc.max(e);
                }
                // The reference gave no ray; nothing to compare.
                None => skipped += 1,
            }
            match (g.calib.unproject(pixel), ray) {
                (None, None) => {}
                (Some(a), Some(b)) => {
                    let e = ray_angle(&a, b);
                    assert!(
                        e <= UNPROJECT_TOL_RAD,
                        "{}: unproject({pixel:?}) = {a:?}, golden {b:?}",
                        g.name
                    );
                    max_checked = max_checked.max(e);
                }
                (a, b) => panic!("{}: unproject({pixel:?}) = {a:?}, golden {b:?}", g.name),
            }
        }
        eprintln!(
            "{}: {n} unproject cases ({skipped} without a no-checks ray), max angle err no_checks {max_nc:.3e} rad, checked {max_checked:.3e} rad",
            g.name
        );
    }
}

#[test]
fn fisheye624_validity_matches_golden() {
    for g in load_all() {
        let (mut valid, mut invalid, mut mismatches) = (0, 0, Vec::new());
        for case in &g.cases {
            let (golden, ours, what) = match case {
                Case::Project { point, pixel, .. } => (
                    pixel.is_some(),
                    g.calib.project(point).is_some(),
                    format!("project {point:?}"),
                ),
                Case::Unproject { pixel, ray, .. } => (
                    ray.is_some(),
                    g.calib.unproject(pixel).is_some(),
                    format!("unproject {pixel:?}"),
                ),
            };
            if golden {
                valid += 1;
            } else {
                invalid += 1;
            }
            if golden != ours {
                mismatches.push(format!("{what}: golden valid={golden}, ours {ours}"));
            }
        }
        eprintln!(
            "{}: {} cases, {valid} valid, {invalid} invalid, {} verdict mismatches",
            g.name,
            g.cases.len(),
            mismatches.len()
        );
        assert!(mismatches.is_empty(), "{}: {mismatches:#?}", g.name);
    }
}

#[test]
fn fisheye624_project_f32_agrees_with_f64() {
    for g in load_all() {
        let mut max_e = 0.0f64;
        for case in &g.cases {
            let Case::Project { point, pixel, .. } = case else {
                continue;
            };
            let p = [point.x as f32, point.y as f32, point.z as f32];
            match (g.calib.project_f32(p), pixel) {
                (Some(a), Some(b)) => {
                    let e = (f64::from(a[0]) - b.x)
                        .abs()
                        .max((f64::from(a[1]) - b.y).abs());
                    assert!(
                        e < 1e-2,
                        "{}: project_f32({p:?}) = {a:?}, golden {b:?}",
                        g.name
                    );
                    max_e = max_e.max(e);
                }
                (None, None) => {}
                (a, b) => panic!("{}: project_f32({p:?}) = {a:?}, golden {b:?}", g.name),
            }
        }
        eprintln!("{}: max |px err| f32 {max_e:.3e}", g.name);
    }
}

#[test]
fn fisheye624_unproject_inverts_project() {
    for g in load_all() {
        let mut max_e = 0.0f64;
        for case in &g.cases {
            let Case::Project {
                point,
                pixel: Some(px),
                ..
            } = case
            else {
                continue;
            };
            let ray = g
                .calib
                .unproject(px)
                .unwrap_or_else(|| panic!("{}: valid pixel {px:?} does not unproject", g.name));
            let e = ray_angle(&ray, point);
            assert!(
                e < 1e-9,
                "{}: round trip of {point:?} is off by {e} rad",
                g.name
            );
            max_e = max_e.max(e);
        }
        eprintln!("{}: max round-trip angle {max_e:.3e} rad", g.name);
    }
}

#[test]
fn fisheye624_rescale_reproduces_adt_rgb_240() {
    let all = load_all();
    let find = |name: &str| {
        all.iter()
            .find(|g| g.name == name)
            .unwrap_or_else(|| panic!("golden file {name}.json not in {}", vectors_dir().display()))
    };
    let full = &find("adt_camera_rgb").calib;
    let small = &find("adt_camera_rgb_240").calib;
    let s = 240.0 / f64::from(full.width);
    let r = full.rescale(s);
    assert_eq!((r.width, r.height), (small.width, small.height));
    assert_eq!(r.params.len(), small.params.len());
    let mut max_rel = 0.0f64;
    for (i, (a, b)) in r.params.iter().zip(&small.params).enumerate() {
        let rel = (a - b).abs() / b.abs().max(1.0);
        assert!(rel < 1e-12, "param {i}: rescaled {a}, golden {b}");
        max_rel = max_rel.max(rel);
    }
    assert!((r.valid_radius - small.valid_radius).abs() < 1e-12);
    assert_eq!(r.max_solid_angle, small.max_solid_angle);
    assert!((r.principal_point() - small.principal_point()).amax() < 1e-12);
    assert_eq!(full.try_rescale(s).as_ref(), Ok(&r));
    assert!(full.try_rescale(0.0).is_err());
    assert!(full.try_rescale(f64::NAN).is_err());
    eprintln!("adt_camera_rgb rescaled by 240/1408: max relative param error {max_rel:.3e}");
}

#[test]
fn fisheye624_wrong_param_count_is_an_error() {
    let e = CameraCalibration::new(
        "camera-rgb",
        CameraModelKind::Fisheye624,
        vec![300.0; 14],
        704,
        704,
        0.0,
        0.0,
        Se3::identity(),
        "",
    )
    .unwrap_err();
    assert!(matches!(
        e,
        GeomError::ParamCount {
            expected: 15,
            got: 14,
            ..
        }
    ));
    let msg = e.to_string();
    assert!(
        msg.contains("15") && msg.contains("14") && msg.contains("camera-rgb"),
        "{msg}"
    );
    let e = CameraCalibration::new(
        "slam",
        CameraModelKind::Linear,
        vec![1.0; 15],
        640,
        480,
        0.0,
        0.0,
        Se3::identity(),
        "",
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "camera 'slam': Linear expects 4 parameters, got 15"
    );
}

#[test]
fn fisheye624_rejects_bad_calibrations() {
    let mk = |params: Vec<f64>, w: u32, r: f64| {
        CameraCalibration::new(
            "cam",
            CameraModelKind::Linear,
            params,
            w,
            480,
            r,
            0.0,
            Se3::identity(),
            "",
        )
    };
    assert!(mk(vec![100.0, 100.0, 320.0, 240.0], 640, 0.0).is_ok());
    let e = mk(vec![100.0, -1.0, 320.0, 240.0], 640, 0.0).unwrap_err();
    assert!(
        matches!(e, GeomError::NonPositiveFocal { value, .. } if value == -1.0),
        "{e}"
    );
    let e = mk(vec![100.0, 100.0, f64::NAN, 240.0], 640, 0.0).unwrap_err();
    assert!(e.to_string().contains("parameter 2"), "{e}");
    let e = mk(vec![100.0, 100.0, 320.0, 240.0], 0, 0.0).unwrap_err();
    assert!(e.to_string().contains("0x480"), "{e}");
    let e = mk(vec![100.0, 100.0, 320.0, 240.0], 640, -3.0).unwrap_err();
    assert!(e.to_string().contains("valid_radius"), "{e}");
    assert!(CameraModelKind::from_name("KANNALA").is_err());
    assert_eq!(
        CameraModelKind::from_name("fisheye624"),
        Ok(CameraModelKind::Fisheye624)
    );
}

/// efm3d's CameraTW projection (with the reference's guards, as the lifter uses it) is the same
/// Fisheye624 model: it reproduces the golden pixels, and its validity rule (pixel in
/// [0, W-1] x [0, H-1], strictly inside the radius, z > 0) accepts no pixel projectaria_tools
/// rejects for being outside the image or the radius.
#[test]
fn camera_tw_projection_matches_golden() {
    let mut files = 0;
    for g in load_all() {
        if g.calib.kind != CameraModelKind::Fisheye624 {
            continue;
        }
        files += 1;
        let stream =
            egovox_geom::Stream::from_label(&g.calib.label).unwrap_or(egovox_geom::Stream::Rgb);
        let cam = CameraTw::from_calibration(&g.calib, stream).unwrap();
        let (mut n, mut max_e, mut valid) = (0, 0.0f64, 0);
        for case in &g.cases {
            let Case::Project {
                point,
                pixel_no_checks,
                ..
            } = case
            else {
                continue;
            };
            n += 1;
            let [u, v] = cam.project(point);
            let e = px_err(&Vector2::new(u, v), pixel_no_checks);
            assert!(
                e <= PROJECT_TOL_PX,
                "{}: CameraTw::project({point:?}) = [{u}, {v}], golden {pixel_no_checks:?}",
                g.name
            );
            max_e = max_e.max(e);
            if cam.is_valid([u, v], point.z) {
                valid += 1;
                assert!(
                    g.calib.is_pixel_valid(&Vector2::new(u, v)),
                    "{}: {point:?} -> [{u}, {v}] valid for the reference, not for projectaria_tools",
                    g.name
                );
            }
        }
        assert!(valid > 0, "{}: no case inside the image", g.name);
        eprintln!(
            "{}: {n} CameraTw cases ({valid} valid), max |px err| {max_e:.3e}",
            g.name
        );
    }
    assert!(files >= 4, "only {files} Fisheye624 golden files");
    let linear = load_all()
        .into_iter()
        .find(|g| g.calib.kind == CameraModelKind::Linear)
        .expect("a Linear golden file");
    let err = CameraTw::from_calibration(&linear.calib, egovox_geom::Stream::Rgb).unwrap_err();
    assert!(
        err.to_string().contains("needs a FISHEYE624 calibration"),
        "{err}"
    );
}
