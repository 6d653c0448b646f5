//! Timings of the scene-state hot paths on synthetic inputs, as a printable table, and the
//! export of the same inputs (NumPy `.npy` + JSON) for the Open3D / scikit-image reference script
//! `crates/scene/scripts/scene_bench_ref.py`.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;
use std::time::Instant;

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use egovox_geom::{CameraCalibration, CameraModelKind, Obb, Se3, VoxelGridSpec, aria};

use crate::error::SceneError;
use crate::grid::BlockGrid;
use crate::mcubes::{Inside, McParams, marching_cubes};
use crate::occupancy::{OccupancyConfig, OccupancyFusion, OccupancyVoxel};
use crate::synth::{BoxRoom, evl_voxel_frame};
use crate::tracker::{Detection, ObbTracker, TrackerConfig};
use crate::tsdf::{CameraRays, DepthKind, TsdfConfig, TsdfFusion, TsdfVoxel};

/// Frames in the TSDF benchmark sequence.
pub const BENCH_FRAMES: usize = 30;
/// Side of the marching-cubes benchmark grid.
pub const MC_SIDE: usize = 128;
/// TSDF voxel size of the benchmark (m).
pub const TSDF_VOXEL_M: f64 = 0.04;
/// TSDF truncation of the benchmark (m).
pub const TSDF_TRUNC_M: f64 = 0.12;

/// Measured numbers (milliseconds unless named otherwise).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BenchResults {
    /// Tracker update + scene output, 100 tracks, 50 detections (median).
    pub tracker_update_ms: f64,
    /// Fusing one 48^3 local occupancy volume into the 4 cm global grid (median).
    pub occupancy_fuse_48_ms: f64,
    /// Fusing one 96^3 local occupancy volume (median).
    pub occupancy_fuse_96_ms: f64,
    /// TSDF integration of one 240x240 fisheye ray-distance frame (mean over the sequence).
    pub tsdf_fisheye_ms: f64,
    /// TSDF integration of one 240x240 pinhole z-depth frame (mean), the Open3D comparison.
    pub tsdf_pinhole_ms: f64,
    /// Marching cubes on the 128^3 benchmark field (median).
    pub mc_128_ms: f64,
    /// Triangles of that mesh.
    pub mc_128_triangles: usize,
    /// Marching cubes of the fused fisheye TSDF.
    pub tsdf_mesh_ms: f64,
    /// Mean distance of the fused fisheye TSDF mesh's vertices to the true surface (m).
    pub tsdf_accuracy_m: f64,
    /// Mean distance of the fused occupancy mesh's vertices to the true surface (m).
    pub occupancy_accuracy_m: f64,
    /// Bytes of one allocated occupancy / TSDF block (8^3 voxels of 8 bytes plus the map entry).
    pub block_bytes: usize,
    /// TSDF grid bytes per m^2 of room floor after the sequence (5 m x 4 m room).
    pub tsdf_bytes_per_floor_m2: f64,
    /// Occupancy grid bytes per m^2 of room floor after fusing one volume per frame.
    pub occupancy_bytes_per_floor_m2: f64,
    /// A dense 4 cm grid over the room bounds +- 2 voxels (value + weight f32), per m^2 of floor.
    pub dense_bytes_per_floor_m2: f64,
    /// rayon threads used.
    pub threads: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// A 240x240 pinhole camera with a 90-degree field of view (the Open3D comparison camera).
pub fn pinhole_240() -> CameraCalibration {
    CameraCalibration {
        label: "pinhole-240".to_owned(),
        kind: CameraModelKind::Linear,
        params: vec![120.0, 120.0, 119.5, 119.5],
        width: 240,
        height: 240,
        valid_radius: 0.0,
        max_solid_angle: 0.0,
        t_device_camera: Se3::identity(),
        serial: String::new(),
    }
}

/// The ASE RGB camera at 240x240.
pub fn fisheye_240() -> CameraCalibration {
    aria::ase_rgb_704().rescale(240.0 / 704.0)
}

/// Depth frames of the benchmark room seen by `calib` along the benchmark trajectory.
pub fn bench_frames(calib: &CameraCalibration, kind: DepthKind) -> (Vec<Se3>, Vec<Vec<f32>>) {
    let scene = BoxRoom::ase_like();
    let rays = CameraRays::new(calib);
    let poses = scene.orbit_poses(BENCH_FRAMES);
    let frames = poses.iter().map(|p| scene.render(&rays, p, kind)).collect();
    (poses, frames)
}

