//! Shared helpers of the simulator's integration tests: one simulated fixture scene, and
//! independent readers (PLY, CSV, calibration JSON) plus a triangle BVH for ray casts and
//! point-to-mesh distances.

#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use egovox_geom::{CameraCalibration, CameraModelKind, Se3, se3_from_wxyz_t};
use egovox_sim::{SimConfig, SimOutput, simulate};
use nalgebra::{Vector2, Vector3};

/// Seed of the shared fixture scene (3 rooms).
pub const FIXTURE_SEED: u64 = 8;
/// Length of the fixture sequence (s).
pub const FIXTURE_SECONDS: f64 = 1.5;

/// The fixture: simulated once per test process into its own folder of the target's temp dir
/// (nextest runs every test in its own process, so a shared folder would be written concurrently).
pub fn fixture() -> &'static (PathBuf, SimOutput) {
    static FIXTURE: OnceLock<(PathBuf, SimOutput)> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("sim_fixture_{FIXTURE_SEED}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cfg = SimConfig::new(FIXTURE_SEED, FIXTURE_SECONDS);
        cfg.threads = 2;
        let out = simulate(&cfg, &dir).expect("fixture simulation");
        (dir, out)
    })
}

/// Triangles of a binary little-endian PLY with float x, y, z vertices and uchar/int faces.
pub fn read_ply_triangles(path: &Path) -> Vec<[Vector3<f64>; 3]> {
    let bytes = std::fs::read(path).expect("read ply");
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("ply header end")
        + 11;
    let header = std::str::from_utf8(&bytes[..end]).expect("ascii header");
    assert!(header.contains("format binary_little_endian 1.0"));
    let count = |name: &str| -> usize {
        header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("element {name} ")))
            .expect("element count")
            .trim()
            .parse()
            .expect("count")
    };
    let (nv, nf) = (count("vertex"), count("face"));
    let mut off = end;
    let f32_at = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
    let mut verts = Vec::with_capacity(nv);
    for _ in 0..nv {
        verts.push(Vector3::new(
            f64::from(f32_at(off)),
            f64::from(f32_at(off + 4)),
            f64::from(f32_at(off + 8)),
        ));
        off += 12;
    }
    let mut tris = Vec::with_capacity(nf);
    for _ in 0..nf {
        assert_eq!(bytes[off], 3, "triangles only");
        let idx = |k: usize| {
            i32::from_le_bytes(bytes[off + 1 + 4 * k..off + 5 + 4 * k].try_into().unwrap()) as usize
        };
        tris.push([verts[idx(0)], verts[idx(1)], verts[idx(2)]]);
        off += 13;
    }
    assert_eq!(off, bytes.len());
    tris
}

/// Rows of a CSV text as (header, rows of fields).
pub fn read_csv(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .filter(|l| !l.is_empty())
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

/// A gzip file as text.
pub fn read_gz(path: &Path) -> String {
    let mut s = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(path).expect("open gz"))
        .read_to_string(&mut s)
        .expect("gunzip");
    s
}

/// Index of a named column.
pub fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

/// Device poses from trajectory.csv (MPS columns, quaternion x, y, z, w).
pub fn read_trajectory(dir: &Path) -> Vec<Se3> {
    let text = std::fs::read_to_string(dir.join("trajectory.csv")).expect("trajectory");
    let (h, rows) = read_csv(&text);
    let c: Vec<usize> = [
        "qw_world_device",
        "qx_world_device",
        "qy_world_device",
        "qz_world_device",
        "tx_world_device",
        "ty_world_device",
        "tz_world_device",
    ]
    .iter()
    .map(|n| col(&h, n))
    .collect();
    rows.iter()
        .map(|r| {
            let v: Vec<f64> = c.iter().map(|&k| r[k].parse().unwrap()).collect();
            se3_from_wxyz_t(v[0], v[1], v[2], v[3], [v[4], v[5], v[6]]).unwrap()
        })
        .collect()
}

