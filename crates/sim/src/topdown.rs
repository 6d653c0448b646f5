//! A top-down floor plan of a scene folder as a PNG: walls, doors, windows, GT boxes by class,
//! the walked trajectory and the well-constrained semi-dense points. For docs and eyeballing.

use std::io::Read;
use std::path::Path;

use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::SimError;
use crate::taxonomy::ASE_CLASS_NAMES;

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<[u8; 3]>,
    x0: f64,
    y1: f64,
    scale: f64,
}

impl Canvas {
    fn to_px(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0) * self.scale, (self.y1 - y) * self.scale)
    }

    fn dot(&mut self, x: f64, y: f64, r: f64, c: [u8; 3], alpha: f32) {
        let (cx, cy) = self.to_px(x, y);
        let (i0, i1) = (
            (cx - r).floor().max(0.0) as usize,
            (cx + r).ceil().max(0.0) as usize,
        );
        let (j0, j1) = (
            (cy - r).floor().max(0.0) as usize,
            (cy + r).ceil().max(0.0) as usize,
        );
        for j in j0..=j1.min(self.h.saturating_sub(1)) {
            for i in i0..=i1.min(self.w.saturating_sub(1)) {
                let (dx, dy) = (i as f64 + 0.5 - cx, j as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    let p = &mut self.px[j * self.w + i];
                    for k in 0..3 {
                        p[k] = (f32::from(p[k]) * (1.0 - alpha) + f32::from(c[k]) * alpha) as u8;
                    }
                }
            }
        }
    }

    fn line(&mut self, a: [f64; 2], b: [f64; 2], width_px: f64, c: [u8; 3]) {
        let len_px = (b[0] - a[0]).hypot(b[1] - a[1]) * self.scale;
        let n = (len_px * 2.0).ceil().max(1.0) as usize;
        for s in 0..=n {
            let t = s as f64 / n as f64;
            self.dot(
                a[0] + (b[0] - a[0]) * t,
                a[1] + (b[1] - a[1]) * t,
                width_px / 2.0,
                c,
                1.0,
            );
        }
    }
}

fn read_text(what: &'static str, path: &Path) -> Result<String, SimError> {
    std::fs::read_to_string(path).map_err(|e| SimError::read(what, path, e))
}

/// Values of `key=value` fields of a SceneScript line.
fn field(line: &str, key: &str) -> Option<f64> {
    line.split(',').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k.trim() == key).then(|| v.trim().parse().ok()).flatten()
    })
}

fn csv_rows(
    what: &'static str,
    path: &Path,
    text: &str,
) -> Result<(Vec<String>, Vec<Vec<String>>), SimError> {
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .ok_or_else(|| SimError::parse(what, 1, "empty file", path))?
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    Ok((header, rows))
}

fn column(
    what: &'static str,
    path: &Path,
    header: &[String],
    name: &str,
) -> Result<usize, SimError> {
    header
        .iter()
        .position(|h| h == name)
        .ok_or_else(|| SimError::parse(what, 1, format!("no column {name}"), path))
}

fn num(
    what: &'static str,
    path: &Path,
    row: &[String],
    col: usize,
    line: usize,
) -> Result<f64, SimError> {
    row.get(col)
        .and_then(|v| v.trim().parse().ok())
        .ok_or_else(|| SimError::parse(what, line, format!("column {col} is not a number"), path))
}

/// A distinct colour per ASE class.
fn class_color(name: &str) -> [u8; 3] {
    let id = ASE_CLASS_NAMES.iter().position(|&n| n == name).unwrap_or(0) as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(crate::noise::mix64(id + 11));
    let c = crate::furniture::random_color(&mut rng, 0.8, 0.85);
    [
        (c[0] * 255.0) as u8,
        (c[1] * 255.0) as u8,
        (c[2] * 255.0) as u8,
    ]
}

