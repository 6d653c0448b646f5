#!/usr/bin/env python3
"""Reference timings for the egovox-scene benchmark: Open3D CPU TSDF integration and
scikit-image marching cubes on the inputs the Rust benchmark exported.

    cargo run --release -p egovox-scene --example scene_bench -- /tmp/scene_bench
    python3 crates/scene/scripts/scene_bench_ref.py /tmp/scene_bench

Needs `pip install open3d scikit-image numpy`; Open3D's wheel loads libusb-1.0.so.0
(Debian: `apt-get install libusb-1.0-0`). Inputs (see egovox_scene::bench::write_reference_inputs):
pinhole_depth.npy (N, 240, 240) f32 z-depth in m, poses.npy (N, 4, 4) f64 T_world_camera,
mc_grid.npy (128, 128, 128) f32, bench.json (camera, voxel size, truncation, Rust timings).
Prints a Markdown table with the Rust / reference ratios (< 1 means Rust is faster).
"""

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def time_tsdf_legacy(o3d, depth, poses, meta, scalable):
    """Open3D legacy TSDF (3DMatch/KinectFusion running average): ScalableTSDFVolume or a dense
    UniformTSDFVolume over the 5 x 4 x 2.6 m room (6 m cube, same voxel size)."""
    intr = o3d.camera.PinholeCameraIntrinsic(
        meta["width"], meta["height"], meta["fx"], meta["fy"], meta["cx"], meta["cy"]
    )
    integ = o3d.pipelines.integration
    if scalable:
        vol = integ.ScalableTSDFVolume(
            voxel_length=meta["voxel_m"],
            sdf_trunc=meta["truncation_m"],
            color_type=integ.TSDFVolumeColorType.NoColor,
        )
    else:
        vol = integ.UniformTSDFVolume(
            length=6.0,
            resolution=int(round(6.0 / meta["voxel_m"])),
            sdf_trunc=meta["truncation_m"],
            color_type=integ.TSDFVolumeColorType.NoColor,
            origin=np.array([-0.5, -0.5, -0.5]),
        )
    colour = o3d.geometry.Image(np.zeros((meta["height"], meta["width"], 3), np.uint8))
    times = []
    for d, t_wc in zip(depth, poses):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            colour,
            o3d.geometry.Image(np.ascontiguousarray(d)),
            depth_scale=1.0,
            depth_trunc=meta["depth_max_m"],
            convert_rgb_to_intensity=False,
        )
        extrinsic = np.linalg.inv(t_wc)
        start = time.perf_counter()
        vol.integrate(rgbd, intr, extrinsic)
        times.append(time.perf_counter() - start)
    start = time.perf_counter()
    mesh = vol.extract_triangle_mesh()
    mesh_ms = (time.perf_counter() - start) * 1e3
    return statistics.mean(times[1:]) * 1e3, mesh_ms, len(mesh.triangles)


def time_tsdf_tensor(o3d, depth, poses, meta):
    """Open3D tensor VoxelBlockGrid on the CPU, 8^3 blocks like egovox."""
    o3c = o3d.core
    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"),
        attr_dtypes=(o3c.float32, o3c.float32),
        attr_channels=((1), (1)),
        voxel_size=meta["voxel_m"],
        block_resolution=8,
        block_count=100000,
        device=dev,
    )
    k = o3c.Tensor(
        [[meta["fx"], 0, meta["cx"]], [0, meta["fy"], meta["cy"]], [0, 0, 1]], o3c.float64
    )
    mult = meta["truncation_m"] / meta["voxel_m"]
    times = []
    for d, t_wc in zip(depth, poses):
        img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d))).to(dev)
        ext = o3c.Tensor(np.linalg.inv(t_wc), o3c.float64)
        start = time.perf_counter()
        coords = vbg.compute_unique_block_coordinates(
            img, k, ext, 1.0, meta["depth_max_m"], trunc_voxel_multiplier=mult
        )
        vbg.integrate(coords, img, k, ext, 1.0, meta["depth_max_m"], trunc_voxel_multiplier=mult)
        times.append(time.perf_counter() - start)
    start = time.perf_counter()
    mesh = vbg.extract_triangle_mesh(weight_threshold=2.0)
    mesh_ms = (time.perf_counter() - start) * 1e3
    return statistics.mean(times[1:]) * 1e3, mesh_ms, len(mesh.triangle.indices)


def time_marching_cubes(grid, iso):
    from skimage import measure

    times = []
    for _ in range(3):
        start = time.perf_counter()
        verts, faces, _, _ = measure.marching_cubes(grid, level=iso)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3, len(faces)


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    d = Path(sys.argv[1])
    meta = json.loads((d / "bench.json").read_text())
    rust = meta["rust"]
    depth = np.load(d / "pinhole_depth.npy")
    poses = np.load(d / "poses.npy")
    grid = np.load(d / "mc_grid.npy")

    rows = []
    mc_ms, mc_tris = time_marching_cubes(grid, meta["mc_iso"])
    rows.append(
        (
            "marching cubes 128^3 (skimage.measure.marching_cubes, Lewiner)",
            mc_ms,
            rust["mc_128_ms"],
            f"{mc_tris} vs {rust['mc_128_triangles']} triangles",
        )
    )
    try:
        import open3d as o3d
    except Exception as e:  # the import error names the missing library
        print(f"Open3D unavailable: {e}")
        o3d = None
    if o3d is not None:
        for scalable, name in [(True, "ScalableTSDFVolume"), (False, "UniformTSDFVolume, dense")]:
            legacy_ms, mesh_ms, tris = time_tsdf_legacy(o3d, depth, poses, meta, scalable)
            note = f"Open3D mesh {mesh_ms:.1f} ms, {tris} triangles"
            if tris == 0:
                note += " (integrated nothing: not a valid comparison)"
            rows.append(
                (f"TSDF 240x240 pinhole frame (Open3D {name})", legacy_ms, rust["tsdf_pinhole_ms"], note)
            )
        try:
            tensor_ms, mesh_ms, tris = time_tsdf_tensor(o3d, depth, poses, meta)
            rows.append(
                (
                    "TSDF 240x240 pinhole frame (Open3D t.VoxelBlockGrid, CPU, 8^3 blocks)",
                    tensor_ms,
                    rust["tsdf_pinhole_ms"],
                    f"Open3D mesh {mesh_ms:.1f} ms, {tris} triangles",
                )
            )
        except Exception as e:
            print(f"Open3D tensor TSDF failed: {e}")
    print(f"Open3D {getattr(o3d, '__version__', 'n/a')}, numpy {np.__version__}")
    print("| measurement | reference ms | egovox ms | egovox / reference | note |")
    print("| --- | --- | --- | --- | --- |")
    for name, ref, ours, note in rows:
        print(f"| {name} | {ref:.2f} | {ours:.2f} | {ours / ref:.2f} | {note} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