/// A smooth field with plenty of surface on a `MC_SIDE`^3 grid, x fastest (a gyroid).
pub fn mc_field() -> Vec<f32> {
    let n = MC_SIDE;
    let k = 2.0 * std::f32::consts::PI * 4.0 / n as f32;
    (0..n * n * n)
        .map(|i| {
            let (x, y, z) = (
                (i % n) as f32 * k,
                ((i / n) % n) as f32 * k,
                (i / (n * n)) as f32 * k,
            );
            x.sin() * y.cos() + y.sin() * z.cos() + z.sin() * x.cos()
        })
        .collect()
}

fn mesh_accuracy(m: &crate::mesh::Mesh, scene: &BoxRoom) -> f64 {
    if m.vertices.is_empty() {
        return f64::NAN;
    }
    m.vertices
        .iter()
        .map(|v| {
            scene.surface_distance(&Point3::new(
                f64::from(v[0]),
                f64::from(v[1]),
                f64::from(v[2]),
            ))
        })
        .sum::<f64>()
        / m.vertices.len() as f64
}

fn bench_tracker() -> Result<f64, SceneError> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let boxes: Vec<Obb> = (0..100)
        .map(|i| {
            let c = Vector3::new((i % 10) as f64, (i / 10) as f64, 0.5);
            Obb::from_center_size_yaw(c, Vector3::new(0.5, 0.4, 0.6), rng.random_range(0.0..1.5))
        })
        .collect();
    let det = |o: &Obb, rng: &mut ChaCha8Rng| {
        let mut o = *o;
        o.t_world_object.translation.vector += Vector3::new(
            rng.random_range(-0.03..0.03),
            rng.random_range(-0.03..0.03),
            rng.random_range(-0.03..0.03),
        );
        Detection {
            obb: o,
            prob: rng.random_range(0.5..0.9),
            class_id: 3,
            class_probs: None,
        }
    };
    let mut t = ObbTracker::new(TrackerConfig::released())?;
    for k in 0..7 {
        let dets: Vec<Detection> = boxes.iter().map(|b| det(b, &mut rng)).collect();
        t.update(k * 100_000_000, &dets)?;
    }
    let mut times = Vec::new();
    for k in 0..100 {
        let dets: Vec<Detection> = boxes.iter().step_by(2).map(|b| det(b, &mut rng)).collect();
        let mut tk = t.clone();
        let start = Instant::now();
        tk.update((10 + k) * 100_000_000, &dets)?;
        let shown = tk.scene_tracks();
        times.push(ms_since(start));
        std::hint::black_box(shown);
    }
    Ok(median(times))
}

fn bench_occupancy(n: usize) -> Result<f64, SceneError> {
    let scene = BoxRoom::ase_like();
    let poses = scene.orbit_poses(8);
    let mut f = OccupancyFusion::new(OccupancyConfig::default())?;
    let vols: Vec<(VoxelGridSpec, Vec<f32>)> = poses
        .iter()
        .map(|p| {
            let spec = VoxelGridSpec::evl_default(evl_voxel_frame(p), n)?;
            let occ = scene.occupancy_volume(&spec);
            Ok((spec, occ))
        })
        .collect::<Result<_, SceneError>>()?;
    let mut times = Vec::new();
    for (spec, occ) in vols.iter().chain(vols.iter()) {
        let start = Instant::now();
        f.fuse(spec, occ)?;
        times.push(ms_since(start));
    }
    // The first pass allocates; the second runs on a warm grid like a long sequence.
    Ok(median(times[vols.len()..].to_vec()))
}