/// Renders the floor plan of the scene folder `scene_dir` into the PNG `png_path`.
///
/// Reads `ase_scene_language.txt`, `gt_scene_obbs.csv`, `trajectory.csv` and
/// `semidense_points.csv.gz` (points with dist_std <= 5 cm are drawn).
pub fn render_top_down(scene_dir: &Path, png_path: &Path) -> Result<(), SimError> {
    let lang_path = scene_dir.join("ase_scene_language.txt");
    let lang = read_text("ase_scene_language.txt", &lang_path)?;
    let mut walls = Vec::new();
    let mut doors = Vec::new();
    let mut windows = Vec::new();
    for (ln, line) in lang.lines().enumerate() {
        let cmd = line.split(',').next().unwrap_or("").trim();
        let get = |k: &str| {
            field(line, k).ok_or_else(|| {
                SimError::parse(
                    "ase_scene_language.txt",
                    ln + 1,
                    format!("missing {k}"),
                    &lang_path,
                )
            })
        };
        match cmd {
            "make_wall" => walls.push((
                get("id")? as i64,
                [get("a_x")?, get("a_y")?],
                [get("b_x")?, get("b_y")?],
                get("thickness")?,
            )),
            "make_door" => doors.push((
                get("wall0_id")? as i64,
                [get("position_x")?, get("position_y")?],
                get("width")?,
            )),
            "make_window" => windows.push((
                get("wall0_id")? as i64,
                [get("position_x")?, get("position_y")?],
                get("width")?,
            )),
            _ => {}
        }
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for w in &walls {
        for p in [w.1, w.2] {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    if !lo[0].is_finite() {
        return Err(SimError::parse(
            "ase_scene_language.txt",
            1,
            "no walls",
            &lang_path,
        ));
    }
    let margin = 0.5;
    let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]) + 2.0 * margin;
    let scale = (1600.0 / extent).min(100.0);
    let w = ((hi[0] - lo[0] + 2.0 * margin) * scale).ceil() as usize;
    let h = ((hi[1] - lo[1] + 2.0 * margin) * scale).ceil() as usize;
    let mut cv = Canvas {
        w,
        h,
        px: vec![[255, 255, 255]; w * h],
        x0: lo[0] - margin,
        y1: hi[1] + margin,
        scale,
    };

    // Points first (background).
    let pts_path = scene_dir.join("semidense_points.csv.gz");
    if pts_path.exists() {
        let f = std::fs::File::open(&pts_path)
            .map_err(|e| SimError::read("semidense_points.csv.gz", &pts_path, e))?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(f)
            .read_to_string(&mut text)
            .map_err(|e| SimError::read("semidense_points.csv.gz", &pts_path, e))?;
        let what = "semidense_points.csv.gz";
        let (header, rows) = csv_rows(what, &pts_path, &text)?;
        let (cx, cy, cd) = (
            column(what, &pts_path, &header, "px_world")?,
            column(what, &pts_path, &header, "py_world")?,
            column(what, &pts_path, &header, "dist_std")?,
        );
        for (k, r) in rows.iter().enumerate() {
            if num(what, &pts_path, r, cd, k + 2)? <= 0.05 {
                cv.dot(
                    num(what, &pts_path, r, cx, k + 2)?,
                    num(what, &pts_path, r, cy, k + 2)?,
                    0.8,
                    [90, 110, 160],
                    0.5,
                );
            }
        }
    }
    let wall_dir = |id: i64| -> [f64; 2] {
        walls
            .iter()
            .find(|w| w.0 == id)
            .map(|w| {
                let d = [w.2[0] - w.1[0], w.2[1] - w.1[1]];
                let n = d[0].hypot(d[1]).max(1e-9);
                [d[0] / n, d[1] / n]
            })
            .unwrap_or([1.0, 0.0])
    };
    for wl in &walls {
        cv.line(wl.1, wl.2, (wl.3 * scale).max(2.0), [20, 20, 20]);
    }
    for (wall, c, width) in &doors {
        let d = wall_dir(*wall);
        let a = [c[0] - d[0] * width / 2.0, c[1] - d[1] * width / 2.0];
        let b = [c[0] + d[0] * width / 2.0, c[1] + d[1] * width / 2.0];
        cv.line(a, b, (0.1 * scale).max(2.0) + 2.0, [255, 255, 255]);
        cv.line(a, b, 2.0, [170, 110, 40]);
    }
    for (wall, c, width) in &windows {
        let d = wall_dir(*wall);
        let a = [c[0] - d[0] * width / 2.0, c[1] - d[1] * width / 2.0];
        let b = [c[0] + d[0] * width / 2.0, c[1] + d[1] * width / 2.0];
        cv.line(a, b, (0.1 * scale).max(2.0), [60, 200, 230]);
    }

    let obb_path = scene_dir.join("gt_scene_obbs.csv");
    let what = "gt_scene_obbs.csv";
    let text = read_text(what, &obb_path)?;
    let (header, rows) = csv_rows(what, &obb_path, &text)?;
    let cols: Vec<usize> = [
        "tx_world_object",
        "ty_world_object",
        "qw_world_object",
        "qz_world_object",
        "scale_x",
        "scale_y",
    ]
    .iter()
    .map(|c| column(what, &obb_path, &header, c))
    .collect::<Result<_, _>>()?;
    let name_col = column(what, &obb_path, &header, "name")?;
    for (k, r) in rows.iter().enumerate() {
        let v: Vec<f64> = cols
            .iter()
            .map(|&c| num(what, &obb_path, r, c, k + 2))
            .collect::<Result<_, _>>()?;
        // Boxes are yaw-only: yaw = 2 atan2(qz, qw).
        let yaw = 2.0 * v[3].atan2(v[2]);
        let (c, s) = (yaw.cos(), yaw.sin());
        let corner = |sx: f64, sy: f64| {
            let (x, y) = (sx * v[4] / 2.0, sy * v[5] / 2.0);
            [v[0] + c * x - s * y, v[1] + s * x + c * y]
        };
        let pts = [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ];
        let col = class_color(r.get(name_col).map_or("", String::as_str));
        for e in 0..4 {
            cv.line(pts[e], pts[(e + 1) % 4], 2.0, col);
        }
        // Mark the front (+y) edge.
        cv.line(pts[2], pts[3], 4.0, col);
    }

    let traj_path = scene_dir.join("trajectory.csv");
    let what = "trajectory.csv";
    let text = read_text(what, &traj_path)?;
    let (header, rows) = csv_rows(what, &traj_path, &text)?;
    let (tx, ty) = (
        column(what, &traj_path, &header, "tx_world_device")?,
        column(what, &traj_path, &header, "ty_world_device")?,
    );
    let mut prev: Option<[f64; 2]> = None;
    for (k, r) in rows.iter().enumerate() {
        let p = [
            num(what, &traj_path, r, tx, k + 2)?,
            num(what, &traj_path, r, ty, k + 2)?,
        ];
        if let Some(q) = prev {
            cv.line(q, p, 2.0, [220, 30, 30]);
        } else {
            cv.dot(p[0], p[1], 6.0, [30, 170, 30], 1.0);
        }
        prev = Some(p);
    }
    if let Some(p) = prev {
        cv.dot(p[0], p[1], 5.0, [220, 30, 30], 1.0);
    }

    let bytes: Vec<u8> = cv.px.iter().flatten().copied().collect();
    let mut buf = Vec::new();
    PngEncoder::new(&mut buf)
        .write_image(&bytes, w as u32, h as u32, ExtendedColorType::Rgb8)
        .map_err(|e| SimError::Encode {
            what: "top-down PNG",
            message: e.to_string(),
            path: png_path.to_owned(),
        })?;
    std::fs::write(png_path, buf).map_err(|e| SimError::write("top-down PNG", png_path, e))
}
