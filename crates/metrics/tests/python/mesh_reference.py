#!/usr/bin/env python3
"""Independent surface metrics from given sample points (numpy + trimesh, which needs rtree and
scipy for its closest-point query).

Reads a case JSON (argv[1]):
  {"pred": {"vertices": [[x, y, z], ...], "faces": [[i, j, k], ...]}, "gt": {...},
   "pred_samples": [[x, y, z], ...], "gt_samples": [[x, y, z], ...]}
and prints {"pred_to_gt": [...], "gt_to_pred": [...], "acc", "comp", "prec", "recal", "fscore",
            "prec_1cm", "recal_1cm"}: exact point-to-triangle distances from
trimesh.proximity.closest_point, thresholds strictly below 0.05 m and 0.01 m as efm3d's
eval_mesh_to_mesh.
"""

import json
import sys

import numpy as np
import trimesh


def mesh(m):
    # process=False keeps vertices and faces exactly as given (no merging or reordering).
    return trimesh.Trimesh(
        vertices=np.asarray(m["vertices"], dtype=np.float64),
        faces=np.asarray(m["faces"], dtype=np.int64),
        process=False,
    )


def distances(target, points):
    _, dist, _ = trimesh.proximity.closest_point(target, np.asarray(points, dtype=np.float64))
    return np.asarray(dist, dtype=np.float64)


def main():
    with open(sys.argv[1]) as f:
        case = json.load(f)
    pred, gt = mesh(case["pred"]), mesh(case["gt"])
    acc = distances(gt, case["pred_samples"])
    comp = distances(pred, case["gt_samples"])
    prec, recal = float(np.mean(acc < 0.05)), float(np.mean(comp < 0.05))
    out = {
        "pred_to_gt": acc.tolist(),
        "gt_to_pred": comp.tolist(),
        "acc": float(np.mean(acc)),
        "comp": float(np.mean(comp)),
        "prec": prec,
        "recal": recal,
        "fscore": 2 * prec * recal / (prec + recal) if prec + recal > 0 else 0.0,
        "prec_1cm": float(np.mean(acc < 0.01)),
        "recal_1cm": float(np.mean(comp < 0.01)),
    }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
