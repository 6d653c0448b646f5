#!/usr/bin/env python3
"""Writes an AEO-layout sequence folder (without its main.vrs) from the real ADT test clip.

The Aria Everyday Objects data is not redistributable and has no public sample, so its eval
layout is reproduced from the ADT clip (same device, same VRS): efm3d's `load_obbs_gt` and
`load_trajectory_aeo` read the file names and column positions written here. ADT's Y-up world
becomes AEO's MPS world (gravity -z) by R = +90 degrees about x, (x, y, z) -> (x, -z, y), applied
to the trajectory (positions, orientations, gravity; velocities are in the device frame) and to
the object poses. Column headers use other names than ADT's on purpose: efm3d reads these
files by position. Classes: ADT categories with an AEO counterpart get the AEO prototype name
(efm3d's aeo_to_efm.csv), the others keep their ADT name (efm3d leaves those out). The 2D boxes
are split per camera into efm3d's 6-column sensor_<i>_2d_bounding_box.csv files.

Standard library only. Run from this folder:
    python3 make_aeo_like.py ../adt_test_sequence .
Tests copy this folder and the clip's video.vrs (as main.vrs) into a temporary sequence folder.
"""

import csv
import json
import math
import os
import sys

S = math.sqrt(0.5)
# R_zup_yup as a quaternion (w, x, y, z).
Q_R = (S, S, 0.0, 0.0)

# ADT category -> AEO prototype name (the AEO names of efm3d's aeo_to_efm.csv).
AEO_NAMES = {
    "dining chair": "Chair",
    "armchair": "Chair",
    "chair": "Chair",
    "sofa": "Couch",
    "dining table": "Table",
    "coffee table": "Table",
    "side table": "Table",
    "table": "Table",
    "bed": "Bed",
    "wall artwork": "WallArt",
    "house plant": "Plant",
    "window": "Window",
    "mirror": "Mirror",
    "light": "Lamp",
    "lamp": "Lamp",
}

STREAMS = {"214-1": 0, "1201-1": 1, "1201-2": 2}


def rot(p):
    x, y, z = p
    return (x, -z, y)


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def fmt(v):
    return repr(float(v))


def main(adt, out):
    os.makedirs(os.path.join(out, "mps", "slam"), exist_ok=True)
    os.makedirs(os.path.join(out, "scene"), exist_ok=True)

    with open(os.path.join(adt, "aria_trajectory.csv")) as f:
        rows = list(csv.DictReader(f))
    cols = list(rows[0].keys())
    with open(os.path.join(out, "mps", "slam", "closed_loop_trajectory.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for r in rows:
            t = rot([float(r[f"t{a}_world_device"]) for a in "xyz"])
            q = (float(r["qw_world_device"]),) + tuple(float(r[f"q{a}_world_device"]) for a in "xyz")
            qw, qx, qy, qz = qmul(Q_R, q)
            g = rot([float(r[f"gravity_{a}_world"]) for a in "xyz"])
            r = dict(r)
            for a, v in zip("xyz", t):
                r[f"t{a}_world_device"] = fmt(v)
            r["qw_world_device"], r["qx_world_device"] = fmt(qw), fmt(qx)
            r["qy_world_device"], r["qz_world_device"] = fmt(qy), fmt(qz)
            for a, v in zip("xyz", g):
                r[f"gravity_{a}_world"] = fmt(v)
            w.writerow(r)

    with open(os.path.join(adt, "scene_objects.csv")) as f:
        rd = csv.reader(f)
        next(rd)
        objects = list(rd)
    with open(os.path.join(out, "scene", "scene_objects.csv"), "w") as f:
        f.write("# Object UID, Timestamp ( ns ), t_wo.x, t_wo.y, t_wo.z, q_wo.w, q_wo.x, q_wo.y, q_wo.z\n")
        for uid, ts, tx, ty, tz, qw, qx, qy, qz in objects:
            t = rot([float(tx), float(ty), float(tz)])
            q = qmul(Q_R, (float(qw), float(qx), float(qy), float(qz)))
            f.write(",".join([uid, ts] + [fmt(v) for v in t] + [fmt(v) for v in q]) + "\n")

    with open(os.path.join(adt, "3d_bounding_box.csv")) as f:
        rd = csv.reader(f)
        next(rd)
        boxes = list(rd)
    with open(os.path.join(out, "scene", "3d_bounding_box.csv"), "w") as f:
        f.write("# Object UID, Timestamp ( ns ), p_local_obj.xmin, p_local_obj.xmax, p_local_obj.ymin, p_local_obj.ymax, p_local_obj.zmin, p_local_obj.zmax\n")
        for row in boxes:
            f.write(",".join(row) + "\n")

    with open(os.path.join(adt, "instances.json")) as f:
        instances = json.load(f)
    with open(os.path.join(out, "scene", "instances.csv"), "w") as f:
        f.write("instance_uid,prototype_uid\n")
        for uid in sorted(instances, key=int):
            cat = instances[uid].get("category", "")
            f.write(f"{uid},{AEO_NAMES.get(cat, cat)}\n")

    per_camera = {0: [], 1: [], 2: []}
    with open(os.path.join(adt, "2d_bounding_box.csv")) as f:
        rd = csv.reader(f)
        next(rd)
        for stream, uid, ts, x0, x1, y0, y1, _ratio in rd:
            per_camera[STREAMS[stream]].append((uid, ts, x0, x1, y0, y1))
    for cam, rows in per_camera.items():
        with open(os.path.join(out, f"sensor_{cam}_2d_bounding_box.csv"), "w") as f:
            f.write("# Object_UID, timestamp [nanoseconds], x_min [pixel], x_max [pixel], y_min [pixel], y_max [pixel]\n")
            for row in rows:
                f.write(",".join(row) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