/// Runs every benchmark (a few seconds in release).
pub fn run_benchmarks() -> Result<BenchResults, SceneError> {
    let mut r = BenchResults {
        threads: rayon::current_num_threads(),
        block_bytes: BlockGrid::<TsdfVoxel>::bytes_per_block(),
        ..BenchResults::default()
    };
    r.tracker_update_ms = bench_tracker()?;
    r.occupancy_fuse_48_ms = bench_occupancy(48)?;
    r.occupancy_fuse_96_ms = bench_occupancy(96)?;

    let scene = BoxRoom::ase_like();
    let cfg = TsdfConfig {
        voxel_m: TSDF_VOXEL_M,
        truncation_m: TSDF_TRUNC_M,
        ..TsdfConfig::default()
    };
    for (calib, kind) in [
        (fisheye_240(), DepthKind::RayDistance),
        (pinhole_240(), DepthKind::ZDepth),
    ] {
        let (poses, frames) = bench_frames(&calib, kind);
        let mut f = TsdfFusion::new(cfg.clone())?;
        // The first call computes the calibration's rays; time the steady state.
        f.integrate(&frames[0], kind, &calib, &poses[0])?;
        let start = Instant::now();
        for (p, d) in poses.iter().zip(&frames).skip(1) {
            f.integrate(d, kind, &calib, p)?;
        }
        let per_frame = ms_since(start) / (poses.len() - 1) as f64;
        if kind == DepthKind::RayDistance {
            r.tsdf_fisheye_ms = per_frame;
            let start = Instant::now();
            let m = f.mesh();
            r.tsdf_mesh_ms = ms_since(start);
            r.tsdf_accuracy_m = mesh_accuracy(&m, &scene);
            let floor =
                (scene.room.max.x - scene.room.min.x) * (scene.room.max.y - scene.room.min.y);
            r.tsdf_bytes_per_floor_m2 = f.grid().memory_bytes() as f64 / floor;
        } else {
            r.tsdf_pinhole_ms = per_frame;
        }
    }

    let vals = mc_field();
    let grid = BlockGrid::from_dense(
        1.0 / MC_SIDE as f64,
        Vector3::zeros(),
        f32::NAN,
        [MC_SIDE; 3],
        [0; 3],
        &vals,
    )?;
    let params = McParams {
        iso: 0.0,
        min_weight: 0.0,
        inside: Inside::Above,
    };
    let mut times = Vec::new();
    for _ in 0..3 {
        let start = Instant::now();
        let m = marching_cubes(&grid, &params);
        times.push(ms_since(start));
        r.mc_128_triangles = m.num_triangles();
    }
    r.mc_128_ms = median(times);

    // Occupancy memory and accuracy: one 96^3 (4.17 cm) local volume per frame of the sequence.
    let mut occ = OccupancyFusion::new(OccupancyConfig::default())?;
    for p in scene.orbit_poses(BENCH_FRAMES) {
        let spec = VoxelGridSpec::evl_default(evl_voxel_frame(&p), 96)?;
        occ.fuse(&spec, &scene.occupancy_volume(&spec))?;
    }
    r.occupancy_accuracy_m = mesh_accuracy(&occ.mesh(), &scene);
    let floor = (scene.room.max.x - scene.room.min.x) * (scene.room.max.y - scene.room.min.y);
    r.occupancy_bytes_per_floor_m2 = occ.grid().memory_bytes() as f64 / floor;
    let h = 0.04;
    let ext = scene.room.max - scene.room.min + Vector3::repeat(4.0 * h);
    let dense_voxels = (ext / h).map(f64::ceil).product();
    r.dense_bytes_per_floor_m2 =
        dense_voxels * std::mem::size_of::<OccupancyVoxel>() as f64 / floor;
    Ok(r)
}

/// The benchmark results as a Markdown table.
pub fn format_table(r: &BenchResults) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "| measurement | value |\n| --- | --- |");
    let mut row = |k: &str, v: String| {
        let _ = writeln!(s, "| {k} | {v} |");
    };
    row("rayon threads", r.threads.to_string());
    row(
        "tracker update + scene output, 100 tracks x 50 detections",
        format!("{:.3} ms", r.tracker_update_ms),
    );
    row(
        "occupancy fuse, 48^3 local (8.3 cm) into 4 cm global",
        format!("{:.2} ms", r.occupancy_fuse_48_ms),
    );
    row(
        "occupancy fuse, 96^3 local (4.2 cm) into 4 cm global",
        format!("{:.2} ms", r.occupancy_fuse_96_ms),
    );
    row(
        "TSDF integrate 240x240 fisheye ray-distance frame (4 cm, trunc 12 cm)",
        format!("{:.2} ms", r.tsdf_fisheye_ms),
    );
    row(
        "TSDF integrate 240x240 pinhole z-depth frame (4 cm, trunc 12 cm)",
        format!("{:.2} ms", r.tsdf_pinhole_ms),
    );
    row(
        "marching cubes 128^3 gyroid",
        format!("{:.1} ms ({} triangles)", r.mc_128_ms, r.mc_128_triangles),
    );
    row(
        "marching cubes of the fused TSDF room",
        format!("{:.1} ms", r.tsdf_mesh_ms),
    );
    row(
        "TSDF mesh accuracy (mean vertex distance)",
        format!("{:.2} mm", r.tsdf_accuracy_m * 1e3),
    );
    row(
        "occupancy mesh accuracy (mean vertex distance)",
        format!("{:.2} mm", r.occupancy_accuracy_m * 1e3),
    );
    row(
        "bytes per allocated block (8^3 x 8 B + map entry)",
        r.block_bytes.to_string(),
    );
    row(
        "TSDF grid per m^2 of floor (5x4x2.6 m room)",
        format!("{:.0} kB", r.tsdf_bytes_per_floor_m2 / 1e3),
    );
    row(
        "occupancy grid per m^2 of floor (same room)",
        format!("{:.0} kB", r.occupancy_bytes_per_floor_m2 / 1e3),
    );
    row(
        "dense 4 cm occupancy grid per m^2 of floor (reference layout)",
        format!("{:.0} kB", r.dense_bytes_per_floor_m2 / 1e3),
    );
    s
}