/// The three cameras of calibration.json with their depth and instance folders.
pub fn read_calibrations(dir: &Path) -> Vec<(CameraCalibration, String, String)> {
    let text = std::fs::read_to_string(dir.join("calibration.json")).expect("calibration");
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["cameras"]
        .as_array()
        .expect("cameras")
        .iter()
        .map(|c| {
            let f = |k: &str| c[k].as_f64().unwrap();
            let q: Vec<f64> = c["T_device_camera"]["q_wxyz"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let t: Vec<f64> = c["T_device_camera"]["t"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let cal = CameraCalibration::new(
                c["label"].as_str().unwrap(),
                CameraModelKind::from_name(c["model"].as_str().unwrap()).unwrap(),
                c["params"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect(),
                c["width"].as_u64().unwrap() as u32,
                c["height"].as_u64().unwrap() as u32,
                f("valid_radius"),
                f("max_solid_angle"),
                se3_from_wxyz_t(q[0], q[1], q[2], q[3], [t[0], t[1], t[2]]).unwrap(),
                c["serial"].as_str().unwrap(),
            )
            .unwrap();
            (
                cal,
                c["depth_folder"].as_str().unwrap().to_owned(),
                c["instance_folder"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

/// A 16-bit grey PNG as values.
pub fn read_png_u16(path: &Path) -> (usize, usize, Vec<u16>) {
    let img = image::open(path).expect("png").into_luma16();
    let (w, h) = img.dimensions();
    (w as usize, h as usize, img.into_raw())
}

/// Unit camera ray of a pixel when the pixel is valid and inside the visible cone.
pub fn camera_ray(cal: &CameraCalibration, u: usize, v: usize) -> Option<Vector3<f64>> {
    let ray = cal.unproject(&Vector2::new(u as f64, v as f64))?;
    cal.is_in_visible_cone(&ray).then(|| ray.normalize())
}

type V3 = [f64; 3];

#[inline]
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
fn mul(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: V3,
    hi: V3,
    children: Option<(usize, usize)>,
    start: usize,
    count: usize,
}

/// A triangle BVH (median split) for nearest-hit ray casts and nearest-point distances; plain
/// f64 arrays so that it stays quick in unoptimised test builds.
pub struct TriangleBvh {
    tris: Vec<[V3; 3]>,
    nodes: Vec<Node>,
}

impl TriangleBvh {
    /// Builds the hierarchy.
    pub fn new(tris: Vec<[Vector3<f64>; 3]>) -> Self {
        let mut tris: Vec<[V3; 3]> = tris
            .iter()
            .map(|t| [t[0].into(), t[1].into(), t[2].into()])
            .collect();
        let mut nodes = Vec::new();
        let n = tris.len();
        build(&mut tris, 0, n, &mut nodes);
        Self { tris, nodes }
    }

    /// Nearest hit distance along a unit ray (Moller-Trumbore, both sides).
    pub fn cast(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let (o, d): (V3, V3) = ((*o).into(), (*d).into());
        let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        let mut best = f64::INFINITY;
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let n = &self.nodes[ni];
            if !ray_box(o, inv, n.lo, n.hi, best) {
                continue;
            }
            match n.children {
                Some((l, r)) => {
                    stack.push(l);
                    stack.push(r);
                }
                None => {
                    for t in &self.tris[n.start..n.start + n.count] {
                        if let Some(t) = moller_trumbore(o, d, t)
                            && t > 1e-4
                            && t < best
                        {
                            best = t;
                        }
                    }
                }
            }
        }
        best.is_finite().then_some(best)
    }

    /// Distance from a point to the nearest triangle.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        let p: V3 = (*p).into();
        let mut best = f64::INFINITY;
        let mut stack = vec![0usize];
        while let Some(ni) = stack.pop() {
            let n = &self.nodes[ni];
            let gap: V3 = std::array::from_fn(|k| (n.lo[k] - p[k]).max(p[k] - n.hi[k]).max(0.0));
            if norm(gap) >= best {
                continue;
            }
            match n.children {
                Some((l, r)) => {
                    stack.push(l);
                    stack.push(r);
                }
                None => {
                    for t in &self.tris[n.start..n.start + n.count] {
                        best = best.min(norm(sub(closest_on_triangle(p, t), p)));
                    }
                }
            }
        }
        best
    }
}

fn build(tris: &mut [[V3; 3]], start: usize, end: usize, nodes: &mut Vec<Node>) -> usize {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for t in &tris[start..end] {
        for v in t {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
    }
    let id = nodes.len();
    nodes.push(Node {
        lo,
        hi,
        children: None,
        start,
        count: end - start,
    });
    if end - start <= 4 {
        return id;
    }
    let ext = sub(hi, lo);
    let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] {
        0
    } else if ext[1] >= ext[2] {
        1
    } else {
        2
    };
    let c = |t: &[V3; 3]| t[0][axis] + t[1][axis] + t[2][axis];
    tris[start..end].sort_by(|a, b| c(a).total_cmp(&c(b)));
    let mid = (start + end) / 2;
    let l = build(tris, start, mid, nodes);
    let r = build(tris, mid, end, nodes);
    nodes[id].children = Some((l, r));
    id
}

fn ray_box(o: V3, inv: V3, lo: V3, hi: V3, t_max: f64) -> bool {
    let mut t0: f64 = 0.0;
    let mut t1 = t_max;
    for k in 0..3 {
        let a = (lo[k] - 1e-9 - o[k]) * inv[k];
        let b = (hi[k] + 1e-9 - o[k]) * inv[k];
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        if a > t0 {
            t0 = a;
        }
        if b < t1 {
            t1 = b;
        }
    }
    t0 <= t1
}

fn moller_trumbore(o: V3, d: V3, t: &[V3; 3]) -> Option<f64> {
    let e1 = sub(t[1], t[0]);
    let e2 = sub(t[2], t[0]);
    let p = cross(d, e2);
    let det = dot(e1, p);
    if det.abs() < 1e-14 {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub(o, t[0]);
    let u = dot(s, p) * inv;
    if !(-1e-9..=1.0 + 1e-9).contains(&u) {
        return None;
    }
    let q = cross(s, e1);
    let v = dot(d, q) * inv;
    if v < -1e-9 || u + v > 1.0 + 1e-9 {
        return None;
    }
    Some(dot(e2, q) * inv)
}

/// Closest point of a triangle to `p` (Voronoi regions of vertices, edges and face).
fn closest_on_triangle(p: V3, t: &[V3; 3]) -> V3 {
    let (a, b, c) = (t[0], t[1], t[2]);
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return add(a, mul(ab, d1 / (d1 - d3)));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return add(a, mul(ac, d2 / (d2 - d6)));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return add(b, mul(sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6))));
    }
    let denom = 1.0 / (va + vb + vc);
    add(a, add(mul(ab, vb * denom), mul(ac, vc * denom)))
}
