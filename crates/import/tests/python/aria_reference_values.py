"""Prints the reference values that import_adt.rs and import_mps.rs compare against, computed with
the official projectaria-tools readers (not with egovox):

    pip install --no-deps projectaria-tools==2.3.0 numpy
    python3 crates/import/tests/python/aria_reference_values.py testdata/aria

ADT: AriaDigitalTwinDataProvider's boxes (T_scene_object, aabb) and device poses, interpolated
on SE(3) with sophus.interpolate, then rotated from ADT's Y-up scene to egovox's z-up world
(+90 degrees about x). MPS: projectaria_tools.core.mps readers.
"""
import sys
from pathlib import Path

import numpy as np
from projectaria_tools.core import mps, sophus
from projectaria_tools.core.sensor_data import TimeQueryOptions
from projectaria_tools.projects.adt import (
    AriaDigitalTwinDataPathsProvider,
    AriaDigitalTwinDataProvider,
)

R_ZUP_YUP = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


def quat_wxyz(T):
    return np.asarray(T.rotation().to_quat()).ravel().tolist()


def interpolated(poses_ns, pose_at, t_ns):
    """sophus.interpolate between the samples around t_ns."""
    i = max(k for k in range(len(poses_ns)) if poses_ns[k] <= t_ns)
    s = (t_ns - poses_ns[i]) / (poses_ns[i + 1] - poses_ns[i])
    return sophus.interpolate(pose_at(i), pose_at(i + 1), s), s


def adt(root: Path):
    prov = AriaDigitalTwinDataProvider(AriaDigitalTwinDataPathsProvider(str(root)).get_datapaths())
    T_zup = sophus.SE3.from_matrix(R_ZUP_YUP)
    for t, iid, name in [
        (87551170910700, 4541398132583473, "tv stand (static), first box time"),
        (87551204238700, 4709930779068635, "bedroom door (dynamic), second box time"),
    ]:
        b = prov.get_object_3d_boundingboxes_by_timestamp_ns(t, TimeQueryOptions.CLOSEST).data()[iid]
        a = b.aabb  # xmin, xmax, ymin, ymax, zmin, zmax in the object frame
        T_world_object = T_zup @ b.transform_scene_object
        centre = (T_world_object @ np.array([[(a[0] + a[1]) / 2], [(a[2] + a[3]) / 2], [(a[4] + a[5]) / 2]])).ravel()
        print(f"ADT {name}: centre {centre.tolist()} size {[float(a[1] - a[0]), float(a[3] - a[2]), float(a[5] - a[4])]}")
        print(f"    q_world_object wxyz {quat_wxyz(T_world_object)}")
    rgb = prov.raw_data_provider_ptr().get_stream_id_from_label("camera-rgb")
    t = prov.get_aria_device_capture_timestamps_ns(rgb)[1]
    traj_ns = [int(line.split(",")[1]) * 1000 for line in open(root / "aria_trajectory.csv").readlines()[1:]]
    T, s = interpolated(
        traj_ns,
        lambda i: prov.get_aria_3d_pose_by_timestamp_ns(traj_ns[i], TimeQueryOptions.CLOSEST).data().transform_scene_device,
        t,
    )
    T = T_zup @ T
    print(f"ADT device pose at RGB frame 1 ({t} ns, s = {s}): t {T.translation().ravel().tolist()}")
    print(f"    q_world_device wxyz {quat_wxyz(T)}")


def mps_sample(slam: Path):
    traj = mps.read_closed_loop_trajectory(str(slam / "closed_loop_trajectory.csv"))
    pts = mps.read_global_point_cloud(str(slam / "semidense_points.csv.gz"))
    keep = [p for p in pts if p.inverse_distance_std <= 0.005 and p.distance_std <= 0.05]
    print(f"MPS {len(traj)} poses, {len(pts)} points, {len(keep)} pass the EFM3D filter")
    print(f"    first kept point uid {keep[0].uid} at {keep[0].position_world.tolist()}")
    cal = mps.read_online_calibration(str(slam / "online_calibration.jsonl"))
    traj_ns = [int(p.tracking_timestamp.total_seconds() * 1e6 + 0.5) * 1000 for p in traj]
    in_span = [
        int(c.tracking_timestamp.total_seconds() * 1e6 + 0.5) * 1000
        for c in cal
        if traj_ns[0] <= c.tracking_timestamp.total_seconds() * 1e9 <= traj_ns[-1]
    ]
    print(f"    {len(cal)} online calibrations, {len(in_span)} inside the trajectory")
    t = in_span[7]
    T, s = interpolated(traj_ns, lambda i: traj[i].transform_world_device, t)
    print(f"MPS device pose at the 8th calibration in the trajectory ({t} ns, s = {s}):")
    print(f"    t {T.translation().ravel().tolist()} q_world_device wxyz {quat_wxyz(T)}")


if __name__ == "__main__":
    data = Path(sys.argv[1] if len(sys.argv) > 1 else "testdata/aria")
    adt(data / "adt_test_sequence")
    mps_sample(data / "mps_sample" / "slam")