/// Runs the benchmarks and formats them.
pub fn bench_table() -> Result<String, SceneError> {
    Ok(format_table(&run_benchmarks()?))
}

/// Writes a little-endian `.npy` file (`descr` e.g. "<f4", shape in C order).
pub fn write_npy(path: &Path, descr: &str, shape: &[usize], data: &[u8]) -> Result<(), SceneError> {
    let shape_txt = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Magic (6) + version (2) + length (2) + header + newline, padded to a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let io = |source| SceneError::Io {
        action: "write npy",
        source,
        path: path.to_owned(),
    };
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    f.write_all(b"\x93NUMPY\x01\x00").map_err(io)?;
    f.write_all(&(header.len() as u16).to_le_bytes())
        .map_err(io)?;
    f.write_all(header.as_bytes()).map_err(io)?;
    f.write_all(data).map_err(io)?;
    f.flush().map_err(io)
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes the reference script's inputs into `dir`: `pinhole_depth.npy` (N, 240, 240) f32 z-depth
/// in m, `poses.npy` (N, 4, 4) f64 T_world_camera, `mc_grid.npy` (128, 128, 128) f32 indexed
/// [z, y, x], `bench.json` (camera, voxel size, truncation, and this run's Rust timings).
pub fn write_reference_inputs(dir: &Path, results: &BenchResults) -> Result<(), SceneError> {
    std::fs::create_dir_all(dir).map_err(|source| SceneError::Io {
        action: "create directory",
        source,
        path: dir.to_owned(),
    })?;
    let calib = pinhole_240();
    let (poses, frames) = bench_frames(&calib, DepthKind::ZDepth);
    let n = frames.len();
    let depth: Vec<f32> = frames.concat();
    write_npy(
        &dir.join("pinhole_depth.npy"),
        "<f4",
        &[n, 240, 240],
        &f32_bytes(&depth),
    )?;
    let mut pose_bytes = Vec::with_capacity(n * 128);
    for p in &poses {
        let m = p.to_homogeneous();
        for r in 0..4 {
            for c in 0..4 {
                pose_bytes.extend_from_slice(&m[(r, c)].to_le_bytes());
            }
        }
    }
    write_npy(&dir.join("poses.npy"), "<f8", &[n, 4, 4], &pose_bytes)?;
    write_npy(
        &dir.join("mc_grid.npy"),
        "<f4",
        &[MC_SIDE; 3],
        &f32_bytes(&mc_field()),
    )?;
    let meta = serde_json::json!({
        "width": 240, "height": 240, "fx": 120.0, "fy": 120.0, "cx": 119.5, "cy": 119.5,
        "voxel_m": TSDF_VOXEL_M, "truncation_m": TSDF_TRUNC_M, "depth_max_m": 10.0,
        "mc_iso": 0.0, "rust": results,
    });
    let text = serde_json::to_string_pretty(&meta).map_err(|e| SceneError::Config {
        what: "benchmark metadata",
        reason: e.to_string(),
    })?;
    let path = dir.join("bench.json");
    std::fs::write(&path, text).map_err(|source| SceneError::Io {
        action: "write benchmark metadata",
        source,
        path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_header_is_aligned_and_parsable() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_npy(
            &p,
            "<f4",
            &[2, 3],
            &f32_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
        )
        .unwrap();
        let b = std::fs::read(&p).unwrap();
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hl]).unwrap();
        assert!(header.contains("'shape': (2, 3)") && header.ends_with('\n'));
        assert_eq!(b.len(), 10 + hl + 24);
        assert_eq!(
            f32::from_le_bytes([
                b[10 + hl + 20],
                b[10 + hl + 21],
                b[10 + hl + 22],
                b[10 + hl + 23]
            ]),
            6.0
        );
    }

    #[test]
    fn mc_field_mesh_is_closed_inside_the_grid() {
        // The gyroid crosses the grid faces, so only interior edges must be shared twice.
        let vals = mc_field();
        let grid =
            BlockGrid::from_dense(1.0, Vector3::zeros(), f32::NAN, [MC_SIDE; 3], [0; 3], &vals)
                .unwrap();
        let m = marching_cubes(
            &grid,
            &McParams {
                iso: 0.0,
                min_weight: 0.0,
                inside: Inside::Above,
            },
        );
        assert!(m.num_triangles() > 100_000);
        let bad = m.edge_use_counts().iter().filter(|(_, c)| *c > 2).count();
        assert_eq!(bad, 0);
    }
}
